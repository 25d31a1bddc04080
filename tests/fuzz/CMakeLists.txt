# libFuzzer targets (clang only): tests/fuzz/fuzz_readers.cc.
foreach(target ilc ipin oxford hwlog inria yaml map_image imdf beacon_sites)
  add_executable(fuzz_${target} fuzz_readers.cc)
  target_compile_definitions(fuzz_${target} PRIVATE HEADWAY_FUZZ_TARGET="${target}")
  target_compile_options(fuzz_${target} PRIVATE -fsanitize=fuzzer,address)
  target_link_options(fuzz_${target} PRIVATE -fsanitize=fuzzer,address)
  target_link_libraries(fuzz_${target} PRIVATE headway_core)
endforeach()
