// Reader for an Inria attitude benchmark sequence folder (accelerometer.txt,
// gyroscope.txt, magnetometer.txt, rotation-vector.txt: space-separated, first
// column phone time in seconds; groundtruth.csv from motion capture).
#ifndef HEADWAY_CORE_IO_INRIA_READER_H_
#define HEADWAY_CORE_IO_INRIA_READER_H_

#include <array>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/io/line_reader.h"
#include "core/io/sensor_stream.h"

namespace headway::io {

// What a sequence folder's name says: "Guillaume_Nexus5_NoDist_Texting".
struct InriaSequenceInfo {
  std::string name;
  std::string user;                   // the walker: "Guillaume", "Thibaud", ...
  std::string phone;                  // "Nexus5" (walks and calib_mag_<phone>_<day>)
  std::string motion;                 // "Texting", "AR", "Phoning", "Swinging", ...
  bool magnetic_disturbance = false;  // "Dist" sequences
  CarryingMode mode = CarryingMode::kUnknown;
  bool running = false;
  bool is_calibration = false;  // calib_mag_* folders (any case)
};
// <user>_<phone>_<Dist|NoDist>_<motion>[_<repetition>]: the mode from the
// motion's words (FrontPocket: front, pocket; pocket, phoning/phone/call,
// swinging/swing, texting/text/AR/hand), kUnknown when they name no mode or
// two; running when a word is "running".
InriaSequenceInfo ParseInriaSequenceName(const std::string& folder_name);

// Streams the four sensor files of one folder merged by time (k-way merge,
// constant memory). Gyroscope and magnetometer values are the raw
// (uncalibrated) columns; Android's bias estimates are ignored. Times are
// seconds -> ns on the phone clock. Missing rotation-vector.txt is allowed.
class InriaReader : public SensorSource {
 public:
  static absl::StatusOr<std::unique_ptr<InriaReader>> Open(const std::string& dir);
  absl::StatusOr<bool> Next(SensorEvent* event) override;

 private:
  enum File { kAccel = 0, kGyro, kMag, kRotation, kNumFiles };
  InriaReader() = default;
  absl::StatusOr<bool> ReadOne(int file, SensorEvent* event);

  std::array<std::unique_ptr<LineReader>, kNumFiles> files_;
  std::array<std::optional<SensorEvent>, kNumFiles> head_;
  bool primed_ = false;
};

// groundtruth.csv rows. Invalid frames (valid = 0 or NaN) have
// has_attitude = false; t is on the phone clock of accelerometer.txt.
absl::StatusOr<std::vector<PoseTruth>> ReadInriaGroundTruth(const std::string& dir);

// Android's hard-iron estimate (magnetometer.txt columns 5-7) averaged over
// the file, uT; for comparison with headway's calibration.
absl::StatusOr<Eigen::Vector3d> ReadInriaAndroidHardIron(const std::string& dir);

// When the recording started: record.properties' "StartTime = <s> <frac>"
// under [Time], Unix seconds. NotFound without the file or the key;
// InvalidArgument (file:line) for a value that is not a time.
absl::StatusOr<double> ReadInriaStartTime(const std::string& dir);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_INRIA_READER_H_
