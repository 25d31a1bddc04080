// headway locate: positions a recorded walk offline with one of the filters
// and writes the track as CSV (the same pipeline the server runs).
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/calib/mag_calibration.h"
#include "core/eval/locate.h"
#include "core/eval/metrics.h"
#include "core/io/log_source.h"
#include "core/map/floor_map.h"
#include "core/pedestrian/carrying_mode_classifier.h"
#include "core/pipeline/pipeline.h"
#include "core/sim/office.h"

ABSL_FLAG(std::string, locate_map, "",
          "map descriptor (YAML), or 'office' for the built-in office");
ABSL_FLAG(std::string, locate_log, "", "recording (file or Inria folder)");
ABSL_FLAG(std::string, locate_format, "",
          "log format: " + absl::StrJoin(headway::io::LogFormats(), ", ") + " (default: detect)");
ABSL_FLAG(std::string, locate_filter, "mpf", "mpf, opf, kf or pdr");
ABSL_FLAG(std::string, locate_out, "", "track CSV to write");
ABSL_FLAG(double, locate_x, NAN, "initial x, map metres (with --y)");
ABSL_FLAG(double, locate_y, NAN, "initial y, map metres (with --x)");
ABSL_FLAG(double, locate_sigma, 1.0, "initial position spread, m (1-sigma)");
ABSL_FLAG(std::string, locate_calib_log, "",
          "two-axis magnetometer rotation capture to calibrate with (default: none, the log's\n"
          "magnetometer stream as it is, tracked by the online calibration)");
ABSL_FLAG(std::string, locate_modes_model, "",
          "carrying-mode model (default: the shipped one; 'none': no mode recognition)");
ABSL_FLAG(int64_t, locate_seed, 1, "random seed of the particle filters");
ABSL_FLAG(int64_t, locate_particles, 500, "particles of the MPF / OPF");
ABSL_FLAG(bool, locate_no_scans, false, "ignore raw beacon scans");
ABSL_FLAG(bool, locate_no_fixes, false, "ignore beacon fixes the log carries");
ABSL_FLAG(double, locate_beacons_until, -1,
          "ignore beacon data after this many seconds of log (< 0: use all)");

