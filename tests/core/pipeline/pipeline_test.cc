#include "core/pipeline/pipeline.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iterator>
#include <limits>
#include <random>

#include "absl/strings/str_cat.h"
#include "core/eval/positioning.h"
#include "core/eval/suite_util.h"
#include "core/filter/beacon_fix.h"
#include "core/map/floor_map.h"
#include "core/sim/office.h"
#include "gtest/gtest.h"
#include "tests/sim_truth.h"

namespace headway {
namespace {

class PipelineTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    map_ = new filter::MapContext(sim::OfficeFloorMap());
    absl::StatusOr<CarryingModeClassifier> c = CarryingModeClassifier::Load(DefaultModeModelPath());
    ASSERT_TRUE(c.ok()) << c.status();
    modes_ = new CarryingModeClassifier(*std::move(c));
  }
  static eval::SimWalk Walk(uint64_t seed, double duration_s, bool four_modes) {
    eval::SimWalkOptions o;
    o.seed = seed;
    o.duration_s = duration_s;
    o.four_modes = four_modes;
    absl::StatusOr<eval::SimWalk> w = eval::SimulatePositioningWalk(o);
    EXPECT_TRUE(w.ok()) << w.status();
    return *std::move(w);
  }
  // Feeds events [from, to) with raw scans, no given fixes (as the suite).
  static void Feed(Pipeline* p, const std::vector<SensorEvent>& events, size_t from, size_t to,
                   std::vector<PositionEstimate>* out) {
    eval::FeedOptions feed;
    feed.use_fixes = false;
    for (size_t i = from; i < to; ++i) ASSERT_TRUE(eval::FeedEvent(events[i], feed, p, out).ok());
  }
  static double P67(const std::vector<double>& e) { return eval::ComputeErrorStats(e).p67; }

  static filter::MapContext* map_;
  static CarryingModeClassifier* modes_;
};
filter::MapContext* PipelineTest::map_ = nullptr;
CarryingModeClassifier* PipelineTest::modes_ = nullptr;

// What pipelines append since the barometer (2026-12-19): the tracker as a
// new pipeline has it (its reference pending on the map's floor), its
// three counters, then pressure_refused.
std::string BarometerTail(const PipelineOptions& o, int floor) {
  BarometricFloorTracker b(o.barometer);
  b.Reset(floor);
  StateWriter w;
  BarometricFloorTracker::Serialize(b, w);
  for (int i = 0; i < 4; ++i) w.Put<int64_t>(0);
  return w.bytes();
}

// Whether `now` is `before` with at most max_rounded of its doubles rounded
// to float and back (the online calibration keeps its readings in floats
// since 2026-12-24: their re-saved values are the floats'), and no other
// change.
::testing::AssertionResult DiffersOnlyByFloatRounding(const std::string& before,
                                                      const std::string& now, int max_rounded) {
  if (before.size() != now.size())
    return ::testing::AssertionFailure() << "sizes " << before.size() << " vs " << now.size();
  int rounded = 0;
  for (size_t i = 0; i < before.size();) {
    if (before[i] == now[i]) {
      ++i;
      continue;
    }
    bool explained = false;
    // The double's start: nearest first (rounding changes the low-order
    // bytes, which come first).
    for (size_t k = i + 1; k-- > (i >= 7 ? i - 7 : 0);) {
      if (k + 8 > before.size()) continue;
      double a, b;
      std::memcpy(&a, before.data() + k, 8);
      std::memcpy(&b, now.data() + k, 8);
      if (std::isfinite(a) && b == static_cast<double>(static_cast<float>(a)) &&
          std::memcmp(before.data() + k, now.data() + k, i - k) == 0) {
        explained = true;
        i = k + 8;
        break;
      }
    }
    if (!explained) return ::testing::AssertionFailure() << "byte " << i << " changed";
    if (++rounded > max_rounded)
      return ::testing::AssertionFailure() << "more than " << max_rounded << " doubles changed";
  }
  return ::testing::AssertionSuccess() << rounded << " doubles rounded";
}

// What this build writes last: the online calibration's gyro state, here of
// a calibrator holding `readings` readings without gyro tags (a fresh one,
// or one restored from a snapshot written before the gyro pairs).
std::string GyroTail(int64_t readings) {
  StateWriter w;
  w.Put(Eigen::Quaterniond::Identity());
  w.Put<int64_t>(INT64_MIN);
  w.Put<int64_t>(1);  // the integration run: the first Reset starts run 1
  w.Put<uint64_t>(static_cast<uint64_t>(readings));
  for (int64_t i = 0; i < readings; ++i) {
    w.Put(Eigen::Quaterniond::Identity());
    w.Put<int64_t>(0);
    w.Put<int64_t>(-1);
  }
  return w.bytes();
}

// After it: the radio-floor vote (floor, count) and the radio-floor and
// level counters.
std::string RadioFloorTail() {
  StateWriter w;
  w.Put<int32_t>(0);
  w.Put<int32_t>(0);
  for (int i = 0; i < 3; ++i) w.Put<int64_t>(0);
  return w.bytes();
}

// Last: the replay history's stair caps (two empty lists: no step on
// stairs) and the last re-seed's time (none).
std::string StairCapTail() {
  StateWriter w;
  w.Put<uint64_t>(0);
  w.Put<uint64_t>(0);
  w.Put<int64_t>(INT64_MIN);
  return w.bytes();
}

// Last since 2026-12-20: the replay history's up vectors and own headings,
// `steps` of them, as a snapshot from before them restores (unknown: zero
// and NaN), and the last resolved change's end (none).
std::string StepTiltsTail(uint64_t steps) {
  StateWriter w;
  w.Put<uint64_t>(steps);
  for (uint64_t i = 0; i < steps; ++i) {
    for (int k = 0; k < 3; ++k) w.Put<float>(0.0f);
    w.Put(std::numeric_limits<double>::quiet_NaN());
  }
  w.Put<int64_t>(INT64_MIN);
  return w.bytes();
}

// Last since 2026-12-20: the online calibration's settled cadence, as a
// snapshot from before it restores (no full fit yet, not settled, no checks).
std::string CadenceTail() {
  StateWriter w;
  w.Put<int64_t>(INT64_MIN);
  w.Put(false);
  w.Put<int64_t>(0);
  return w.bytes();
}

// Then (2026-12-20) the online soft iron, as a snapshot from before it
// restores (S = I, no fits, no candidate on probation), and the last
// step's time and height (stair steps; none yet).
std::string SoftIronTail() {
  StateWriter w;
  w(Eigen::Matrix3d(Eigen::Matrix3d::Identity()), int64_t{0}, int64_t{0}, int64_t{INT64_MIN});
  w(uint8_t{0}, Eigen::Matrix3d(Eigen::Matrix3d::Identity()), Eigen::Vector3d(0, 0, 0), 0.0,
    int64_t{0}, Eigen::Vector3d(0, 0, 0));
  return w.bytes();
}
std::string StepHeightTail(int64_t t_ns = INT64_MIN, double height_m = 0) {
  StateWriter w;
  w(t_ns, height_m, false);
  return w.bytes();
}
// Then the BLE window (empty).
std::string BleWindowTail() {
  StateWriter w;
  w(int64_t{INT64_MIN}, int64_t{INT64_MIN}, uint64_t{0});
  return w.bytes();
}

// The last fix, none yet.
std::string LastFixTail() {
  StateWriter w;
  w(int64_t{0}, 0.0, 0.0, 0.0, int32_t{0});
  return w.bytes();
}

// Since 2026-12-24: the gait's walking direction (eq. (14)'s check), as a
// pipeline that has seen no sample has it.
std::string WalkingTail() {
  StateWriter w;
  WalkingDirectionEstimator().SaveState(&w);
  w(std::deque<Eigen::Vector3f>(), std::optional<double>(), std::numeric_limits<int64_t>::min(),
    int64_t{0});
  return w.bytes();
}

// The online calibration's pair gate clock (2026-12-25): not stale since.
std::string PairGateTail() {
  StateWriter w;
  w(std::numeric_limits<int64_t>::min());
  return w.bytes();
}

// The radio budget (2026-12-25): full, not refilled yet, none throttled.
std::string RadioThrottleTail() {
  StateWriter w;
  w(PipelineOptions::kRadioBurst, std::numeric_limits<int64_t>::min(), int64_t{0});
  return w.bytes();
}

// The AHRS's carried gravity (2026-12-25): none before a first sample,
// and no recalibration yet.
std::string GravityTail() {
  StateWriter w;
  w(Eigen::Vector3d(Eigen::Vector3d::Zero()), false, false);
  return w.bytes();
}

// What a snapshot's gravity tail (its last bytes) holds.
struct GravityFields {
  Eigen::Vector3d g = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  bool recalibrated = true, steering = true;
};
GravityFields ReadGravityTail(const std::string& snapshot) {
  const std::string tail = snapshot.substr(snapshot.size() - GravityTail().size());
  StateReader r(tail);  // reads in place
  GravityFields f;
  r(f.g, f.recalibrated, f.steering);
  return f;
}

