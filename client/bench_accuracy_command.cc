// headway bench-accuracy: runs one accuracy suite and writes its JSON.
#include <algorithm>
#include <cstdio>
#include <fstream>
#include <string>

#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/eval/accuracy.h"

namespace headway::cli {
namespace {

double Num(const google::protobuf::Struct& s, std::initializer_list<const char*> path) {
  const google::protobuf::Struct* cur = &s;
  const google::protobuf::Value* v = nullptr;
  for (const char* key : path) {
    auto it = cur->fields().find(key);
    if (it == cur->fields().end()) return 0;
    v = &it->second;
    if (v->has_struct_value()) cur = &v->struct_value();
  }
  return v ? v->number_value() : 0;
}

// A short human-readable digest on stdout; the JSON has everything.
void PrintDigest(const std::string& suite, const google::protobuf::Struct& r) {
  const auto& summary = r.fields().at("summary").struct_value();
  if (suite == "inria" && summary.fields().count("per_mode")) {
    std::printf("yaw RMSE (deg)      NoDist              Dist               all\n");
    std::printf("%-10s %8s %8s %8s %8s %8s %8s\n", "mode", "android", "headway", "android",
                "headway", "android", "headway");
    for (const auto& [mode, v] : summary.fields().at("per_mode").struct_value().fields()) {
      const auto& m = v.struct_value();
      std::printf(
          "%-10s %8.2f %8.2f %8.2f %8.2f %8.2f %8.2f\n", mode.c_str(),
          Num(m, {"nodist", "android_yaw_rmse_deg"}), Num(m, {"nodist", "attitude_yaw_rmse_deg"}),
          Num(m, {"dist", "android_yaw_rmse_deg"}), Num(m, {"dist", "attitude_yaw_rmse_deg"}),
          Num(m, {"android_yaw_rmse_deg"}), Num(m, {"attitude_yaw_rmse_deg"}));
    }
    std::printf("magnetometer calibration variance reduction: %.2f %%\n",
                Num(summary, {"mag_calibration", "variance_reduction_pct"}));
    std::printf("carrying-mode accuracy (held-out Dist walks): %.4f\n",
                Num(summary, {"mode_accuracy"}));
    return;
  }
  if (suite == "oxford-steps") {
    std::printf("step count accuracy: headway %.4f, Oxford app %.4f\n",
                Num(summary, {"step_count_accuracy"}),
                Num(summary, {"peers", "oxford_app", "step_count_accuracy"}));
    for (const auto& [p, v] : summary.fields().at("per_placement").struct_value().fields()) {
      std::printf("  %-12s %.4f\n", p.c_str(), Num(v.struct_value(), {"step_count_accuracy"}));
    }
    return;
  }
  std::string json = eval::ToJson(summary);
  std::printf("summary: %s\n", json.c_str());
}

}  // namespace

int RunBenchAccuracyCommand(int argc, char** argv) {
  eval::AccuracyOptions o;
  std::string json_path;
  int64_t seeds = o.sim_seeds, first_seed = static_cast<int64_t>(o.first_seed);
  Flags flags("headway bench-accuracy",
              "Runs an accuracy suite on its data and ground truth and writes the metrics as\n"
              "JSON (keys documented in docs/accuracy.md). Suites: " +
                  absl::StrJoin(eval::AccuracySuites(), ", ") +
                  ".\nExample: headway bench-accuracy --suite inria --data-dir "
                  "../shared/data/inria-attitude --json inria.json");
  flags.String("suite", &o.suite, "suite to run");
  flags.String("data-dir", &o.data_dir, "the suite's data folder (not used by 'sim')");
  flags.String("json", &json_path, "write the result JSON here ('-' = stdout)");
  flags.String("plots", &o.plots_dir, "write PNG plots into this folder");
  flags.Int("seeds", &seeds, "suite sim: number of simulated walks");
  flags.Int("first-seed", &first_seed, "suite sim: seed of the first walk");
  flags.Double("duration", &o.sim_duration_s, "suite sim: walk duration, seconds");
  flags.String("mode-model", &o.mode_model_path, "carrying-mode model (default: shipped)");
  flags.String("calibration", &o.calibration,
               "suite inria: none (raw magnetometer), folder (the folder's first calib_mag_*\n"
               "capture, fixed) or auto (that capture if any, then online hard-iron tracking)");
  flags.String("ahrs", &o.ahrs,
               "suites inria, ilc: the AHRS for the heading figures: madgwick or eskf");
  int64_t axis_steps = o.walking_direction.axis_steps;
  flags.Double("walking-band-hz", &o.walking_direction.band_hz,
               "suites inria, ilc: walking direction: the band-pass's centre, Hz");
  flags.Double("walking-band-q", &o.walking_direction.band_q,
               "suites inria, ilc: walking direction: the band-pass's quality factor");
  flags.Int("walking-axis-steps", &axis_steps,
            "suites inria, ilc: walking direction: steps per principal axis");
  flags.Double("walking-average-steps", &o.walking_direction.average_steps,
               "suites inria, ilc: walking direction: averaging time constant, steps");
  std::string filters = absl::StrJoin(o.filters, ",");
  flags.String("filters", &filters, "suites sim, ilc: filters to compare (mpf,opf,kf,pdr)");
  flags.Bool("ablations", &o.ablations,
             "suites sim, ilc: also the MPF with each addition switched off");
  flags.Require("suite");
  flags.Require("json");
  if (std::optional<int> code = flags.ParseOrExitCode(argc, argv, 2)) return *code;
  o.sim_seeds = static_cast<int>(seeds);
  o.walking_direction.axis_steps = static_cast<int>(std::clamp<int64_t>(axis_steps, 0, 100));
  o.filters = absl::StrSplit(filters, ',', absl::SkipEmpty());
  o.first_seed = static_cast<uint64_t>(first_seed);
  std::string error;
  if (!o.IsValid(&error)) {
    std::fprintf(stderr, "headway bench-accuracy: %s\n", error.c_str());
    return kExitUsage;
  }
  absl::StatusOr<google::protobuf::Struct> result = eval::RunAccuracySuite(o);
  if (!result.ok()) {
    std::fprintf(stderr, "headway bench-accuracy: %s\n",
                 std::string(result.status().message()).c_str());
    return kExitFailure;
  }
  const std::string json = eval::ToJson(*result);
  if (json_path == "-") {
    std::fputs(json.c_str(), stdout);
  } else {
    std::ofstream out(json_path);
    out << json;
    out.close();
    if (!out) {
      std::fprintf(stderr, "headway bench-accuracy: %s: cannot write\n", json_path.c_str());
      return kExitFailure;
    }
    PrintDigest(o.suite, *result);
    std::printf("wrote %s\n", json_path.c_str());
  }
  return kExitOk;
}

}  // namespace headway::cli
