#include "core/pipeline/mode_change_resolver.h"

#include <cmath>
#include <functional>
#include <limits>
#include <optional>
#include <vector>

#include "core/filter/baselines.h"
#include "core/geometry.h"
#include "core/pedestrian/mode_change.h"
#include "gtest/gtest.h"

namespace headway {
namespace {

constexpr int64_t kStepNs = 500'000'000;  // 2 steps/s
const Eigen::Vector2d kReseedAt(5, 5);    // where a re-seed puts the filter, m

// Walks due north; the phone moves to a new place after `change_at` steps,
// which turns its heading by `jump_rad`; the recogniser confirms the change
// three steps later. Returns the resolver's outcome once it resolved. The
// pipeline's walking direction from the gait is `walking(step)` (due north
// unless a test says otherwise).
struct Walk {
  ModeChangeResolver resolver;
  filter::Pdr pdr;
  ModeChangeResolver::Outcome outcome;
  int resolved_at = -1;  // the step that resolved the change
  std::function<std::optional<double>(int)> walking = [](int) { return 0.0; };
  bool fresh = true;  // false: the gait's direction was learnt across the change
  explicit Walk(const ModeChangeOptions& o) : resolver(o, /*recognising=*/true) {
    pdr.Initialize({Eigen::Vector2d::Zero(), 1.0});
  }
  void Run(int steps, int change_at, double jump_rad, CarryingMode to = CarryingMode::kPocket,
           CarryingMode from = CarryingMode::kHandheld, int reseed_at = -1, double turn_rad = 0) {
    for (int i = 0; i < steps; ++i) {
      const int64_t t = (i + 1) * kStepNs;
      if (i == reseed_at) {  // the pipeline re-seeds the filter
        pdr.Initialize({kReseedAt, 1.0});
        resolver.ForgetCheckpoints();
      }
      if (i == change_at + 3) resolver.OnModeChange(from, to, t);
      // The walker turns by turn_rad as the phone moves.
      const double base = i >= change_at ? jump_rad + turn_rad : 0.0;
      const double applied = base + resolver.offset_rad();
      filter::StepInput in;
      in.t_ns = t;
      in.frequency_hz = 2;
      in.length_m = 0.7;
      in.heading_rad = applied;
      resolver.BeforeStep(t, base, Eigen::Vector3f::Zero(), pdr);
      pdr.OnStep(in);
      resolver.Record({t, base, applied, 0.7, 2, 1, false});
      // The gait's direction starts afresh as the phone moves (unless a test
      // says it was learnt across the change).
      GaitDirection gait;
      gait.heading_rad = walking(i);
      gait.since_ns = i >= change_at && fresh ? (change_at + 1) * kStepNs : 0;
      const ModeChangeResolver::Outcome o = resolver.Resolve(&pdr, nullptr, gait);
      if (o.offset && resolved_at < 0) resolved_at = i;
      outcome.offset |= o.offset;
      outcome.remembered |= o.remembered;
      outcome.replayed |= o.replayed;
      outcome.walking |= o.walking;
    }
  }
};

TEST(ModeChangeResolverTest, OffsetUndoesTheJumpAndTheFilterIsReplayed) {
  Walk w{ModeChangeOptions()};
  w.Run(/*steps=*/24, /*change_at=*/10, /*jump_rad=*/1.0);
  EXPECT_TRUE(w.outcome.offset);
  EXPECT_TRUE(w.outcome.replayed);  // a checkpoint was kept at the jump
  EXPECT_FALSE(w.outcome.remembered);
  EXPECT_NEAR(w.resolver.offset_rad(), -1.0, 1e-6);
  // Re-run from before the jump: the whole track is due north.
  EXPECT_NEAR(w.pdr.Estimate().xy_m.x(), 0.0, 1e-6);
  EXPECT_NEAR(w.pdr.Estimate().xy_m.y(), 24 * 0.7, 1e-6);
}

// The walker turns west as the phone moves (eq. (14) cannot tell the two
// apart: it takes the whole jump for the phone's). The gait's walking
// direction, west, disagrees with eq. (14)'s north by 90 deg: the offset
// takes the gait's, and the walk from the change on goes west.
TEST(ModeChangeResolverTest, ATurnDuringTheChangeTakesTheGaitsWalkingDirection) {
  for (const bool check : {true, false}) {
    SCOPED_TRACE(check ? "with the check" : "without");
    ModeChangeOptions o;
    if (!check) o.walking_check_rad = 0;
    Walk w{o};
    w.walking = [](int i) { return i >= 10 ? std::optional<double>(-kPi / 2) : 0.0; };
    w.Run(/*steps=*/24, /*change_at=*/10, /*jump_rad=*/1.0, CarryingMode::kPocket,
          CarryingMode::kHandheld, /*reseed_at=*/-1, /*turn_rad=*/-kPi / 2);
    ASSERT_TRUE(w.outcome.offset);
    EXPECT_EQ(w.outcome.walking, check);
    if (check) {
      EXPECT_NEAR(w.resolver.offset_rad(), -1.0, 1e-6);
      // North up to the change; after it the settle steps are taken straight
      // on (north), the rest west.
      EXPECT_LT(w.pdr.Estimate().xy_m.x(), -8 * 0.7);
    } else {
      EXPECT_NEAR(w.resolver.offset_rad(), -1.0 + kPi / 2, 1e-6);  // the turn went into it
      EXPECT_NEAR(w.pdr.Estimate().xy_m.x(), 0.0, 1e-6);
    }
  }
}

// Eq. (14) stands when the gait's direction is within its own error of it
// (30 deg off), opposite to it (what a gait sign gone wrong looks like), or
// learnt across the change (it mixes the old carry's in).
TEST(ModeChangeResolverTest, AGaitDirectionNearOppositeOrStaleLeavesEq14sOffset) {
  struct Case {
    const char* what;
    double heading_rad;
    bool fresh;
  };
  for (const Case& c :
       {Case{"near", 0.5, true}, Case{"opposite", kPi, true}, Case{"stale", -kPi / 2, false}}) {
    SCOPED_TRACE(c.what);
    Walk w{ModeChangeOptions()};
    w.walking = [&c](int) { return c.heading_rad; };
    w.fresh = c.fresh;
    w.Run(/*steps=*/24, /*change_at=*/10, /*jump_rad=*/1.0);
    ASSERT_TRUE(w.outcome.offset);
    EXPECT_FALSE(w.outcome.walking);
    EXPECT_NEAR(w.resolver.offset_rad(), -1.0, 1e-6);
  }
}

// Without the gait's direction yet the resolution waits up to
// walking_wait_steps for it, then takes eq. (14) alone.
TEST(ModeChangeResolverTest, TheResolutionWaitsABoundedTimeForTheGaitsDirection) {
  Walk with{ModeChangeOptions()};
  with.Run(/*steps=*/30, /*change_at=*/10, /*jump_rad=*/1.0);
  Walk late{ModeChangeOptions()};
  late.walking = [](int i) { return i >= 18 ? std::optional<double>(0.0) : std::nullopt; };
  late.Run(/*steps=*/30, /*change_at=*/10, /*jump_rad=*/1.0);
  Walk never{ModeChangeOptions()};
  never.walking = [](int) { return std::nullopt; };
  never.Run(/*steps=*/30, /*change_at=*/10, /*jump_rad=*/1.0);
  ASSERT_GE(with.resolved_at, 0);
  EXPECT_EQ(late.resolved_at, 18);
  EXPECT_EQ(never.resolved_at, with.resolved_at + ModeChangeOptions().walking_wait_steps);
  for (const Walk* w : {&with, &late, &never}) {
    EXPECT_NEAR(w->resolver.offset_rad(), -1.0, 1e-6);
    EXPECT_NEAR(w->pdr.Estimate().xy_m.x(), 0.0, 1e-6);  // replayed: due north throughout
  }
}

// A re-seed (a pose, a level change) between the jump and the confirmation:
// the state from before it must not come back through a replay.
TEST(ModeChangeResolverTest, AReseedAfterTheJumpIsNotUndoneByAReplay) {
  Walk w{ModeChangeOptions()};
  w.Run(/*steps=*/24, /*change_at=*/10, /*jump_rad=*/1.0, CarryingMode::kPocket,
        CarryingMode::kHandheld, /*reseed_at=*/12);
  EXPECT_TRUE(w.outcome.offset);
  EXPECT_FALSE(w.outcome.replayed);
  // The re-seed stands: only the 12 steps after it move the filter, all
  // due north once corrected (the ones before it are not corrected into it).
  EXPECT_NEAR(w.pdr.Estimate().xy_m.x(), kReseedAt.x(), 1e-6);
  EXPECT_NEAR(w.pdr.Estimate().xy_m.y(), kReseedAt.y() + 12 * 0.7, 1e-6);
}

// PDR that notes the stair cap of every step it is given.
class CapRecordingPdr : public filter::Pdr {
 public:
  void OnStep(const filter::StepInput& step) override {
    caps.push_back(step.max_length_m);
    filter::Pdr::OnStep(step);
  }
  std::vector<double> caps;
};

// Steps on stairs keep their cap when a mode change re-runs them.
TEST(ModeChangeResolverTest, AReplayKeepsTheStairCapsOfTheStepsItReruns) {
  ModeChangeResolver resolver(ModeChangeOptions(), /*recognising=*/true);
  CapRecordingPdr pdr;
  pdr.Initialize({Eigen::Vector2d::Zero(), 1.0});
  bool replayed = false;
  for (int i = 0; i < 24; ++i) {
    const int64_t t = (i + 1) * kStepNs;
    if (i == 13) resolver.OnModeChange(CarryingMode::kHandheld, CarryingMode::kPocket, t);
    const double base = i >= 10 ? 1.0 : 0.0;
    const double cap = i >= 8 && i < 16 ? 0.3 : std::numeric_limits<double>::infinity();
    filter::StepInput in;
    in.t_ns = t;
    in.frequency_hz = 2;
    in.length_m = 0.3;
    in.heading_rad = base + resolver.offset_rad();
    in.max_length_m = cap;
    resolver.BeforeStep(t, base, Eigen::Vector3f::Zero(), pdr);
    pdr.OnStep(in);
    resolver.Record({t, base, in.heading_rad, 0.3, 2, 1, false, cap});
    replayed |= resolver.Resolve(&pdr, nullptr).replayed;
  }
  ASSERT_TRUE(replayed);
  // 24 steps, and the re-run ones on top: every capped step was capped.
  ASSERT_GT(pdr.caps.size(), 24u);
  int capped = 0;
  for (double c : pdr.caps) capped += c == 0.3;
  EXPECT_GT(capped, 8);  // the 8 stair steps, and the re-run ones among them again

  // The caps survive a snapshot of the resolver's history.
  StateWriter w;
  resolver.SaveState(&w);
  ModeChangeResolver::SerializeStairCaps(resolver, w);
  const std::string bytes = w.Take();
  StateReader r(bytes);
  ModeChangeResolver back(ModeChangeOptions(), true);
  back.LoadState(&r);
  ModeChangeResolver::SerializeStairCaps(back, r);
  ASSERT_FALSE(r.failed());
  EXPECT_TRUE(r.at_end());
  StateWriter again;
  back.SaveState(&again);
  ModeChangeResolver::SerializeStairCaps(back, again);
  EXPECT_EQ(again.Take(), bytes);
}

// A turn keeps the filter's state in case it was a change; once the
// look-back can no longer reach that step, the state is freed.
TEST(ModeChangeResolverTest, AStateTheLookBackCannotReachIsFreed) {
  ModeChangeResolver resolver(ModeChangeOptions(), /*recognising=*/true);
  filter::Pdr pdr;
  pdr.Initialize({Eigen::Vector2d::Zero(), 1.0});
  constexpr int kTurnAt = 6;
  // The turn's step is the history's kStepsBefore-th step (the oldest one
  // a jump is sought at) after this many more steps.
  constexpr int kReachable =
      static_cast<int>(ModeChangeResolver::kHistorySteps) - ModeChangeResolver::kStepsBefore - 1;
  for (int i = 0; i <= kTurnAt + kReachable + 1; ++i) {
    const int64_t t = (i + 1) * kStepNs;
    const double base = i >= kTurnAt ? 1.0 : 0.0;
    filter::StepInput in;
    in.t_ns = t;
    in.frequency_hz = 2;
    in.length_m = 0.7;
    in.heading_rad = base;
    resolver.BeforeStep(t, base, Eigen::Vector3f::Zero(), pdr);
    pdr.OnStep(in);
    resolver.Record({t, base, base, 0.7, 2, 1, false});
    if (i < kTurnAt) {
      EXPECT_EQ(resolver.checkpoints(), 0u) << i;
    } else if (i <= kTurnAt + kReachable) {
      EXPECT_EQ(resolver.checkpoints(), 1u) << i;
    } else {
      EXPECT_EQ(resolver.checkpoints(), 0u) << i;
    }
  }
}

TEST(ModeChangeResolverTest, WithoutReplayTheFilterIsHandedTheStepsToCorrect) {
  ModeChangeOptions o;
  o.retro_correction = false;
  Walk w(o);
  w.Run(24, 10, 1.0);
  EXPECT_TRUE(w.outcome.offset);
  EXPECT_FALSE(w.outcome.replayed);
  EXPECT_NEAR(w.resolver.offset_rad(), -1.0, 1e-6);
  EXPECT_GT(std::abs(w.pdr.Estimate().xy_m.x()), 1.0);  // the steps before it stay turned
}

TEST(ModeChangeResolverTest, NoCompensationMeansNoCheckpointsAndNoOffset) {
  ModeChangeOptions o;
  o.compensation = false;
  Walk w(o);
  w.Run(24, 10, 1.0);
  // The pipeline does not report changes when compensation is off; the
  // resolver given one anyway has no checkpoint to replay from.
  EXPECT_FALSE(w.outcome.replayed);
}

TEST(ModeChangeResolverTest, BackToAModeLeftMomentsAgoRestoresItsOffset) {
  Walk w{ModeChangeOptions()};
  w.Run(24, 10, 1.0, CarryingMode::kPocket, CarryingMode::kCalling);
  ASSERT_NEAR(w.resolver.offset_rad(), -1.0, 1e-6);
  // Back to the ear: the heading returns to 0 and the offset to 0.
  w.resolver.OnModeChange(CarryingMode::kPocket, CarryingMode::kCalling, 25 * kStepNs);
  ModeChangeResolver::Outcome back;
  for (int i = 24; i < 40; ++i) {
    const int64_t t = (i + 1) * kStepNs;
    const double base = i >= 26 ? 0.0 : 1.0;
    w.resolver.Record({t, base, base + w.resolver.offset_rad(), 0.7, 2, 1, false});
    const ModeChangeResolver::Outcome o = w.resolver.Resolve(&w.pdr, nullptr);
    back.offset |= o.offset;
    back.remembered |= o.remembered;
  }
  EXPECT_TRUE(back.offset);
  EXPECT_TRUE(back.remembered);
  EXPECT_NEAR(w.resolver.offset_rad(), 0.0, 1e-9);
}

// Ear -> pocket, back to the ear, and into the pocket again within the
// mode memory's 30 s, the gait's direction fresh at each change. Returns
// the last change's outcome and the offset after it. `turn_rad`: the first
// change happens in a turn that nothing checks (the gait's direction was
// learnt across it), so the pocket's remembered offset holds the turn.
struct MemoryCase {
  ModeChangeResolver::Outcome last;
  double offset_rad;
};
MemoryCase EarPocketEarPocket(const ModeChangeOptions& o, double turn_rad, double gait_rad) {
  Walk w{o};
  w.fresh = false;
  w.Run(24, 10, 1.0, CarryingMode::kPocket, CarryingMode::kCalling, /*reseed_at=*/-1, turn_rad);
  // From step 24 on: the phone's heading `before` until `moved_at`, then
  // `after`; the change confirmed at `confirm_at`.
  auto walk = [&](int from, int to, int moved_at, double before, double after, int confirm_at,
                  CarryingMode was, CarryingMode now) {
    ModeChangeResolver::Outcome seen;
    for (int i = from; i < to; ++i) {
      const int64_t t = (i + 1) * kStepNs;
      if (i == confirm_at) w.resolver.OnModeChange(was, now, t);
      const double base = i >= moved_at ? after : before;
      const double applied = base + w.resolver.offset_rad();
      filter::StepInput in;
      in.t_ns = t;
      in.frequency_hz = 2;
      in.length_m = 0.7;
      in.heading_rad = applied;
      w.resolver.BeforeStep(t, base, Eigen::Vector3f::Zero(), w.pdr);
      w.pdr.OnStep(in);
      w.resolver.Record({t, base, applied, 0.7, 2, 1, false});
      GaitDirection gait;
      gait.heading_rad = gait_rad;
      gait.since_ns = (moved_at + 1) * kStepNs;
      const ModeChangeResolver::Outcome r = w.resolver.Resolve(&w.pdr, nullptr, gait);
      seen.offset |= r.offset;
      seen.remembered |= r.remembered;
      seen.walking |= r.walking;
      seen.memory_overruled |= r.memory_overruled;
    }
    return seen;
  };
  // The walk's heading from the first change on is turn_rad; at the ear the
  // phone's heading is the walk's.
  const ModeChangeResolver::Outcome ear =
      walk(24, 44, 26, 1.0 + turn_rad, turn_rad, 29, CarryingMode::kPocket, CarryingMode::kCalling);
  EXPECT_TRUE(ear.remembered);
  EXPECT_NEAR(w.resolver.offset_rad(), 0.0, 1e-6);
  MemoryCase c;
  c.last =
      walk(44, 68, 46, turn_rad, 1.0 + turn_rad, 49, CarryingMode::kCalling, CarryingMode::kPocket);
  c.offset_rad = w.resolver.offset_rad();
  return c;
}

// The memory would bring the first change's turn back (north, while the
// walk goes west); the gait (west) is far from it and agrees with eq. (14)'s
// own offset, which is taken.
TEST(ModeChangeResolverTest, AMemoryTheGaitsDirectionContradictsGivesWayToEq14) {
  const MemoryCase c = EarPocketEarPocket(ModeChangeOptions(), -kPi / 2, -kPi / 2);
  EXPECT_TRUE(c.last.offset);
  EXPECT_FALSE(c.last.remembered);
  EXPECT_TRUE(c.last.memory_overruled);
  EXPECT_FALSE(c.last.walking);  // eq. (14)'s own offset
  EXPECT_NEAR(c.offset_rad, -1.0, 1e-6);
  // Without the check the memory brings the turn back.
  ModeChangeOptions off;
  off.walking_check_rad = 0;
  const MemoryCase unchecked = EarPocketEarPocket(off, -kPi / 2, -kPi / 2);
  EXPECT_TRUE(unchecked.last.remembered);
  EXPECT_NEAR(unchecked.offset_rad, -1.0 + kPi / 2, 1e-6);
}

// A right memory and a gait direction of the wrong sign (south, the walk
// going north): eq. (14) does not agree with the gait either, so the memory
// stands; nothing is turned round.
TEST(ModeChangeResolverTest, AReversedGaitDirectionLeavesARightMemory) {
  const MemoryCase c = EarPocketEarPocket(ModeChangeOptions(), 0.0, kPi);
  EXPECT_TRUE(c.last.remembered);
  EXPECT_FALSE(c.last.memory_overruled);
  EXPECT_FALSE(c.last.walking);
  EXPECT_NEAR(c.offset_rad, -1.0, 1e-6);
}

TEST(ModeChangeResolverTest, AChangeToHandheldRestoresTheReferenceOffset) {
  // A swinging phone taken into the hand while its heading jumps by 1 rad:
  // eq. (14) would call the jump an offset; in the hand the phone points
  // where the walker goes, so the offset is 0 and the new heading holds.
  for (const bool reference : {true, false}) {
    ModeChangeOptions o;
    o.handheld_reference = reference;
    Walk w(o);
    w.Run(24, 10, 1.0, CarryingMode::kHandheld, CarryingMode::kSwinging);
    EXPECT_TRUE(w.outcome.offset);
    EXPECT_NEAR(w.resolver.offset_rad(), reference ? 0.0 : -1.0, 1e-6) << reference;
  }
  // With an offset from before (hand -> pocket), the hand brings it back to
  // 0 even when the mode memory has forgotten the hand.
  ModeChangeOptions o;
  o.memory_s = 0;
  Walk w(o);
  w.Run(24, 10, 1.0, CarryingMode::kPocket, CarryingMode::kHandheld);
  ASSERT_NEAR(w.resolver.offset_rad(), -1.0, 1e-6);
  w.resolver.OnModeChange(CarryingMode::kPocket, CarryingMode::kHandheld, 25 * kStepNs);
  for (int i = 24; i < 40; ++i) {
    const int64_t t = (i + 1) * kStepNs;
    const double base = i >= 26 ? 0.3 : 1.0;  // the hand holds the phone a little turned
    w.resolver.Record({t, base, base + w.resolver.offset_rad(), 0.7, 2, 1, false});
    w.resolver.Resolve(&w.pdr, nullptr);
  }
  EXPECT_NEAR(w.resolver.offset_rad(), 0.0, 1e-9);
}

// One step as the pipeline hands it over: heading over the step (or gait
// cycle), the step's own heading and the phone's up vector.
struct TiltedStep {
  double base, own;
  Eigen::Vector3f up;
};

// Feeds `steps` to a PDR through the resolver, the change confirmed at
// `confirm_at`; returns the resolver's offset.
double Resolve(const ModeChangeOptions& o, const std::vector<TiltedStep>& steps, int confirm_at,
               CarryingMode from, CarryingMode to, filter::Pdr* pdr, bool* replayed) {
  ModeChangeResolver resolver(o, /*recognising=*/true);
  pdr->Initialize({Eigen::Vector2d::Zero(), 1.0});
  *replayed = false;
  for (size_t i = 0; i < steps.size(); ++i) {
    const int64_t t = static_cast<int64_t>(i + 1) * kStepNs;
    if (static_cast<int>(i) == confirm_at) resolver.OnModeChange(from, to, t);
    const TiltedStep& st = steps[i];
    filter::StepInput in;
    in.t_ns = t;
    in.frequency_hz = 2;
    in.length_m = 0.7;
    in.heading_rad = st.base + resolver.offset_rad();
    resolver.BeforeStep(t, st.own, st.up, *pdr);
    pdr->OnStep(in);
    resolver.Record({t, st.base, in.heading_rad, 0.7, 2, 1, false,
                     std::numeric_limits<double>::infinity(), st.up, st.own});
    *replayed |= resolver.Resolve(pdr, nullptr).replayed;
  }
  return resolver.offset_rad();
}

// The walker turns left by 90 deg, walks on for two seconds, then puts the
// phone from the ear into a pocket (it tilts by 60 deg and its heading
// jumps by 1 rad); the change is confirmed three steps later. The turn lies
// in the look-back window, and its heading jump comes first: the tilt says
// which jump was the phone.
TEST(ModeChangeResolverTest, ATurnJustBeforeTheChangeIsNotTakenForIt) {
  const Eigen::Vector3f ear(0, 0, 1);
  const Eigen::Vector3f pocket(0, std::sin(1.05f), std::cos(1.05f));
  // The turn 4 or 3 steps before the phone moves (at step 10). Closer than
  // that, the four steps theta_before is taken from straddle the turn: a
  // known limit (eq. (14) assumes a straight walk around the change).
  for (const int turn_at : {6, 7}) {
    std::vector<TiltedStep> steps;
    for (int i = 0; i < 30; ++i) {
      const double turn = i >= turn_at ? -kPi / 2 : 0.0;
      const double h = turn + (i >= 10 ? 1.0 : 0.0);
      steps.push_back({h, h, i >= 10 ? pocket : ear});
    }
    for (const bool tilt : {true, false}) {
      SCOPED_TRACE(::testing::Message() << "turn at " << turn_at << ", tilt " << tilt);
      ModeChangeOptions o;
      o.tilt_jump = tilt;
      filter::Pdr pdr;
      bool replayed = false;
      const double offset =
          Resolve(o, steps, 13, CarryingMode::kCalling, CarryingMode::kPocket, &pdr, &replayed);
      if (tilt) {
        EXPECT_NEAR(offset, -1.0, 1e-6);
        EXPECT_TRUE(replayed);
        // Re-run from the change: north until the turn, then west.
        EXPECT_NEAR(pdr.Estimate().xy_m.x(), -(30 - turn_at) * 0.7, 1e-6);
        EXPECT_NEAR(pdr.Estimate().xy_m.y(), turn_at * 0.7, 1e-6);
      } else if (turn_at == 6) {
        EXPECT_GT(std::abs(offset + 1.0), 0.5);  // the turn went into the offset
      }
    }
  }
}

// A swinging phone's heading alternates left and right of the path from step
// to step. Until the recogniser calls it swinging the pipeline takes each
// step's own heading, afterwards the gait cycle's: theta_after mixing the two
// is biased by half the swing. The steps' own headings over whole cycles are
// not.
TEST(ModeChangeResolverTest, ASwingingPhonesOffsetIsTakenOverWholeGaitCycles) {
  const Eigen::Vector3f ear(0, 0, 1), hand(0, 1, 0);
  std::vector<TiltedStep> steps;
  for (int i = 0; i < 30; ++i) {
    if (i < 10) {
      steps.push_back({0.0, 0.0, ear});
      continue;
    }
    const double own = 1.0 + (i % 2 ? 0.4 : -0.4);
    const double base = i < 14 ? own : 1.0;  // cycle means from step 14 on
    steps.push_back({base, own, hand});
  }
  filter::Pdr pdr;
  bool replayed = false;
  EXPECT_NEAR(Resolve(ModeChangeOptions(), steps, 13, CarryingMode::kCalling,
                      CarryingMode::kSwinging, &pdr, &replayed),
              -1.0, 1e-6);
  // The state kept at the change survived the switch to cycle means (half
  // a swing, more than the jump threshold): the steps were re-run, every
  // one corrected back to north but for the swing left and right.
  EXPECT_TRUE(replayed);
  EXPECT_NEAR(pdr.Estimate().xy_m.x(), 0.0, 0.7);
  EXPECT_GT(pdr.Estimate().xy_m.y(), 29 * 0.7 * std::cos(0.4) - 1e-6);
}

// From a swinging hand into a pocket: both alternate, so theta_before is
// taken over whole gait cycles too (the three of four that agree best would
// be two of one side and one of the other).
TEST(ModeChangeResolverTest, FromASwingingHandTheOffsetIsTakenOverWholeCyclesToo) {
  const Eigen::Vector3f hand(0, 1, 0), pocket(0, -1, 0);
  std::vector<TiltedStep> steps;
  for (int i = 0; i < 30; ++i) {
    const double side = i % 2 ? 0.4 : -0.4;
    if (i < 10) {
      steps.push_back({0.0, side, hand});  // recognised swinging: cycle means
      continue;
    }
    const double own = 1.0 + 0.6 * side;  // the thigh swings less
    steps.push_back({i < 14 ? own : 1.0, own, pocket});
  }
  filter::Pdr pdr;
  bool replayed = false;
  EXPECT_NEAR(Resolve(ModeChangeOptions(), steps, 13, CarryingMode::kSwinging,
                      CarryingMode::kPocket, &pdr, &replayed),
              -1.0, 1e-6);
  EXPECT_TRUE(replayed);
}

TEST(ModeChangeResolverTest, StateRoundTripsAndRefusesAnOverlongHistory) {
  Walk w{ModeChangeOptions()};
  w.Run(12, 10, 1.0);  // change pending, checkpoint held
  StateWriter sw;
  w.resolver.SaveState(&sw);
  ModeChangeResolver copy(ModeChangeOptions(), true);
  StateReader r(sw.bytes());
  copy.LoadState(&r);
  ASSERT_FALSE(r.failed());
  StateWriter again;
  copy.SaveState(&again);
  EXPECT_EQ(again.bytes(), sw.bytes());

  // The steps' tilts round-trip; a count that is not the history's, an up
  // vector longer than a unit or not finite, or an absurd heading is refused.
  for (int i = 0; i < 12; ++i) {
    const int64_t t = (13 + i) * kStepNs;
    w.resolver.Record({t, 0.1 * i, 0.1 * i, 0.7, 2, 1, false,
                       std::numeric_limits<double>::infinity(), Eigen::Vector3f(0, 0.6f, 0.8f),
                       0.05 * i});
  }
  StateWriter tilts, history;
  ModeChangeResolver::SerializeStepTilts(w.resolver, tilts);
  w.resolver.SaveState(&history);
  StateReader rh(history.bytes());
  copy.LoadState(&rh);
  StateReader rt(tilts.bytes());
  ModeChangeResolver::SerializeStepTilts(copy, rt);
  EXPECT_FALSE(rt.failed());
  EXPECT_TRUE(rt.at_end());
  StateWriter tilts_again;
  ModeChangeResolver::SerializeStepTilts(copy, tilts_again);
  EXPECT_EQ(tilts_again.bytes(), tilts.bytes());  // the values came back
  const uint64_t held = w.resolver.kHistorySteps < 24 ? 0 : 24;
  for (const float bad_x :
       {5.0f, std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity()}) {
    StateWriter damaged;
    damaged.Put<uint64_t>(held);
    for (uint64_t i = 0; i < held; ++i) damaged(i == 3 ? bad_x : 0.0f, 0.0f, 1.0f, 0.0);
    damaged.Put<int64_t>(0);
    StateReader rd(damaged.bytes());
    ModeChangeResolver::SerializeStepTilts(copy, rd);
    EXPECT_TRUE(rd.failed()) << bad_x;
  }
  StateWriter absurd;
  absurd.Put<uint64_t>(held);
  for (uint64_t i = 0; i < held; ++i) absurd(0.0f, 0.0f, 1.0f, i == 5 ? 1e9 : 0.0);
  absurd.Put<int64_t>(0);
  StateReader ra(absurd.bytes());
  ModeChangeResolver::SerializeStepTilts(copy, ra);
  EXPECT_TRUE(ra.failed());
  StateWriter wrong_count;
  wrong_count.Put<uint64_t>(3);
  StateReader rw(wrong_count.bytes());
  ModeChangeResolver::SerializeStepTilts(copy, rw);
  EXPECT_TRUE(rw.failed());
  StateWriter long_up;
  long_up.Put<uint64_t>(12);
  for (int i = 0; i < 12; ++i) {
    long_up(5.0f, 0.0f, 0.0f, 0.0);
  }
  StateReader rl(long_up.bytes());
  ModeChangeResolver::SerializeStepTilts(copy, rl);
  EXPECT_TRUE(rl.failed());

  StateWriter bad;
  bad.Put<uint64_t>(ModeChangeResolver::kHistorySteps + 1);
  for (size_t i = 0; i <= ModeChangeResolver::kHistorySteps; ++i)
    bad.Put(StepRecord{0, 0, 0, 0, 0, 0, false});
  bad.Put<uint64_t>(0);  // no checkpoints
  bad(false, CarryingMode::kUnknown, CarryingMode::kUnknown, int64_t{0}, 0.0);
  StateReader rb(bad.bytes());
  ModeChangeResolver refused(ModeChangeOptions(), true);
  refused.LoadState(&rb);
  EXPECT_TRUE(rb.at_end());  // well formed, but more steps than a resolver keeps
  EXPECT_TRUE(rb.failed());

  // A mode that is none of the modes would index past the mode memory.
  StateWriter odd;
  odd.Put<uint64_t>(0);
  odd.Put<uint64_t>(0);
  odd(true, static_cast<CarryingMode>(0x40000000), CarryingMode::kPocket, int64_t{0}, 0.0);
  StateReader ro(odd.bytes());
  ModeChangeResolver(ModeChangeOptions(), true).LoadState(&ro);
  EXPECT_TRUE(ro.failed());
  StateWriter detector;
  detector(static_cast<CarryingMode>(-7), CarryingMode::kUnknown, 0);
  StateReader rd(detector.bytes());
  ModeChangeDetector d;
  d.LoadState(&rd);
  EXPECT_TRUE(rd.failed());
}

}  // namespace
}  // namespace headway
