// headway convert: any supported recording -> *.hwlog (sensor stream merged
// onto the accelerometer clock, plus the ground truth the format carries).
#include <cstdio>
#include <string>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/io/hwlog.h"
#include "core/io/log_source.h"
#include "core/io/proto_convert.h"

ABSL_FLAG(std::string, convert_log, "", "input file or folder (Inria sequence)");
ABSL_FLAG(std::string, convert_format, "",
          "input format: " + absl::StrJoin(headway::io::LogFormats(), ", ") + " (default: detect)");
ABSL_FLAG(std::string, convert_out, "", "output *.hwlog file");
ABSL_FLAG(double, convert_batch, 1.0, "ImuBatch length, seconds");

namespace headway::cli {

int RunConvertCommand(int argc, char** argv) {
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway convert",
           "convert_",
           "Converts a recording to *.hwlog: IMU merged onto the accelerometer clock\n"
           "(gyroscope and magnetometer interpolated), beacon scans, and the log's ground\n"
           "truth (ILC waypoints, Inria motion capture, Oxford steps). From ILC logs the\n"
           "magnetometer is Android's calibrated one, as a phone app streams it.",
           {"log", "out"}},
          argc, argv, 2))
    return *code;
  std::string log = absl::GetFlag(FLAGS_convert_log);
  std::string format = absl::GetFlag(FLAGS_convert_format);
  std::string out_path = absl::GetFlag(FLAGS_convert_out);
  double batch_s = absl::GetFlag(FLAGS_convert_batch);
  auto fail = [](const absl::Status& s) {
    std::fprintf(stderr, "headway convert: %s\n", std::string(s.message()).c_str());
    return kExitFailure;
  };
  absl::StatusOr<std::unique_ptr<SensorSource>> raw = io::OpenLog(&format, log);
  if (!raw.ok()) return fail(raw.status());
  absl::StatusOr<io::HwlogTruth> truth = io::ReadLogTruth(format, log);
  if (!truth.ok()) return fail(truth.status());
  v1::LogHeader header;
  header.set_created_by("headway convert 0.1.0");
  header.set_source(absl::StrCat(format, ":", log));
  absl::StatusOr<std::unique_ptr<io::HwlogWriter>> writer =
      io::HwlogWriter::Create(out_path, header, batch_s);
  if (!writer.ok()) return fail(writer.status());

  ImuMerger merger(*std::move(raw));
  v1::LogRecord rec;
  absl::Status status;
  SensorEvent e;
  while (status.ok()) {
    absl::StatusOr<bool> got = merger.Next(&e);
    if (!got.ok()) return fail(got.status());
    if (!*got) break;
    rec.Clear();
    if (const auto* s = std::get_if<ImuSample>(&e)) {
      status = (*writer)->WriteImu(*s);
      continue;
    }
    if (const auto* scan = std::get_if<BeaconScan>(&e)) {
      io::ToProto(*scan, rec.mutable_beacon_scan());
    } else if (const auto* fix = std::get_if<BeaconFix>(&e)) {
      io::ToProto(*fix, rec.mutable_beacon_fix());
    } else if (const auto* p = std::get_if<PressureSample>(&e)) {
      rec.mutable_pressure()->set_t_ns(p->t_ns);
      rec.mutable_pressure()->set_pressure_hpa(static_cast<float>(p->pressure_hpa));
    } else {
      continue;  // the phone's own rotation vector is not part of the stream
    }
    status = (*writer)->Write(rec);
  }
  for (const PoseTruth& p : truth->poses) {
    if (!status.ok()) break;
    rec.Clear();
    io::ToProto(p, rec.mutable_pose_truth());
    status = (*writer)->Write(rec);
  }
  for (const StepTruth& s : truth->steps) {
    if (!status.ok()) break;
    rec.Clear();
    io::ToProto(s, rec.mutable_step_truth());
    status = (*writer)->Write(rec);
  }
  if (status.ok()) status = (*writer)->Close();
  if (!status.ok()) return fail(status);
  const MergerStats& ms = merger.stats();
  std::printf(
      "wrote %s: %lld IMU samples (gyro missing %lld, mag missing %lld, out-of-order dropped "
      "%lld), %lld other events, %zu truth poses, %zu truth steps\n",
      out_path.c_str(), static_cast<long long>(ms.imu_out), static_cast<long long>(ms.gyro_missing),
      static_cast<long long>(ms.mag_missing), static_cast<long long>(ms.out_of_order_dropped),
      static_cast<long long>(ms.other_out), truth->poses.size(), truth->steps.size());
  return kExitOk;
}

}  // namespace headway::cli
