// Per-sample cost of the heading pipeline's kernels (Google Benchmark).
// Inputs are a simulated 60 s handheld walk, merged, replayed in a loop.
#include <vector>

#include "benchmark/benchmark.h"
#include "core/dsp/elliptic.h"
#include "core/heading_estimator.h"
#include "core/madgwick_ahrs.h"
#include "core/sim/simulator.h"
#include "core/step_detector.h"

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

void BM_MadgwickUpdate(benchmark::State& state) {
  const auto& samples = Samples();
  MadgwickAhrs ahrs;
  size_t i = 0;
  for (auto _ : state) {
    ahrs.Update(samples[i]);
    benchmark::DoNotOptimize(ahrs.attitude());
    if (++i == samples.size()) i = 0;
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_MadgwickUpdate);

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

// The whole per-sample chain: AHRS, step detection, heading (paper filter).
void BM_HeadingChain(benchmark::State& state) {
  const auto& samples = Samples();
  MadgwickAhrs ahrs;
  StepDetector detector;
  HeadingEstimator heading(state.range(0) ? HeadingSettings::Paper() : HeadingSettings());
  size_t i = 0;
  for (auto _ : state) {
    const ImuSample& s = samples[i];
    ahrs.Update(s);
    heading.AddSample(s, ahrs.attitude());
    if (auto step = detector.Update(s)) benchmark::DoNotOptimize(heading.OnStep(*step));
    if (++i == samples.size()) i = 0;
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_HeadingChain)->Arg(0)->Arg(1)->ArgName("paper");

}  // namespace
}  // namespace headway
