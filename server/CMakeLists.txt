# headway_server: the Positioning service (transport around core's Pipeline).
add_library(headway_server STATIC
  log.cc
  options_file.cc
  positioning_service.cc
)
target_include_directories(headway_server PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(headway_server PUBLIC headway_core headway_grpc gRPC::grpc++ absl::strings
  absl::str_format absl::time)
headway_target_warnings(headway_server)

add_executable(headwayd headwayd_main.cc)
target_link_libraries(headwayd PRIVATE
  headway_server
  gRPC::grpc++
  gRPC::grpc++_reflection
  absl::flags
  absl::flags_parse
  absl::flags_reflection
  absl::flags_usage
  absl::synchronization
)
headway_target_warnings(headwayd)
