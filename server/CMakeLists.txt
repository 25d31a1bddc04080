add_executable(headwayd headwayd_main.cc)
target_link_libraries(headwayd PRIVATE
  gRPC::grpc++
  gRPC::grpc++_reflection
  absl::flags
  absl::flags_parse
  absl::flags_usage
  absl::synchronization
)
headway_target_warnings(headwayd)
