// The accuracy harness behind `headway bench-accuracy`: loads a suite's data
// and ground truth, computes its metrics and returns them as JSON with the
// stable keys documented in docs/accuracy.md.
#ifndef HEADWAY_CORE_EVAL_ACCURACY_H_
#define HEADWAY_CORE_EVAL_ACCURACY_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "google/protobuf/struct.pb.h"

namespace headway::eval {

struct AccuracyOptions {
  std::string suite;      // sim | ilc | ipin | inria | oxford-steps
  std::string data_dir;   // the suite's data folder (unused by sim)
  std::string plots_dir;  // PNGs are written here when not empty
  // Suite sim: walks of sim_duration_s for seeds first_seed ...
  uint64_t first_seed = 1;
  int sim_seeds = 10;
  double sim_duration_s = 900.0;
  // Carrying-mode model; empty = the shipped one.
  std::string mode_model_path;
  // Positioning (suites sim, ilc): the filters compared, and whether to run
  // the MPF ablations too.
  std::vector<std::string> filters = {"mpf", "opf", "kf", "pdr"};
  bool ablations = false;
  // Suite inria: what the AHRS starts from. none: raw magnetometer; folder:
  // the folder's first calibration capture (any name), fixed; auto: that
  // capture if there is one, then the online hard-iron fit.
  std::string calibration = "auto";

  bool IsValid(std::string* error) const;
};

const std::vector<std::string>& AccuracySuites();

// Runs one suite. The result's top level has "suite", "sequences" (one object
// per sequence) and "summary".
absl::StatusOr<google::protobuf::Struct> RunAccuracySuite(const AccuracyOptions& options);

// Pretty JSON text of a result.
std::string ToJson(const google::protobuf::Struct& result);

}  // namespace headway::eval

#endif  // HEADWAY_CORE_EVAL_ACCURACY_H_
