#include "core/io/log_source.h"

#include <filesystem>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "core/io/ilc_reader.h"
#include "core/io/inria_reader.h"
#include "core/io/ipin_reader.h"
#include "core/io/json.h"
#include "core/io/oxford_reader.h"

namespace headway::io {
namespace fs = std::filesystem;

const std::vector<std::string>& LogFormats() {
  static const auto* f = new std::vector<std::string>{"ilc", "ipin", "inria", "oxford", "hwlog"};
  return *f;
}

absl::StatusOr<std::string> DetectLogFormat(const std::string& path) {
  if (fs::is_directory(path)) {
    if (fs::exists(fs::path(path) / "accelerometer.txt")) return std::string("inria");
    return absl::InvalidArgumentError(absl::StrCat(path, ": a folder but not an Inria sequence"));
  }
  if (!fs::exists(path)) return absl::NotFoundError(absl::StrCat(path, ": no such file"));
  const std::string ext = fs::path(path).extension().string();
  if (ext == ".hwlog") return std::string("hwlog");
  if (ext == ".csv") return std::string("oxford");
  // Sniff the first 4 KiB.
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (f == nullptr) return absl::PermissionDeniedError(absl::StrCat(path, ": cannot open"));
  char buf[4096];
  const size_t n = std::fread(buf, 1, sizeof buf, f);
  std::fclose(f);
  const absl::string_view head(buf, n);
  if (absl::StartsWith(head, absl::string_view(kHwlogMagic, sizeof kHwlogMagic)))
    return std::string("hwlog");
  if (absl::StrContains(head, "\tTYPE_")) return std::string("ilc");
  if (absl::StrContains(head, "ACCE;") || absl::StrContains(head, "\nGYRO;") ||
      absl::StrContains(head, "% LogFile")) {
    return std::string("ipin");
  }
  return absl::InvalidArgumentError(
      absl::StrCat(path, ": cannot tell the log format; pass --format (one of ",
                   absl::StrJoin(LogFormats(), ", "), ")"));
}

absl::StatusOr<std::unique_ptr<SensorSource>> OpenLog(std::string* format_inout,
                                                      const std::string& path,
                                                      const LogOptions& options) {
  if (format_inout->empty()) {
    absl::StatusOr<std::string> detected = DetectLogFormat(path);
    if (!detected.ok()) return detected.status();
    *format_inout = *detected;
  }
  const std::string& format = *format_inout;
  auto up = [](auto r) -> absl::StatusOr<std::unique_ptr<SensorSource>> {
    if (!r.ok()) return r.status();
    return std::unique_ptr<SensorSource>(std::move(*r));
  };
  if (format == "ilc") {
    IlcReaderOptions ilc;
    ilc.uncalibrated_mag = options.raw_magnetometer;
    ilc.other_mag_stream = !options.raw_magnetometer;
    return up(IlcReader::Open(path, ilc));
  }
  if (format == "ipin") return up(IpinReader::Open(path));
  if (format == "inria") return up(InriaReader::Open(path));
  if (format == "oxford") return up(OxfordReader::Open(path));
  if (format == "hwlog") return up(HwlogSource::Open(path));
  return absl::InvalidArgumentError(absl::StrCat("unknown log format '", format, "' (one of ",
                                                 absl::StrJoin(LogFormats(), ", "), ")"));
}

absl::StatusOr<HwlogTruth> ReadLogTruth(const std::string& format, const std::string& path) {
  HwlogTruth truth;
  if (format == "hwlog") return ReadHwlogTruth(path);
  if (format == "ilc") {
    absl::StatusOr<std::vector<IlcWaypoint>> w = ReadIlcWaypoints(path);
    if (!w.ok()) return w.status();
    for (const IlcWaypoint& p : *w) {
      PoseTruth t;
      t.t_ns = p.t_ns;
      t.position_m = Eigen::Vector3d(p.x_m, p.y_m, 0);
      t.mode = CarryingMode::kHandheld;  // surveyors hold the phone flat in front
      truth.poses.push_back(t);
    }
  } else if (format == "inria") {
    absl::StatusOr<std::vector<PoseTruth>> p = ReadInriaGroundTruth(path);
    if (!p.ok()) return p.status();
    const CarryingMode mode = ParseInriaSequenceName(fs::path(path).filename().string()).mode;
    for (PoseTruth& t : *p) {
      if (!t.has_attitude) continue;  // invalid frames carry no truth
      t.mode = mode;
      truth.poses.push_back(t);
    }
  } else if (format == "oxford") {
    absl::StatusOr<OxfordSteps> s = ReadOxfordSteps(path);
    if (!s.ok()) return s.status();
    truth.steps = std::move(s->truth);
  }
  return truth;
}

}  // namespace headway::io
