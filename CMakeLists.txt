cmake_minimum_required(VERSION 3.22)
project(headway VERSION 0.1.0 LANGUAGES CXX)

# Build options. Sanitizers are exclusive: pick one at configure time.
option(HEADWAY_ASAN "Build with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
option(HEADWAY_TSAN "Build with ThreadSanitizer" OFF)
option(HEADWAY_WERROR "Treat warnings in project code as errors" ON)
option(HEADWAY_BUILD_TESTS "Build the GoogleTest suites" ON)
option(HEADWAY_BUILD_BENCH "Build the Google Benchmark programs" ON)
option(HEADWAY_FUZZ "Build the libFuzzer targets in tests/fuzz (needs clang)" OFF)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
endif()

if(HEADWAY_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "HEADWAY_FUZZ needs clang: -DCMAKE_CXX_COMPILER=clang++")
  endif()
  # Coverage feedback from the code under test, not only the target.
  add_compile_options(-fsanitize=fuzzer-no-link,address)
  add_link_options(-fsanitize=address)
endif()
if(HEADWAY_ASAN AND HEADWAY_TSAN)
  message(FATAL_ERROR "HEADWAY_ASAN and HEADWAY_TSAN cannot be combined")
endif()
if(HEADWAY_ASAN)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
if(HEADWAY_TSAN)
  add_compile_options(-fsanitize=thread -fno-omit-frame-pointer)
  add_link_options(-fsanitize=thread)
endif()

# Debian 12 ships CMake configs for gRPC, Abseil and Eigen; protobuf only has
# the FindProtobuf module and OpenCV's config needs the meta-package (see
# cmake/FindHeadwayOpenCV.cmake).
find_package(Threads REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_package(absl CONFIG REQUIRED)
find_package(Eigen3 3.4 CONFIG REQUIRED)
find_package(yaml-cpp CONFIG REQUIRED)  # map descriptors (core/io/yaml.cc)
list(APPEND CMAKE_MODULE_PATH ${PROJECT_SOURCE_DIR}/cmake)
find_package(HeadwayOpenCV REQUIRED COMPONENTS core imgproc imgcodecs ml)

# Warnings for project targets only (generated code and third-party headers
# are compiled without -Werror).
set(HEADWAY_WARNINGS -Wall -Wextra -Wpedantic -Wshadow -Wnon-virtual-dtor
                     -Wno-sign-compare)
if(HEADWAY_WERROR)
  list(APPEND HEADWAY_WARNINGS -Werror)
endif()
function(headway_target_warnings target)
  target_compile_options(${target} PRIVATE ${HEADWAY_WARNINGS})
endfunction()

add_subdirectory(proto)
add_subdirectory(core)
add_subdirectory(server)
add_subdirectory(client)

if(HEADWAY_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
  add_subdirectory(tests)
  if(HEADWAY_FUZZ)
    add_subdirectory(tests/fuzz)
  endif()
endif()
if(HEADWAY_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()
