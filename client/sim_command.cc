// headway sim: writes a simulated walk as *.hwlog with ground truth.
#include <chrono>
#include <cstdio>
#include <fstream>
#include <string>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/io/hwlog.h"
#include "core/io/proto_convert.h"
#include "core/sim/simulator.h"

ABSL_FLAG(std::string, sim_out, "", "output *.hwlog file");
ABSL_FLAG(int64_t, sim_seed, 1, "random seed");
ABSL_FLAG(double, sim_duration, headway::sim::SimOptions().duration_s, "walk duration, seconds");
ABSL_FLAG(double, sim_imu_rate, headway::sim::SimOptions().imu_rate_hz,
          "accelerometer/gyroscope rate, Hz");
ABSL_FLAG(double, sim_mag_rate, headway::sim::SimOptions().mag_rate_hz, "magnetometer rate, Hz");
ABSL_FLAG(std::string, sim_modes, "",
          "carrying modes: 'handheld,calling,swinging,pocket' in equal parts, or "
          "'0:handheld,120:pocket' with start seconds (default: all four)");
ABSL_FLAG(bool, sim_random_route, headway::sim::SimOptions().random_route,
          "random walk over the corridor graph instead of laps");
ABSL_FLAG(double, sim_beacons_until, headway::sim::SimOptions().beacons_until_s,
          "stop beacon scans after this many seconds (<0: never)");
ABSL_FLAG(double, sim_disturbance, headway::sim::SimOptions().disturbance_max_ut,
          "max indoor magnetic disturbance, uT");
ABSL_FLAG(double, sim_batch, 1.0, "ImuBatch length in the log, seconds");
ABSL_FLAG(std::string, sim_truth_csv, "", "also write the pose truth as CSV here");
ABSL_FLAG(std::string, sim_steps_csv, "",
          "also write the step truth (t_ns,length_m,frequency_hz) here");
ABSL_FLAG(std::string, sim_calib_out, "",
          "also write this phone's two-axis magnetometer calibration capture (*.hwlog), "
          "for 'headway calib mag' and 'headway locate --calib-log'");

