// Ground truth of a simulated walk for tests that run the same walk's
// sensors separately (the simulator is deterministic for its options).
#ifndef HEADWAY_TESTS_SIM_TRUTH_H_
#define HEADWAY_TESTS_SIM_TRUTH_H_

#include <algorithm>
#include <vector>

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

}  // namespace headway::testing

#endif  // HEADWAY_TESTS_SIM_TRUTH_H_
