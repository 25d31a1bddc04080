// Ground truth of a simulated walk for tests that run the same walk's
// sensors separately (the simulator is deterministic for its options).
#ifndef HEADWAY_TESTS_SIM_TRUTH_H_
#define HEADWAY_TESTS_SIM_TRUTH_H_

#include <algorithm>
#include <cmath>
#include <vector>

#include "core/io/sensor_stream.h"
#include "core/sim/simulator.h"

namespace headway::testing {

inline std::vector<PoseTruth> SimulateTruthPoses(const sim::SimOptions& options) {
  std::vector<PoseTruth> truth;
  sim::Simulator sim(options);
  sim::SimEvent e;
  while (sim.Next(&e)) {
    if (const auto* p = std::get_if<PoseTruth>(&e)) truth.push_back(*p);
  }
  return truth;
}

// The truth pose at or just before t (the first one before the walk starts).
inline const PoseTruth& TruthAt(const std::vector<PoseTruth>& truth, int64_t t_ns) {
  auto it = std::upper_bound(truth.begin(), truth.end(), t_ns,
                             [](int64_t t, const PoseTruth& p) { return t < p.t_ns; });
  return *(it == truth.begin() ? it : it - 1);
}

// The events with a barometer: level, then down `depth_m` (one 3.5 m
// storey by default) from down_s to down_s + duration_s after the first
// event (stairs: 0.23 m/s), then level; 5 Hz, in time order, as floats
// (what the proto carries).
inline std::vector<SensorEvent> WithStairsDown(const std::vector<SensorEvent>& events,
                                               double down_s, double duration_s = 15,
                                               double depth_m = 3.5) {
  std::vector<SensorEvent> out;
  if (events.empty()) return out;
  const int64_t t0 = EventTimeNs(events.front());
  int64_t next = t0;
  for (const SensorEvent& e : events) {
    for (const int64_t t = EventTimeNs(e); next <= t; next += 200'000'000) {
      const double s = (next - t0) * 1e-9;
      const double h = -depth_m * std::clamp((s - down_s) / duration_s, 0.0, 1.0);
      out.push_back(
          PressureSample{next, static_cast<float>(1000 * std::pow(1 - h / 44330.8, 5.25588))});
    }
    out.push_back(e);
  }
  return out;
}

}  // namespace headway::testing

#endif  // HEADWAY_TESTS_SIM_TRUTH_H_
