#include "core/io/oxford_reader.h"

#include <filesystem>

#include <cmath>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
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

absl::StatusOr<std::unique_ptr<OxfordReader>> OxfordReader::Open(const std::string& path,
                                                                 OxfordFormat format) {
  absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  return std::unique_ptr<OxfordReader>(new OxfordReader(*std::move(lines), format));
}

absl::StatusOr<bool> OxfordReader::Next(SensorEvent* event) {
  absl::string_view line;
  while (true) {
    absl::StatusOr<bool> got = lines_->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) return false;
    if (line.empty()) continue;
    OxfordRow row;
    if (format_ == OxfordFormat::kOptimisation) {
      const std::vector<absl::string_view> f = SplitFields(line, ",");
      int64_t accuracy = 0;
      if (f.size() != 5 || !ParseInt64(f[0], &row.t_ns) || row.t_ns < 0 ||
          !ParseInt64(f[1], &accuracy) || !ParseFiniteDouble(f[2], &row.acc[0]) ||
          !ParseFiniteDouble(f[3], &row.acc[1]) || !ParseFiniteDouble(f[4], &row.acc[2])) {
        return lines_->Error("expected 't_ns,accuracy,ax,ay,az'");
      }
    } else if (!ParseOxfordRow(line, &row)) {
      return lines_->Error("expected 't_ns,ax,ay,az,steps_algorithm,steps_truth[,steps_hw]'");
    }
    if (std::abs(row.acc[0]) > 1000 || std::abs(row.acc[1]) > 1000 || std::abs(row.acc[2]) > 1000) {
      return lines_->Error("acceleration beyond 1000 m/s^2: not a phone accelerometer in m/s^2");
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
  // user<N>_<placement>_<ms>: the placement is everything between (it may
  // hold an underscore of its own, "front_pocket").
  if (parts.size() >= 3) {
    out.placement = NormaliseOxfordPlacement(absl::StrJoin(parts.begin() + 1, parts.end() - 1, ""));
  } else if (parts.size() == 2) {
    out.placement = NormaliseOxfordPlacement(parts[1]);
  }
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

std::string NormaliseOxfordPlacement(absl::string_view placement) {
  std::string p;
  for (char c : placement) {  // "Front-Pocket", "front_pocket", "FrontPocket"
    if (absl::ascii_isalnum(static_cast<unsigned char>(c)))
      p += absl::ascii_tolower(static_cast<unsigned char>(c));
  }
  if (p == "inhand" || p == "handheld") return "hand";
  if (p == "swingingarm" || p == "swingarm" || p == "swing") return "swinging";
  return p;
}

absl::StatusOr<std::vector<OxfordWalk>> ReadOxfordStats(const std::string& path) {
  absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  std::vector<OxfordWalk> out;
  absl::string_view line;
  while (true) {
    absl::StatusOr<bool> got = (*lines)->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) break;
    line = absl::StripAsciiWhitespace(line);
    if (line.empty() || line[0] == '#') continue;
    std::vector<absl::string_view> f = SplitFields(line, ",");
    for (absl::string_view& x : f) x = absl::StripAsciiWhitespace(x);
    OxfordWalk w;
    if (f.size() != 7 || f[0].empty() || !ParseFiniteDouble(f[5], &w.duration_s) ||
        !ParseInt64(f[6], &w.steps) || w.steps < 0 || w.steps > 1'000'000) {
      return (*lines)->Error("expected 'dir, user, phone, position, surface, duration(s), steps'");
    }
    if (f[0].find('/') != absl::string_view::npos || f[0] == "..") {
      return (*lines)->Error("dir must be a folder name beside stats.csv");
    }
    w.dir = std::string(f[0]);
    w.user = std::string(f[1]);
    w.phone = std::string(f[2]);
    w.placement = NormaliseOxfordPlacement(f[3]);
    w.surface = std::string(f[4]);
    out.push_back(std::move(w));
  }
  return out;
}

}  // namespace headway::io
