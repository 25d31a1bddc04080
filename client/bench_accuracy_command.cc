// headway bench-accuracy: runs one accuracy suite and writes its JSON.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <string>

#include "absl/flags/flag.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/eval/accuracy.h"

ABSL_FLAG(std::string, bench_accuracy_suite, headway::eval::AccuracyOptions().suite,
          "suite to run");
ABSL_FLAG(std::string, bench_accuracy_data_dir, headway::eval::AccuracyOptions().data_dir,
          "the suite's data folder (not used by 'sim')");
ABSL_FLAG(std::string, bench_accuracy_json, "", "write the result JSON here ('-' = stdout)");
ABSL_FLAG(std::string, bench_accuracy_plots, headway::eval::AccuracyOptions().plots_dir,
          "write PNG plots into this folder");
ABSL_FLAG(std::string, bench_accuracy_traces, headway::eval::AccuracyOptions().traces_dir,
          "suite inria: write per-walk CSV traces into this folder: <walk>_attitude.csv (yaw\n"
          "and tilt errors at every motion-capture frame, ours and Android's) and\n"
          "<walk>_magnetometer.csv (the online calibration and the AHRS's rejection, 1 Hz)");
ABSL_FLAG(int64_t, bench_accuracy_seeds, headway::eval::AccuracyOptions().sim_seeds,
          "suite sim: number of simulated walks");
ABSL_FLAG(int64_t, bench_accuracy_first_seed,
          static_cast<int64_t>(headway::eval::AccuracyOptions().first_seed),
          "suite sim: seed of the first walk");
ABSL_FLAG(int64_t, bench_accuracy_filter_seeds, headway::eval::AccuracyOptions().filter_seeds,
          "suites sim, ilc, ipin: runs of the MPF and OPF per sequence, with filter seeds 1..N\n"
          "(one run's figure moves by metres with the particles' random draws alone; the figures\n"
          "pool the runs)");
ABSL_FLAG(double, bench_accuracy_duration, headway::eval::AccuracyOptions().sim_duration_s,
          "suite sim: walk duration, seconds");
ABSL_FLAG(std::string, bench_accuracy_mode_changes,
          headway::eval::AccuracyOptions().sim_mode_changes,
          "suite sim: carrying-mode changes on straight stretches near the quarters ('straight',\n"
          "the paper's setting) or at the quarters wherever the walker is ('anywhere': turns too)");
ABSL_FLAG(std::string, bench_accuracy_mode_model, headway::eval::AccuracyOptions().mode_model_path,
          "carrying-mode model (default: shipped)");
ABSL_FLAG(std::string, bench_accuracy_calibration, headway::eval::AccuracyOptions().calibration,
          "suite inria: none (raw magnetometer), folder (the folder's first calib_mag_*\n"
          "capture, fixed) or auto (that capture if any, then online hard-iron tracking)");
ABSL_FLAG(double, bench_accuracy_stride_max_hz, headway::eval::AccuracyOptions().stride_max_hz,
          "in swinging and pocket modes a detection below this cadence counts as a stride\n"
          "(two steps): positioning (suites sim, ilc, ipin) and the inria step-length figure, Hz");
ABSL_FLAG(std::string, bench_accuracy_ahrs, headway::eval::AccuracyOptions().ahrs,
          "suites inria, ilc: the AHRS for the heading figures: madgwick or eskf");
ABSL_FLAG(std::string, bench_accuracy_north, headway::eval::AccuracyOptions().ilc_north,
          "suite ilc, positioning: the map's magnetic north from the floor's other survey\n"
          "traces (survey: their waypoint legs against our AHRS; with fewer than 10 legs the\n"
          "declination) or the site's declination (site)");
ABSL_FLAG(double, bench_accuracy_declination_deg,
          headway::eval::AccuracyOptions().ilc_declination_deg,
          "suite ilc: the site's magnetic declination, deg east (default: site1's, Hangzhou):\n"
          "the heading figures' north, and positioning's with --north site");
