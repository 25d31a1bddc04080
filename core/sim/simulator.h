// Pedestrian-and-phone simulator: walks a route through the built-in office
// and produces the sensor samples a phone would record, with exact ground
// truth. Deterministic for a given seed. Defaults and where they come from:
// docs/simulator.md.
//
// Kinematics: the phone's world position is computed on an internal 0.5 ms
// grid (trunk path + gait oscillations + carrying-mode offset) and the
// accelerometer is its second difference, so specific force, attitude and
// position are consistent by construction. The gyroscope reports the mean
// angular rate over each sample interval (from consecutive attitudes).
#ifndef HEADWAY_CORE_SIM_SIMULATOR_H_
#define HEADWAY_CORE_SIM_SIMULATOR_H_

#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <variant>
#include <vector>

#include "core/io/sensor_stream.h"
#include "core/sim/office.h"
#include "core/types.h"

namespace headway::sim {

struct ModeSegment {
  double start_s = 0;  // walk time at which the mode starts
  CarryingMode mode = CarryingMode::kHandheld;
};

struct SensorErrors {
  double accel_noise_mps2 = 0.02;                   // white noise per sample, 1-sigma
  double accel_bias_mps2 = 0.05;                    // constant bias per axis, 1-sigma
  double gyro_noise_radps = 0.0015;                 // white noise per sample, 1-sigma
  double gyro_bias_radps = 0.04;                    // initial bias per axis, 1-sigma
  double gyro_bias_walk_radps_per_sqrt_s = 0.0002;  // bias random walk
  double mag_noise_ut = 0.4;                        // white noise per sample, 1-sigma
  double hard_iron_ut = 60.0;                       // hard-iron offset per axis, 1-sigma
  double soft_iron = 0.05;                          // soft-iron matrix I + S, |S_ij| <= this
  double timing_jitter_ms = 0.4;                    // sample-time jitter, 1-sigma
  double drop_probability = 0.002;                  // fraction of samples lost
};

struct SimOptions {
  uint64_t seed = 1;
  double duration_s = 600.0;
  double imu_rate_hz = 100.0;             // accelerometer + gyroscope (same clock)
  double mag_rate_hz = 50.0;              // magnetometer (own clock)
  int64_t start_time_ns = 1'000'000'000;  // device clock at t = 0

  // Route: a closed lap of office nodes repeated, or (random_route) a random
  // walk over the corridor graph. Waypoints get lateral offsets of up to
  // lateral_offset_m so the walker does not follow the centre line exactly.
  bool random_route = false;
  double lateral_offset_m = 0.3;
  double stop_probability = 0.1;  // chance of a 2-5 s stop at a waypoint
  double initial_stand_s = 2.0;   // standing still before walking

  // Gait: step frequency follows a bounded random walk.
  double step_freq_mean_hz = 1.8;
  double step_freq_min_hz = 1.5;
  double step_freq_max_hz = 2.2;
  // Step length L = alpha*freq + beta*var + gamma (paper eq. 10), var being
  // the variance of the vertical acceleration over the step (m^2/s^4). The
  // walker's own parameters are drawn around these with relative spread.
  double alpha_m_per_hz = 0.30;
  double beta_m_per_var = 0.02;
  double gamma_m = 0.12;
  double walker_param_spread = 0.1;
  double step_length_noise_m = 0.03;

  // Carrying modes over walk time; empty = the four modes in equal parts.
  std::vector<ModeSegment> modes;
  double mode_transition_s = 1.0;

  // Magnetic field: Earth's field (ENU; declination east-positive, map +y
  // taken as true north) plus a smooth indoor disturbance whose magnitude
  // departs from the Earth field by at most disturbance_max_ut.
  double earth_field_ut = 42.0;
  double inclination_deg = 46.0;
  double declination_deg = -5.6;
  double disturbance_max_ut = 10.0;

