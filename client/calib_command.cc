// headway calib mag: magnetometer calibration from a recording of the phone
// rotated about two perpendicular axes (paper II.A).
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/calib/mag_calibration.h"
#include "core/io/log_source.h"

ABSL_FLAG(std::string, calib_log, "", "recording (file or Inria folder)");
ABSL_FLAG(std::string, calib_format, "",
          "log format: " + absl::StrJoin(headway::io::LogFormats(), ", ") + " (default: detect)");
ABSL_FLAG(std::string, calib_json, "", "write the parameters and quality as JSON here");
ABSL_FLAG(std::string, calib_model, "auto", "ellipsoid model: auto, full, diagonal, sphere");
ABSL_FLAG(double, calib_field, 0, "local field magnitude to normalise to, uT (0: from the data)");

namespace headway::cli {

int RunCalibCommand(int argc, char** argv) {
  if (argc < 3 || std::strcmp(argv[2], "mag") != 0) {
    const bool help = argc >= 3 && !std::strcmp(argv[2], "--help");
    std::fprintf(help ? stdout : stderr,
                 "usage: headway calib mag --log FILE [--format F] [--json OUT]\n");
    return help ? kExitOk : kExitUsage;
  }
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway calib mag",
           "calib_",
           "Fits the magnetometer's soft-iron matrix A^-1 and hard-iron offset b by ellipsoid\n"
           "fitting of the raw readings of a log in which the phone was rotated about two\n"
           "perpendicular device axes (2-4 s suffice), and reports the fit's quality.",
           {"log"}},
          argc, argv, 3))
    return *code;
  std::string log = absl::GetFlag(FLAGS_calib_log);
  std::string format = absl::GetFlag(FLAGS_calib_format);
  std::string json_path = absl::GetFlag(FLAGS_calib_json);
  std::string model = absl::GetFlag(FLAGS_calib_model);
  double field = absl::GetFlag(FLAGS_calib_field);
  auto fail = [](const absl::Status& s, int code) {
    std::fprintf(stderr, "headway calib mag: %s\n", std::string(s.message()).c_str());
    return code;
  };
  calib::MagCalibrationOptions o;
  o.reference_field_ut = field;
  if (model == "full") {
    o.model = calib::EllipsoidModel::kFull;
  } else if (model == "diagonal") {
    o.model = calib::EllipsoidModel::kDiagonal;
  } else if (model == "sphere") {
    o.model = calib::EllipsoidModel::kSphere;
  } else if (model != "auto") {
    return fail(absl::InvalidArgumentError("--model must be auto, full, diagonal or sphere"),
                kExitUsage);
  }
  io::LogOptions log_options;
  log_options.raw_magnetometer = true;  // the fit is of the raw readings
  absl::StatusOr<std::unique_ptr<SensorSource>> src = io::OpenLog(&format, log, log_options);
  if (!src.ok()) return fail(src.status(), kExitFailure);
  // A calibration capture is seconds long: read it once, fit the raw
  // readings, and merge the same events for the static-heading figure.
  absl::StatusOr<std::vector<SensorEvent>> events = ReadAll(**src);
  if (!events.ok()) return fail(events.status(), kExitFailure);
  std::vector<Eigen::Vector3d> raw;
  for (const SensorEvent& ev : *events) {
    if (const auto* s = std::get_if<ImuSample>(&ev); s && s->has_mag) raw.push_back(s->mag_ut);
  }
  std::vector<ImuSample> merged;
  ImuMerger merger(std::make_unique<VectorSource>(*std::move(events)));
  SensorEvent e;
  while (true) {
    absl::StatusOr<bool> got = merger.Next(&e);
    if (!got.ok()) return fail(got.status(), kExitFailure);
    if (!*got) break;
    if (const auto* s = std::get_if<ImuSample>(&e); s && s->has_mag) merged.push_back(*s);
  }
  absl::StatusOr<calib::MagCalibrationReport> rep = calib::CalibrateMagnetometer(raw, o);
  if (!rep.ok()) return fail(rep.status(), kExitFailure);
  std::printf("%s\n", rep->summary.c_str());
  const calib::StaticHeadingSpread still =
      calib::MeasureStaticHeadingSpread(merged, rep->calibration);
  if (still.windows > 0) {
    std::printf("heading std while still (%d windows of 1 s): raw %.2f deg, calibrated %.2f deg\n",
                still.windows, still.raw_std_deg, still.calibrated_std_deg);
  } else {
    std::printf("heading std while still: no still 1 s window in this log\n");
  }
  const Eigen::Matrix3d& a = rep->calibration.soft_iron_inv;
  const Eigen::Vector3d& b = rep->calibration.hard_iron_ut;
  std::printf("soft iron A^-1:\n");
  for (int r = 0; r < 3; ++r) std::printf("  %9.5f %9.5f %9.5f\n", a(r, 0), a(r, 1), a(r, 2));
  if (!json_path.empty()) {
    std::ofstream out(json_path);
    out << absl::StrFormat(
        "{\"soft_iron_inv\": [[%.8g, %.8g, %.8g], [%.8g, %.8g, %.8g], [%.8g, %.8g, %.8g]],\n"
        " \"hard_iron_ut\": [%.6g, %.6g, %.6g], \"field_ut\": %.6g,\n"
        " \"samples\": %d, \"outliers_rejected\": %d, \"residual_rms_ut\": %.6g,\n"
        " \"raw_magnitude_std_ut\": %.6g, \"calibrated_magnitude_std_ut\": %.6g,\n"
        " \"variance_reduction_pct\": %.6g, \"static_windows\": %d,\n"
        " \"static_heading_std_raw_deg\": %.6g, \"static_heading_std_calibrated_deg\": %.6g}\n",
        a(0, 0), a(0, 1), a(0, 2), a(1, 0), a(1, 1), a(1, 2), a(2, 0), a(2, 1), a(2, 2), b.x(),
        b.y(), b.z(), rep->calibration.field_ut, rep->samples_used, rep->outliers_rejected,
        rep->residual_rms_ut, rep->raw_magnitude_std_ut, rep->calibrated_magnitude_std_ut,
        rep->variance_reduction_pct, still.windows, still.raw_std_deg, still.calibrated_std_deg);
    if (!out) return fail(absl::PermissionDeniedError(json_path + ": cannot write"), kExitFailure);
  }
  return kExitOk;
}

}  // namespace headway::cli