ABSL_FLAG(bool, bench_accuracy_mag_gyro_pairs, headway::eval::AccuracyOptions().mag_gyro_pairs,
          "suites inria, ilc, ipin: the online magnetometer calibration uses the gyro's rotation\n"
          "between readings (false: the radial fit alone) for the heading figures");
ABSL_FLAG(bool, bench_accuracy_mag_soft_iron, headway::eval::AccuracyOptions().mag_soft_iron,
          "suites inria, ilc, ipin: the online magnetometer calibration also fits the soft\n"
          "iron where the motion observes it, for the heading figures");
ABSL_FLAG(double, bench_accuracy_walking_band_hz,
          headway::eval::AccuracyOptions().walking_direction.band_hz,
          "suites inria, ilc: walking direction: the band-pass's centre, Hz");
ABSL_FLAG(double, bench_accuracy_walking_band_q,
          headway::eval::AccuracyOptions().walking_direction.band_q,
          "suites inria, ilc: walking direction: the band-pass's quality factor");
ABSL_FLAG(int64_t, bench_accuracy_walking_axis_steps,
          headway::eval::AccuracyOptions().walking_direction.axis_steps,
          "suites inria, ilc: walking direction: steps per principal axis");
ABSL_FLAG(double, bench_accuracy_walking_average_steps,
          headway::eval::AccuracyOptions().walking_direction.average_steps,
          "suites inria, ilc: walking direction: averaging time constant, steps");
ABSL_FLAG(
    std::string, bench_accuracy_radio, "",
    "suites ilc, ipin: 'leave-one-out' adds mpf_radio, the MPF with Wi-Fi fingerprint fixes from "
    "the other traces of each floor (ipin: of the other trials)");
ABSL_FLAG(std::string, bench_accuracy_radio_kinds, headway::eval::AccuracyOptions().radio_kinds,
          "suite ilc with --radio: the scans that make the radio map and the fixes: wifi, ble\n"
          "or wifi,ble (BLE readings in windows of --ble-window-s)");
ABSL_FLAG(double, bench_accuracy_ble_window_s, headway::eval::AccuracyOptions().ble_window_s,
          "suite ilc: BLE readings are gathered into one scan per this many seconds");
ABSL_FLAG(std::string, bench_accuracy_radio_estimator, headway::radio::RadioMapSettings().estimator,
          "suites ilc, ipin: the radio fix estimator, knn or pathloss");
ABSL_FLAG(int64_t, bench_accuracy_radio_k, headway::radio::RadioMapSettings().k,
          "suites ilc, ipin, --radio: survey scans averaged per fix");
ABSL_FLAG(double, bench_accuracy_radio_missing_dbm, headway::radio::RadioMapSettings().missing_dbm,
          "suites ilc, ipin, --radio: RSSI of an access point heard on one side only, dBm");
ABSL_FLAG(double, bench_accuracy_radio_max_age_s, headway::radio::RadioMapSettings().max_age_s,
          "suites ilc, ipin, --radio: entries last seen this long before their scan are stale, s");
ABSL_FLAG(std::string, bench_accuracy_filters,
          absl::StrJoin(headway::eval::AccuracyOptions().filters, ","),
          "suites sim, ilc, ipin: filters to compare (mpf,opf,kf,pdr)");
ABSL_FLAG(bool, bench_accuracy_ablations, headway::eval::AccuracyOptions().ablations,
          "suites sim, ilc, ipin: also the MPF with each addition switched off");

