// Per-sample cost of the heading pipeline's kernels (Google Benchmark).
// Inputs are a simulated 60 s handheld walk, merged, replayed in a loop.
#include <vector>

#include "benchmark/benchmark.h"
#include "core/calib/mag_calibration.h"
#include "core/calib/online_mag_calibration.h"
#include "core/dsp/elliptic.h"
#include "core/geometry.h"
#include "core/pedestrian/carrying_mode_classifier.h"
#include "core/pedestrian/eskf_ahrs.h"
#include "core/pedestrian/heading_estimator.h"
#include "core/pedestrian/madgwick_ahrs.h"
#include "core/pedestrian/step_detector.h"
#include "core/pedestrian/walking_direction.h"
#include "core/sim/simulator.h"

namespace headway {
namespace {

const std::vector<ImuSample>& Samples() {
  static const std::vector<ImuSample>* samples = [] {
    sim::SimOptions o;
    o.duration_s = 60;
    o.errors.hard_iron_ut = 0;
    ImuMerger merger(std::make_unique<sim::SimulatorSource>(o));
    auto* v = new std::vector<ImuSample>;
    SensorEvent e;
    while (*merger.Next(&e)) {
      if (const auto* s = std::get_if<ImuSample>(&e)) v->push_back(*s);
    }
    return v;
  }();
  return *samples;
}

// Either AHRS design, one sample per iteration.
template <typename Ahrs>
void RunAhrs(benchmark::State& state, Ahrs ahrs) {
  const auto& samples = Samples();
  size_t i = 0;
  for (auto _ : state) {
    ahrs.Update(samples[i]);
    benchmark::DoNotOptimize(ahrs.attitude());
    if (++i == samples.size()) i = 0;
  }
  state.SetItemsProcessed(state.iterations());
}
template <typename Ahrs>
void BM_AhrsUpdate(benchmark::State& state) {
  RunAhrs(state, Ahrs());
}
BENCHMARK_TEMPLATE(BM_AhrsUpdate, MadgwickAhrs);
BENCHMARK_TEMPLATE(BM_AhrsUpdate, EskfAhrs);

// The carried gravity's share: tracked all along (a stream that never
// recalibrates, the worst case; arg 1) against switched off (arg 0).
void BM_MadgwickCarriedGravity(benchmark::State& state) {
  MadgwickSettings settings;
  if (state.range(0) == 0) settings.gravity_tau_s = 0;
  RunAhrs(state, MadgwickAhrs(settings));
}
BENCHMARK(BM_MadgwickCarriedGravity)->ArgName("gravity")->Arg(0)->Arg(1);

void BM_WalkingDirection(benchmark::State& state) {
  const auto& samples = Samples();
  WalkingDirectionEstimator direction;
  const Eigen::Quaterniond q = HeadingRotation(0.3);
  size_t i = 0;
  for (auto _ : state) {
    direction.AddSample(samples[i], q);
    if (i % 110 == 0) benchmark::DoNotOptimize(direction.OnStep());  // ~1.8 steps/s at 200 Hz
    if (++i == samples.size()) i = 0;
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_WalkingDirection);

void BM_StepDetector(benchmark::State& state) {
  const auto& samples = Samples();
  StepDetector detector;
  size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(detector.Update(samples[i]));
    if (++i == samples.size()) i = 0;
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_StepDetector);

void BM_SosFilter12thOrder(benchmark::State& state) {
  const auto& samples = Samples();
  dsp::SosFilter filter(*dsp::DesignEllipticBandpass(12, 3, 80, 0.9, 1.8, 100));
  size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(filter.Process(samples[i].accel_mps2.x()));
    if (++i == samples.size()) i = 0;
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_SosFilter12thOrder);

void BM_EllipticDesign12thOrder(benchmark::State& state) {
  double f = 1.5;
  for (auto _ : state) {
    benchmark::DoNotOptimize(dsp::DesignEllipticBandpass(12, 3, 80, f / 2, f, 100));
    f = f > 2.2 ? 1.5 : f + 0.05;
  }
}
BENCHMARK(BM_EllipticDesign12thOrder);

// Online hard-iron tracking alone (every sample's gyro, magnetometer
// samples, refits included), with and without the gyro pairs.
void BM_OnlineMagCalibration(benchmark::State& state) {
  const auto& samples = Samples();
  calib::OnlineMagSettings settings;
  if (state.range(0) == 0) settings.pair_weight = 0;
  calib::OnlineMagCalibrator online(settings);
  size_t i = 0;
  int64_t lap_ns = 0;  // the walk replays later each lap: time must move on
  const int64_t lap = samples.back().t_ns - samples.front().t_ns + 10'000'000;
  const Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  for (auto _ : state) {
    const ImuSample& s = samples[i];
    if (s.has_gyro) online.Propagate(s.t_ns + lap_ns, s.gyro_radps);
    if (s.has_mag) online.Update(s.t_ns + lap_ns, s.mag_ut, up);
    benchmark::DoNotOptimize(online.quality());
    if (++i == samples.size()) {
      i = 0;
      lap_ns += lap;
    }
  }
  state.counters["fits"] = static_cast<double>(online.quality().fits);
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_OnlineMagCalibration)->Arg(0)->Arg(1)->ArgName("pairs");

// The whole per-sample chain after merging: magnetometer calibration (the
// stored one, then the online fit), carrying-mode recognition, AHRS, step
// detection, heading, and the gait's walking direction (eq. (14)'s check).
void BM_HeadingChain(benchmark::State& state) {
  const auto& samples = Samples();
  calib::MagCalibration cal;
  cal.hard_iron_ut = Eigen::Vector3d(10, -20, 30);
  calib::MagCalibrationChain chain(cal, calib::OnlineMagSettings{});
  static const auto* classifier = new absl::StatusOr<CarryingModeClassifier>(
      CarryingModeClassifier::Load(DefaultModeModelPath()));
  if (!classifier->ok()) {
    state.SkipWithError("carrying-mode model missing");
    return;
  }
  ModeRecognizer modes(&**classifier);
  MadgwickAhrs ahrs;
  StepDetector detector;
  HeadingEstimator heading(state.range(0) ? HeadingSettings::Paper() : HeadingSettings());
  WalkingDirectionEstimator walking;
  const bool with_walking = state.range(1) != 0;  // 0: the chain before 2026-12-24
  size_t i = 0;
  int64_t lap_ns = 0;  // the walk replays later each lap: time must move on
  const int64_t lap = samples.back().t_ns - samples.front().t_ns + 10'000'000;
  for (auto _ : state) {
    ImuSample s = samples[i];
    s.t_ns += lap_ns;
    CalibrateForAhrs(&s, &chain, &ahrs);
    benchmark::DoNotOptimize(modes.Update(s));
    ahrs.Update(s);
    heading.AddSample(s, ahrs.attitude());
    if (with_walking) walking.AddSample(s, ahrs.attitude());
    if (auto step = detector.Update(s)) {
      benchmark::DoNotOptimize(heading.OnStep(*step));
      if (with_walking) benchmark::DoNotOptimize(walking.OnStep());
    }
    if (++i == samples.size()) {
      i = 0;
      lap_ns += lap;
    }
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_HeadingChain)->ArgsProduct({{0, 1}, {1, 0}})->ArgNames({"paper", "walking"});

// Merging raw per-sensor events onto the accelerometer clock (ILC-like: one
// event per sensor reading).
void BM_ImuMerger(benchmark::State& state) {
  std::vector<SensorEvent> raw;
  for (const ImuSample& s : Samples()) {
    ImuSample a = s, g = s, m = s;
    a.has_gyro = a.has_mag = false;
    g.has_accel = g.has_mag = false;
    m.has_accel = m.has_gyro = false;
    if (s.has_accel) raw.push_back(a);
    if (s.has_gyro) raw.push_back(g);
    if (s.has_mag) raw.push_back(m);
  }
  int64_t out = 0;
  for (auto _ : state) {
    ImuMerger merger(std::make_unique<VectorSource>(raw));
    SensorEvent e;
    while (*merger.Next(&e)) ++out;
  }
  state.SetItemsProcessed(out);  // merged samples
}
BENCHMARK(BM_ImuMerger)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace headway
