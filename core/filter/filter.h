// The position filters behind the per-user pipeline: the paper's
// multidimensional particle filter (MPF) and the baselines it is compared
// with (ordinary particle filter, Kalman filter, plain dead reckoning).
// All are driven by detected steps (paper section III.A) and work in map
// metres; headings are clockwise from map +y (docs/conventions.md).
#ifndef HEADWAY_CORE_FILTER_FILTER_H_
#define HEADWAY_CORE_FILTER_FILTER_H_

#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "core/map/floor_map.h"
#include "core/map/path_constraint.h"
#include "core/map/wall_index.h"
#include "core/pedestrian/step_length.h"
#include "core/radio/radio_map.h"
#include "core/state_io.h"
#include "core/types.h"

namespace headway::filter {

// What a map gives the filters; built once per map and shared read-only by
// every session on it.
struct MapContext {
  explicit MapContext(const map::FloorMap& map);
  std::string id;
  int floor = 0;
  map::WallIndex walls;
  map::PathConstraint paths;  // eqs. (5-6): paths.Apply(x, y, heading)
  bool has_paths = false;
  std::vector<map::MapBeacon> beacons;
  std::string venue;                         // maps of one venue are its levels
  std::vector<Eigen::Vector2d> transitions;  // stairs, elevators, escalators, m
  // Wi-Fi / BLE fingerprints of the floor (null: none): raw scans of
  // transmitters the map does not place are located against it.
  std::shared_ptr<const radio::RadioMap> radio;
  // Map heading = magnetic heading + this (declination + north rotation).
  double map_from_magnetic_rad = 0;
  double field_ut = 0, dip_deg = 0;  // the site's field (0: unknown)
  // The map's extent (its image, walls, paths and beacons), map frame, m;
  // +-kUnboundedExtentM for a map with none of them.
  Eigen::Vector2d lo_m, hi_m;
  static constexpr double kUnboundedExtentM = 1e5;
  // Is `p` within the extent grown by `margin_m`? Positions given from
  // outside (poses, fixes) must be, or they poison every later estimate.
  bool Near(const Eigen::Vector2d& p, double margin_m) const {
    return p.allFinite() && (p.array() >= lo_m.array() - margin_m).all() &&
           (p.array() <= hi_m.array() + margin_m).all();
  }

  // The free point nearest to p within max_m (p itself when free or when
  // the map has no image); nullopt when there is none.
  std::optional<Eigen::Vector2d> NearestFree(const Eigen::Vector2d& p, double max_m) const;

  // Is a point in free space (a free pixel of the occupancy image)? Maps
  // without an image are free everywhere. One memory read.
  bool IsFree(float x_m, float y_m) const {
    if (free_.empty()) return true;
    const float cx = (x_m - origin_x_) * inv_res_, cy = (y_m - origin_y_) * inv_res_;
    if (!(cx >= 0 && cy >= 0 && cx < cols_ && cy < rows_)) return false;
    return free_[static_cast<size_t>(cy) * cols_ + static_cast<size_t>(cx)];
  }

