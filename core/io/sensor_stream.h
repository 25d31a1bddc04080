// The streaming interface every log reader and the simulator provide, and the
// merger that turns separate, jittery per-sensor streams into ImuSamples on
// the accelerometer clock.
#ifndef HEADWAY_CORE_IO_SENSOR_STREAM_H_
#define HEADWAY_CORE_IO_SENSOR_STREAM_H_

#include <cstdint>
#include <deque>
#include <memory>
#include <string>
#include <variant>
#include <vector>

#include "absl/status/statusor.h"
#include "core/types.h"

namespace headway {

// A batch of beacon readings reported together.
struct BeaconScan {
  int64_t t_ns = 0;  // when the scan was reported
  std::vector<BeaconObservation> observations;
};

// The phone's own fused attitude (Android TYPE_ROTATION_VECTOR): rotates
// device vectors into ENU referenced to *magnetic* north. A peer baseline.
struct RotationVectorSample {
  int64_t t_ns = 0;
  Eigen::Quaterniond device_to_enu = Eigen::Quaterniond::Identity();
};

using SensorEvent =
    std::variant<ImuSample, PressureSample, BeaconScan, BeaconFix, RotationVectorSample>;

int64_t EventTimeNs(const SensorEvent& event);

// A source of sensor events. Raw readers return ImuSamples with any subset of
// sensors present, in file order; wrap them in ImuMerger to get time order
// and one sample per accelerometer reading.
class SensorSource {
 public:
  virtual ~SensorSource() = default;
  // Writes the next event. Returns false at the end of the stream, or an
  // error (file:line for logs) on malformed input.
  virtual absl::StatusOr<bool> Next(SensorEvent* event) = 0;
};

// Counts a merger keeps so that no data is dropped silently.
struct MergerStats {
  int64_t accel_in = 0;
  int64_t gyro_in = 0;
  int64_t mag_in = 0;
  int64_t imu_out = 0;
  int64_t gyro_missing = 0;          // emitted samples without a gyro value
  int64_t mag_missing = 0;           // emitted samples without a mag value
  int64_t out_of_order_dropped = 0;  // per-sensor timestamps not increasing
  int64_t late_events_dropped = 0;   // other events older than the lookahead
  int64_t other_out = 0;
};

struct ImuMergerOptions {
  // How long to wait for slower streams before emitting an accelerometer
  // sample, ns of device time. Must exceed the slowest sensor's interval.
  int64_t lookahead_ns = 100'000'000;
  // Largest interval between two samples of one sensor across which we still
  // interpolate linearly, ns.
  int64_t max_interp_gap_ns = 100'000'000;
  // With only one neighbour, hold its value if it is at most this far, ns.
  int64_t max_hold_ns = 25'000'000;

  bool IsValid(std::string* error) const;
};

// Merges gyroscope and magnetometer readings onto the accelerometer clock by
// linear interpolation between the bracketing samples of each stream; events
// of other kinds pass through. Output is in non-decreasing time. Memory is
// bounded by lookahead_ns times the input rates.
class ImuMerger : public SensorSource {
 public:
  ImuMerger(std::unique_ptr<SensorSource> source, ImuMergerOptions options = {});
  absl::StatusOr<bool> Next(SensorEvent* event) override;
  const MergerStats& stats() const { return stats_; }

 private:
  struct Reading {
    int64_t t_ns;
    Eigen::Vector3d v;
  };
  void Ingest(const SensorEvent& event);
  // True when the head item may be emitted given what has been read.
  bool HeadReady(int64_t head_t_ns) const;
  bool Interpolate(const std::deque<Reading>& stream, int64_t t_ns, Eigen::Vector3d* out) const;
  void TrimHistory(int64_t t_ns);

  std::unique_ptr<SensorSource> source_;
  ImuMergerOptions options_;
  bool source_done_ = false;
  int64_t watermark_ns_ = INT64_MIN;  // newest input time seen
  int64_t last_emitted_ns_ = INT64_MIN;
  std::deque<ImuSample> accel_;  // pending accelerometer samples
  std::deque<Reading> gyro_;
  std::deque<Reading> mag_;
  std::deque<SensorEvent> others_;  // pending, sorted by time
  MergerStats stats_;
};

// Replays events held in memory (recorded streams, tests, benchmarks).
class VectorSource : public SensorSource {
 public:
  explicit VectorSource(std::vector<SensorEvent> events) : events_(std::move(events)) {}
  absl::StatusOr<bool> Next(SensorEvent* event) override {
    if (next_ == events_.size()) return false;
    *event = events_[next_++];
    return true;
  }

 private:
  std::vector<SensorEvent> events_;
  size_t next_ = 0;
};

// Convenience for tests and tools: drains a source into a vector.
absl::StatusOr<std::vector<SensorEvent>> ReadAll(SensorSource& source);

}  // namespace headway

#endif  // HEADWAY_CORE_IO_SENSOR_STREAM_H_