void ExpectSame(const PositionEstimate& a, const PositionEstimate& b) {
  ASSERT_EQ(a.t_ns, b.t_ns);
  ASSERT_EQ(a.x_m, b.x_m);
  ASSERT_EQ(a.y_m, b.y_m);
  ASSERT_EQ(a.heading_rad, b.heading_rad);
  ASSERT_EQ(a.radius67_m, b.radius67_m);
  ASSERT_EQ(a.mode, b.mode);
  ASSERT_EQ(a.particles, b.particles);
}

TEST_F(PipelineTest, SnapshotMidWalkRestoresToIdenticalEstimates) {
  const eval::SimWalk walk = Walk(3, 240, /*four_modes=*/true);  // mode changes included
  for (FilterKind kind : {FilterKind::kMpf, FilterKind::kOpf, FilterKind::kKf, FilterKind::kPdr}) {
    SCOPED_TRACE(std::string(FilterKindName(kind)));
    const PipelineOptions o = PipelineOptions::ForFilter(kind);
    Pipeline straight(map_, modes_, o, walk.user);
    std::vector<PositionEstimate> expected;
    Feed(&straight, walk.events, 0, walk.events.size(), &expected);

    Pipeline first(map_, modes_, o, walk.user);
    std::vector<PositionEstimate> got;
    const size_t mid = walk.events.size() / 2;
    Feed(&first, walk.events, 0, mid, &got);
    const std::string bytes = first.Snapshot();
    absl::StatusOr<std::unique_ptr<Pipeline>> restored = Pipeline::Restore(bytes, map_, modes_, o);
    ASSERT_TRUE(restored.ok()) << restored.status();
    EXPECT_EQ((*restored)->Snapshot(), bytes);  // nothing lost or added
    Feed(restored->get(), walk.events, mid, walk.events.size(), &got);
    ASSERT_EQ(got.size(), expected.size());
    ASSERT_GT(got.size(), 200u);
    for (size_t i = 0; i < got.size(); ++i) ExpectSame(got[i], expected[i]);
    EXPECT_EQ((*restored)->stats().steps, straight.stats().steps);
  }
}

// A user without a stored calibration: the raw readings carry the
// simulated phone's hard iron until the first fit, whose start-up steers by
// the AHRS's carried gravity (23 s into this walk). Snapshots before,
// during and after that start-up restore to the same estimates.
TEST_F(PipelineTest, SnapshotsAroundAFirstCalibrationRestoreToIdenticalEstimates) {
  const eval::SimWalk walk = Walk(4, 30, /*four_modes=*/false);
  UserState user = walk.user;
  user.mag_calibration.reset();
  const PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kMpf);
  Pipeline straight(map_, modes_, o, user);
  std::vector<PositionEstimate> expected;
  Feed(&straight, walk.events, 0, walk.events.size(), &expected);
  ASSERT_GT(straight.stats().online_mag.accepted, 0);
  int steered = 0;  // cuts inside the start-up the carried gravity steers
  for (size_t cut = walk.events.size() / 40; cut < walk.events.size();
       cut += walk.events.size() / 40) {
    SCOPED_TRACE(cut);
    Pipeline first(map_, modes_, o, user);
    std::vector<PositionEstimate> got;
    Feed(&first, walk.events, 0, cut, &got);
    const std::string bytes = first.Snapshot();
    absl::StatusOr<std::unique_ptr<Pipeline>> restored = Pipeline::Restore(bytes, map_, modes_, o);
    ASSERT_TRUE(restored.ok()) << restored.status();
    Feed(restored->get(), walk.events, cut, walk.events.size(), &got);
    ASSERT_EQ(got.size(), expected.size());
    for (size_t i = 0; i < got.size(); ++i) ExpectSame(got[i], expected[i]);
    steered += ReadGravityTail(bytes).steering;
    // A damaged carried gravity is refused.
    std::string damaged = bytes;
    const double nan = std::numeric_limits<double>::quiet_NaN();
    std::memcpy(&damaged[damaged.size() - GravityTail().size()], &nan, sizeof nan);
    EXPECT_FALSE(Pipeline::Restore(damaged, map_, modes_, o).ok());
  }
  EXPECT_GT(steered, 0);
}

// Snapshots written before the online calibration end where its state now
// begins; they must still load (and start the calibration fresh).
TEST_F(PipelineTest, SnapshotsFromBeforeTheOnlineCalibrationStillLoad) {
  const eval::SimWalk walk = Walk(2, 60, false);
  const PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kMpf);
  Pipeline fresh(map_, modes_, o, walk.user);
  const std::string bytes = fresh.Snapshot();
  // The appended tails of a fresh pipeline, newest last: the online
  // calibration (2026-12-14), the mode memory (2026-12-15), the barometer,
  // the gyro pairs and the radio-floor vote (2026-12-19), the stair caps, the
  // steps' tilts, the settled calibration cadence and the soft iron
  // (2026-12-20), ..., the gait's walking direction (2026-12-24), the pair gate, the
  // radio throttle and the AHRS's carried gravity (2026-12-25).
  StateWriter memory;
  for (int i = 0; i < kNumCarryingModes; ++i) {
    memory.Put(std::numeric_limits<double>::quiet_NaN());
    memory.Put<int64_t>(0);
  }
  memory.Put<int64_t>(0);
  StateWriter mag;
  calib::MagCalibrationChain(walk.user.mag_calibration, o.online_mag).SaveState(&mag);
  const std::string baro = BarometerTail(o, map_->floor);
  const std::string gyro = GyroTail(0);
  const std::string radio_floor = RadioFloorTail() + StairCapTail() + StepTiltsTail(0) +
                                  CadenceTail() + SoftIronTail() + StepHeightTail() +
                                  BleWindowTail() + LastFixTail() + WalkingTail() + PairGateTail() +
                                  RadioThrottleTail() + GravityTail();
  const std::string tail = mag.bytes() + memory.bytes() + baro + gyro + radio_floor;
  ASSERT_GT(bytes.size(), tail.size());
  ASSERT_EQ(bytes.substr(bytes.size() - tail.size()), tail);
  std::vector<PositionEstimate> expected;
  Feed(&fresh, walk.events, 0, walk.events.size(), &expected);
  ASSERT_GT(expected.size(), 50u);
  const size_t r = radio_floor.size();
  const size_t gravity = GravityTail().size();
  const size_t throttle = RadioThrottleTail().size() + gravity;
  const size_t gate = PairGateTail().size() + throttle;
  const size_t ble = BleWindowTail().size() + LastFixTail().size() + WalkingTail().size() + gate;
  const size_t soft = SoftIronTail().size() + StepHeightTail().size() + ble;
  for (size_t cut :
       {gravity, throttle, gate, WalkingTail().size() + gate,
        LastFixTail().size() + WalkingTail().size() + gate, soft, soft + CadenceTail().size(),
        soft + CadenceTail().size() + StepTiltsTail(0).size(), r, r + gyro.size(),
        r + gyro.size() + baro.size(), r + gyro.size() + baro.size() + memory.bytes().size(),
        tail.size()}) {
    SCOPED_TRACE(cut);
    const std::string old_bytes = bytes.substr(0, bytes.size() - cut);  // an older build's
    absl::StatusOr<std::unique_ptr<Pipeline>> old = Pipeline::Restore(old_bytes, map_, modes_, o);
    ASSERT_TRUE(old.ok()) << old.status();
    std::vector<PositionEstimate> got;
    Feed(old->get(), walk.events, 0, walk.events.size(), &got);
    ASSERT_EQ(got.size(), expected.size());
    for (size_t i = 0; i < got.size(); ++i) ExpectSame(got[i], expected[i]);
  }
}

TEST_F(PipelineTest, RestoreRefusesCorruptAndMismatchedSnapshots) {
  const eval::SimWalk walk = Walk(1, 30, false);
  const PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kMpf);
  Pipeline p(map_, modes_, o, walk.user);
  std::vector<PositionEstimate> out;
  Feed(&p, walk.events, 0, walk.events.size(), &out);
  const std::string bytes = p.Snapshot();
  auto truncated = Pipeline::Restore(bytes.substr(0, bytes.size() / 2), map_, modes_, o);
  EXPECT_EQ(truncated.status().code(), absl::StatusCode::kDataLoss);
  auto garbage = Pipeline::Restore("not a snapshot at all", map_, modes_, o);
  EXPECT_EQ(garbage.status().code(), absl::StatusCode::kDataLoss);
  auto other = Pipeline::Restore(bytes, map_, modes_, PipelineOptions::ForFilter(FilterKind::kKf));
  EXPECT_EQ(other.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(other.status().message().find("mpf"), absl::string_view::npos);
  auto no_modes = Pipeline::Restore(bytes, map_, nullptr, o);
  EXPECT_EQ(no_modes.status().code(), absl::StatusCode::kFailedPrecondition);
}

