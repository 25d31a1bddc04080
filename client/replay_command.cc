// headway replay: streams a recorded log to headwayd as a phone would and
// writes the positions that come back.
#include <unistd.h>

#include <cstdio>
#include <fstream>
#include <sstream>

#include "absl/flags/flag.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "client/replay.h"
#include "core/eval/locate.h"
#include "core/eval/metrics.h"
#include "core/eval/plot.h"
#include "core/geometry.h"
#include "core/io/log_source.h"
#include "core/map/floor_map.h"
#include "core/sim/office.h"

ABSL_FLAG(std::string, replay_server, "127.0.0.1:50051", "headwayd address");
ABSL_FLAG(std::string, replay_log, "", "recording (file or Inria folder)");
ABSL_FLAG(std::string, replay_format, "",
          "log format: " + absl::StrJoin(headway::io::LogFormats(), ", ") + " (default: detect)");
ABSL_FLAG(std::string, replay_map, "office", "map id on the server");
ABSL_FLAG(std::string, replay_out, "", "track CSV to write");
ABSL_FLAG(std::string, replay_token, "", "bearer token (see headwayd --tokens)");
ABSL_FLAG(std::string, replay_session, "", "session id (default: one per run)");
ABSL_FLAG(std::string, replay_speed, "max",
          "max (as fast as possible), or a factor of real time: 1, 10, ...");
ABSL_FLAG(double, replay_batch_s, 1.0, "IMU batch length, seconds");
ABSL_FLAG(double, replay_x, NAN, "initial x, map metres (with --y)");
ABSL_FLAG(double, replay_y, NAN, "initial y, map metres (with --x)");
ABSL_FLAG(double, replay_sigma, 1.0, "initial position spread, m");
ABSL_FLAG(bool, replay_insecure, false,
          "plaintext (no TLS): for a headwayd --insecure on loopback");
ABSL_FLAG(std::string, replay_tls_ca, "", "PEM root certificates to trust (default: the system's)");
ABSL_FLAG(std::string, replay_calib_log, "",
          "two-axis magnetometer rotation capture: its calibration is sent at open");
ABSL_FLAG(std::string, replay_plot, "",
          "write a PNG of the track over the floor plan (map 'office' only)");
ABSL_FLAG(bool, replay_step_updates, false,
          "ask for each step's update as its own message instead of inside the batch's ack");
ABSL_FLAG(int64_t, replay_print_every, 0, "print every Nth position as it arrives (0: none)");

