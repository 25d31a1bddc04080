#include "core/io/oxford_reader.h"

#include <filesystem>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace headway::io {

bool ParseOxfordRow(absl::string_view line, OxfordRow* row) {
  const std::vector<absl::string_view> f = SplitFields(line, ",");
  if (f.size() < 6) return false;
  return ParseInt64(f[0], &row->t_ns) && row->t_ns >= 0 && ParseFiniteDouble(f[1], &row->acc[0]) &&
         ParseFiniteDouble(f[2], &row->acc[1]) && ParseFiniteDouble(f[3], &row->acc[2]) &&
         ParseInt64(f[4], &row->steps_algorithm) && ParseInt64(f[5], &row->steps_truth) &&
         row->steps_algorithm >= 0 && row->steps_truth >= 0;
}

absl::StatusOr<std::unique_ptr<OxfordReader>> OxfordReader::Open(const std::string& path) {
  absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  return std::unique_ptr<OxfordReader>(new OxfordReader(*std::move(lines)));
}

absl::StatusOr<bool> OxfordReader::Next(SensorEvent* event) {
  absl::string_view line;
  while (true) {
    absl::StatusOr<bool> got = lines_->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) return false;
    if (line.empty()) continue;
    OxfordRow row;
    if (!ParseOxfordRow(line, &row)) {
      return lines_->Error("expected 't_ns,ax,ay,az,steps_algorithm,steps_truth[,steps_hw]'");
    }
    if (row.t_ns == 0 && row.acc[0] == 0 && row.acc[1] == 0 && row.acc[2] == 0) {
      ++zero_rows_;
      continue;
    }
    ImuSample s;
    s.t_ns = row.t_ns;
    s.accel_mps2 = Eigen::Vector3d(row.acc[0], row.acc[1], row.acc[2]);
    s.has_accel = true;
    *event = s;
    return true;
  }
}

absl::StatusOr<OxfordSteps> ReadOxfordSteps(const std::string& path) {
  absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  OxfordSteps out;
  const std::string stem = std::filesystem::path(path).stem().string();
  const std::vector<std::string> parts = absl::StrSplit(stem, '_');
  if (parts.size() >= 2) out.placement = parts[1];
  int64_t last_truth = 0;
  absl::string_view line;
  while (true) {
    absl::StatusOr<bool> got = (*lines)->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) break;
    if (line.empty()) continue;
    OxfordRow row;
    if (!ParseOxfordRow(line, &row)) return (*lines)->Error("malformed row");
    if (row.steps_truth < last_truth) return (*lines)->Error("steps_ground_truth decreased");
    // At 100 Hz a person takes at most a step per row; allow slack for gaps.
    if (row.steps_truth - last_truth > 100) {
      return (*lines)->Error(absl::StrCat("steps_ground_truth jumps by ",
                                          row.steps_truth - last_truth, " in one row"));
    }
    for (int64_t k = last_truth; k < row.steps_truth; ++k) out.truth.push_back({row.t_ns, 0, 0});
    last_truth = row.steps_truth;
    out.algorithm_total = std::max(out.algorithm_total, row.steps_algorithm);
  }
  out.truth_total = last_truth;
  return out;
}

}  // namespace headway::io
