// The accuracy harness behind `headway bench-accuracy`: loads a suite's data
// and ground truth, computes its metrics and returns them as JSON with the
// stable keys documented in docs/accuracy.md.
#ifndef HEADWAY_CORE_EVAL_ACCURACY_H_
#define HEADWAY_CORE_EVAL_ACCURACY_H_

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/calib/online_mag_calibration.h"
#include "core/pedestrian/step_counter.h"
#include "core/pedestrian/step_detector.h"
#include "core/pedestrian/step_length.h"
#include "core/pedestrian/walking_direction.h"
#include "core/pipeline/pipeline.h"
#include "core/radio/radio_map.h"
#include "google/protobuf/struct.pb.h"

namespace headway::eval {

struct AccuracyOptions {
  std::string suite;      // sim | ilc | ipin | inria | oxford-steps
  std::string data_dir;   // the suite's data folder (unused by sim)
  std::string plots_dir;  // PNGs are written here when not empty
  // Suite inria: per-walk CSV traces (the attitude's errors at every
  // motion-capture frame, the magnetometer calibration once a second) are
  // written here when not empty; diagnostics for the start-up transients.
  std::string traces_dir;
  // Suite sim: walks of sim_duration_s for seeds first_seed ...
  uint64_t first_seed = 1;
  int sim_seeds = 10;
  // Suites sim, ilc, ipin: the MPF and OPF run every sequence this many
  // times, with filter seeds 1..filter_seeds (the particles' random draws).
  // One run's figure moves by metres with the seed alone; the figures pool
  // the runs.
  int filter_seeds = 5;
  double sim_duration_s = 900.0;
  // Suite sim: the carrying-mode changes on straight stretches near the
  // quarters ("straight", the paper's setting) or at the quarters wherever
  // the walker is ("anywhere": turns at changes too).
  std::string sim_mode_changes = "straight";
  // Carrying-mode model; empty = the shipped one.
  std::string mode_model_path;
  // Positioning (suites sim, ilc, ipin): the filters compared, and whether to run
  // the MPF ablations too.
  std::vector<std::string> filters = {"mpf", "opf", "kf", "pdr"};
  bool ablations = false;
  // Suite inria: what the AHRS starts from. none: raw magnetometer; folder:
  // the folder's first calibration capture (any name), fixed; auto: that
  // capture if there is one, then the online hard-iron fit.
  std::string calibration = "auto";
  // Suites inria, ilc: the AHRS design, madgwick or eskf (heading figures;
  // positioning uses the pipeline's).
  std::string ahrs = "madgwick";
  // Suite ilc, positioning: where the map's magnetic north comes from.
  // "survey": each trace's from the floor's other traces (their legs
  // against our AHRS), as a venue's survey walks give it; "site": the
  // site's declination (Hangzhou's, right for site1 only).
  std::string ilc_north = "survey";
  // Suite ilc: the site's magnetic declination, deg east (site1's, Hangzhou
  // 2019, WMM2015: -5.63); what "site" north uses, and the heading figures.
  double ilc_declination_deg = -5.63;
  // Suites inria, ilc, ipin: the online calibration's gyro pairs for the
  // heading figures (false: the radial fit alone; positioning compares the
  // two through the mpf-no-mag-gyro-pairs ablation).
  bool mag_gyro_pairs = true;
  // Suites inria, ilc, ipin: the online calibration also fits the soft iron
  // (OnlineMagSettings::soft_iron) for the heading figures.
  bool mag_soft_iron = calib::OnlineMagSettings().soft_iron;
  // Suites ilc, ipin: "leave-one-out" adds the MPF with Wi-Fi fingerprint
  // fixes (mpf_radio), each trace's radio map built from the other traces
  // of its floor only (ipin: the other trials); "" = none.
  std::string radio;
  // Suite ilc, with radio: which scans make the radio map and the fixes:
  // "wifi", "ble" or "wifi,ble" (BLE readings in windows of ble_window_s).
  std::string radio_kinds = "wifi";
  double ble_window_s = 2.0;
  radio::RadioMapSettings radio_settings;
  // Suite oxford-steps: the detector's settings (defaults: the shipped ones).
  StepDetectorSettings step_detector;
  StepCounterSettings step_counter;  // the oxford suite's step count
  // Suites inria, ilc: the walking-direction estimator's settings.
  WalkingDirectionSettings walking_direction;
  // The positioning's rule that a detection below this cadence in swinging
  // and pocket modes is a stride (PipelineOptions::stride_max_hz), Hz: for
  // the inria step-length figure and every positioning run.
  double stride_max_hz = PipelineOptions().stride_max_hz;