 private:
  std::vector<uint8_t> free_;  // row 0 = lowest y
  float origin_x_ = 0, origin_y_ = 0, inv_res_ = 1;
  int cols_ = 0, rows_ = 0;
};

// One detected step as the filters see it.
struct StepInput {
  int64_t t_ns = 0;
  double frequency_hz = 0;    // step detector, for eq. (10)
  double accel_variance = 0;  // (m/s^2)^2, for eq. (10)
  double length_m = 0;        // the user's eq. (10) length
  double heading_rad = 0;     // PDR walking heading, map frame
  bool turning = false;       // eq. (17): the walker is turning
  // On stairs a step's horizontal length is the tread's, whatever eq. (10)
  // says: particle filters cap their own lengths at this, m.
  double max_length_m = std::numeric_limits<double>::infinity();
};

// A position given from outside: the user's initial pose, a correction, or
// a beacon fix.
struct PoseInput {
  PoseInput() = default;
  PoseInput(const Eigen::Vector2d& xy, double sigma, std::optional<int> on_floor = std::nullopt)
      : xy_m(xy), sigma_m(sigma), floor(on_floor) {}
  Eigen::Vector2d xy_m = Eigen::Vector2d::Zero();
  double sigma_m = 1.0;      // 1-sigma horizontal spread
  std::optional<int> floor;  // when known: the barometer's reference
};

// A detected change of carrying mode with its eq. (14) heading offset
// (new device heading minus old, for the same walking direction), and the
// steps walked since the change happened (detection lags a few steps), so
// the hypothesis "it was a mode change" can also correct those steps.
struct ModeChange {
  CarryingMode from = CarryingMode::kUnknown, to = CarryingMode::kUnknown;
  double offset_rad = 0;
  double p_motion = 1.0;  // share of particles that take the change (Fig. 23)
  struct PastStep {
    double length_m, heading_rad;
    double offset_rad;  // how far the device heading had moved at this step
  };
  std::vector<PastStep> since_change;
};

struct FilterEstimate {
  bool initialised = false;
  Eigen::Vector2d xy_m = Eigen::Vector2d::Zero();
  double heading_rad = 0;      // of the last step, map frame
  double heading_std_rad = 0;  // circular spread of the particles (PF) or 1-sigma (KF)
  double radius67_m = 0, radius95_m = 0;
  int particles = 0;                                 // live particles after the step (0: KF, PDR)
  double heading_bias_rad = 0;                       // eq. (12): mean heading bias
  CarryingMode mode_label = CarryingMode::kUnknown;  // dominant motion label (MPF)

  template <typename Self, typename Archive>
  static void Serialize(Self& e, Archive& a) {
    a(e.initialised, e.xy_m, e.heading_rad, e.heading_std_rad, e.radius67_m, e.radius95_m);
    a.template As<int32_t>(e.particles);
    a(e.heading_bias_rad, e.mode_label);
    if constexpr (Archive::kLoading) {
      a.Require(e.xy_m.allFinite() && std::isfinite(e.heading_rad) && e.particles >= 0 &&
                std::isfinite(e.heading_bias_rad) && static_cast<int>(e.mode_label) >= 0 &&
                static_cast<int>(e.mode_label) < kNumCarryingModes);
    }
  }
};

struct FilterCounters {
  int64_t steps = 0;
  int64_t recoveries = 0;     // every particle died: re-seeded
  int64_t wall_deaths = 0;    // particles killed by walls
  int64_t radius_deaths = 0;  // by the divergence radius (eq. 13)
  int64_t weight_deaths = 0;  // by the weight threshold or label-set elimination
  int64_t mode_splits = 0;
  int64_t fixes_rejected = 0;  // beacon fixes taken as outliers
};

// The displacement the "it was a mode change" hypothesis adds to the steps
// walked since the change (their headings less the offset).
Eigen::Vector2d ModeChangeCorrection(const ModeChange& change);

class PositionFilter {
 public:
  virtual ~PositionFilter() = default;
  virtual const char* name() const = 0;
  // (Re)initialises around a pose (initial pose, correction or first fix).
  virtual void Initialize(const PoseInput& pose) = 0;
  virtual void OnStep(const StepInput& step) = 0;
  // An absolute fix (beacons); filters without a fix model ignore it.
  virtual void OnFix(const BeaconFix& fix) = 0;
  // A carrying-mode change: the steps since it are corrected. The pipeline
  // compensates later headings itself; only the MPF's motion labels (a
  // split, p_motion < 1) keep the offset as a hypothesis in particle biases.
  virtual void OnModeChange(const ModeChange& change) = 0;
  // Eq. (16) feedback: the pipeline moved `rad` of the filter's heading bias
  // into the PDR heading; the filter removes it from its own.
  virtual void ShiftHeadingBias(double rad) = 0;
  virtual FilterEstimate Estimate() const = 0;
  virtual FilterCounters counters() const = 0;
  // Another level's map of the same venue (same frame) from now on; it
  // must outlive the filter. Filters without a map ignore it.
  virtual void SetMap(const MapContext* /*map*/) {}
  // The eq. (10) parameters the filter has learnt, if it learns them.
  virtual std::optional<StepLengthModel> LearntStepModel() const { return std::nullopt; }
  virtual void SaveState(StateWriter* w) const = 0;
  virtual void LoadState(StateReader* r) = 0;
};

}  // namespace headway::filter

#endif  // HEADWAY_CORE_FILTER_FILTER_H_
