#include "core/io/inria_reader.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"

namespace headway::io {

InriaSequenceInfo ParseInriaSequenceName(const std::string& folder_name) {
  InriaSequenceInfo info;
  info.name = folder_name;
  std::vector<std::string> parts = absl::StrSplit(folder_name, '_');
  if (absl::StartsWith(absl::AsciiStrToLower(folder_name), "calib")) {
    info.is_calibration = true;
    if (parts.size() >= 3) info.phone = parts[2];  // calib_mag_<phone>_<day>
    return info;
  }
  // <user>_<phone>_<Dist|NoDist>_<motion>, maybe with a repetition number.
  while (parts.size() > 1 && !parts.back().empty() &&
         std::all_of(parts.back().begin(), parts.back().end(),
                     [](char c) { return absl::ascii_isdigit(static_cast<unsigned char>(c)); })) {
    parts.pop_back();
  }
  size_t k = parts.size();
  for (size_t i = 0; i < parts.size(); ++i) {
    const std::string t = absl::AsciiStrToLower(parts[i]);
    if (t == "dist" || t == "nodist") {
      k = i;
      break;
    }
  }
  if (k < parts.size()) {
    info.magnetic_disturbance = absl::AsciiStrToLower(parts[k]) == "dist";
    if (k >= 1) info.user = parts[0];
    if (k >= 2) info.phone = absl::StrJoin(parts.begin() + 1, parts.begin() + k, "_");
    info.motion = absl::StrJoin(parts.begin() + k + 1, parts.end(), "");
  } else if (!parts.empty()) {
    info.motion = parts.back();
    if (parts.size() >= 3) info.user = parts.front();
  }
  // The motion's words ("FrontPocket": front, pocket), each naming a mode or
  // none; two modes named is no answer ("PhoneInHand").
  std::vector<std::string> words;
  for (size_t i = 0; i < info.motion.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(info.motion[i]);
    const bool upper_starts = absl::ascii_isupper(c) && i > 0 &&
                              absl::ascii_islower(static_cast<unsigned char>(info.motion[i - 1]));
    if (!absl::ascii_isalnum(c)) {
      words.emplace_back();
      continue;
    }
    if (words.empty() || upper_starts) words.emplace_back();
    words.back() += absl::ascii_tolower(c);
  }
  static const std::map<std::string, CarryingMode> kWords = {
      {"pocket", CarryingMode::kPocket},     {"trousers", CarryingMode::kPocket},
      {"phoning", CarryingMode::kCalling},   {"phone", CarryingMode::kCalling},
      {"calling", CarryingMode::kCalling},   {"call", CarryingMode::kCalling},
      {"swinging", CarryingMode::kSwinging}, {"swing", CarryingMode::kSwinging},
      {"texting", CarryingMode::kHandheld},  {"text", CarryingMode::kHandheld},
      {"ar", CarryingMode::kHandheld},       {"hand", CarryingMode::kHandheld},
      {"handheld", CarryingMode::kHandheld}, {"reading", CarryingMode::kHandheld}};
  for (const std::string& w : words) {
    if (w == "running") info.running = true;
    const auto it = kWords.find(w);
    if (it == kWords.end()) continue;
    if (info.mode != CarryingMode::kUnknown && info.mode != it->second) {
      info.mode = CarryingMode::kUnknown;
      break;
    }
    info.mode = it->second;
  }
  return info;
}

absl::StatusOr<std::unique_ptr<InriaReader>> InriaReader::Open(const std::string& dir) {
  namespace fs = std::filesystem;
  if (!fs::is_directory(dir)) return absl::NotFoundError(absl::StrCat(dir, ": not a directory"));
  std::unique_ptr<InriaReader> r(new InriaReader());
  const char* names[kNumFiles] = {"accelerometer.txt", "gyroscope.txt", "magnetometer.txt",
                                  "rotation-vector.txt"};
  for (int i = 0; i < kNumFiles; ++i) {
    const std::string path = (fs::path(dir) / names[i]).string();
    if (i == kRotation && !fs::exists(path)) continue;
    absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);
    if (!lines.ok()) return lines.status();
    r->files_[i] = *std::move(lines);
  }
  return r;
}

absl::StatusOr<bool> InriaReader::ReadOne(int file, SensorEvent* event) {
  LineReader& lines = *files_[file];
  absl::string_view line;
  while (true) {
    absl::StatusOr<bool> got = lines.Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) return false;
    const std::vector<absl::string_view> f = SplitWhitespace(line);
    if (f.empty()) continue;
    const size_t want = file == kAccel ? 4 : 5;
    int64_t t_ns;
    double v[4];
    bool ok = f.size() >= want && ParseSecondsToNs(f[0], &t_ns);
    for (size_t i = 0; ok && i + 1 < want; ++i) ok = ParseFiniteDouble(f[i + 1], &v[i]);
    if (!ok) {
      return lines.Error(absl::StrCat("expected time and ", want - 1, " finite numbers"));
    }
    if (file == kRotation) {
      RotationVectorSample r;
      r.t_ns = t_ns;
      r.device_to_enu = Eigen::Quaterniond(v[3], v[0], v[1], v[2]);
      if (std::abs(r.device_to_enu.norm() - 1.0) > 0.01) return lines.Error("quaternion not unit");
      r.device_to_enu.normalize();
      *event = r;
      return true;
    }
    ImuSample s;
    s.t_ns = t_ns;
    const Eigen::Vector3d vec(v[0], v[1], v[2]);
    if (file == kAccel) {
      s.accel_mps2 = vec;
      s.has_accel = true;
    } else if (file == kGyro) {
      s.gyro_radps = vec;
      s.has_gyro = true;
    } else {
      s.mag_ut = vec;
      s.has_mag = true;
    }
    *event = s;
    return true;
  }
}