TEST_F(PipelineTest, RandomlyDamagedSnapshotsNeverHangOrCrash) {
  // 5 of 382 mutated session snapshots restored with damaged values and
  // froze the server on the first batch (issue 13, probe finding 8). Every
  // mutation here is either refused or runs a further 10 s of walk.
  const eval::SimWalk walk = Walk(2, 40, true);
  const PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kMpf);
  Pipeline p(map_, modes_, o, walk.user);
  std::vector<PositionEstimate> out;
  const size_t half = walk.events.size() * 3 / 4;
  Feed(&p, walk.events, 0, half, &out);
  const std::string bytes = p.Snapshot();
  std::mt19937_64 rng(7);
  int refused = 0, ran = 0;
  for (int trial = 0; trial < 400; ++trial) {
    std::string damaged = bytes;
    const int flips = 1 + static_cast<int>(rng() % 4);
    for (int f = 0; f < flips; ++f) damaged[rng() % damaged.size()] = static_cast<char>(rng());
    absl::StatusOr<std::unique_ptr<Pipeline>> r = Pipeline::Restore(damaged, map_, modes_, o);
    if (!r.ok()) {
      ++refused;
      continue;
    }
    ++ran;
    eval::FeedOptions feed;
    feed.use_fixes = false;
    std::vector<PositionEstimate> more;
    for (size_t i = half; i < walk.events.size(); ++i)
      (void)eval::FeedEvent(walk.events[i], feed, r->get(), &more);  // may refuse; must return
    for (const PositionEstimate& e : more) {
      ASSERT_TRUE(std::isfinite(e.x_m) && std::isfinite(e.y_m)) << "trial " << trial;
    }
  }
  EXPECT_GT(refused, 0);
  EXPECT_GT(ran, 0);  // most flips hit values that stay plausible
}

TEST_F(PipelineTest, BadSamplesAreRefusedAndLeaveTheSessionUnharmed) {
  const eval::SimWalk walk = Walk(2, 60, false);
  const PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kMpf);
  Pipeline clean(map_, modes_, o, walk.user), poked(map_, modes_, o, walk.user);
  std::vector<PositionEstimate> a, b;
  const size_t mid = walk.events.size() / 2;
  Feed(&clean, walk.events, 0, mid, &a);
  Feed(&poked, walk.events, 0, mid, &b);
  // The last sample fed, to build bad ones from.
  ImuSample last;
  for (size_t i = mid; i-- > 0;) {
    if (const auto* s = std::get_if<ImuSample>(&walk.events[i]); s && s->has_accel) {
      last = *s;
      break;
    }
  }
  ImuSample nan = last;
  nan.t_ns += 100'000'000;  // after everything fed
  nan.accel_mps2.x() = NAN;
  std::vector<PositionEstimate> ignored;
  absl::Status st = poked.AddImu(nan, &ignored);
  EXPECT_EQ(st.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("finite"), absl::string_view::npos);
  ImuSample back = last;
  back.t_ns -= 1'000'000;
  st = poked.AddImu(back, &ignored);
  EXPECT_EQ(st.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("before"), absl::string_view::npos);
  ImuSample newest;  // the last IMU event fed, whatever its sensors
  for (size_t i = mid; i-- > 0;) {
    if (const auto* s = std::get_if<ImuSample>(&walk.events[i])) {
      newest = *s;
      break;
    }
  }
  st = poked.AddImu(newest, &ignored);  // the same sample again
  EXPECT_EQ(st.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("duplicates"), absl::string_view::npos);
  ImuSample empty;
  empty.t_ns = newest.t_ns + 2;
  EXPECT_FALSE(poked.AddImu(empty, &ignored).ok());
  // Finite but past any phone's full scale: a glitch, or a unit error.
  const struct {
    Eigen::Vector3d ImuSample::*field;
    double value;
    const char* expect;
  } absurd[] = {
      {&ImuSample::accel_mps2, 5e3, "accelerometer value 5000 m/s^2 is beyond any phone's range"},
      {&ImuSample::gyro_radps, -1e3, "gyroscope value 1000 rad/s is beyond any phone's range"},
      {&ImuSample::mag_ut, 45e3, "magnetometer value 45000 uT is beyond"},  // nT sent
  };
  for (const auto& c : absurd) {
    ImuSample bad = last;
    bad.t_ns += 100'000'000;
    bad.has_mag = true;
    (bad.*c.field).y() = c.value;
    st = poked.AddImu(bad, &ignored);
    EXPECT_EQ(st.code(), absl::StatusCode::kInvalidArgument) << c.expect;
    EXPECT_NE(st.message().find(c.expect), absl::string_view::npos) << st.message();
  }
  ImuSample far = last;
  far.t_ns = INT64_MAX;  // differences with it would overflow
  st = poked.AddImu(far, &ignored);
  EXPECT_NE(st.message().find("times must be within"), absl::string_view::npos) << st.message();
  BeaconFix bad_fix;
  bad_fix.x_m = INFINITY;
  EXPECT_FALSE(poked.AddBeaconFix(bad_fix).ok());
  EXPECT_FALSE(poked.SetPose({Eigen::Vector2d(1, 1), -1}).ok());
  EXPECT_TRUE(ignored.empty());
  Feed(&clean, walk.events, mid, walk.events.size(), &a);
  Feed(&poked, walk.events, mid, walk.events.size(), &b);
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) ExpectSame(a[i], b[i]);
}

// INT64_MIN is also the pipeline's "no sample yet": as a first sample's
// time it would switch the gap check off for good (and every later time
// difference would overflow).
TEST_F(PipelineTest, ASampleAtTheNoTimeMarkIsRefused) {
  Pipeline p(map_, modes_, PipelineOptions::ForFilter(FilterKind::kPdr), {});
  ImuSample s;
  s.t_ns = INT64_MIN;
  s.has_accel = s.has_gyro = true;
  s.accel_mps2 = Eigen::Vector3d(0, 0, 9.81);
  std::vector<PositionEstimate> out;
  absl::Status st = p.AddImu(s, &out);
  EXPECT_EQ(st.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("times must be within"), absl::string_view::npos) << st.message();
  s.t_ns = 1'000'000'000;
  ASSERT_TRUE(p.AddImu(s, &out).ok());
  s.t_ns += int64_t{700} * 1'000'000'000;  // the gap check is still on
  EXPECT_NE(p.AddImu(s, &out).message().find("max_time_gap_s"), absl::string_view::npos);
  PressureSample pr;
  pr.t_ns = INT64_MIN;
  pr.pressure_hpa = 1000;
  EXPECT_NE(p.AddPressure(pr).message().find("times must be within"), absl::string_view::npos);
}

// Errors of one filter pooled over simulated walks.
// Errors pooled over the walks and, for the particle filters, over filter
// seeds 1..kFilterSeeds (eval::RunSeeds, as the suites do): one run's
// figure moves by metres with the particles' draws alone
// (docs/positioning.md), so a guard on one draw passes or fails by luck.
constexpr int kFilterSeeds = 5;
std::vector<double> PooledErrors(const char* filter, const std::vector<eval::SimWalk>& walks,
                                 const filter::MapContext& map, const CarryingModeClassifier* modes,
                                 int64_t* mode_changes) {
  std::vector<double> errors;
  auto configs = eval::StandardFilters({filter});
  EXPECT_TRUE(configs.ok());
  for (const eval::SimWalk& walk : walks) {
    eval::PositioningInput in;
    in.events = &walk.events;
    in.truth = &walk.truth;
    in.feed.use_fixes = false;
    auto runs = eval::suite::RunSeeds(in, map, modes, configs->front(), walk.user, kFilterSeeds);
    EXPECT_TRUE(runs.ok()) << runs.status();
    if (!runs.ok()) continue;
    for (const eval::PositioningRun& run : *runs) {
      errors.insert(errors.end(), run.errors_m.begin(), run.errors_m.end());
      if (mode_changes) *mode_changes = std::min(*mode_changes, run.stats.mode_changes);
    }
  }
  return errors;
}

// Handheld walks: the MPF (walls, path constraint) must stay within a
// couple of metres where dead reckoning drifts.
TEST_F(PipelineTest, MpfTracksHandheldWalksAndBeatsDeadReckoning) {
  const std::vector<eval::SimWalk> walks = {Walk(1, 300, false), Walk(2, 300, false)};
  const auto mpf = PooledErrors("mpf", walks, *map_, modes_, nullptr);
  const auto pdr = PooledErrors("pdr", walks, *map_, modes_, nullptr);
  EXPECT_LT(P67(mpf), 2.5);
  EXPECT_LT(P67(mpf), P67(pdr) / 2);
}