namespace headway::cli {

int RunReplayCommand(int argc, char** argv) {
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway replay",
           "replay_",
           "Streams a log to headwayd (headway.v1.Positioning/Track) in IMU batches with its\n"
           "beacon scans and fixes in time order, writes the positions that come back (one\n"
           "row per step, as 'headway locate'), resumes after a dropped connection, and\n"
           "prints the errors when the log has ground truth.",
           {"log", "out"}},
          argc, argv, 2))
    return *code;
  std::string server = absl::GetFlag(FLAGS_replay_server);
  std::string log = absl::GetFlag(FLAGS_replay_log);
  std::string format = absl::GetFlag(FLAGS_replay_format);
  std::string map_id = absl::GetFlag(FLAGS_replay_map);
  std::string out = absl::GetFlag(FLAGS_replay_out);
  std::string token = absl::GetFlag(FLAGS_replay_token);
  std::string session = absl::GetFlag(FLAGS_replay_session);
  std::string speed = absl::GetFlag(FLAGS_replay_speed);
  double batch_s = absl::GetFlag(FLAGS_replay_batch_s);
  double x = absl::GetFlag(FLAGS_replay_x);
  double y = absl::GetFlag(FLAGS_replay_y);
  double sigma = absl::GetFlag(FLAGS_replay_sigma);
  bool insecure = absl::GetFlag(FLAGS_replay_insecure);
  std::string tls_ca = absl::GetFlag(FLAGS_replay_tls_ca);
  std::string calib_log = absl::GetFlag(FLAGS_replay_calib_log);
  std::string plot = absl::GetFlag(FLAGS_replay_plot);
  int64_t print_every = absl::GetFlag(FLAGS_replay_print_every);
  auto fail = [](const absl::Status& s, int code) {
    std::fprintf(stderr, "headway replay: %s\n", std::string(s.message()).c_str());
    return code;
  };
  client::ReplayOptions o;
  o.map_id = map_id;
  o.token = token;
  o.batch_s = batch_s;
  o.updates_in_ack = !absl::GetFlag(FLAGS_replay_step_updates);
  o.session_id = session.empty() ? absl::StrCat("replay-", getpid(), "-", time(nullptr)) : session;
  if (speed != "max" && (!absl::SimpleAtod(speed, &o.speed) || !(o.speed > 0)))
    return fail(absl::InvalidArgumentError("--speed must be 'max' or a number > 0"), kExitUsage);
  if (!(batch_s > 0 && batch_s <= 60))
    return fail(absl::InvalidArgumentError("--batch-s must be in (0, 60]"), kExitUsage);
  if (!std::isnan(x) || !std::isnan(y)) {
    if (std::isnan(x) || std::isnan(y))
      return fail(absl::InvalidArgumentError("--x and --y go together"), kExitUsage);
    o.initial_pose = filter::PoseInput{Eigen::Vector2d(x, y), sigma};
  }
  if (!calib_log.empty()) {
    absl::StatusOr<calib::MagCalibration> c = CalibrationFromLog(calib_log);
    if (!c.ok()) return fail(c.status(), kExitFailure);
    o.mag_calibration = *c;
  }
  if (!plot.empty() && map_id != "office")
    return fail(absl::InvalidArgumentError("--plot draws over the built-in office map only"),
                kExitUsage);
  absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> creds =
      client::ClientCredentials(insecure, tls_ca);
  if (!creds.ok()) return fail(creds.status(), kExitFailure);
  absl::StatusOr<std::unique_ptr<SensorSource>> src = io::OpenLog(&format, log);
  if (!src.ok()) return fail(src.status(), kExitFailure);
  absl::StatusOr<std::vector<SensorEvent>> events = ReadAll(**src);
  if (!events.ok()) return fail(events.status(), kExitFailure);
  const bool tty = isatty(fileno(stderr));
  int64_t shown = 0;
  o.on_update = [&](const PositionEstimate& e) {
    if (print_every > 0 && e.step % print_every == 0) {
      std::printf(
          "step %5lld  t %7.1f s  x %6.1f m  y %6.1f m  heading %6.1f deg  r67 %4.1f m  %s\n",
          static_cast<long long>(e.step), NsToS(e.t_ns), e.x_m, e.y_m, e.heading_rad * kDegPerRad,
          e.radius67_m, std::string(CarryingModeName(e.mode)).c_str());
      std::fflush(stdout);
    }
    if (tty && print_every == 0 && ++shown % 20 == 0)
      std::fprintf(stderr, "\rstep %lld: x %.1f m, y %.1f m   ", static_cast<long long>(e.step),
                   e.x_m, e.y_m);
  };
  absl::StatusOr<client::ReplayResult> r =
      client::Replay([&] { return grpc::CreateChannel(server, *creds); }, *events, o);
  if (tty) std::fprintf(stderr, "\n");
  if (!r.ok()) return fail(r.status(), kExitFailure);
  if (absl::Status s = eval::WriteTrackCsv(out, r->track); !s.ok()) return fail(s, kExitFailure);
  std::printf(
      "%s: %zu updates from %lld batches (%d reconnects, %lld batches resent that the server "
      "had lost) -> %s\n",
      o.session_id.c_str(), r->track.size(), static_cast<long long>(r->batches), r->reconnects,
      static_cast<long long>(r->resent_batches), out.c_str());
  if (!plot.empty()) {
    absl::StatusOr<io::HwlogTruth> truth = io::ReadLogTruth(format, log);
    const map::FloorMap office = sim::OfficeFloorMap();
    eval::FloorCanvas canvas(cv::Mat(), office.width_m(), office.height_m(), 12.0);
    for (const map::Segment& w : office.walls) canvas.DrawSegment(w.a, w.b, {0, 0, 0}, 2);
    if (truth.ok()) {
      eval::PlotSeries t{"truth", eval::PlotColor(0), {}, false};
      for (size_t i = 0; i < truth->poses.size(); i += 50)
        t.points.emplace_back(truth->poses[i].position_m.x(), truth->poses[i].position_m.y());
      canvas.DrawSeries(t);
    }
    eval::PlotSeries est{"headwayd", eval::PlotColor(1), {}, false};
    for (const PositionEstimate& p : r->track) est.points.emplace_back(p.x_m, p.y_m);
    canvas.DrawSeries(est);
    if (absl::Status s = canvas.Write(plot, "headway replay: " + o.session_id); !s.ok())
      return fail(s, kExitFailure);
  }
  PrintTruthErrors(format, log, r->track);
  return kExitOk;
}

}  // namespace headway::cli
