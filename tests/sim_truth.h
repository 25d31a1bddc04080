// Ground truth of a simulated walk for tests that run the same walk's
// sensors separately (the simulator is deterministic for its options).
#ifndef HEADWAY_TESTS_SIM_TRUTH_H_
#define HEADWAY_TESTS_SIM_TRUTH_H_

#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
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

// Feeds the walk's sensors to f(const ImuSample&), merged onto the
// accelerometer clock as the pipeline takes them.
template <typename F>
void ForEachMergedSample(const sim::SimOptions& options, F&& f) {
  ImuMerger merger(std::make_unique<sim::SimulatorSource>(options));
  SensorEvent e;
  while (*merger.Next(&e)) {
    if (const auto* s = std::get_if<ImuSample>(&e)) f(*s);
  }
}

// A 120 s walk in one carrying mode with a calibrated magnetometer (no
// hard or soft iron), for the AHRS and heading tests.
inline sim::SimOptions OneModeWalk(CarryingMode mode, uint64_t seed) {
  sim::SimOptions o;
  o.seed = seed;
  o.duration_s = 120;
  o.modes = {{0, mode}};
  o.errors.hard_iron_ut = 0;
  o.errors.soft_iron = 0;
  return o;
}

// The truth pose at or just before t (the first one before the walk starts).
inline const PoseTruth& TruthAt(const std::vector<PoseTruth>& truth, int64_t t_ns) {
  auto it = std::upper_bound(truth.begin(), truth.end(), t_ns,
                             [](int64_t t, const PoseTruth& p) { return t < p.t_ns; });
  return *(it == truth.begin() ? it : it - 1);
}

// A Wi-Fi scan at `at` (map metres) of eight access points along the
// office (x = 0, 8, ... 56 m; y alternating 30 and 5 m), RSSI by a
// log-distance model, as floats (what the proto carries).
inline BeaconScan OfficeWifiScan(const Eigen::Vector2d& at, int64_t t_ns) {
  BeaconScan scan;
  scan.t_ns = t_ns;
  for (int i = 0; i < 8; ++i) {
    const Eigen::Vector2d ap(8.0 * i, i % 2 ? 5.0 : 30.0);
    BeaconObservation o;
    o.t_ns = t_ns;
    o.id = "02:00:00:00:00:0" + std::to_string(i);
    o.kind = BeaconKind::kWifi;
    o.rssi_dbm = static_cast<float>(-40 - 25 * std::log10(std::max(1.0, (ap - at).norm())));
    scan.observations.push_back(o);
  }
  return scan;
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

// The events with a ride down `depth_m` without steps (a lift; standing
// on an escalator): ride_s after ride_at_s the walker stands still while
// the barometer falls at a steady speed over the ride's middle (1 s level
// at each end), and every later event comes ride_s later. The still
// phone's readings at 100 Hz are the means of its last second before the
// ride (gravity and the field in its frame); the barometer runs at 5 Hz
// throughout, as floats.
inline std::vector<SensorEvent> WithRideDown(const std::vector<SensorEvent>& events,
                                             double ride_at_s, double ride_s,
                                             double depth_m = 3.5) {
  std::vector<SensorEvent> out;
  if (events.empty()) return out;
  const int64_t t0 = EventTimeNs(events.front());
  const int64_t ride_ns = static_cast<int64_t>(ride_s * 1e9);
  const int64_t start_ns = t0 + static_cast<int64_t>(ride_at_s * 1e9);
  auto height = [&](int64_t t) {  // m, at output time t
    const double s = (t - start_ns) * 1e-9 - 1;
    return -depth_m * std::clamp(s / (ride_s - 2), 0.0, 1.0);
  };
  int64_t next_p = t0;
  auto pressure_until = [&](int64_t t) {
    for (; next_p <= t; next_p += 200'000'000) {
      out.push_back(PressureSample{
          next_p, static_cast<float>(1000 * std::pow(1 - height(next_p) / 44330.8, 5.25588))});
    }
  };
  Eigen::Vector3d accel = Eigen::Vector3d::Zero(), mag = Eigen::Vector3d::Zero();
  int n_accel = 0, n_mag = 0;
  bool ridden = false;
  for (SensorEvent e : events) {
    const int64_t t = EventTimeNs(e);
    if (t >= start_ns && !ridden) {
      ridden = true;
      for (int64_t s = start_ns; s < start_ns + ride_ns; s += 10'000'000) {
        pressure_until(s);
        ImuSample still;
        still.t_ns = s;
        still.accel_mps2 = accel / std::max(1, n_accel);
        still.mag_ut = mag / std::max(1, n_mag);
        still.has_accel = still.has_gyro = true;
        still.has_mag = n_mag > 0;
        out.push_back(still);
      }
    }
    if (ridden) {
      std::visit([&](auto& x) { x.t_ns += ride_ns; }, e);
      if (auto* scan = std::get_if<BeaconScan>(&e)) {
        for (auto& o : scan->observations) {
          if (o.t_ns != 0) o.t_ns += ride_ns;  // 0: unknown
        }
      }
    } else if (const auto* imu = std::get_if<ImuSample>(&e); imu && t >= start_ns - 1'000'000'000) {
      if (imu->has_accel) accel += imu->accel_mps2, ++n_accel;
      if (imu->has_mag) mag += imu->mag_ut, ++n_mag;
    }
    pressure_until(EventTimeNs(e));
    out.push_back(e);
  }
  return out;
}

}  // namespace headway::testing

#endif  // HEADWAY_TESTS_SIM_TRUTH_H_