// The Table-5 analogue (four carrying modes): a regression guard on three
// seeds; docs/positioning.md has the 10-seed figures.
TEST_F(PipelineTest, MpfBeatsDeadReckoningAcrossCarryingModes) {
  const std::vector<eval::SimWalk> walks = {Walk(1, 900, true), Walk(2, 900, true),
                                            Walk(3, 900, true)};
  int64_t mode_changes = INT64_MAX;
  const auto mpf = PooledErrors("mpf", walks, *map_, modes_, &mode_changes);
  const auto pdr = PooledErrors("pdr", walks, *map_, modes_, nullptr);
  EXPECT_GE(mode_changes, 3);  // every walk's three changes were recognised
  EXPECT_LT(P67(mpf), P67(pdr));
}

// A recogniser blip: it calls the phone another mode for a few seconds (a
// turn) and back; eq. (14) then makes an offset far from the true one and
// the MPF loses the walk for good. The mode memory restores the old offset
// when the blip ends. Walk 3 is the first simulated walk with such a blip
// (walk 2 was, on the simulator before 2026-12-24: p67 15.4 m without).
TEST_F(PipelineTest, ReturningToAModeLeftMomentsAgoRestoresItsOffset) {
  const eval::SimWalk walk = Walk(3, 900, true);
  auto configs = eval::StandardFilters({"mpf", "pdr"});
  ASSERT_TRUE(configs.ok());
  eval::PositioningInput in;
  in.events = &walk.events;
  in.truth = &walk.truth;
  in.feed.use_fixes = false;
  std::vector<double> mpf_p67[2], pdr_p67(2);  // [0] with the memory, [1] without
  for (int memory = 0; memory < 2; ++memory) {
    for (eval::FilterConfig config : *configs) {
      if (memory == 1) config.options.mode_change.memory_s = 0;
      // The memory alone: the walking-direction check also catches this
      // blip's offset (docs/positioning.md).
      config.options.mode_change.walking_check_rad = 0;
      const bool pdr = config.name == "pdr";
      auto runs =
          eval::suite::RunSeeds(in, *map_, modes_, config, walk.user, pdr ? 1 : kFilterSeeds);
      ASSERT_TRUE(runs.ok());
      for (const eval::PositioningRun& r : *runs) {
        if (memory == 0) {
          EXPECT_GE(r.stats.mode_offsets_remembered, 1);
        } else {
          EXPECT_EQ(r.stats.mode_offsets_remembered, 0);
        }
        (pdr ? pdr_p67[memory] : mpf_p67[memory].emplace_back()) = P67(r.errors_m);
      }
    }
  }
  for (int k = 0; k < kFilterSeeds; ++k) {
    std::printf("filter seed %d: MPF p67 %.2f m with mode memory, %.2f m without\n", k + 1,
                mpf_p67[0][k], mpf_p67[1][k]);
  }
  std::printf("PDR p67 %.2f m with mode memory, %.2f m without\n", pdr_p67[0], pdr_p67[1]);
  // Dead reckoning reads the offsets directly (no particles, no seeds).
  EXPECT_LT(pdr_p67[0], pdr_p67[1]);
  // Without a single fix in 900 s, whether one seed's MPF run holds the walk
  // is partly chance (a pooled bound held for one random stream and not for
  // another equivalent one, docs/performance.md): judged seed by seed.
  int better = 0;
  for (int k = 0; k < kFilterSeeds; ++k) better += mpf_p67[0][k] < mpf_p67[1][k];
  EXPECT_GE(better, kFilterSeeds / 2 + 1);
  auto median = [](std::vector<double> v) {
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    return v[v.size() / 2];
  };
  EXPECT_LT(median(mpf_p67[0]), median(mpf_p67[1]));
}

// The demo's walk (`headway sim --seed 2`: four modes in equal quarters,
// beacons all along): the walker turns a corner as the phone goes from the
// hand to the ear at 150 s. Eq. (14) alone takes the turn for the phone's
// rotation, and the calling quarter's heading is ~86 deg off; the gait's
// walking direction catches it.
TEST_F(PipelineTest, ATurnAtACarryingModeChangeIsNotTakenForThePhonesRotation) {
  eval::SimWalkOptions wo;
  wo.seed = 2;
  wo.duration_s = 600;
  wo.beacons_until_s = -1;
  wo.straight_changes = false;
  absl::StatusOr<eval::SimWalk> walk = eval::SimulatePositioningWalk(wo);
  ASSERT_TRUE(walk.ok()) << walk.status();
  auto configs = eval::StandardFilters({"mpf"});
  ASSERT_TRUE(configs.ok());
  eval::PositioningInput in;
  in.events = &walk->events;
  in.truth = &walk->truth;
  in.feed.use_fixes = false;
  eval::FilterConfig with = configs->front(), without = configs->front();
  without.options.mode_change.walking_check_rad = 0;
  auto a = eval::suite::RunSeeds(in, *map_, modes_, with, walk->user, kFilterSeeds);
  auto b = eval::suite::RunSeeds(in, *map_, modes_, without, walk->user, kFilterSeeds);
  ASSERT_TRUE(a.ok() && b.ok());
  std::vector<double> errors_a, errors_b;
  for (int k = 0; k < kFilterSeeds; ++k) {
    errors_a.insert(errors_a.end(), (*a)[k].errors_m.begin(), (*a)[k].errors_m.end());
    errors_b.insert(errors_b.end(), (*b)[k].errors_m.begin(), (*b)[k].errors_m.end());
    std::printf("filter seed %d: MPF p67 %.2f m with the walking check, %.2f m without\n", k + 1,
                P67((*a)[k].errors_m), P67((*b)[k].errors_m));
    EXPECT_GE((*a)[k].stats.mode_offsets_walking, 1);
    EXPECT_EQ((*b)[k].stats.mode_offsets_walking, 0);
  }
  EXPECT_LT(P67(errors_a), 2.0);
  EXPECT_LT(P67(errors_a), P67(errors_b) / 2);
}

TEST_F(PipelineTest, UserStateComesBackWithTheLearntParameters) {
  const eval::SimWalk walk = Walk(1, 120, false);
  UserState user = walk.user;
  user.p_record[2] = 0.7;
  Pipeline p(map_, modes_, PipelineOptions::ForFilter(FilterKind::kMpf), user);
  std::vector<PositionEstimate> out;
  Feed(&p, walk.events, 0, walk.events.size(), &out);
  const UserState back = p.user_state();
  ASSERT_TRUE(back.mag_calibration.has_value());
  // The online fit refines the capture's hard iron; the soft iron is kept.
  EXPECT_GT(p.stats().online_mag.accepted, 0);
  EXPECT_LT((back.mag_calibration->hard_iron_ut - user.mag_calibration->hard_iron_ut).norm(), 5.0);
  EXPECT_EQ(back.mag_calibration->soft_iron_inv, user.mag_calibration->soft_iron_inv);
  EXPECT_EQ(back.p_record[2], 0.7);
  EXPECT_NE(back.step_model.alpha_m_per_hz, StepLengthModel().alpha_m_per_hz);  // learnt
  std::string err;
  EXPECT_TRUE(back.step_model.IsValid(&err)) << err;
}

// A Wi-Fi scan of transmitters the map does not place is located against
// the floor's radio map, and starts the filter there.
TEST_F(PipelineTest, WifiScansAreLocatedAgainstTheRadioMap) {
  const auto& scan_at = ::headway::testing::OfficeWifiScan;
  auto radio = std::make_shared<radio::RadioMap>();
  for (double x = 2; x <= 58; x += 1) radio->Add(scan_at({x, 20}, 0), {x, 20}, 0);
  filter::MapContext map = *map_;
  Pipeline without(&map, modes_, PipelineOptions::ForFilter(FilterKind::kMpf));
  ASSERT_TRUE(without.AddBeaconScan(scan_at({30, 20}, 1)).ok());
  EXPECT_FALSE(without.initialised());
  EXPECT_EQ(without.stats().scans_unusable, 1);

  map.radio = radio;
  Pipeline with(&map, modes_, PipelineOptions::ForFilter(FilterKind::kMpf));
  ASSERT_TRUE(with.AddBeaconScan(scan_at({30, 20}, 1)).ok());
  EXPECT_TRUE(with.initialised());
  EXPECT_EQ(with.stats().scan_fixes, 1);
  // A cached copy reported 10 s later is not a new scan: no fix.
  BeaconScan cached = scan_at({30, 20}, 1);
  cached.t_ns += 10'000'000'000;
  ASSERT_TRUE(with.AddBeaconScan(cached).ok());
  EXPECT_EQ(with.stats().scan_fixes, 1);
  EXPECT_EQ(with.stats().scans_unusable, 1);

  // `headway radiomap build` numbers a floor's survey 0: on an upper
  // floor's map a one-floor radio map is that floor's.
  map.floor = 3;
  Pipeline upper(&map, modes_, PipelineOptions::ForFilter(FilterKind::kMpf));
  ASSERT_TRUE(upper.AddBeaconScan(scan_at({30, 20}, 1)).ok());
  EXPECT_EQ(upper.stats().scan_fixes, 1);
  EXPECT_EQ(upper.stats().fixes_other_floor, 0);
}

