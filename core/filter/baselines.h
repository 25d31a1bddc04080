// The baselines the MPF is measured against (paper section IV): an
// ordinary SIR particle filter over position and heading, an extended
// Kalman filter on the PDR steps with beacon-fix updates, and plain dead
// reckoning, the floor every filter must beat.
#ifndef HEADWAY_CORE_FILTER_BASELINES_H_
#define HEADWAY_CORE_FILTER_BASELINES_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "core/filter/filter.h"
#include "core/filter/rng.h"

namespace headway::filter {

struct OpfSettings {
  int particles = 500;
  double init_heading_sigma_rad = 0.26;   // per-particle heading offset at start
  double step_heading_sigma_rad = 0.035;  // per step
  double heading_walk_sigma_rad = 0.01;   // random walk of the heading offset
  double step_length_sigma_m = 0.08;      // per step (no learnt step model)
  double fix_sigma_floor_m = 1.0;
  double resample_fraction = 0.5;  // resample when N_eff < this * N
  double recovery_sigma_m = 2.0;
  uint64_t seed = 1;
  bool IsValid(std::string* error) const;
};

// Ordinary particle filter: particles are (x, y, heading offset) with a
// weight; a wall crossing zeroes the weight, a fix multiplies a Gaussian
// likelihood, systematic resampling when the effective count drops.
class Opf : public PositionFilter {
 public:
  Opf(const MapContext* map, const OpfSettings& settings);
  const char* name() const override { return "opf"; }
  void SetMap(const MapContext* map) override { map_ = map; }
  void Initialize(const PoseInput& pose) override;
  void OnStep(const StepInput& step) override;
  void OnFix(const BeaconFix& fix) override;
  void OnModeChange(const ModeChange& change) override;
  void ShiftHeadingBias(double rad) override;
  FilterEstimate Estimate() const override { return estimate_; }
  FilterCounters counters() const override { return counters_; }
  void SaveState(StateWriter* w) const override;
  void LoadState(StateReader* r) override;

 private:
  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a);
  // wall_check: every particle reachable from the centre without crossing a
  // wall.
  void Seed(const Eigen::Vector2d& centre, double sigma_m, double offset_mean_rad, bool wall_check);
  void Normalise();
  void UpdateEstimate();
  const MapContext* map_;
  OpfSettings s_;
  Rng rng_;
  std::vector<float> x_, y_, offset_, heading_, w_;
  std::vector<float> nx_, ny_, noffset_, nheading_, dist_;  // resampling scratch
  bool initialised_ = false;
  FilterEstimate estimate_;
  FilterCounters counters_;
};

struct KfSettings {
  double step_length_sigma_m = 0.08;     // per step
  double step_heading_sigma_rad = 0.05;  // per step
  double bias_walk_sigma_rad = 0.005;    // per step
  double init_heading_sigma_rad = 0.26;
  double fix_sigma_floor_m = 1.0;
  bool IsValid(std::string* error) const;
};

// EKF with state (x, y, heading bias): prediction by eq. (7) from each
// step, update from beacon fixes. No walls.
class Kf : public PositionFilter {
 public:
  explicit Kf(const KfSettings& settings) : s_(settings) {}
  const char* name() const override { return "kf"; }
  void Initialize(const PoseInput& pose) override;
  void OnStep(const StepInput& step) override;
  void OnFix(const BeaconFix& fix) override;
  void OnModeChange(const ModeChange& change) override;
  void ShiftHeadingBias(double rad) override;
  FilterEstimate Estimate() const override;
  FilterCounters counters() const override { return counters_; }
  void SaveState(StateWriter* w) const override;
  void LoadState(StateReader* r) override;

 private:
  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a);
  KfSettings s_;
  bool initialised_ = false;
  Eigen::Vector3d x_ = Eigen::Vector3d::Zero();  // x_m, y_m, bias_rad
  Eigen::Matrix3d p_ = Eigen::Matrix3d::Identity();
  double heading_rad_ = 0;
  FilterCounters counters_;
};

// Dead reckoning: eq. (7) with the PDR heading and the user's step length.
class Pdr : public PositionFilter {
 public:
  const char* name() const override { return "pdr"; }
  void Initialize(const PoseInput& pose) override;
  void OnStep(const StepInput& step) override;
  void OnFix(const BeaconFix&) override {}
  void OnModeChange(const ModeChange& change) override;
  void ShiftHeadingBias(double rad) override { bias_rad_ -= rad; }
  FilterEstimate Estimate() const override;
  FilterCounters counters() const override { return counters_; }
  void SaveState(StateWriter* w) const override;
  void LoadState(StateReader* r) override;

 private:
  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a);
  bool initialised_ = false;
  Eigen::Vector2d xy_m_ = Eigen::Vector2d::Zero();
  double bias_rad_ = 0, heading_rad_ = 0, sigma_m_ = 0;
  FilterCounters counters_;
};

}  // namespace headway::filter

#endif  // HEADWAY_CORE_FILTER_BASELINES_H_
