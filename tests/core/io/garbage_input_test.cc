// Every reader fed random bytes (and mutated real-looking lines) must return
// an error or parse, never crash or hang. Fixed seeds: reproducible.
#include <filesystem>
#include <fstream>
#include <random>

#include "core/io/hwlog.h"
#include "core/io/ilc_reader.h"
#include "core/io/inria_reader.h"
#include "core/io/ipin_reader.h"
#include "core/io/log_source.h"
#include "core/io/oxford_reader.h"
#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway::io {
namespace {

using ::headway::testing::ScratchDir;

std::string RandomBytes(std::mt19937_64& rng, size_t n, bool texty) {
  const char alphabet[] = "0123456789.-eE;,\t \nTYPE_ACCELROMTGYSBNWFIPQ#%nai";
  std::string s(n, '\0');
  for (char& c : s) {
    c = texty ? alphabet[rng() % (sizeof alphabet - 1)] : static_cast<char>(rng() & 0xff);
  }
  return s;
}

// Drains a source; returns the status (OK when it parsed cleanly).
absl::Status Drain(absl::StatusOr<std::unique_ptr<SensorSource>> src) {
  if (!src.ok()) return src.status();
  ImuMerger merger(*std::move(src));
  return ReadAll(merger).status();
}

TEST(GarbageInputTest, RandomBytesNeverCrashAnyReader) {
  const std::string dir = ScratchDir();
  std::mt19937_64 rng(20261213);
  int errors = 0, runs = 0;
  for (int iter = 0; iter < 150; ++iter) {
    const bool texty = iter % 2 == 0;
    const std::string bytes = RandomBytes(rng, 1 + rng() % 4000, texty);
    const std::string file = dir + "/g.bin";
    std::ofstream(file, std::ios::binary) << bytes;
    for (const char* format : {"ilc", "ipin", "oxford", "hwlog"}) {
      std::string f = format;
      const absl::Status s = Drain(OpenLog(&f, file));
      ++runs;
      if (!s.ok()) {
        ++errors;
        EXPECT_NE(s.message().find("g.bin"), std::string::npos) << format << ": " << s;
      }
    }
    // Inria: garbage in one of the four files.
    const std::string seq = dir + "/seq";
    std::filesystem::create_directories(seq);
    for (const char* f : {"accelerometer.txt", "gyroscope.txt", "magnetometer.txt"}) {
      std::ofstream(seq + "/" + f, std::ios::binary) << (f[0] == 'g' ? bytes : "0.1 1 2 3 4 5 6\n");
    }
    std::string inria = "inria";
    const absl::Status s = Drain(OpenLog(&inria, seq));
    if (!s.ok()) {
      EXPECT_NE(s.message().find("gyroscope.txt"), std::string::npos) << s;
    }
    (void)ReadIlcWaypoints(file);
    (void)ReadIpinLandmarks(file);
    (void)ReadOxfordSteps(file);
    (void)ReadHwlogTruth(file);
  }
  // Random bytes are almost never a valid log.
  EXPECT_GT(errors, runs / 2);
}

TEST(GarbageInputTest, MutatedValidLogsFailCleanly) {
  const std::string dir = ScratchDir();
  const std::string ilc =
      "1574559495401\tTYPE_ACCELEROMETER\t-0.85562134\t1.8243561\t9.826508\t2\n"
      "1574559495401\tTYPE_GYROSCOPE_UNCALIBRATED\t-0.35\t0.0017\t0.057\t-0.0015\t-6.2E-4\t-1.3E-"
      "4\t3\n"
      "1574559497191\tTYPE_WIFI\tFMI\ta8:0c:ca:03:9d:d7\t-49\t2422\t1574559495450\n";
  std::mt19937_64 rng(7);
  for (int iter = 0; iter < 300; ++iter) {
    std::string m = ilc;
    for (int k = 0; k < 3; ++k) m[rng() % m.size()] = static_cast<char>(rng() & 0xff);
    std::ofstream(dir + "/m.txt", std::ios::binary) << m;
    std::string format = "ilc";
    (void)Drain(OpenLog(&format, dir + "/m.txt"));  // must return, either way
  }
  SUCCEED();
}

}  // namespace
}  // namespace headway::io