// A client sending scans faster than any phone scans costs at most
// kRadioBurst radio-map locations, then one per radio_min_interval_s of IMU
// time, whatever times the scans themselves carry; the budget is in the
// snapshot.
TEST_F(PipelineTest, RadioScansFasterThanAPhoneScansAreThrottled) {
  const auto& scan_at = ::headway::testing::OfficeWifiScan;
  auto radio = std::make_shared<radio::RadioMap>();
  for (double x = 2; x <= 58; x += 1) radio->Add(scan_at({x, 20}, 0), {x, 20}, 0);
  filter::MapContext map = *map_;
  map.radio = radio;
  const PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kMpf);
  ASSERT_EQ(o.radio_min_interval_s, 0.5);
  ASSERT_EQ(PipelineOptions::kRadioBurst, 4);
  constexpr int64_t kT0 = 1'000'000'000, kMs = 1'000'000;
  auto still = [](int64_t t_ns) {
    ImuSample s;
    s.t_ns = t_ns;
    s.has_accel = s.has_gyro = true;
    s.accel_mps2 = Eigen::Vector3d(0, 0, 9.81);
    s.gyro_radps = Eigen::Vector3d::Zero();
    return s;
  };
  std::vector<PositionEstimate> out;
  Pipeline p(&map, modes_, o);
  ASSERT_TRUE(p.AddImu(still(kT0), &out).ok());
  // A flood held for one batch, its scans a second apart in their own
  // times: the burst is located, the rest is not.
  for (int i = 0; i < 100; ++i)
    ASSERT_TRUE(p.AddBeaconScan(scan_at({30, 20}, kT0 + i * 1000 * kMs)).ok());
  EXPECT_EQ(p.stats().scan_fixes, 4);
  EXPECT_EQ(p.stats().scans_throttled, 96);
  // A second of IMU time: two more.
  for (int k = 1; k <= 100; ++k) ASSERT_TRUE(p.AddImu(still(kT0 + k * 10 * kMs), &out).ok());
  for (int i = 0; i < 10; ++i) ASSERT_TRUE(p.AddBeaconScan(scan_at({30, 20}, kT0 + i * kMs)).ok());
  EXPECT_EQ(p.stats().scan_fixes, 6);
  EXPECT_EQ(p.stats().scans_throttled, 104);

  const std::string bytes = p.Snapshot();
  absl::StatusOr<std::unique_ptr<Pipeline>> back = Pipeline::Restore(bytes, &map, modes_, o);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ((*back)->stats().scans_throttled, 104);
  // Half a second more after the restore: one, from the budget and the time
  // it was last refilled at (both restored: a fresh budget would give two,
  // a lost refill time none).
  for (int k = 101; k <= 150; ++k)
    ASSERT_TRUE((*back)->AddImu(still(kT0 + k * 10 * kMs), &out).ok());
  for (int i = 0; i < 2; ++i)
    ASSERT_TRUE((*back)->AddBeaconScan(scan_at({30, 20}, kT0 + 1500 * kMs)).ok());
  EXPECT_EQ((*back)->stats().scan_fixes, 7);
  EXPECT_EQ((*back)->stats().scans_throttled, 105);
  // A damaged budget (the throttle tail's first value, past the burst) is
  // refused.
  std::string damaged = bytes;
  const double five = 5;
  std::memcpy(&damaged[damaged.size() - 24 - GravityTail().size()], &five, sizeof five);
  EXPECT_FALSE(Pipeline::Restore(damaged, &map, modes_, o).ok());

  // Off (0): every scan is located.
  PipelineOptions every = o;
  every.radio_min_interval_s = 0;
  Pipeline q(&map, modes_, every);
  for (int i = 0; i < 10; ++i) ASSERT_TRUE(q.AddBeaconScan(scan_at({30, 20}, kT0 - i * kMs)).ok());
  EXPECT_EQ(q.stats().scan_fixes, 10);
  EXPECT_EQ(q.stats().scans_throttled, 0);
}

// Three beacons almost on a line (as along a corridor): the range fit is
// ill-posed across the line, and its fix would state an accuracy of
// thousands of metres. The scan gives the weighted centroid instead, which
// the pipeline applies; before, such a fix was refused as unusable, and
// before that its error ended the stream.
TEST_F(PipelineTest, BeaconsNearlyInALineGiveTheCentroidAndTheSessionUsesIt) {
  filter::MapContext map = *map_;
  const Eigen::Vector2d phone(20, 20);
  BeaconScan scan;
  scan.t_ns = 1'000'000'000;
  for (double off_m : {0.001, 0.002, 0.005, 0.01, 0.02, 0.05}) {
    SCOPED_TRACE(off_m);
    map.beacons.clear();
    scan.observations.clear();
    for (const Eigen::Vector2d& at :
         {Eigen::Vector2d(10, 20), Eigen::Vector2d(30, 20 + off_m), Eigen::Vector2d(50, 20)}) {
      map::MapBeacon b;
      b.id = absl::StrCat("b", map.beacons.size());
      b.xy_m = at;
      map.beacons.push_back(b);
      // The log-distance model's RSSI at the phone, exactly.
      BeaconObservation o;
      o.t_ns = scan.t_ns;
      o.id = b.id;
      o.kind = BeaconKind::kBle;
      o.rssi_dbm = b.tx_power_dbm - 20 * std::log10((at - phone).norm());
      scan.observations.push_back(o);
    }
    const std::optional<BeaconFix> fix = filter::FixFromScan(scan, map.beacons, 0, {});
    ASSERT_TRUE(fix.has_value());
    // The centroid's accuracy: the nearest range (10 m from the middle one).
    EXPECT_NEAR(fix->accuracy_m, 10, 0.01);
    // Between the two near beacons, pulled a little toward the far one.
    EXPECT_LT((Eigen::Vector2d(fix->x_m, fix->y_m) - phone).norm(), 2.0);
    Pipeline p(&map, modes_, PipelineOptions::ForFilter(FilterKind::kMpf));
    EXPECT_TRUE(p.AddBeaconScan(scan).ok());
    EXPECT_EQ(p.stats().scans_unusable, 0);
    EXPECT_EQ(p.stats().scan_fixes, 1);
    EXPECT_TRUE(p.initialised());
  }
}

// BLE fingerprints: readings that come a beacon at a time (as ILC logs and
// Android's ranging give them) are gathered in windows of ble_window_s and
// located against the radio map, one fix per window; beacons the map does
// not know place nothing, and the window survives a snapshot.
TEST_F(PipelineTest, BleReadingsAreLocatedAgainstTheRadioMapInWindows) {
  auto rssi_at = [](int beacon, const Eigen::Vector2d& at) {
    const Eigen::Vector2d b(8.0 * beacon, beacon % 2 ? 5.0 : 30.0);
    return -50 - 20 * std::log10(std::max(1.0, (b - at).norm()));
  };
  auto reading = [&](int beacon, const Eigen::Vector2d& at, int64_t t_ns) {
    BeaconScan scan;
    scan.t_ns = t_ns;
    BeaconObservation o;
    o.t_ns = t_ns;
    o.id = absl::StrCat("ble-", beacon);
    o.kind = BeaconKind::kBle;
    o.rssi_dbm = rssi_at(beacon, at);
    scan.observations.push_back(o);
    return scan;
  };
  auto radio = std::make_shared<radio::RadioMap>();
  for (double x = 2; x <= 58; x += 1) {
    BeaconScan print;
    print.t_ns = 1;
    for (int b = 0; b < 8; ++b)
      print.observations.push_back(reading(b, {x, 20}, 1).observations[0]);
    radio->Add(print, {x, 20}, 0);
  }
  filter::MapContext map = *map_;
  map.radio = radio;
  PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kMpf);
  o.ble_window_s = 2;
  Pipeline p(&map, modes_, o);
  // Eight beacons, one every 0.25 s, from (30, 20); an unknown one too.
  int64_t t = 1'000'000'000;
  for (int k = 0; k < 16; ++k, t += 250'000'000) {
    ASSERT_TRUE(p.AddBeaconScan(reading(k % 8, {30, 20}, t)).ok());
    if (k == 3) {
      BeaconScan stranger = reading(0, {30, 20}, t);
      stranger.observations[0].id = "not-in-the-map";
      ASSERT_TRUE(p.AddBeaconScan(stranger).ok());
    }
  }
  // The window opened at the first reading closes 2 s later with all eight
  // (and the stranger, which the map does not know): one fix. The next one
  // is still open.
  EXPECT_EQ(p.stats().scans_unusable, 0);
  EXPECT_EQ(p.stats().scan_fixes, 1);
  ASSERT_TRUE(p.initialised());
  // A restored session continues the same window.
  absl::StatusOr<std::unique_ptr<Pipeline>> back = Pipeline::Restore(p.Snapshot(), &map, modes_, o);
  ASSERT_TRUE(back.ok()) << back.status();
  for (int k = 0; k < 8; ++k, t += 250'000'000) {
    ASSERT_TRUE(p.AddBeaconScan(reading(k, {30, 20}, t)).ok());
    ASSERT_TRUE((*back)->AddBeaconScan(reading(k, {30, 20}, t)).ok());
  }
  EXPECT_EQ(p.stats().scan_fixes, 2);
  EXPECT_EQ((*back)->stats().scan_fixes, 2);
  // Later, a window of beacons the map does not know gives no fix.
  t += 10'000'000'000;
  for (int k = 0; k < 12; ++k, t += 250'000'000) {
    BeaconScan stranger = reading(k % 4, {30, 20}, t);
    stranger.observations[0].id = absl::StrCat("not-in-the-map-", k % 4);
    ASSERT_TRUE(p.AddBeaconScan(stranger).ok());
  }
  EXPECT_EQ(p.stats().scan_fixes, 2);
  EXPECT_EQ(p.stats().scans_unusable, 1);
  EXPECT_EQ((*back)->stats().scan_fixes, 2);
}