namespace headway::cli {
namespace {

int Fail(const absl::Status& s, int code) {
  std::fprintf(stderr, "headway locate: %s\n", std::string(s.message()).c_str());
  return code;
}

}  // namespace

void PrintTruthErrors(const std::string& format, const std::string& log,
                      const std::vector<PositionEstimate>& track) {
  absl::StatusOr<io::HwlogTruth> truth = io::ReadLogTruth(format, log);
  if (!truth.ok() || truth->poses.empty() || track.empty()) return;
  std::vector<eval::TrackPoint> points;
  for (const PositionEstimate& p : track) points.push_back({p.t_ns, p.x_m, p.y_m, p.heading_rad});
  std::vector<double> errors;
  for (const PoseTruth& t : truth->poses) {
    // Within the track only: InterpolateTrack never extrapolates.
    if (std::optional<Eigen::Vector2d> p = eval::InterpolateTrack(points, t.t_ns))
      errors.push_back((*p - t.position_m.head<2>()).norm());
  }
  const eval::ErrorStats s = eval::ComputeErrorStats(errors);
  std::printf("error at %lld truth points: p50 %.2f m, p67 %.2f m, p95 %.2f m, max %.2f m\n",
              static_cast<long long>(s.n), s.p50, s.p67, s.p95, s.max);
}

absl::StatusOr<calib::MagCalibration> CalibrationFromLog(const std::string& path) {
  std::string format;
  absl::StatusOr<std::unique_ptr<SensorSource>> src = io::OpenLog(&format, path);
  if (!src.ok()) return src.status();
  absl::StatusOr<std::vector<SensorEvent>> events = ReadAll(**src);
  if (!events.ok()) return events.status();
  std::vector<Eigen::Vector3d> raw;
  for (const SensorEvent& e : *events) {
    if (const auto* s = std::get_if<ImuSample>(&e); s && s->has_mag) raw.push_back(s->mag_ut);
  }
  absl::StatusOr<calib::MagCalibrationReport> rep = calib::CalibrateMagnetometer(raw);
  if (!rep.ok()) return rep.status();
  return rep->calibration;
}

int RunLocateCommand(int argc, char** argv) {
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway locate",
           "locate_",
           "Runs the per-user positioning pipeline (AHRS, steps, carrying modes, heading,\n"
           "filter) over a recorded log and writes one row per step:\n"
           "t_s, x_m, y_m, floor, heading_deg, radius67_m, mode, n_particles.\n"
           "The filter starts at --x/--y if given, else at the first beacon fix (from the\n"
           "log's fixes or from raw scans of beacons the map lists), else at the map's\n"
           "initial-pose hint. When the log carries ground truth, prints the errors.",
           {"map", "log", "out"}},
          argc, argv, 2))
    return *code;
  std::string map_path = absl::GetFlag(FLAGS_locate_map);
  std::string log = absl::GetFlag(FLAGS_locate_log);
  std::string format = absl::GetFlag(FLAGS_locate_format);
  std::string filter_name = absl::GetFlag(FLAGS_locate_filter);
  std::string out = absl::GetFlag(FLAGS_locate_out);
  double x = absl::GetFlag(FLAGS_locate_x);
  double y = absl::GetFlag(FLAGS_locate_y);
  double sigma = absl::GetFlag(FLAGS_locate_sigma);
  std::string calib_log = absl::GetFlag(FLAGS_locate_calib_log);
  std::string modes_path = absl::GetFlag(FLAGS_locate_modes_model);
  int64_t seed = absl::GetFlag(FLAGS_locate_seed);
  int64_t particles = absl::GetFlag(FLAGS_locate_particles);
  bool no_scans = absl::GetFlag(FLAGS_locate_no_scans);
  bool no_fixes = absl::GetFlag(FLAGS_locate_no_fixes);
  double beacons_until = absl::GetFlag(FLAGS_locate_beacons_until);

  FilterKind kind;
  if (!ParseFilterKind(filter_name, &kind))
    return Fail(absl::InvalidArgumentError("--filter must be mpf, opf, kf or pdr"), kExitUsage);
  if (std::isnan(x) != std::isnan(y))
    return Fail(absl::InvalidArgumentError("--x and --y go together"), kExitUsage);
  absl::StatusOr<map::FloorMap> floor_map =
      map_path == "office" ? absl::StatusOr<map::FloorMap>(sim::OfficeFloorMap())
                           : map::LoadFloorMap(map_path);
  if (!floor_map.ok()) return Fail(floor_map.status(), kExitFailure);
  const filter::MapContext context(*floor_map);

  std::optional<CarryingModeClassifier> classifier;
  if (modes_path != "none") {
    absl::StatusOr<CarryingModeClassifier> c =
        CarryingModeClassifier::Load(modes_path.empty() ? DefaultModeModelPath() : modes_path);
    if (!c.ok()) return Fail(c.status(), kExitFailure);
    classifier = *std::move(c);
  }
  UserState user;
  if (!calib_log.empty()) {
    absl::StatusOr<calib::MagCalibration> c = CalibrationFromLog(calib_log);
    if (!c.ok()) return Fail(c.status(), kExitFailure);
    user.mag_calibration = *c;
  }
  PipelineOptions options = PipelineOptions::ForFilter(kind);
  options.seed = static_cast<uint64_t>(seed);
  options.mpf.max_particles = static_cast<int>(particles);
  options.opf.particles = static_cast<int>(particles);
  std::string err;
  if (!options.IsValid(&err)) return Fail(absl::InvalidArgumentError(err), kExitUsage);

  absl::StatusOr<std::unique_ptr<SensorSource>> src = io::OpenLog(&format, log);
  if (!src.ok()) return Fail(src.status(), kExitFailure);
  ImuMerger merged(*std::move(src));
  Pipeline pipeline(&context, classifier ? &*classifier : nullptr, options, user);
  if (!std::isnan(x)) {
    if (absl::Status s = pipeline.SetPose({Eigen::Vector2d(x, y), sigma}); !s.ok())
      return Fail(s, kExitUsage);
  }
  eval::FeedOptions feed;
  feed.use_scans = !no_scans;
  feed.use_fixes = !no_fixes;
  std::vector<PositionEstimate> track;
  SensorEvent e;
  int64_t first_ns = INT64_MIN;
  while (true) {
    absl::StatusOr<bool> got = merged.Next(&e);
    if (!got.ok()) return Fail(got.status(), kExitFailure);
    if (!*got) break;
    const int64_t t = EventTimeNs(e);
    if (first_ns == INT64_MIN) {
      first_ns = t;
      if (beacons_until >= 0) feed.beacons_until_ns = t + SToNs(beacons_until);
    }
    if (!pipeline.initialised() && std::holds_alternative<ImuSample>(e) &&
        !floor_map->initial_poses.empty() && t - first_ns > SToNs(5.0)) {
      // No pose and no fix in the first seconds: the map's hint.
      const map::InitialPoseHint& h = floor_map->initial_poses.front();
      if (absl::Status s = pipeline.SetPose({h.xy_m, h.radius_m}); !s.ok())
        return Fail(s, kExitFailure);
    }
    if (absl::Status s = eval::FeedEvent(e, feed, &pipeline, &track); !s.ok())
      return Fail(absl::Status(s.code(), absl::StrCat(log, ": t=", t, " ns: ", s.message())),
                  kExitFailure);
  }
  if (absl::Status s = eval::WriteTrackCsv(out, track); !s.ok()) return Fail(s, kExitFailure);
  const PipelineStats& st = pipeline.stats();
  std::printf(
      "%s: %zu estimates from %lld steps (%lld before initialisation), %lld beacon fixes, "
      "%lld mode changes, %lld recoveries -> %s\n",
      filter_name.c_str(), track.size(), static_cast<long long>(st.steps),
      static_cast<long long>(st.steps_before_init),
      static_cast<long long>(st.beacon_fixes + st.scan_fixes),
      static_cast<long long>(st.mode_changes), static_cast<long long>(st.filter.recoveries),
      out.c_str());
  if (!pipeline.initialised()) {
    std::fprintf(stderr,
                 "headway locate: never initialised: give --x/--y, or a log with beacons the "
                 "map lists\n");
    return kExitFailure;
  }
  PrintTruthErrors(format, log, track);
  return kExitOk;
}

}  // namespace headway::cli