namespace headway::cli {
namespace {

// NaN (printed "nan") for a figure the suite has not got.
double Num(const google::protobuf::Struct& s, std::initializer_list<const char*> path) {
  const google::protobuf::Struct* cur = &s;
  const google::protobuf::Value* v = nullptr;
  for (const char* key : path) {
    auto it = cur->fields().find(key);
    if (it == cur->fields().end()) return std::nan("");
    v = &it->second;
    if (v->has_struct_value()) cur = &v->struct_value();
  }
  return v && v->has_number_value() ? v->number_value() : std::nan("");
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
    std::printf("carrying-mode accuracy (walks the model was not trained on): %.4f\n",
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
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway bench-accuracy",
           "bench_accuracy_",
           "Runs an accuracy suite on its data and ground truth and writes the metrics as\n"
           "JSON (keys documented in docs/accuracy.md). Suites: " +
               absl::StrJoin(eval::AccuracySuites(), ", ") +
               ".\nExample: headway bench-accuracy --suite inria --data-dir "
               "../shared/data/inria-attitude --json inria.json",
           {"suite", "json"}},
          argc, argv, 2))
    return *code;
  o.suite = absl::GetFlag(FLAGS_bench_accuracy_suite);
  o.data_dir = absl::GetFlag(FLAGS_bench_accuracy_data_dir);
  std::string json_path = absl::GetFlag(FLAGS_bench_accuracy_json);
  o.plots_dir = absl::GetFlag(FLAGS_bench_accuracy_plots);
  o.traces_dir = absl::GetFlag(FLAGS_bench_accuracy_traces);
  int64_t seeds = absl::GetFlag(FLAGS_bench_accuracy_seeds);
  int64_t first_seed = absl::GetFlag(FLAGS_bench_accuracy_first_seed);
  o.sim_duration_s = absl::GetFlag(FLAGS_bench_accuracy_duration);
  o.sim_mode_changes = absl::GetFlag(FLAGS_bench_accuracy_mode_changes);
  o.mode_model_path = absl::GetFlag(FLAGS_bench_accuracy_mode_model);
  o.calibration = absl::GetFlag(FLAGS_bench_accuracy_calibration);
  o.ahrs = absl::GetFlag(FLAGS_bench_accuracy_ahrs);
  o.ilc_north = absl::GetFlag(FLAGS_bench_accuracy_north);
  o.ilc_declination_deg = absl::GetFlag(FLAGS_bench_accuracy_declination_deg);
  o.stride_max_hz = absl::GetFlag(FLAGS_bench_accuracy_stride_max_hz);
  o.mag_gyro_pairs = absl::GetFlag(FLAGS_bench_accuracy_mag_gyro_pairs);
  o.mag_soft_iron = absl::GetFlag(FLAGS_bench_accuracy_mag_soft_iron);
  o.walking_direction.band_hz = absl::GetFlag(FLAGS_bench_accuracy_walking_band_hz);
  o.walking_direction.band_q = absl::GetFlag(FLAGS_bench_accuracy_walking_band_q);
  const int64_t axis_steps = absl::GetFlag(FLAGS_bench_accuracy_walking_axis_steps);
  o.walking_direction.average_steps = absl::GetFlag(FLAGS_bench_accuracy_walking_average_steps);
  const std::string filters = absl::GetFlag(FLAGS_bench_accuracy_filters);
  o.radio = absl::GetFlag(FLAGS_bench_accuracy_radio);
  o.radio_settings.k =
      static_cast<int>(std::clamp<int64_t>(absl::GetFlag(FLAGS_bench_accuracy_radio_k), 0, 1000));
  o.radio_settings.missing_dbm = absl::GetFlag(FLAGS_bench_accuracy_radio_missing_dbm);
  o.radio_settings.max_age_s = absl::GetFlag(FLAGS_bench_accuracy_radio_max_age_s);
  o.radio_settings.estimator = absl::GetFlag(FLAGS_bench_accuracy_radio_estimator);
  o.radio_kinds = absl::GetFlag(FLAGS_bench_accuracy_radio_kinds);
  o.ble_window_s = absl::GetFlag(FLAGS_bench_accuracy_ble_window_s);
  o.ablations = absl::GetFlag(FLAGS_bench_accuracy_ablations);
  o.sim_seeds = static_cast<int>(seeds);
  o.filter_seeds = static_cast<int>(
      std::clamp<int64_t>(absl::GetFlag(FLAGS_bench_accuracy_filter_seeds), -1, 1000));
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
