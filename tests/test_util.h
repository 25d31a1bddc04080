// Helpers shared by the tests: the data folder and scratch files.
#ifndef HEADWAY_TESTS_TEST_UTIL_H_
#define HEADWAY_TESTS_TEST_UTIL_H_

#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

#include "gtest/gtest.h"

namespace headway::testing {

// The public recordings: $HEADWAY_DATA_DIR, default ../shared/data beside
// the source tree. Empty when absent.
inline std::string DataDir() {
  const char* env = std::getenv("HEADWAY_DATA_DIR");
  const std::string dir = env && *env ? env : std::string(HEADWAY_SOURCE_DIR) + "/../shared/data";
  return std::filesystem::is_directory(dir) ? dir : std::string();
}

// Skips the test with a clear message when the data subfolder is missing.
#define HEADWAY_REQUIRE_DATA(sub, var)                                                \
  const std::string var = ::headway::testing::DataDir().empty()                       \
                              ? std::string()                                         \
                              : ::headway::testing::DataDir() + "/" + (sub);          \
  if (var.empty() || !std::filesystem::exists(var)) {                                 \
    GTEST_SKIP() << "public data '" << (sub) << "' not found (set HEADWAY_DATA_DIR; " \
                 << "default ../shared/data beside the source tree)";                 \
  }

// A fresh scratch folder per test.
inline std::string ScratchDir() {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const std::filesystem::path dir = std::filesystem::temp_directory_path() /
                                    ("headway_test_" + std::to_string(::getpid())) /
                                    (std::string(info->test_suite_name()) + "." + info->name());
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir.string();
}

inline std::string WriteFile(const std::string& path, const std::string& content) {
  std::ofstream out(path, std::ios::binary);
  out << content;
  return path;
}

}  // namespace headway::testing

#endif  // HEADWAY_TESTS_TEST_UTIL_H_
