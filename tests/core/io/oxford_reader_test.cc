#include "core/io/oxford_reader.h"

#include <filesystem>

#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway::io {
namespace {

using ::headway::testing::ScratchDir;
using ::headway::testing::WriteFile;

TEST(OxfordReaderTest, StreamsAccelAndSkipsZeroRows) {
  const std::string p = WriteFile(ScratchDir() + "/user1_hand_1.csv",
                                  "0,0,0,0,0,0,0\n"
                                  "1012471532132,0.48243165,2.4528596,4.9643774,0,0,0\n"
                                  "1012481532132,0.5,2.4,4.9,1,1,0\n"
                                  "1012491532132,0.5,2.4,4.9,1,3,0\n");
  auto r = OxfordReader::Open(p);
  ASSERT_TRUE(r.ok()) << r.status();
  auto events = ReadAll(**r);
  ASSERT_TRUE(events.ok()) << events.status();
  ASSERT_EQ(events->size(), 3u);
  EXPECT_EQ((*r)->zero_rows_skipped(), 1);
  const auto& s = std::get<ImuSample>((*events)[0]);
  EXPECT_TRUE(s.has_accel);
  EXPECT_FALSE(s.has_gyro);
  EXPECT_EQ(s.t_ns, 1012471532132LL);
  auto steps = ReadOxfordSteps(p);
  ASSERT_TRUE(steps.ok()) << steps.status();
  EXPECT_EQ(steps->placement, "hand");
  EXPECT_EQ(steps->truth_total, 3);
  ASSERT_EQ(steps->truth.size(), 3u);  // one entry per step, two at the last row
  EXPECT_EQ(steps->truth[2].t_ns, 1012491532132LL);
  EXPECT_EQ(steps->algorithm_total, 1);
}

TEST(OxfordReaderTest, MalformedRowsNameFileAndLine) {
  const std::string p =
      WriteFile(ScratchDir() + "/user1_bag_1.csv", "1,2,3,4,0,0,0\n5,6,seven,8,0,0,0\n");
  auto r = OxfordReader::Open(p);
  ASSERT_TRUE(r.ok());
  auto events = ReadAll(**r);
  ASSERT_FALSE(events.ok());
  EXPECT_NE(events.status().message().find(p + ":2: expected"), std::string::npos)
      << events.status();
  const std::string q =
      WriteFile(ScratchDir() + "/user1_bag_2.csv", "1,2,3,4,0,5,0\n2,2,3,4,0,4,0\n");
  auto steps = ReadOxfordSteps(q);
  ASSERT_FALSE(steps.ok());
  EXPECT_NE(steps.status().message().find(q + ":2: steps_ground_truth decreased"),
            std::string::npos);
}

TEST(OxfordReaderTest, AbsurdStepJumpIsAnErrorNotAnAllocation) {
  const std::string p =
      WriteFile(ScratchDir() + "/user1_bag_3.csv", "1,0,0,9.8,0,0,0\n2,0,0,9.8,0,999999999999,0\n");
  auto steps = ReadOxfordSteps(p);
  ASSERT_FALSE(steps.ok());
  EXPECT_NE(steps.status().message().find(p + ":2: steps_ground_truth jumps by 999999999999"),
            std::string::npos)
      << steps.status();
}

TEST(OxfordReaderTest, EveryRealTraceParses) {
  HEADWAY_REQUIRE_DATA("oxford-steps", root);
  int files = 0;
  for (const auto& e : std::filesystem::directory_iterator(root)) {
    if (e.path().extension() != ".csv") continue;
    auto r = OxfordReader::Open(e.path().string());
    ASSERT_TRUE(r.ok()) << r.status();
    ImuMerger merger(*std::move(r));
    auto events = ReadAll(merger);
    ASSERT_TRUE(events.ok()) << events.status();
    auto steps = ReadOxfordSteps(e.path().string());
    ASSERT_TRUE(steps.ok()) << steps.status();
    EXPECT_GE(steps->truth_total, 300) << e.path();
    EXPECT_LE(steps->truth_total, 360) << e.path();
    std::printf("%-45s %6lld samples, %lld out-of-order dropped, %lld truth steps\n",
                e.path().filename().c_str(), static_cast<long long>(merger.stats().imu_out),
                static_cast<long long>(merger.stats().out_of_order_dropped),
                static_cast<long long>(steps->truth_total));
    ++files;
  }
  EXPECT_GT(files, 0);
}

}  // namespace
}  // namespace headway::io
