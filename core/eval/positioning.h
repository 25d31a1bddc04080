// Positioning runs for the accuracy suites: the filter configurations
// compared (the four filters and the MPF ablations) and a simulated walk
// with everything a run needs.
#ifndef HEADWAY_CORE_EVAL_POSITIONING_H_
#define HEADWAY_CORE_EVAL_POSITIONING_H_

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/eval/locate.h"
#include "core/eval/metrics.h"
#include "core/io/sensor_stream.h"
#include "core/pipeline/pipeline.h"

namespace headway::eval {

struct FilterConfig {
  std::string name;  // mpf, opf, kf, pdr, or mpf-no-<addition>
  PipelineOptions options;
};

// The named filters with their defaults; errors name an unknown one.
absl::StatusOr<std::vector<FilterConfig>> StandardFilters(const std::vector<std::string>& names);
// The MPF with each addition switched off in turn, and with the variable
// particle count switched on.
std::vector<FilterConfig> MpfAblations();

// The Table-5 analogue walk: laps of the office, the carrying mode
// changing every quarter (handheld -> calling -> swinging -> pocket),
// indoor magnetic disturbances, beacons only in the first seconds.
struct SimWalk {
  std::vector<SensorEvent> events;
  std::vector<TrackPoint> truth;          // 100 Hz, with the walking heading
  std::vector<CarryingMode> truth_modes;  // the carrying mode at each truth point
  UserState user;                         // with the two-axis magnetometer calibration
  double walked_m = 0;
  int64_t truth_steps = 0;
};
struct SimWalkOptions {
  uint64_t seed = 1;
  double duration_s = 900;
  double beacons_until_s = 20;
  bool four_modes = true;  // false: handheld all the way
  // Four modes: each change on a straight stretch near its quarter (paper
  // III.B: people change while walking straight), or (false) at the quarter
  // wherever the walker is, turns included (as `headway sim`).
  bool straight_changes = true;
};
absl::StatusOr<SimWalk> SimulatePositioningWalk(const SimWalkOptions& options);

// Runs one configuration over recorded events. Errors: at every estimate
// against the truth track interpolated at its time (dense truth), or, with
// truth_is_sparse, at every truth point against the estimated track
// interpolated there (surveyed waypoints).
struct PositioningInput {
  const std::vector<SensorEvent>* events = nullptr;
  const std::vector<TrackPoint>* truth = nullptr;
  bool truth_is_sparse = false;
  // A manual start: the pose is given when the stream reaches its time.
  std::optional<filter::PoseInput> start_pose;
  int64_t start_t_ns = 0;
  FeedOptions feed;
};
struct PositioningRun {
  std::vector<PositionEstimate> track;
  std::vector<double> errors_m;
  PipelineStats stats;
};
// Where `track` puts the walker at t_ns: interpolated between estimates,
// the nearest estimate before the first or after the last; nullopt for an
// empty track.
std::optional<Eigen::Vector2d> EstimateAt(const std::vector<PositionEstimate>& track, int64_t t_ns);

absl::StatusOr<PositioningRun> RunPositioning(const PositioningInput& input,
                                              const filter::MapContext& map,
                                              const CarryingModeClassifier* modes,
                                              const FilterConfig& config, const UserState& user);

}  // namespace headway::eval

#endif  // HEADWAY_CORE_EVAL_POSITIONING_H_
