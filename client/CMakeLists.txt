# headway_client: the Track client (replay), shared by the CLI and the tests.
add_library(headway_client STATIC replay.cc)
target_include_directories(headway_client PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(headway_client PUBLIC headway_api headway_core headway_grpc gRPC::grpc++)
headway_target_warnings(headway_client)

# Per-subcommand flags over absl flags.
add_library(headway_cli_flags STATIC cli_flags.cc)
target_include_directories(headway_cli_flags PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(headway_cli_flags PUBLIC absl::flags absl::flags_reflection absl::status
  absl::strings absl::str_format)
headway_target_warnings(headway_cli_flags)

add_executable(headway
  bench_accuracy_command.cc
  calib_command.cc
  convert_command.cc
  dsp_command.cc
  health_command.cc
  headway_main.cc
  load_command.cc
  locate_command.cc
  replay_command.cc
  map_command.cc
  radiomap_command.cc
  sim_command.cc
  train_modes_command.cc
  tune_steps_command.cc
)
target_link_libraries(headway PRIVATE headway_core headway_client headway_cli_flags)
headway_target_warnings(headway)