absl::StatusOr<bool> InriaReader::Next(SensorEvent* event) {
  if (!primed_) {
    for (int i = 0; i < kNumFiles; ++i) {
      if (!files_[i]) continue;
      SensorEvent e;
      absl::StatusOr<bool> got = ReadOne(i, &e);
      if (!got.ok()) return got.status();
      if (*got) head_[i] = std::move(e);
    }
    primed_ = true;
  }
  int best = -1;
  for (int i = 0; i < kNumFiles; ++i) {
    if (head_[i] && (best < 0 || EventTimeNs(*head_[i]) < EventTimeNs(*head_[best]))) best = i;
  }
  if (best < 0) return false;
  *event = std::move(*head_[best]);
  head_[best].reset();
  SensorEvent e;
  absl::StatusOr<bool> got = ReadOne(best, &e);
  if (!got.ok()) return got.status();
  if (*got) head_[best] = std::move(e);
  return true;
}

absl::StatusOr<std::vector<PoseTruth>> ReadInriaGroundTruth(const std::string& dir) {
  const std::string path = (std::filesystem::path(dir) / "groundtruth.csv").string();
  absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  std::vector<PoseTruth> out;
  absl::string_view line;
  bool header = true;
  while (true) {
    absl::StatusOr<bool> got = (*lines)->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) break;
    if (header) {
      if (!absl::StartsWith(line, "t,x_m,y_m,z_m,qw,qx,qy,qz")) {
        return (*lines)->Error("expected header 't,x_m,y_m,z_m,qw,qx,qy,qz,yaw_deg,valid'");
      }
      header = false;
      continue;
    }
    const std::vector<absl::string_view> f = SplitFields(line, ",");
    PoseTruth p;
    int64_t valid = 0;
    if (f.size() < 10 || !ParseSecondsToNs(f[0], &p.t_ns) || !ParseInt64(f[9], &valid)) {
      return (*lines)->Error("expected 10 columns t,x,y,z,qw,qx,qy,qz,yaw,valid");
    }
    double v[7];
    bool finite = true;
    for (int i = 0; i < 7; ++i) finite = finite && ParseFiniteDouble(f[i + 1], &v[i]);
    if (valid == 1 && !finite) return (*lines)->Error("valid frame with non-numeric values");
    if (valid == 1) {
      p.position_m = Eigen::Vector3d(v[0], v[1], v[2]);
      p.device_to_map = Eigen::Quaterniond(v[3], v[4], v[5], v[6]).normalized();
      p.has_attitude = true;
    }
    out.push_back(p);
  }
  return out;
}

absl::StatusOr<Eigen::Vector3d> ReadInriaAndroidHardIron(const std::string& dir) {
  const std::string path = (std::filesystem::path(dir) / "magnetometer.txt").string();
  absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  int64_t n = 0;
  absl::string_view line;
  while (true) {
    absl::StatusOr<bool> got = (*lines)->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) break;
    const std::vector<absl::string_view> f = SplitWhitespace(line);
    if (f.empty()) continue;
    double h[3];
    if (f.size() < 7 || !ParseFiniteDouble(f[4], &h[0]) || !ParseFiniteDouble(f[5], &h[1]) ||
        !ParseFiniteDouble(f[6], &h[2])) {
      return (*lines)->Error("expected t mx my mz hx hy hz");
    }
    sum += Eigen::Vector3d(h[0], h[1], h[2]);
    ++n;
  }
  if (n == 0) return absl::InvalidArgumentError(absl::StrCat(path, ": no samples"));
  return Eigen::Vector3d(sum / static_cast<double>(n));
}

absl::StatusOr<double> ReadInriaStartTime(const std::string& dir) {
  const std::string path = (std::filesystem::path(dir) / "record.properties").string();
  absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);  // NotFound if absent
  if (!lines.ok()) return lines.status();
  bool in_time = false;
  absl::string_view line;
  while (true) {
    absl::StatusOr<bool> got = (*lines)->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) break;
    line = absl::StripAsciiWhitespace(line);
    if (absl::StartsWith(line, "[")) {
      in_time = line == "[Time]";
      continue;
    }
    const size_t eq = line.find('=');
    if (!in_time || eq == absl::string_view::npos ||
        absl::StripAsciiWhitespace(line.substr(0, eq)) != "StartTime")
      continue;
    const std::vector<absl::string_view> f = SplitWhitespace(line.substr(eq + 1));
    double s = 0, frac = 0;
    // Seconds, then a fraction of a second (1e9 = 1 s would not be one).
    if (f.empty() || f.size() > 2 || !ParseFiniteDouble(f[0], &s) || s < 0 || s > 1e11 ||
        (f.size() == 2 && (!ParseFiniteDouble(f[1], &frac) || frac < 0 || frac >= 1)))
      return (*lines)->Error("expected StartTime = <unix seconds> [<fraction of a second>]");
    return s + frac;
  }
  return absl::NotFoundError(absl::StrCat(path, ": no StartTime under [Time]"));
}

}  // namespace headway::io
