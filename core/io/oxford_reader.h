// Readers for the Oxford step counter's two published layouts:
// - validation traces (oxford-steps/): one CSV per walk, "timestamp_ns_since_boot,
//   acc_x, acc_y, acc_z, steps_algorithm, steps_ground_truth, steps_hardware"
//   (no header; step columns are cumulative counts);
// - the tuning set (oxford-steps-optimisation/): one folder per walk with
//   accelerometer.csv ("timestamp_ns, accuracy, acc_x, acc_y, acc_z") and
//   the true step total per walk in stats.csv.
#ifndef HEADWAY_CORE_IO_OXFORD_READER_H_
#define HEADWAY_CORE_IO_OXFORD_READER_H_

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "core/io/line_reader.h"
#include "core/io/sensor_stream.h"

namespace headway::io {

// Streams accelerometer-only ImuSamples. All-zero rows (seen as the first
// row) are skipped and counted; non-increasing timestamps pass through and
// are dropped, counted, by ImuMerger.
enum class OxfordFormat {
  kValidation,    // t_ns, ax, ay, az, steps_algorithm, steps_truth[, steps_hw]
  kOptimisation,  // t_ns, accuracy, ax, ay, az (accelerometer.csv)
};

class OxfordReader : public SensorSource {
 public:
  static absl::StatusOr<std::unique_ptr<OxfordReader>> Open(
      const std::string& path, OxfordFormat format = OxfordFormat::kValidation);
  absl::StatusOr<bool> Next(SensorEvent* event) override;
  int64_t zero_rows_skipped() const { return zero_rows_; }

 private:
  OxfordReader(std::unique_ptr<LineReader> lines, OxfordFormat format)
      : lines_(std::move(lines)), format_(format) {}
  std::unique_ptr<LineReader> lines_;
  OxfordFormat format_;
  int64_t zero_rows_ = 0;
};

struct OxfordSteps {
  std::vector<StepTruth> truth;  // one entry per ground-truth step
  int64_t algorithm_total = 0;   // final steps_algorithm count (peer baseline)
  int64_t truth_total = 0;
  std::string placement;  // from the file name: "hand", "backpocket", ...
};

absl::StatusOr<OxfordSteps> ReadOxfordSteps(const std::string& path);

// One row of the tuning set's stats.csv ("dir, user, phone, position,
// surface, duration(s), steps"; '#' starts the header).
struct OxfordWalk {
  std::string dir, user, phone, placement, surface;
  double duration_s = 0;
  int64_t steps = 0;
};
absl::StatusOr<std::vector<OxfordWalk>> ReadOxfordStats(const std::string& path);

// One spelling per placement across both layouts (lower case; "InHand" ->
// "hand", "SwingingArm" -> "swinging", "ArmBand" -> "armband").
std::string NormaliseOxfordPlacement(absl::string_view placement);

// Parses one data row; exposed for tests. False when malformed.
struct OxfordRow {
  int64_t t_ns;
  double acc[3];
  int64_t steps_algorithm, steps_truth;
};
bool ParseOxfordRow(absl::string_view line, OxfordRow* row);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_OXFORD_READER_H_
