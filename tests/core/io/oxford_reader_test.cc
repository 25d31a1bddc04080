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

// Placements in one spelling whatever the file or the stats.csv row says.
TEST(OxfordReaderTest, PlacementsInOneSpelling) {
  EXPECT_EQ(NormaliseOxfordPlacement("InHand"), "hand");
  EXPECT_EQ(NormaliseOxfordPlacement("SwingingArm"), "swinging");
  EXPECT_EQ(NormaliseOxfordPlacement("Front-Pocket"), "frontpocket");
  EXPECT_EQ(NormaliseOxfordPlacement("ArmBand"), "armband");
  EXPECT_EQ(NormaliseOxfordPlacement("purse"), "purse");
  const std::string p =
      WriteFile(ScratchDir() + "/user12_front_pocket_1506422223341.csv", "1,0.5,2.4,4.9,1,1,0\n");
  auto steps = ReadOxfordSteps(p);
  ASSERT_TRUE(steps.ok()) << steps.status();
  EXPECT_EQ(steps->placement, "frontpocket");
}

TEST(OxfordReaderTest, TuningSetLayout) {
  const std::string dir = ScratchDir();
  const std::string acc = WriteFile(dir + "/acc.csv",
                                    "583718602288785,3,-1.829795,2.5267458,9.544153\n"
                                    "583718622014098,3,-1.223855,3.1973512,7.077283\n");
  auto r = OxfordReader::Open(acc, OxfordFormat::kOptimisation);
  ASSERT_TRUE(r.ok()) << r.status();
  auto events = ReadAll(**r);
  ASSERT_TRUE(events.ok()) << events.status();
  ASSERT_EQ(events->size(), 2u);
  EXPECT_DOUBLE_EQ(std::get<ImuSample>((*events)[1]).accel_mps2.z(), 7.077283);
  // A validation-layout row is not a tuning-set row.
  const std::string bad = WriteFile(dir + "/bad.csv", "1012471532132,0.48,2.45,4.96,0,0,0\n");
  auto rb = OxfordReader::Open(bad, OxfordFormat::kOptimisation);
  ASSERT_TRUE(rb.ok());
  auto eb = ReadAll(**rb);
  ASSERT_FALSE(eb.ok());
  EXPECT_NE(eb.status().message().find(bad + ":1"), std::string::npos) << eb.status();
  const std::string absurd = WriteFile(dir + "/absurd.csv", "1,3,1e9,0,0\n");
  auto ra = OxfordReader::Open(absurd, OxfordFormat::kOptimisation);
  ASSERT_TRUE(ra.ok());
  EXPECT_FALSE(ReadAll(**ra).ok());

  const std::string stats =
      WriteFile(dir + "/stats.csv",
                "#dir, user, phone, position, surface, duration(s), steps \n"
                "Pixel_Jamie_Hard_InHand_1, Jamie, Pixel, InHand, Hard, 163, 292\n"
                "Samsung_Dario_Hard_ArmBand_1, Dario, Samsung, ArmBand, Hard, 177, 316\n");
  auto walks = ReadOxfordStats(stats);
  ASSERT_TRUE(walks.ok()) << walks.status();
  ASSERT_EQ(walks->size(), 2u);
  EXPECT_EQ((*walks)[0].dir, "Pixel_Jamie_Hard_InHand_1");
  EXPECT_EQ((*walks)[0].placement, "hand");
  EXPECT_EQ((*walks)[0].steps, 292);
  EXPECT_EQ((*walks)[1].placement, "armband");
  const std::string bad_stats = WriteFile(dir + "/s2.csv", "../etc, a, b, c, d, 1, 2\nx, y\n");
  auto bw = ReadOxfordStats(bad_stats);
  ASSERT_FALSE(bw.ok());
  EXPECT_NE(bw.status().message().find(bad_stats + ":1"), std::string::npos) << bw.status();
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
