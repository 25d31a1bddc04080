#include "core/pedestrian/step_counter.h"

#include <vector>

#include "core/pedestrian/step_detector.h"
#include "core/sim/simulator.h"
#include "gtest/gtest.h"

namespace headway {
namespace {

constexpr int64_t kMs = 1'000'000;

// Feeds detections at these intervals (ms) after a first one at t0_ms.
int64_t Feed(StepCounter* c, int64_t t0_ms, const std::vector<int64_t>& intervals_ms) {
  int64_t t = t0_ms;
  c->OnStep(t * kMs);
  for (int64_t d : intervals_ms) {
    t += d;
    c->OnStep(t * kMs);
  }
  return t;
}

TEST(StepCounterTest, AWalkCountsFromItsFirstStepOnceABoutOpens) {
  StepCounter c;  // 8 steps open a bout
  int64_t t = 0;
  for (int i = 0; i < 7; ++i) {
    c.OnStep(t * kMs);
    t += 550;
  }
  EXPECT_EQ(c.steps(), 0);  // not yet a bout
  c.OnStep(t * kMs);
  EXPECT_EQ(c.steps(), 8);  // the opening steps count at once
  for (int i = 0; i < 100; ++i) {
    t += 550;
    c.OnStep(t * kMs);
  }
  EXPECT_EQ(c.steps(), 108);
  EXPECT_EQ(c.detections(), 108);
}

TEST(StepCounterTest, AnAsymmetricGaitIsAWalk) {
  // A phone in one back pocket: the two legs' peaks alternate 0.42 / 0.61 s.
  StepCounter c;
  std::vector<int64_t> gait;
  for (int i = 0; i < 40; ++i) gait.push_back(i % 2 ? 610 : 420);
  Feed(&c, 0, gait);
  EXPECT_EQ(c.steps(), 41);
}

TEST(StepCounterTest, HandlingPeaksBeforeAWalkAreNotCounted) {
  StepCounter c;
  // Putting the phone away: irregular peaks, none a pause long enough to
  // end anything (< 1.2 s), then 1.1 s later a steady walk of 30 steps.
  int64_t t = Feed(&c, 0, {280, 920, 320, 950, 1130, 370, 1150});
  EXPECT_EQ(c.steps(), 0);
  Feed(&c, t + 1100, std::vector<int64_t>(29, 500));
  // The irregular peaks are never counted; all 30 steps of the walk are.
  EXPECT_EQ(c.steps(), 30);
  EXPECT_EQ(c.detections(), 8 + 30);
}

TEST(StepCounterTest, APauseEndsABoutAndAShortShuffleAfterItIsNotCounted) {
  StepCounter c;
  int64_t t = Feed(&c, 0, std::vector<int64_t>(19, 500));  // 20 steps
  ASSERT_EQ(c.steps(), 20);
  // 3 s standing, then five steps: turning round at a door.
  Feed(&c, t + 3000, std::vector<int64_t>(4, 500));
  EXPECT_EQ(c.steps(), 20);
  EXPECT_EQ(c.detections(), 25);
}

TEST(StepCounterTest, APauseOfExactlyTheGapEndsTheBout) {
  StepCounter c;  // 1.2 s
  int64_t t = Feed(&c, 0, std::vector<int64_t>(9, 500));
  ASSERT_EQ(c.steps(), 10);
  Feed(&c, t + 1199, {});
  EXPECT_EQ(c.steps(), 11);  // just inside: still walking
  Feed(&c, t + 1199 + 1200, {});
  EXPECT_EQ(c.steps(), 11);  // a pause of exactly 1.2 s
}

TEST(StepCounterTest, TwoStepBoutsNeedOnlyTwoDetectionsApartInTime) {
  StepCounterSettings s;
  s.bout_min_steps = 2;
  StepCounter c(s);
  c.OnStep(0);
  EXPECT_EQ(c.steps(), 0);
  c.OnStep(0);  // the same instant: no interval, no bout
  EXPECT_EQ(c.steps(), 0);
  c.OnStep(600 * kMs);
  EXPECT_EQ(c.steps(), 2);
}

TEST(StepCounterTest, TimesFarApartDoNotOverflow) {
  StepCounter c;
  c.OnStep(INT64_MIN);
  c.OnStep(INT64_MAX);  // a pause of ~585 years
  EXPECT_EQ(c.detections(), 2);
  EXPECT_EQ(c.steps(), 0);
}

TEST(StepCounterTest, OneStepBoutsCountEveryDetection) {
  StepCounterSettings s;
  s.bout_min_steps = 1;
  StepCounter c(s);
  Feed(&c, 0, {280, 920, 5000, 320});
  EXPECT_EQ(c.steps(), 5);
}

TEST(StepCounterTest, ATimeGoingBackEndsTheBout) {
  StepCounter c;
  int64_t t = Feed(&c, 10'000, std::vector<int64_t>(9, 500));
  ASSERT_EQ(c.steps(), 10);
  c.OnStep((t - 5000) * kMs);  // a clock reset: not part of the walk
  EXPECT_EQ(c.steps(), 10);
}

TEST(StepCounterTest, ASimulatedWalkIsCountedWhole) {
  // The detector on a simulated walk in two modes, counted in bouts: a
  // steady walk keeps its steps.
  for (CarryingMode mode : {CarryingMode::kHandheld, CarryingMode::kPocket}) {
    sim::SimOptions o;
    o.duration_s = 120;
    o.seed = 5;
    o.modes = {{0, mode}};
    sim::Simulator sim(o);
    StepDetector detector;
    StepCounter counter;
    int64_t truth = 0;
    sim::SimEvent e;
    while (sim.Next(&e)) {
      if (std::holds_alternative<StepTruth>(e)) ++truth;
      if (const auto* s = std::get_if<ImuSample>(&e)) {
        if (auto step = detector.Update(*s)) counter.OnStep(step->t_ns);
      }
    }
    ASSERT_GT(detector.steps(), 100);
    EXPECT_EQ(counter.detections(), detector.steps());
    std::printf("%s: truth %lld, detected %lld, counted %lld\n", CarryingModeName(mode).data(),
                static_cast<long long>(truth), static_cast<long long>(detector.steps()),
                static_cast<long long>(counter.steps()));
    // One step at most: the first interval out of standing may be irregular
    // (seen: handheld 206 true, 206 detected, 205 counted). Losing the
    // opening bout would cost 8.
    EXPECT_LE(std::abs(counter.steps() - truth), 1);
  }
}

TEST(StepCounterTest, SettingsAreChecked) {
  std::string error;
  EXPECT_TRUE(StepCounterSettings{}.IsValid(&error));
  StepCounterSettings s;
  s.bout_min_steps = 0;
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("bout_min_steps"), std::string::npos);
  s = {};
  s.bout_gap_s = 0;
  EXPECT_FALSE(s.IsValid(&error));
  s = {};
  s.bout_max_interval_ratio = 0.5;
  EXPECT_FALSE(s.IsValid(&error));
}

}  // namespace
}  // namespace headway
