// Reader for Indoor Location Competition 2020 trace files (tab-separated
// "<unix ms>\t<TYPE>\t<values...>", see ../shared/data/README.md).
#ifndef HEADWAY_CORE_IO_ILC_READER_H_
#define HEADWAY_CORE_IO_ILC_READER_H_

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "core/io/line_reader.h"
#include "core/io/sensor_stream.h"

namespace headway::io {

struct IlcReaderOptions {
  // The raw *_UNCALIBRATED gyroscope (the AHRS learns its bias) and Android's
  // calibrated magnetometer, which is what a phone app streams. The raw
  // magnetometer of these phones carries ~300 uT of hard iron on z (Android's
  // own estimate in the file), which a heading cannot be learnt through in
  // a walk of a minute or two held flat: `headway locate` on the ILC traces
  // had medians of 5-55 m where Android's stream gives 1-17 m.
  // A trace that logs only a sensor's other stream is read from that one;
  // for the magnetometer only with other_mag_stream, else Open fails (a
  // calibration fit of Android's calibrated stream would fit nothing).
  bool uncalibrated_gyro = true;
  bool uncalibrated_mag = false;
  bool other_mag_stream = true;
};

struct IlcHeader {
  int64_t start_time_ms = 0;
  std::string site_id, floor_name, brand, model;
};

struct IlcStats {
  std::map<std::string, int64_t> lines_by_type;  // every TYPE seen, used or not
  int64_t header_lines = 0;
};

// Streams one trace: IMU readings (one sensor per ImuSample), rotation vector,
// iBeacon and Wi-Fi readings (consecutive lines of one type and time form one
// BeaconScan). TYPE_WAYPOINT is ground truth: read it with ReadIlcWaypoints.
// Undocumented types are counted in stats() and skipped. Times: unix ms -> ns.
class IlcReader : public SensorSource {
 public:
  static absl::StatusOr<std::unique_ptr<IlcReader>> Open(const std::string& path,
                                                         IlcReaderOptions options = {});
  absl::StatusOr<bool> Next(SensorEvent* event) override;
  const IlcHeader& header() const { return header_; }
  // The streams read: the options', or a sensor's other stream when the
  // trace logs only that one.
  const IlcReaderOptions& options() const { return options_; }
  const IlcStats& stats() const { return stats_; }

 private:
  IlcReader(std::unique_ptr<LineReader> lines, IlcReaderOptions options)
      : lines_(std::move(lines)), options_(options) {}
  // Parses one data line; sets *produced when it yields an event.
  absl::Status ParseLine(absl::string_view line, bool* produced, SensorEvent* event);

  std::unique_ptr<LineReader> lines_;
  IlcReaderOptions options_;
  IlcHeader header_;
  IlcStats stats_;
  std::optional<BeaconScan> pending_scan_;
  std::optional<SensorEvent> held_;  // event read while closing a scan
  BeaconKind pending_kind_ = BeaconKind::kUnspecified;
  bool done_ = false;
};

struct IlcWaypoint {
  int64_t t_ns = 0;
  double x_m = 0, y_m = 0;  // floor map frame
};

// All TYPE_WAYPOINT lines of a trace, sorted by time (the last one is written
// at the end of the file, out of order).
absl::StatusOr<std::vector<IlcWaypoint>> ReadIlcWaypoints(const std::string& path);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_ILC_READER_H_