  bool IsValid(std::string* error) const;
};

const std::vector<std::string>& AccuracySuites();

// Eq. (10) for a step detector: each detected step's cadence and |a|
// variance against the true length of the simulated step nearest in time
// (within 0.25 s), least squares over `walkers` simulated walkers (seeds
// first_seed...) in each of the four carrying modes, duration_s each.
// How StepLengthModel's defaults are made.
struct StepLengthFit {
  StepLengthModel model;
  double rms_m = 0;  // per step, with the fitted model
  int64_t steps = 0;
  double mean_variance = 0;  // of the matched steps' |a|, (m/s^2)^2
  double default_rms_m = 0;  // per step, with StepLengthModel's defaults
};
absl::StatusOr<StepLengthFit> FitStepLengthOnSimulation(const StepDetectorSettings& detector,
                                                        int walkers, double duration_s,
                                                        uint64_t first_seed);

// Step length against motion capture: the phone's horizontal position,
// averaged over a stride (1.2 s centred), on a 0.1 s grid, cut into 10 s
// segments where each grid point has at least 90 % of its frames valid.
// Each segment is a walk of known length (its smoothed path) with the steps
// in it; segments with fewer than 5 steps (standing) are dropped.
std::vector<KnownWalk> MocapStepSegments(const std::vector<PoseTruth>& truth,
                                         const std::vector<DetectedStep>& steps);

// A walk of a step-counting data set (either Oxford layout), in memory.
struct StepWalk {
  std::string name, walker, placement;
  int64_t truth_steps = 0;
  int64_t app_steps = -1;  // the Oxford app's count (validation layout); -1: none
  std::vector<ImuSample> samples;
  int64_t out_of_order_dropped = 0, zero_rows_skipped = 0;
};
// Reads oxford-steps/ (user*_<placement>_*.csv) or oxford-steps-optimisation/
// (stats.csv + one folder per walk) from `dir`; walks whose accelerometer
// file is absent are listed in *skipped.
absl::StatusOr<std::vector<StepWalk>> LoadStepWalks(const std::string& dir,
                                                    std::vector<std::string>* skipped);
// Each walk's detected step times, ns.
std::vector<std::vector<int64_t>> DetectSteps(const std::vector<StepWalk>& walks,
                                              const StepDetectorSettings& settings);
// Each walk's number of detections (of DetectSteps).
std::vector<int64_t> DetectionCounts(const std::vector<std::vector<int64_t>>& detections);
// Detected steps of each walk with these settings.
std::vector<int64_t> CountSteps(const std::vector<StepWalk>& walks,
                                const StepDetectorSettings& settings);
// Each walk's count by a StepCounter over its detections (DetectSteps).
std::vector<int64_t> CountInBouts(const std::vector<std::vector<int64_t>>& detections,
                                  const StepCounterSettings& settings);
// Each placement's mean of its walks' step-count accuracies.
std::map<std::string, double> PlacementAccuracies(const std::vector<StepWalk>& walks,
                                                  const std::vector<int64_t>& detected);
// The tuning objective: the mean of PlacementAccuracies (every placement
// weighs the same).
double MeanPlacementAccuracy(const std::vector<StepWalk>& walks,
                             const std::vector<int64_t>& detected);

// Runs one suite. The result's top level has "suite", "sequences" (one object
// per sequence) and "summary".
absl::StatusOr<google::protobuf::Struct> RunAccuracySuite(const AccuracyOptions& options);

// Where an ILC floor's survey walks (path_data_files) put magnetic north in
// the map: the median over their straight waypoint legs of the leg's
// direction less our AHRS's device +y azimuth (these phones are held flat in
// front), deg; `legs` < 10 leaves it unknown (map_from_magnetic_deg NaN).
// What `headway map import-ilc` writes as the map's declination, and the
// ilc suite's --north survey (there from the other traces only).
struct IlcSurveyNorth {
  double map_from_magnetic_deg = 0;
  int64_t legs = 0, traces = 0;
  int64_t skipped = 0;  // unreadable traces (all of them: an error)
};
absl::StatusOr<IlcSurveyNorth> SurveyNorthOfIlcFloor(const std::string& floor_dir);

// Pretty JSON text of a result.
std::string ToJson(const google::protobuf::Struct& result);

}  // namespace headway::eval

#endif  // HEADWAY_CORE_EVAL_ACCURACY_H_