namespace headway::cli {
namespace {

// "handheld,calling,swinging,pocket" (equal parts) or
// "0:handheld,150:calling,..." (start seconds).
absl::Status ParseModes(const std::string& text, double duration_s,
                        std::vector<sim::ModeSegment>* out) {
  const std::vector<std::string> parts = absl::StrSplit(text, ',', absl::SkipEmpty());
  for (size_t i = 0; i < parts.size(); ++i) {
    std::string name = parts[i];
    double start = duration_s * i / parts.size();
    if (const size_t colon = name.find(':'); colon != std::string::npos) {
      if (!absl::SimpleAtod(name.substr(0, colon), &start)) {
        return absl::InvalidArgumentError(
            absl::StrCat("--modes: bad start time in '", parts[i], "'"));
      }
      name = name.substr(colon + 1);
    }
    CarryingMode m;
    if (!ParseCarryingMode(name, &m) || m == CarryingMode::kUnknown) {
      return absl::InvalidArgumentError(
          absl::StrCat("--modes: unknown mode '", name, "' (handheld, calling, swinging, pocket)"));
    }
    out->push_back({start, m});
  }
  return absl::OkStatus();
}

}  // namespace

int RunSimCommand(int argc, char** argv) {
  sim::SimOptions o;
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway sim",
           "sim_",
           "Simulates a pedestrian walking the built-in office with a phone (four carrying\n"
           "modes, magnetic disturbances, BLE beacons) and writes the sensor stream plus\n"
           "ground truth as *.hwlog. Deterministic for a given --seed.",
           {"out"}},
          argc, argv, 2))
    return *code;
  std::string out_path = absl::GetFlag(FLAGS_sim_out);
  int64_t seed = absl::GetFlag(FLAGS_sim_seed);
  o.duration_s = absl::GetFlag(FLAGS_sim_duration);
  o.imu_rate_hz = absl::GetFlag(FLAGS_sim_imu_rate);
  o.mag_rate_hz = absl::GetFlag(FLAGS_sim_mag_rate);
  std::string modes = absl::GetFlag(FLAGS_sim_modes);
  o.random_route = absl::GetFlag(FLAGS_sim_random_route);
  o.beacons_until_s = absl::GetFlag(FLAGS_sim_beacons_until);
  o.disturbance_max_ut = absl::GetFlag(FLAGS_sim_disturbance);
  double batch_s = absl::GetFlag(FLAGS_sim_batch);
  std::string truth_csv = absl::GetFlag(FLAGS_sim_truth_csv);
  std::string steps_csv = absl::GetFlag(FLAGS_sim_steps_csv);
  const std::string calib_out = absl::GetFlag(FLAGS_sim_calib_out);
  o.seed = static_cast<uint64_t>(seed);
  if (absl::Status s = ParseModes(modes, o.duration_s, &o.modes); !s.ok()) {
    std::fprintf(stderr, "headway sim: %s\n", std::string(s.message()).c_str());
    return kExitUsage;
  }
  std::string error;
  if (!o.IsValid(&error) || !(batch_s > 0 && batch_s <= 60)) {
    std::fprintf(stderr, "headway sim: %s\n",
                 error.empty() ? "--batch must be in (0, 60]" : error.c_str());
    return kExitUsage;
  }

  const auto t0 = std::chrono::steady_clock::now();
  v1::LogHeader header;
  header.set_created_by("headway sim 0.1.0");
  header.set_device_model("simulated phone");
  header.set_source(absl::StrCat("sim seed=", o.seed, " duration_s=", o.duration_s));
  header.set_map_id("office");
  absl::StatusOr<std::unique_ptr<io::HwlogWriter>> writer =
      io::HwlogWriter::Create(out_path, header);
  if (!writer.ok()) {
    std::fprintf(stderr, "headway sim: %s\n", std::string(writer.status().message()).c_str());
    return kExitFailure;
  }
  std::ofstream csv;
  if (!truth_csv.empty()) {
    csv.open(truth_csv);
    if (!csv) {
      std::fprintf(stderr, "headway sim: %s: cannot create\n", truth_csv.c_str());
      return kExitFailure;
    }
    csv << "t_ns,x_m,y_m,z_m,qw,qx,qy,qz,walking_heading_deg,mode\n";
  }
  std::ofstream steps_out;
  if (!steps_csv.empty()) {
    steps_out.open(steps_csv);
    if (!steps_out) {
      std::fprintf(stderr, "headway sim: %s: cannot create\n", steps_csv.c_str());
      return kExitFailure;
    }
    steps_out << "t_ns,length_m,frequency_hz\n";
  }

  sim::Simulator simulator(o);
  v1::LogRecord rec;
  int64_t imu = 0, steps = 0, scans = 0;
  double walked = 0;
  absl::Status status;
  sim::SimEvent e;
  while (status.ok() && simulator.Next(&e)) {
    rec.Clear();
    if (const auto* s = std::get_if<ImuSample>(&e)) {
      status = (*writer)->WriteImu(*s);
      ++imu;
      continue;
    }
    if (const auto* p = std::get_if<PoseTruth>(&e)) {
      io::ToProto(*p, rec.mutable_pose_truth());
      if (csv.is_open()) {
        csv << absl::StrFormat("%d,%.4f,%.4f,%.4f,%.6f,%.6f,%.6f,%.6f,%.3f,%s\n", p->t_ns,
                               p->position_m.x(), p->position_m.y(), p->position_m.z(),
                               p->device_to_map.w(), p->device_to_map.x(), p->device_to_map.y(),
                               p->device_to_map.z(),
                               p->walking_heading_rad * 180 / 3.14159265358979,
                               std::string(CarryingModeName(p->mode)));
      }
    } else if (const auto* st = std::get_if<StepTruth>(&e)) {
      io::ToProto(*st, rec.mutable_step_truth());
      ++steps;
      walked += st->length_m;
      if (steps_out.is_open()) {
        steps_out << absl::StrFormat("%d,%.4f,%.4f\n", st->t_ns, st->length_m, st->frequency_hz);
      }
    } else if (const auto* scan = std::get_if<BeaconScan>(&e)) {
      io::ToProto(*scan, rec.mutable_beacon_scan());
      ++scans;
    } else if (const auto* fix = std::get_if<BeaconFix>(&e)) {
      io::ToProto(*fix, rec.mutable_beacon_fix());
    }
    if (status.ok()) status = (*writer)->Write(rec);
  }
  if (status.ok()) status = (*writer)->Close();
  if (status.ok() && !calib_out.empty()) {
    // The same phone (its iron), rotated about two axes before the walk.
    const sim::MagCapture cap =
        sim::SimulateMagCapture(sim::CaptureOptionsFor(o, simulator.walker()));
    v1::LogHeader h = header;
    h.set_source(absl::StrCat("sim seed=", o.seed, " two-axis magnetometer capture"));
    absl::StatusOr<std::unique_ptr<io::HwlogWriter>> cw = io::HwlogWriter::Create(calib_out, h);
    status = cw.status();
    for (size_t i = 0; status.ok() && i < cap.samples.size(); ++i)
      status = (*cw)->WriteImu(cap.samples[i]);
    if (status.ok()) status = (*cw)->Close();
  }
  if (!status.ok()) {
    std::fprintf(stderr, "headway sim: %s\n", std::string(status.message()).c_str());
    return kExitFailure;
  }
  const double elapsed =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf(
      "wrote %s: %.0f s walk, %lld steps, %.1f m, %lld IMU/mag samples, %lld scans (%.2f s)\n",
      out_path.c_str(), o.duration_s, static_cast<long long>(steps), walked,
      static_cast<long long>(imu), static_cast<long long>(scans), elapsed);
  return kExitOk;
}

}  // namespace headway::cli
