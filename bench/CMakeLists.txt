foreach(name pipeline_bench map_bench positioning_bench)
  add_executable(${name} ${name}.cc)
  target_link_libraries(${name} PRIVATE headway_core benchmark::benchmark benchmark::benchmark_main)
  target_compile_definitions(${name} PRIVATE HEADWAY_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  headway_target_warnings(${name})
endforeach()

# The session store: links the server library (core does not).
add_executable(store_bench store_bench.cc)
target_link_libraries(store_bench PRIVATE headway_server benchmark::benchmark
  benchmark::benchmark_main)
headway_target_warnings(store_bench)

# One batch end to end through the service (links the server and the
# replay client's message builder).
add_executable(service_bench service_bench.cc)
target_link_libraries(service_bench PRIVATE headway_server headway_client benchmark::benchmark
  benchmark::benchmark_main)
headway_target_warnings(service_bench)
