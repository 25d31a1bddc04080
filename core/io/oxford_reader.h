// Reader for Oxford step-counter CSV traces: "timestamp_ns_since_boot, acc_x,
// acc_y, acc_z, steps_algorithm, steps_ground_truth, steps_hardware" (no
// header; step columns are cumulative counts).
#ifndef HEADWAY_CORE_IO_OXFORD_READER_H_
#define HEADWAY_CORE_IO_OXFORD_READER_H_

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "core/io/line_reader.h"
#include "core/sensor_stream.h"

namespace headway::io {

// Streams accelerometer-only ImuSamples. All-zero rows (seen as the first
// row) are skipped and counted; non-increasing timestamps pass through and
// are dropped, counted, by ImuMerger.
class OxfordReader : public SensorSource {
 public:
  static absl::StatusOr<std::unique_ptr<OxfordReader>> Open(const std::string& path);
  absl::StatusOr<bool> Next(SensorEvent* event) override;
  int64_t zero_rows_skipped() const { return zero_rows_; }

 private:
  explicit OxfordReader(std::unique_ptr<LineReader> lines) : lines_(std::move(lines)) {}
  std::unique_ptr<LineReader> lines_;
  int64_t zero_rows_ = 0;
};

struct OxfordSteps {
  std::vector<StepTruth> truth;  // one entry per ground-truth step
  int64_t algorithm_total = 0;   // final steps_algorithm count (peer baseline)
  int64_t truth_total = 0;
  std::string placement;  // from the file name: "hand", "backpocket", ...
};

absl::StatusOr<OxfordSteps> ReadOxfordSteps(const std::string& path);

// Parses one data row; exposed for tests. False when malformed.
struct OxfordRow {
  int64_t t_ns;
  double acc[3];
  int64_t steps_algorithm, steps_truth;
};
bool ParseOxfordRow(absl::string_view line, OxfordRow* row);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_OXFORD_READER_H_
