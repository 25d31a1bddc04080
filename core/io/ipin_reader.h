// Reader for IPIN competition logfiles written by the GetSensorData app:
// ';'-separated lines "TYPE;AppTimestamp(s);...", comments start with '%'.
#ifndef HEADWAY_CORE_IO_IPIN_READER_H_
#define HEADWAY_CORE_IO_IPIN_READER_H_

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

struct IpinStats {
  std::map<std::string, int64_t> lines_by_type;
  int64_t comment_lines = 0;
};

// Streams ACCE, GYRO, MAGN (one sensor per ImuSample), PRES, AHRS (as a
// rotation vector), BLE4 (one advertisement per scan) and WIFI (the lines of
// one scan delivery, which share their AppTimestamp, as one scan). Inertial lines
// carry a SensorTimestamp with accurate intervals but its own epoch; each
// sensor's stream is shifted onto the AppTimestamp clock by the offset of its
// first line, so all events share one time base. POSI lines are ground truth:
// read them with ReadIpinLandmarks. Other types are counted and skipped.
class IpinReader : public SensorSource {
 public:
  static absl::StatusOr<std::unique_ptr<IpinReader>> Open(const std::string& path);
  absl::StatusOr<bool> Next(SensorEvent* event) override;
  const IpinStats& stats() const { return stats_; }

 private:
  explicit IpinReader(std::unique_ptr<LineReader> lines) : lines_(std::move(lines)) {}
  absl::Status ParseLine(absl::string_view line, bool* produced, SensorEvent* event);
  // AppTimestamp-based time of a sensor line.
  absl::Status SensorTime(const std::string& type, const std::vector<absl::string_view>& f,
                          int64_t* t_ns);

  std::unique_ptr<LineReader> lines_;
  IpinStats stats_;
  // A Wi-Fi scan still collecting lines, and an event read past it.
  std::optional<BeaconScan> wifi_;
  std::optional<SensorEvent> after_wifi_;
  std::map<std::string, int64_t> offset_ns_;  // per type: app - sensor clock
};

// A POSI landmark: a surveyed position the walker tapped.
struct IpinLandmark {
  int64_t t_ns = 0;  // AppTimestamp clock
  int counter = 0;
  double lat_deg = 0, lon_deg = 0;
  int floor = 0, building = 0;
};

absl::StatusOr<std::vector<IpinLandmark>> ReadIpinLandmarks(const std::string& path);

// Whether a file looks like an IPIN (GetSensorData) logfile: within its
// first 200 lines, a data line "TAG;..." with a known sensor tag. Lets a
// harness skip READMEs and notes that share the .txt suffix.
bool LooksLikeIpinLogfile(const std::string& path);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_IPIN_READER_H_
