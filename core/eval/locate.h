// Offline positioning: feeds a recorded stream through a Pipeline and
// writes the track (`headway locate`, the accuracy suites).
#ifndef HEADWAY_CORE_EVAL_LOCATE_H_
#define HEADWAY_CORE_EVAL_LOCATE_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "core/io/sensor_stream.h"
#include "core/pipeline/pipeline.h"

namespace headway::eval {

struct FeedOptions {
  bool use_scans = true;     // raw beacon scans -> fixes from the map's beacons
  bool use_fixes = true;     // fixes the log carries
  bool use_pressure = true;  // barometer: floors and stairs
  // Beacon data after this device time is ignored (INT64_MAX: all).
  int64_t beacons_until_ns = INT64_MAX;
};

// Feeds one event (rotation-vector samples are not used).
absl::Status FeedEvent(const SensorEvent& event, const FeedOptions& options, Pipeline* pipeline,
                       std::vector<PositionEstimate>* out);

// Feeds a whole stream; errors name the event time.
absl::Status FeedStream(SensorSource& source, const FeedOptions& options, Pipeline* pipeline,
                        std::vector<PositionEstimate>* out);

// CSV: t_s, x_m, y_m, floor, heading_deg, radius67_m, mode, n_particles.
absl::Status WriteTrackCsv(const std::string& path, const std::vector<PositionEstimate>& track);

}  // namespace headway::eval

#endif  // HEADWAY_CORE_EVAL_LOCATE_H_
