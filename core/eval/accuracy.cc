#include "core/eval/accuracy.h"

#include <cmath>
#include <filesystem>
#include <map>

#include "core/eval/suite_util.h"
#include "google/protobuf/util/json_util.h"

namespace headway::eval {

namespace fs = std::filesystem;
using google::protobuf::Struct;

const std::vector<std::string>& AccuracySuites() {
  static const auto* suites =
      new std::vector<std::string>{"sim", "ilc", "ipin", "inria", "oxford-steps"};
  return *suites;
}

bool AccuracyOptions::IsValid(std::string* error) const {
  const auto& s = AccuracySuites();
  if (std::find(s.begin(), s.end(), suite) == s.end()) {
    *error = absl::StrCat("unknown suite '", suite, "' (one of: ", absl::StrJoin(s, ", "), ")");
    return false;
  }
  if (!traces_dir.empty() && suite != "inria") {
    *error = absl::StrCat("--traces: only the inria suite writes traces, not '", suite, "'");
    return false;
  }
  if (radio_kinds != "wifi" && radio_kinds != "ble" && radio_kinds != "wifi,ble") {
    *error = absl::StrCat("--radio-kinds: want wifi, ble or wifi,ble, got '", radio_kinds, "'");
    return false;
  }
  if (!(ble_window_s > 0 && ble_window_s <= 60)) {
    *error = "--ble-window-s: must be in (0, 60] s";
    return false;
  }
  if (suite != "sim" && data_dir.empty()) {
    *error = absl::StrCat("suite '", suite, "' needs --data-dir");
    return false;
  }
  if (suite != "sim" && !fs::is_directory(data_dir)) {
    *error = absl::StrCat("--data-dir ", data_dir, ": not a directory");
    return false;
  }
  if (calibration != "auto" && calibration != "folder" && calibration != "none") {
    *error = absl::StrCat("calibration must be auto, folder or none, got '", calibration, "'");
    return false;
  }
  if (!radio.empty() && radio != "leave-one-out") {
    *error = absl::StrCat("radio must be leave-one-out or empty, got '", radio, "'");
    return false;
  }
  if (std::string e; !radio_settings.IsValid(&e)) {
    *error = "radio: " + e;
    return false;
  }
  if (ilc_north != "survey" && ilc_north != "site") {
    *error = absl::StrCat("north must be survey or site, got '", ilc_north, "'");
    return false;
  }
  if (!(std::abs(ilc_declination_deg) <= 180)) {
    *error = "ilc declination must be in [-180, 180] deg";
    return false;
  }
  if (ahrs != "madgwick" && ahrs != "eskf") {
    *error = absl::StrCat("ahrs must be madgwick or eskf, got '", ahrs, "'");
    return false;
  }
  if (std::string sc; !step_counter.IsValid(&sc)) {
    *error = absl::StrCat("step counter: ", sc);
    return false;
  }
  if (!(stride_max_hz >= 0 && stride_max_hz <= 10)) {
    *error = "stride_max_hz must be in [0, 10] Hz";
    return false;
  }
  if (std::string wd; !walking_direction.IsValid(&wd)) {
    *error = absl::StrCat("walking direction: ", wd);
    return false;
  }
  if (filter_seeds < 1 || filter_seeds > 100) {
    *error = "filter_seeds must be in [1, 100]";
    return false;
  }
  if (sim_seeds < 1 || sim_seeds > 1000) {
    *error = "sim_seeds must be in [1, 1000]";
    return false;
  }
  if (sim_mode_changes != "straight" && sim_mode_changes != "anywhere") {
    *error = "sim_mode_changes (--mode-changes) must be 'straight' or 'anywhere', not '" +
             sim_mode_changes + "'";
    return false;
  }
  if (!(sim_duration_s > 0 && sim_duration_s <= 24 * 3600.0)) {
    *error = "sim_duration_s must be in (0, 86400]";
    return false;
  }
  return true;
}

absl::StatusOr<Struct> RunAccuracySuite(const AccuracyOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) return absl::InvalidArgumentError(error);
  if (absl::Status s = suite::MakeOutputDirs(options); !s.ok()) return s;
  // The registry: one entry point per suite, each in its own file.
  static const auto* runs =
      new std::map<std::string, absl::StatusOr<Struct> (*)(const AccuracyOptions&)>{
          {"inria", suite::RunInria},
          {"ilc", suite::RunIlc},
          {"oxford-steps", suite::RunOxford},
          {"ipin", suite::RunIpin},
          {"sim", suite::RunSim}};
  absl::StatusOr<Struct> r = runs->at(options.suite)(options);
  if (!r.ok()) return r.status();
  suite::Set(&*r, "suite", options.suite);
  suite::Set(&*r, "data_dir", options.data_dir);
  suite::Set(&*r, "schema_version", 1.0);
  return r;
}

std::string ToJson(const Struct& result) {
  std::string out;
  google::protobuf::util::JsonPrintOptions opts;
  opts.add_whitespace = true;
  opts.always_print_primitive_fields = true;
  (void)google::protobuf::util::MessageToJsonString(result, &out, opts);
  return out;
}

}  // namespace headway::eval