  // Beacons: one scan per scan_interval_s until beacons_until_s (< 0 = the
  // whole walk); each beacon heard unless dropped. A fix (weighted centroid
  // of the 3 strongest) accompanies each scan with >= 3 beacons.
  double scan_interval_s = 1.0;
  double beacons_until_s = -1.0;
  double shadowing_db = 4.0;
  double wall_loss_db = 3.0;
  double beacon_dropout = 0.1;
  double rssi_floor_dbm = -100.0;

  SensorErrors errors;
  double gravity_mps2 = 9.81;
  double truth_rate_hz = 100.0;

  bool IsValid(std::string* error) const;
};

// Everything the simulator emits, in time order.
using SimEvent = std::variant<ImuSample, BeaconScan, BeaconFix, PoseTruth, StepTruth>;

// The walker's realised parameters (ground truth for calibration work).
struct WalkerTruth {
  double alpha, beta, gamma;  // step-length model
  Eigen::Matrix3d soft_iron;  // raw = soft_iron * field + hard_iron
  Eigen::Vector3d hard_iron_ut;
  Eigen::Vector3d gyro_bias0_radps;
  Eigen::Vector3d accel_bias_mps2;
};

class Simulator {
 public:
  // options must be valid (check IsValid first).
  explicit Simulator(const SimOptions& options, const OfficeLayout& office = BuiltInOffice());
  ~Simulator();
  // Writes the next event; false once duration_s is reached.
  bool Next(SimEvent* event);
  const WalkerTruth& walker() const;
  // Indoor field (map frame, uT) at a position; exposed for tests.
  Eigen::Vector3d FieldAt(const Eigen::Vector3d& p) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// The true carrying mode over a walk, as the times at which it changes
// (runs the simulation once).
class ModeTimeline {
 public:
  explicit ModeTimeline(const SimOptions& options);
  // The mode at device time t; kUnknown before the walk starts.
  CarryingMode At(int64_t t_ns) const;

 private:
  std::vector<std::pair<int64_t, CarryingMode>> changes_;
};

// Adapts a Simulator to the SensorSource interface (truth is dropped).
class SimulatorSource : public SensorSource {
 public:
  explicit SimulatorSource(const SimOptions& options) : sim_(options) {}
  absl::StatusOr<bool> Next(SensorEvent* event) override;

 private:
  Simulator sim_;
};

// A magnetometer calibration capture (paper section II.A): the phone held
// still, rotated 360 degrees about device axis `first_axis`, then about
// `second_axis` (0 = x, 1 = y, 2 = z), each over rotation_s seconds.
struct MagCaptureOptions {
  uint64_t seed = 1;
  int first_axis = 0;
  int second_axis = 2;
  double rotation_s = 2.0;
  double rate_hz = 100.0;
  double field_ut = 42.0;
  double inclination_deg = 46.0;
  // Off-diagonal soft iron as well as diagonal (see errors.soft_iron).
  bool cross_axis_soft_iron = true;
  // The phone's own iron (e.g. a Simulator's WalkerTruth) instead of drawn
  // values, so a walk and its calibration capture come from one phone.
  std::optional<Eigen::Matrix3d> soft_iron;
  std::optional<Eigen::Vector3d> hard_iron_ut;
  SensorErrors errors;
};
struct MagCapture {
  std::vector<ImuSample> samples;  // accel + gyro + raw mag on one clock
  Eigen::Matrix3d soft_iron;       // raw = soft_iron * field + hard_iron + noise
  Eigen::Vector3d hard_iron_ut;
  double field_ut;
};
MagCapture SimulateMagCapture(const MagCaptureOptions& options);
// The capture options for the phone of a walk (its iron, field and noise):
// what its user would record before walking.
MagCaptureOptions CaptureOptionsFor(const SimOptions& walk, const WalkerTruth& walker);

}  // namespace headway::sim

#endif  // HEADWAY_CORE_SIM_SIMULATOR_H_