// What a scan may carry: ids are kept (the BLE window, snapshots), so they
// are bounded like session ids; powers must be plausible dBm values.
TEST_F(PipelineTest, AbsurdBeaconScansAreRefusedByName) {
  auto scan_with = [](const std::string& id, double rssi, double tx) {
    BeaconScan s;
    s.t_ns = 1;
    s.observations.push_back({1, id, BeaconKind::kBle, rssi, tx});
    return s;
  };
  EXPECT_TRUE(Pipeline::CheckBeaconScan(scan_with("ok", -70, -59)).ok());
  for (const auto& [scan, message] : std::vector<std::pair<BeaconScan, std::string>>{
           {scan_with(std::string(129, 'x'), -70, 0), "1-128 bytes"},
           {scan_with("", -70, 0), "1-128 bytes"},
           {scan_with("nan-power", -70, std::nan("")), "tx power of 'nan-power'"},
           {scan_with("loud", 90, 0), "RSSI of 'loud'"}}) {
    const absl::Status st = Pipeline::CheckBeaconScan(scan);
    EXPECT_EQ(st.code(), absl::StatusCode::kInvalidArgument) << message;
    EXPECT_NE(st.message().find(message), std::string::npos) << st.message();
  }
  BeaconScan many;
  for (int i = 0; i < 1025; ++i) many.observations.push_back({1, "b", BeaconKind::kBle, -70, 0});
  EXPECT_NE(Pipeline::CheckBeaconScan(many).message().find("at most 1024"), std::string::npos);
}

// A radio map surveyed on two floors: fixes from the other floor are not
// applied; without a barometer, enough of them in a row move the session
// to their floor; with one, the barometer keeps deciding.
TEST_F(PipelineTest, RadioFixesFromAnotherFloorMoveTheSessionOnlyWithoutABarometer) {
  // Scans t_s seconds in.
  auto scan_at = [](double x, int floor, int64_t t_s) {
    BeaconScan scan;
    scan.t_ns = t_s * 1'000'000'000;
    for (int i = 0; i < 6; ++i) {
      BeaconObservation o;
      o.t_ns = scan.t_ns;
      o.id = absl::StrCat("02:00:00:00:0", floor, ":0", i);  // each floor its own transmitters
      o.kind = BeaconKind::kWifi;
      o.rssi_dbm = -40 - 25 * std::log10(std::max(1.0, std::abs(x - 10.0 * i)));
      scan.observations.push_back(o);
    }
    return scan;
  };
  const int ground = map_->floor;
  auto radio = std::make_shared<radio::RadioMap>();
  for (int floor : {ground, ground + 1})
    for (double x = 2; x <= 50; x += 1) radio->Add(scan_at(x, floor, 0), {x, 20}, floor);
  filter::MapContext map = *map_;
  map.radio = radio;
  PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kMpf);
  o.radio_floor_votes = 3;
  o.radio_min_interval_s = 0;  // scans without IMU time between them

  Pipeline p(&map, modes_, o);
  ASSERT_TRUE(p.AddBeaconScan(scan_at(20, ground, 1)).ok());
  EXPECT_EQ(p.stats().scan_fixes, 1);
  for (int k = 1; k <= 2; ++k) {
    ASSERT_TRUE(p.AddBeaconScan(scan_at(20, ground + 1, 1 + k)).ok());
    EXPECT_EQ(p.floor(), ground);
    EXPECT_EQ(p.stats().fixes_other_floor, k);
  }
  ASSERT_TRUE(p.AddBeaconScan(scan_at(20, ground + 1, 4)).ok());
  EXPECT_EQ(p.floor(), ground + 1);
  EXPECT_EQ(p.stats().radio_floor_changes, 1);
  EXPECT_EQ(p.stats().scan_fixes, 2);  // the third one was applied, on its floor
  // A fix back on the ground floor alone does not move it back.
  ASSERT_TRUE(p.AddBeaconScan(scan_at(20, ground, 5)).ok());
  EXPECT_EQ(p.floor(), ground + 1);

  Pipeline baro(&map, modes_, o);
  ASSERT_TRUE(baro.AddPressure({1, 1013.25}).ok());
  for (int k = 1; k <= 5; ++k) ASSERT_TRUE(baro.AddBeaconScan(scan_at(20, ground + 1, 1 + k)).ok());
  EXPECT_EQ(baro.floor(), ground);
  EXPECT_EQ(baro.stats().fixes_other_floor, 5);
  EXPECT_EQ(baro.stats().radio_floor_changes, 0);

  o.radio_floor_votes = 0;  // the default: radio never moves the floor
  Pipeline off(&map, modes_, o);
  for (int k = 1; k <= 5; ++k) ASSERT_TRUE(off.AddBeaconScan(scan_at(20, ground + 1, k)).ok());
  EXPECT_EQ(off.floor(), ground);
  EXPECT_EQ(off.stats().fixes_other_floor, 5);
}

TEST(PipelineOptionsTest, ValidationNamesTheField) {
  std::string err;
  PipelineOptions o;
  EXPECT_TRUE(o.IsValid(&err)) << err;
  o.mpf.max_particles = -1;
  EXPECT_FALSE(o.IsValid(&err));
  EXPECT_NE(err.find("mpf: max_particles"), std::string::npos) << err;
  o = PipelineOptions();
  o.heading.smoothing.alpha = 2;
  EXPECT_FALSE(o.IsValid(&err));
  EXPECT_NE(err.find("heading: smoothing: alpha"), std::string::npos) << err;
  o = PipelineOptions();
  o.mode_change.confirm_windows = 0;
  EXPECT_FALSE(o.IsValid(&err));
  EXPECT_NE(err.find("mode_change: confirm_windows"), std::string::npos) << err;
  FilterKind k;
  EXPECT_TRUE(ParseFilterKind("opf", &k));
  EXPECT_EQ(k, FilterKind::kOpf);
  EXPECT_FALSE(ParseFilterKind("ekf", &k));
}

// Snapshots a build wrote before (testdata/*_v1.snapshot: a four-mode sim
// walk, seed 3, cut halfway, default options) load, and write back the same
// bytes: the layout has not moved under them. A deliberate layout change
// bumps kSnapshotVersion; old snapshots are then refused with a clear error.
TEST_F(PipelineTest, SnapshotsWrittenByAnEarlierBuildLoadByteForByte) {
  for (FilterKind kind : {FilterKind::kMpf, FilterKind::kOpf, FilterKind::kKf, FilterKind::kPdr}) {
    const std::string name = std::string(FilterKindName(kind)) + "_v1.snapshot";
    SCOPED_TRACE(name);
    std::ifstream in(std::string(HEADWAY_SOURCE_DIR) + "/tests/core/pipeline/testdata/" + name,
                     std::ios::binary);
    ASSERT_TRUE(in) << "missing fixture";
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    const PipelineOptions o = PipelineOptions::ForFilter(kind);
    absl::StatusOr<std::unique_ptr<Pipeline>> p = Pipeline::Restore(bytes, map_, modes_, o);
    ASSERT_TRUE(p.ok()) << p.status();
    EXPECT_TRUE((*p)->initialised());
    EXPECT_GT((*p)->stats().steps, 100);
    // The same bytes, and what this build appends after them: the replay
    // history's tilts, unknown for the steps it restored.
    const std::string before_tilts = bytes + BarometerTail(o, map_->floor) +
                                     GyroTail((*p)->stats().online_mag.samples) + RadioFloorTail() +
                                     StairCapTail();
    const std::string now = (*p)->Snapshot();
    ASSERT_GE(now.size(), before_tilts.size() + sizeof(uint64_t));
    // The magnetometer buffer's readings (6 doubles each) come back as floats.
    EXPECT_TRUE(DiffersOnlyByFloatRounding(before_tilts, now.substr(0, before_tilts.size()),
                                           6 * (*p)->stats().online_mag.samples));
    uint64_t steps = 0;
    std::memcpy(&steps, now.data() + before_tilts.size(), sizeof steps);
    EXPECT_GT(steps, 0u);  // a walk cut halfway holds its last steps
    EXPECT_LE(steps, ModeChangeResolver::kHistorySteps);
    const std::string tails = StepTiltsTail(steps) + CadenceTail() + SoftIronTail() +
                              StepHeightTail() + BleWindowTail() + LastFixTail() + WalkingTail() +
                              PairGateTail() + RadioThrottleTail();
    ASSERT_EQ(now.size(), before_tilts.size() + tails.size() + GravityTail().size());
    EXPECT_EQ(now.substr(before_tilts.size(), tails.size()), tails);
    // The AHRS's carried gravity starts as its own vertical (g long), with
    // no recalibration seen and no start-up steered by it.
    const GravityFields gravity = ReadGravityTail(now);
    EXPECT_NEAR(gravity.g.norm(), 9.81, 1e-9);
    EXPECT_FALSE(gravity.recalibrated);
    EXPECT_FALSE(gravity.steering);
  }
}

