add_executable(headway
  bench_accuracy_command.cc
  calib_command.cc
  cli_flags.cc
  convert_command.cc
  dsp_command.cc
  headway_main.cc
  locate_command.cc
  map_command.cc
  sim_command.cc
  train_modes_command.cc
)
target_link_libraries(headway PRIVATE headway_core)
headway_target_warnings(headway)