// Rides without steps: a lift (8 s, 3.5 m: ~0.6 m/s over its middle) and
// standing on an escalator (16 s, ~0.25 m/s, landing 10 m further on). The
// barometer alone moves the session to the lower level, re-seeded at that
// level's transition (the lift's door 4 m off; the escalator's foot),
// with no steps and so no stair steps during the ride.
struct Ride {
  const char* what;
  double ride_s;
  Eigen::Vector2d landing_offset_m;
};
class RideTest : public PipelineTest, public ::testing::WithParamInterface<Ride> {};

TEST_P(RideTest, ARideWithoutStepsMovesTheSessionToTheLevelsTransition) {
  const Ride ride = GetParam();
  const eval::SimWalk walk = Walk(1, 120, /*four_modes=*/false);
  constexpr double kRideAtS = 50;
  const std::vector<SensorEvent> events = testing::WithRideDown(walk.events, kRideAtS, ride.ride_s);
  const PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kMpf);
  filter::MapContext ground = *map_;
  ground.venue = "office";
  const int64_t t0 = EventTimeNs(events.front());
  const int64_t ride_start = t0 + static_cast<int64_t>(kRideAtS * 1e9);
  const int64_t ride_end = ride_start + static_cast<int64_t>(ride.ride_s * 1e9);
  // Where the single-level run is when the ride starts: where one boards.
  Pipeline single(&ground, modes_, o, walk.user);
  std::vector<PositionEstimate> one;
  Feed(&single, events, 0, events.size(), &one);
  size_t board = 0;
  while (board + 1 < one.size() && one[board + 1].t_ns <= ride_start) ++board;
  const Eigen::Vector2d boarded(one[board].x_m, one[board].y_m);
  for (const PositionEstimate& e : one) {
    EXPECT_FALSE(e.t_ns > ride_start + 500'000'000 && e.t_ns < ride_end)
        << "a step during the ride";
  }

  filter::MapContext lower = ground;
  lower.id = "office_L-1";
  lower.floor = ground.floor - 1;
  const Eigen::Vector2d landing = boarded + ride.landing_offset_m;
  lower.transitions = {boarded + Eigen::Vector2d(0, 25), landing};
  Pipeline venue(&ground, modes_, o, walk.user);
  venue.SetLevels({&ground, &lower});
  std::vector<PositionEstimate> two;
  Feed(&venue, events, 0, events.size(), &two);
  EXPECT_EQ(venue.map_id(), lower.id);
  EXPECT_EQ(venue.stats().level_changes, 1);
  EXPECT_EQ(venue.stats().stair_steps, 0);
  size_t first = 0;
  while (first < two.size() && two[first].floor == ground.floor) ++first;
  ASSERT_LT(first, two.size());
  EXPECT_GE(two[first].t_ns, ride_end);  // the first step after the ride
  std::printf("%s: first step below %.2f m from the landing, %.2f m from where it boarded\n",
              ride.what, std::hypot(two[first].x_m - landing.x(), two[first].y_m - landing.y()),
              std::hypot(two[first].x_m - boarded.x(), two[first].y_m - boarded.y()));
  // One step (<= 1 m) from the landing's 2 m seed.
  EXPECT_LT(std::hypot(two[first].x_m - landing.x(), two[first].y_m - landing.y()), 2.5);
  EXPECT_EQ(two.back().floor, lower.floor);
}

INSTANTIATE_TEST_SUITE_P(LiftAndEscalator, RideTest,
                         ::testing::Values(Ride{"lift", 8, Eigen::Vector2d(4, 0)},
                                           Ride{"escalator", 16, Eigen::Vector2d(10, 0)}),
                         [](const ::testing::TestParamInfo<Ride>& p) {
                           return std::string(p.param.what);
                         });

// A venue of two levels: when the barometer takes the walker down a floor,
// the session moves to the lower level's map, re-seeded at its stairs; a
// snapshot restores onto the level it was on.
TEST_F(PipelineTest, AFloorChangeMovesTheSessionToThatLevelsMapAtItsStairs) {
  const eval::SimWalk walk = Walk(1, 120, /*four_modes=*/false);
  const std::vector<SensorEvent> events = testing::WithStairsDown(walk.events, 50);
  const PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kMpf);
  filter::MapContext ground = *map_;
  ground.venue = "office";
  // Where the single-level run is when its floor changes: the stairs.
  Pipeline single(&ground, modes_, o, walk.user);
  std::vector<PositionEstimate> one;
  Feed(&single, events, 0, events.size(), &one);
  size_t change = 0;
  while (change < one.size() && one[change].floor == ground.floor) ++change;
  ASSERT_LT(change, one.size());
  const Eigen::Vector2d stairs(one[change].x_m, one[change].y_m);
  EXPECT_EQ(single.map_id(), ground.id);

  filter::MapContext lower = ground;
  lower.id = "office_L-1";
  lower.floor = ground.floor - 1;
  // The nearer transition 6 m off (within transition_radius_m), another
  // farther: the session must land at the nearer one.
  const Eigen::Vector2d near = stairs + Eigen::Vector2d(6.0, 0.0);
  lower.transitions = {stairs + Eigen::Vector2d(0, 25), near};
  Pipeline venue(&ground, modes_, o, walk.user);
  venue.SetLevels({&ground, &lower});
  std::vector<PositionEstimate> two;
  size_t cut = 0;
  while (NsToS(EventTimeNs(events[cut]) - EventTimeNs(events.front())) < 90) ++cut;
  Feed(&venue, events, 0, cut, &two);
  EXPECT_EQ(venue.map_id(), lower.id);
  EXPECT_EQ(venue.stats().level_changes, 1);
  size_t first = 0;
  while (first < two.size() && two[first].floor == ground.floor) ++first;
  ASSERT_LT(first, two.size());
  // Re-seeded at the nearer transition (2 m spread), not where it was.
  EXPECT_LT(std::hypot(two[first].x_m - near.x(), two[first].y_m - near.y()), 2.5);
  EXPECT_GT(std::hypot(two[first].x_m - stairs.x(), two[first].y_m - stairs.y()), 3.5);

  // A snapshot taken down there restores onto the lower level.
  absl::StatusOr<std::unique_ptr<Pipeline>> back =
      Pipeline::Restore(venue.Snapshot(), &ground, modes_, o);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ((*back)->map_id(), ground.id);  // until it knows the venue
  (*back)->SetLevels({&ground, &lower});
  EXPECT_EQ((*back)->map_id(), lower.id);
  EXPECT_EQ((*back)->stats().level_changes, 1);  // the move is not counted twice
  std::vector<PositionEstimate> rest_a, rest_b;
  Feed(&venue, events, cut, events.size(), &rest_a);
  Feed(back->get(), events, cut, events.size(), &rest_b);
  ASSERT_EQ(rest_a.size(), rest_b.size());
  ASSERT_GT(rest_a.size(), 10u);
  for (size_t i = 0; i < rest_a.size(); ++i) ExpectSame(rest_a[i], rest_b[i]);

  // Without a map of the new floor the session stays on its map.
  Pipeline alone(&ground, modes_, o, walk.user);
  alone.SetLevels({&ground});
  std::vector<PositionEstimate> three;
  Feed(&alone, events, 0, events.size(), &three);
  EXPECT_EQ(alone.map_id(), ground.id);
  EXPECT_EQ(alone.stats().level_changes, 0);
  EXPECT_EQ(three.back().floor, ground.floor - 1);
}

TEST_F(PipelineTest, TheBarometerGivesTheFloorAndShortensStairSteps) {
  const eval::SimWalk walk = Walk(1, 120, /*four_modes=*/false);
  const std::vector<SensorEvent> events = testing::WithStairsDown(walk.events, 50);
  const int64_t t0 = EventTimeNs(events.front());
  const PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kMpf);
  Pipeline straight(map_, modes_, o, walk.user);
  std::vector<PositionEstimate> expected;
  Feed(&straight, events, 0, events.size(), &expected);
  const PipelineStats& st = straight.stats();
  EXPECT_EQ(st.floor_changes, 1);
  EXPECT_GT(st.pressure_samples, 500);
  // ~27 steps in the 15 s down; the 1 s smoothing starts the climb late.
  EXPECT_GE(st.stair_steps, 15);
  EXPECT_LE(st.stair_steps, 30);
  int on_stairs = 0;
  for (const PositionEstimate& e : expected) {
    const double s = NsToS(e.t_ns - t0);
    if (s < 50) {
      EXPECT_EQ(e.floor, 0) << s;
    }
    if (s > 70) {
      EXPECT_EQ(e.floor, -1) << s;
      EXPECT_GT(e.step_length_m, o.stair_step_m) << s;  // level again
    }
    if (s > 54 && s < 64) {
      EXPECT_LE(e.step_length_m, o.stair_step_m) << s;
      ++on_stairs;
    }
  }
  EXPECT_GT(on_stairs, 10);
  // The particles walk the capped length too: the MPF's estimate moves by
  // about a tread per step on the stairs, by a stride's half off them.
  std::vector<double> stairs_moves, level_moves;
  for (size_t i = 1; i < expected.size(); ++i) {
    const double s = NsToS(expected[i].t_ns - t0);
    const double d =
        std::hypot(expected[i].x_m - expected[i - 1].x_m, expected[i].y_m - expected[i - 1].y_m);
    if (s > 54 && s < 64) stairs_moves.push_back(d);
    if (s > 75) level_moves.push_back(d);
  }
  ASSERT_GT(stairs_moves.size(), 10u);
  EXPECT_LT(eval::ComputeErrorStats(stairs_moves).p50, 0.4);
  EXPECT_GT(eval::ComputeErrorStats(level_moves).p50, 0.5);
  // A snapshot on the stairs continues exactly, floors included.
  size_t mid = 0;
  while (NsToS(EventTimeNs(events[mid]) - t0) < 56) ++mid;
  Pipeline first(map_, modes_, o, walk.user);
  std::vector<PositionEstimate> got;
  Feed(&first, events, 0, mid, &got);
  absl::StatusOr<std::unique_ptr<Pipeline>> restored =
      Pipeline::Restore(first.Snapshot(), map_, modes_, o);
  ASSERT_TRUE(restored.ok()) << restored.status();
  Feed(restored->get(), events, mid, events.size(), &got);
  ASSERT_EQ(got.size(), expected.size());
  for (size_t i = 0; i < got.size(); ++i) {
    ExpectSame(got[i], expected[i]);
    ASSERT_EQ(got[i].floor, expected[i].floor);
    ASSERT_EQ(got[i].step_length_m, expected[i].step_length_m);
  }
}

TEST_F(PipelineTest, NoCarryingModeChangesWhileClimbing) {
  // Four modes, the first change a minute in, during 60 s of stairs (four
  // storeys, 0.23 m/s) from 30 s: held until the walker is level again.
  const eval::SimWalk walk = Walk(3, 240, /*four_modes=*/true);
  const std::vector<SensorEvent> events = testing::WithStairsDown(walk.events, 30, 60, 14);
  const int64_t t0 = EventTimeNs(events.front());
  auto first_change_s = [&](bool hold) {
    PipelineOptions o = PipelineOptions::ForFilter(FilterKind::kPdr);
    o.hold_mode_on_stairs = hold;
    Pipeline p(map_, modes_, o, walk.user);
    std::vector<PositionEstimate> out;
    Feed(&p, events, 0, events.size(), &out);
    EXPECT_EQ(p.stats().floor_changes, 4);
    for (const PositionEstimate& e : out) {
      if (e.mode != CarryingMode::kHandheld && e.mode != CarryingMode::kUnknown)
        return NsToS(e.t_ns - t0);
    }
    return 1e9;
  };
  const double held = first_change_s(true), free = first_change_s(false);
  EXPECT_LT(free, 90) << "the walk's first change is not on the stairs";
  EXPECT_GT(held, 90);
  EXPECT_LT(held, 120);
}

TEST_F(PipelineTest, APoseOnAFloorSetsTheBarometersReference) {
  const eval::SimWalk walk = Walk(1, 60, /*four_modes=*/false);
  const std::vector<SensorEvent> events = testing::WithStairsDown(walk.events, 1000);  // level
  Pipeline p(map_, modes_, PipelineOptions::ForFilter(FilterKind::kPdr), walk.user);
  ASSERT_TRUE(p.SetPose({Eigen::Vector2d(5, 2), 1.0, 3}).ok());
  std::vector<PositionEstimate> out;
  eval::FeedOptions feed;
  feed.use_fixes = feed.use_scans = false;
  for (const SensorEvent& e : events) ASSERT_TRUE(eval::FeedEvent(e, feed, &p, &out).ok());
  ASSERT_GT(out.size(), 20u);
  for (const PositionEstimate& e : out) ASSERT_EQ(e.floor, 3);
  // Bad readings are refused, counted, and change nothing.
  const int64_t last = EventTimeNs(events.back());
  const int64_t accepted = p.stats().pressure_samples;
  EXPECT_FALSE(p.AddPressure({last + 1'000'000'000, 5000}).ok());
  EXPECT_FALSE(p.AddPressure({last - 1'000'000'000, 1000}).ok());  // not after the last
  // A reading on another clock (wall time against boot time).
  EXPECT_FALSE(p.AddPressure({INT64_MAX, 1000}).ok());
  EXPECT_FALSE(p.CheckPressure({{last + 2'000'000'000, 1000}, {last + 1'500'000'000, 1000}}).ok());
  EXPECT_TRUE(p.CheckPressure({{last + 1'000'000'000, 999}, {last + 2'000'000'000, 999}}).ok());
  EXPECT_EQ(p.stats().pressure_samples, accepted);
  EXPECT_EQ(p.stats().pressure_refused, 3);
  // The next good reading is still taken: the refused ones left no trace.
  EXPECT_TRUE(p.AddPressure({last + 1'000'000'000, 1000}).ok());
  EXPECT_FALSE(p.SetPose({Eigen::Vector2d(5, 2), 1.0, 5000}).ok());  // no such floor
}

TEST_F(PipelineTest, APoseFloorHoldsWithoutABarometerAndSilenceEndsAClimb) {
  const eval::SimWalk walk = Walk(1, 90, /*four_modes=*/false);
  // No barometer: the pose's floor is the floor.
  Pipeline p(map_, modes_, PipelineOptions::ForFilter(FilterKind::kPdr), walk.user);
  ASSERT_TRUE(p.SetPose({Eigen::Vector2d(5, 2), 1.0, 2}).ok());
  std::vector<PositionEstimate> out;
  eval::FeedOptions feed;
  feed.use_fixes = feed.use_scans = false;
  for (const SensorEvent& e : walk.events) ASSERT_TRUE(eval::FeedEvent(e, feed, &p, &out).ok());
  ASSERT_GT(out.size(), 20u);
  EXPECT_EQ(out.back().floor, 2);
  // The barometer falls silent half-way down the stairs (30 s in): steps
  // are short for at most its freshness window, then full again.
  std::vector<SensorEvent> events = testing::WithStairsDown(walk.events, 20, 20);
  const int64_t t0 = EventTimeNs(events.front());
  events.erase(std::remove_if(events.begin(), events.end(),
                              [&](const SensorEvent& e) {
                                return std::holds_alternative<PressureSample>(e) &&
                                       NsToS(EventTimeNs(e) - t0) > 30;
                              }),
               events.end());
  Pipeline q(map_, modes_, PipelineOptions::ForFilter(FilterKind::kPdr), walk.user);
  ASSERT_TRUE(q.SetPose({Eigen::Vector2d(5, 2), 1.0}).ok());
  out.clear();
  for (const SensorEvent& e : events) ASSERT_TRUE(eval::FeedEvent(e, feed, &q, &out).ok());
  int short_after = 0, long_after = 0;
  for (const PositionEstimate& e : out) {
    const double s = NsToS(e.t_ns - t0);
    if (s > 30 + BarometricFloorTracker::kFreshS + 0.5) {
      short_after += e.step_length_m <= PipelineOptions().stair_step_m;
      ++long_after;
    }
  }
  EXPECT_GT(q.stats().stair_steps, 5);
  EXPECT_GT(long_after, 50);
  EXPECT_EQ(short_after, 0);
}
}  // namespace
}  // namespace headway
