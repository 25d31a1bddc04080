#include "core/eval/accuracy.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>

#include "Eigen/QR"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "core/calib/mag_calibration.h"
#include "core/calib/online_mag_calibration.h"
#include "core/eval/metrics.h"
#include "core/eval/plot.h"
#include "core/eval/positioning.h"
#include "core/geometry.h"
#include "core/io/ilc_floor.h"
#include "core/io/ilc_reader.h"
#include "core/io/inria_reader.h"
#include "core/io/ipin_reader.h"
#include "core/io/oxford_reader.h"
#include "core/map/floor_map.h"
#include "core/pedestrian/carrying_mode_classifier.h"
#include "core/pedestrian/eskf_ahrs.h"
#include "core/pedestrian/heading_estimator.h"
#include "core/pedestrian/madgwick_ahrs.h"
#include "core/pedestrian/step_detector.h"
#include "core/pedestrian/step_length.h"
#include "core/sim/office.h"
#include "core/sim/simulator.h"
#include "google/protobuf/util/json_util.h"

namespace headway::eval {
namespace {

namespace fs = std::filesystem;
using google::protobuf::Struct;
using google::protobuf::Value;

// Magnetic declinations (WMM2015, see ../shared/data/README.md), degrees east.
constexpr double kInriaDeclinationDeg = 1.476;  // Grenoble, 2016-05-31
constexpr double kIlcDeclinationDeg = -5.63;    // Hangzhou, 2019-11
// The sites' field (WMM2015): magnitude uT, dip deg (down).
constexpr double kInriaFieldUt = 46.6, kInriaDipDeg = 60.9;
constexpr double kIlcFieldUt = 49.4, kIlcDipDeg = 46.4;
// Yaw is ill-defined when the device +y axis is within 30 deg of vertical.
constexpr double kMaxYElevationRad = 60.0 * kPi / 180.0;

void Set(Struct* s, const std::string& key, double v) {
  (*s->mutable_fields())[key].set_number_value(std::isfinite(v) ? v : 0.0);
}
void Set(Struct* s, const std::string& key, const std::string& v) {
  (*s->mutable_fields())[key].set_string_value(v);
}
void SetBool(Struct* s, const std::string& key, bool v) {
  (*s->mutable_fields())[key].set_bool_value(v);
}
Struct* Child(Struct* s, const std::string& key) {
  return (*s->mutable_fields())[key].mutable_struct_value();
}
void Append(Struct* s, const std::string& key, Struct item) {
  *(*s->mutable_fields())[key].mutable_list_value()->add_values()->mutable_struct_value() =
      std::move(item);
}
// Mean of per-walk figures (a placement's walks weigh the same whatever
// their length, and over- and under-counts do not cancel).
struct MeanOf {
  double sum = 0;
  int n = 0;
  void Add(double v) {
    sum += v;
    ++n;
  }
  double mean() const { return n ? sum / n : 0; }
};

void AppendString(Struct* s, const std::string& key, const std::string& item) {
  (*s->mutable_fields())[key].mutable_list_value()->add_values()->set_string_value(item);
}
void SetStats(Struct* s, const std::string& prefix, const ErrorStats& e, const std::string& unit) {
  Set(s, prefix + "n", static_cast<double>(e.n));
  Set(s, prefix + "mean_" + unit, e.mean);
  Set(s, prefix + "p50_" + unit, e.p50);
  Set(s, prefix + "p67_" + unit, e.p67);
  Set(s, prefix + "p75_" + unit, e.p75);
  Set(s, prefix + "p95_" + unit, e.p95);
  Set(s, prefix + "max_" + unit, e.max);
}
double RmsDeg(const std::vector<double>& rad) { return WrappedRmse(rad) * kDegPerRad; }
double MeanDeg(const std::vector<double>& rad) {
  if (rad.empty()) return 0;
  double s = 0;
  for (double r : rad) s += WrapPi(r);
  return s / rad.size() * kDegPerRad;
}

std::vector<fs::path> SortedEntries(const fs::path& dir, bool dirs, const std::string& ext) {
  std::vector<fs::path> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    if (dirs ? e.is_directory() : (e.is_regular_file() && e.path().extension() == ext)) {
      out.push_back(e.path());
    }
  }
  std::sort(out.begin(), out.end());
  return out;
}

absl::Status MaybePlotDir(const AccuracyOptions& o) {
  if (o.plots_dir.empty()) return absl::OkStatus();
  std::error_code ec;
  fs::create_directories(o.plots_dir, ec);
  if (ec) return absl::PermissionDeniedError(absl::StrCat(o.plots_dir, ": ", ec.message()));
  return absl::OkStatus();
}

// ---------------------------------------------------------------- inria --

// Raw magnetometer readings of a folder (magnetometer.txt through the reader).
absl::StatusOr<std::vector<Eigen::Vector3d>> ReadRawMag(const fs::path& dir) {
  absl::StatusOr<std::unique_ptr<io::InriaReader>> reader = io::InriaReader::Open(dir.string());
  if (!reader.ok()) return reader.status();
  std::vector<Eigen::Vector3d> mag;
  SensorEvent e;
  while (true) {
    absl::StatusOr<bool> got = (*reader)->Next(&e);
    if (!got.ok()) return got.status();
    if (!*got) return mag;
    if (const auto* s = std::get_if<ImuSample>(&e); s && s->has_mag) mag.push_back(s->mag_ut);
  }
}

struct AttitudeTrack {
  std::vector<int64_t> t;
  std::vector<Eigen::Quaterniond> q;
};

// Errors of an attitude track against the motion capture: yaw of device +y
// (only where +y is > 30 deg from vertical) and the whole-attitude angle.
void CompareAttitude(const AttitudeTrack& track, const std::vector<PoseTruth>& truth,
                     const Eigen::Quaterniond& to_true, std::vector<double>* yaw_err,
                     std::vector<double>* att_err) {
  for (const PoseTruth& p : truth) {
    if (!p.has_attitude) continue;
    auto q = InterpolateAttitude(track.t, track.q, p.t_ns, 50'000'000);
    if (!q) continue;
    const Eigen::Quaterniond est = to_true * *q;
    att_err->push_back(est.angularDistance(p.device_to_map));
    if (DeviceYElevation(p.device_to_map) < kMaxYElevationRad) {
      yaw_err->push_back(WrapPi(DeviceYAzimuth(est) - DeviceYAzimuth(p.device_to_map)));
    }
  }
}

// Walking direction from motion-capture positions 0.5 s either side of t
// (radians clockwise from north); nullopt when slower than 0.25 m/s or the
// frames are invalid.
std::optional<double> TruthWalkingHeading(const std::vector<PoseTruth>& truth, int64_t t_ns) {
  auto at = [&](int64_t t) -> const PoseTruth* {
    auto it = std::lower_bound(truth.begin(), truth.end(), t,
                               [](const PoseTruth& p, int64_t tt) { return p.t_ns < tt; });
    if (it == truth.end() || std::llabs(it->t_ns - t) > 20'000'000 || !it->has_attitude)
      return nullptr;
    return &*it;
  };
  const PoseTruth* a = at(t_ns - 500'000'000);
  const PoseTruth* b = at(t_ns + 500'000'000);
  if (!a || !b) return std::nullopt;
  const Eigen::Vector2d d = (b->position_m - a->position_m).head<2>();
  if (d.norm() / NsToS(b->t_ns - a->t_ns) < 0.25) return std::nullopt;
  return HeadingOf(d.x(), d.y());
}

// A reference for estimates fixed to the phone (WalkingDirectionEstimator's
// model): the walking heading's error when the device-frame direction is one
// constant per walk, the mean of the truth's device-frame walking direction,
// at every truth frame with an attitude where TruthWalkingHeading is
// defined. Not a bound: an estimate that adapts over the walk can beat it.
std::vector<double> ConstantDirectionErrors(const std::vector<PoseTruth>& truth) {
  std::vector<std::pair<const PoseTruth*, double>> frames;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const PoseTruth& p : truth) {
    if (!p.has_attitude) continue;
    const std::optional<double> w = TruthWalkingHeading(truth, p.t_ns);
    if (!w) continue;
    frames.emplace_back(&p, *w);
    mean += p.device_to_map.conjugate() * Eigen::Vector3d(std::sin(*w), std::cos(*w), 0);
  }
  std::vector<double> err;
  for (const auto& [p, w] : frames) {
    const Eigen::Vector3d v = p->device_to_map * mean;
    err.push_back(WrapPi(HeadingOf(v.x(), v.y()) - w));
  }
  return err;
}

// The heading pipeline's per-step output, for both heading methods.
struct StepHeadings {
  std::vector<int64_t> t;
  std::vector<double> paper, principal;  // rad, magnetic north
  // WalkingDirectionEstimator, at the steps where it has an answer.
  std::vector<int64_t> direction_t;
  std::vector<double> direction;  // rad, magnetic north
};

// Magnetometer calibration -> AHRS -> step detection -> both walking-heading
// estimators, fed sample by sample (raw samples); what the suites compare
// against their ground truth.
class HeadingRun {
 public:
  HeadingRun(calib::MagCalibrationChain chain, const AccuracyOptions& o)
      : chain_(std::move(chain)),
        eskf_(o.ahrs == "eskf"),
        paper_(HeadingSettings::Paper()),
        direction_(o.walking_direction) {}
  void Update(const ImuSample& in) {
    ImuSample s = in;
    if (eskf_) {
      if (s.has_mag) s.mag_ut = CalibrateForAhrs(s.t_ns, s.mag_ut, &chain_, &eskf_ahrs_);
      eskf_ahrs_.Update(s);
    } else {
      if (s.has_mag) s.mag_ut = CalibrateForAhrs(s.t_ns, s.mag_ut, &chain_, &madgwick_);
      madgwick_.Update(s);
    }
    if (diagnostics().initialised) {
      paper_.AddSample(s, attitude());
      principal_.AddSample(s, attitude());
      direction_.AddSample(s, attitude());
    }
    if (auto step = detector.Update(s)) {
      steps.push_back(*step);
      const auto h1 = paper_.OnStep(*step);
      const auto h2 = principal_.OnStep(*step);
      if (const auto d = direction_.OnStep()) {
        headings.direction_t.push_back(step->t_ns);
        headings.direction.push_back(*d);
      }
      if (h1 && h2) {
        headings.t.push_back(step->t_ns);
        headings.paper.push_back(*h1);
        headings.principal.push_back(*h2);
      }
    }
  }
  const calib::MagCalibrationChain& chain() const { return chain_; }
  // Of the AHRS chosen by AccuracyOptions::ahrs.
  const Eigen::Quaterniond& attitude() const {
    return eskf_ ? eskf_ahrs_.attitude() : madgwick_.attitude();
  }
  const AhrsDiagnostics& diagnostics() const {
    return eskf_ ? eskf_ahrs_.diagnostics() : madgwick_.diagnostics();
  }

  // As the positioning uses it: the eq. (10) step lengths on ILC legs are
  // computed from these steps.
  StepDetector detector{StepSettingsForPositioning()};
  std::vector<DetectedStep> steps;
  StepHeadings headings;

 private:
  calib::MagCalibrationChain chain_;
  bool eskf_;
  MadgwickAhrs madgwick_;
  EskfAhrs eskf_ahrs_;
  HeadingEstimator paper_, principal_;
  WalkingDirectionEstimator direction_;
};

absl::StatusOr<Struct> RunInria(const AccuracyOptions& o) {
  Struct result;
  Struct* summary = Child(&result, "summary");

  // Magnetometer calibration on the calibration recordings (all directions).
  Struct* mag_cal = Child(summary, "mag_calibration");
  std::map<std::string, calib::MagCalibration> calibrations;
  double vr_sum = 0;
  int n_cal = 0;
  for (const fs::path& dir : SortedEntries(o.data_dir, /*dirs=*/true, "")) {
    const io::InriaSequenceInfo info = io::ParseInriaSequenceName(dir.filename().string());
    if (!info.is_calibration) continue;
    absl::StatusOr<std::vector<Eigen::Vector3d>> raw = ReadRawMag(dir);
    if (!raw.ok()) return raw.status();
    absl::StatusOr<calib::MagCalibrationReport> rep = calib::CalibrateMagnetometer(*raw);
    if (!rep.ok())
      return absl::Status(rep.status().code(),
                          absl::StrCat(dir.string(), ": ", rep.status().message()));
    absl::StatusOr<Eigen::Vector3d> android = io::ReadInriaAndroidHardIron(dir.string());
    if (!android.ok()) return android.status();
    const std::string set = dir.filename().string();
    Struct* c = Child(mag_cal, set);
    Set(c, "samples", rep->samples_used);
    Set(c, "variance_reduction_pct", rep->variance_reduction_pct);
    Set(c, "residual_rms_ut", rep->residual_rms_ut);
    Set(c, "field_ut", rep->calibration.field_ut);
    Set(c, "hard_iron_distance_to_android_ut", (rep->calibration.hard_iron_ut - *android).norm());
    calibrations[set] = rep->calibration;
    vr_sum += rep->variance_reduction_pct;
    ++n_cal;
  }
  if (n_cal > 0) Set(mag_cal, "variance_reduction_pct", vr_sum / n_cal);
  // What the AHRS starts from: the first capture in the folder (any name),
  // unless --calibration none; auto also tracks the hard iron online.
  std::optional<calib::MagCalibration> capture;
  std::string capture_name = "none";
  if (o.calibration != "none" && !calibrations.empty()) {
    capture = calibrations.begin()->second;
    capture_name = calibrations.begin()->first;
  }
  calib::OnlineMagSettings online;
  online.enabled = o.calibration == "auto";
  online.expected_field_ut = kInriaFieldUt;
  online.expected_dip_deg = kInriaDipDeg;
  std::map<std::string, calib::MagCalibration> carried;  // by walker and phone
  Struct* cal_used = Child(summary, "calibration");
  Set(cal_used, "mode", o.calibration);
  Set(cal_used, "capture", capture_name);
  std::printf("inria: calibration %s, capture %s\n", o.calibration.c_str(), capture_name.c_str());

  // The shipped carrying-mode model was trained on the NoDist walks: the
  // Dist walks are held out.
  absl::StatusOr<CarryingModeClassifier> classifier = CarryingModeClassifier::Load(
      o.mode_model_path.empty() ? DefaultModeModelPath() : o.mode_model_path);
  if (!classifier.ok()) return classifier.status();
  int64_t heldout_windows = 0, heldout_correct = 0;
  struct ModeAcc {
    int64_t mode_windows = 0, mode_correct = 0;
    std::vector<double> yaw_all, yaw_nodist, yaw_dist, att_all;
    std::vector<double> ours_all, ours_nodist, ours_dist, ours_att;
    std::vector<double> walk_principal, walk_paper;
    std::vector<double> dir_nodist, dir_dist, dir_truth_nodist, dir_truth_dist;
    std::vector<double> dir_const_nodist, dir_const_dist;
  };
  std::map<std::string, ModeAcc> modes;
  std::map<std::string, std::map<std::string, ModeAcc>> user_modes;
  const Eigen::Quaterniond to_true = HeadingRotation(kInriaDeclinationDeg * kPi / 180);
  int sequences = 0;
  for (const fs::path& dir : SortedEntries(o.data_dir, /*dirs=*/true, "")) {
    const io::InriaSequenceInfo info = io::ParseInriaSequenceName(dir.filename().string());
    if (info.is_calibration || !fs::exists(dir / "groundtruth.csv")) continue;
    absl::StatusOr<std::vector<PoseTruth>> truth = io::ReadInriaGroundTruth(dir.string());
    if (!truth.ok()) return truth.status();
    absl::StatusOr<std::unique_ptr<io::InriaReader>> reader = io::InriaReader::Open(dir.string());
    if (!reader.ok()) return reader.status();
    ImuMerger merger(*std::move(reader));
    ModeRecognizer recognizer(&*classifier);
    int64_t windows = 0, correct = 0;
    // auto: a walker's next recording starts from what the last one learnt
    // (as the server's UserState does), in name order.
    const std::string carrier = dir.filename().string().substr(
        0, dir.filename().string().find('_', info.user.size() + 1));  // walker_phone
    const auto carried_it = carried.find(carrier);
    const std::optional<calib::MagCalibration>& start =
        online.enabled && carried_it != carried.end() ? carried_it->second : capture;
    HeadingRun run(calib::MagCalibrationChain(start, online), o);
    // The same walking-direction estimator on the motion-capture attitude:
    // how well it finds the direction relative to the phone, without our
    // AHRS's yaw error.
    WalkingDirectionEstimator truth_direction(o.walking_direction);
    std::vector<int64_t> truth_direction_t;
    std::vector<double> truth_direction_rad;  // map (true) north
    size_t truth_i = 0;
    const HeadingRun& ahrs = run;
    const StepHeadings& headings = run.headings;
    AttitudeTrack android, ours;
    SensorEvent e;
    while (true) {
      absl::StatusOr<bool> got = merger.Next(&e);
      if (!got.ok()) return got.status();
      if (!*got) break;
      if (const auto* rv = std::get_if<RotationVectorSample>(&e)) {
        android.t.push_back(rv->t_ns);
        android.q.push_back(rv->device_to_enu);
      } else if (const auto* c = std::get_if<ImuSample>(&e)) {
        if (auto mode = recognizer.Update(*c)) {
          ++windows;
          correct += *mode == info.mode;
        }
        while (truth_i + 1 < truth->size() && (*truth)[truth_i + 1].t_ns <= c->t_ns) ++truth_i;
        const PoseTruth& pt = (*truth)[truth_i];
        if (pt.has_attitude && std::llabs(pt.t_ns - c->t_ns) < 20'000'000)
          truth_direction.AddSample(*c, pt.device_to_map);
        const size_t steps_before = run.steps.size();
        run.Update(*c);
        if (run.steps.size() > steps_before) {
          if (auto d = truth_direction.OnStep()) {
            truth_direction_t.push_back(run.steps.back().t_ns);
            truth_direction_rad.push_back(*d);
          }
        }
        if (ahrs.diagnostics().initialised) {
          ours.t.push_back(c->t_ns);
          ours.q.push_back(ahrs.attitude());
        }
      }
    }
    std::vector<double> yaw_err, att_err, our_yaw, our_att;
    CompareAttitude(android, *truth, to_true, &yaw_err, &att_err);
    CompareAttitude(ours, *truth, to_true, &our_yaw, &our_att);
    int64_t valid = 0;
    for (const PoseTruth& p : *truth) valid += p.has_attitude ? 1 : 0;
    std::vector<double> walk_paper, walk_principal, walk_axis;
    const double decl = kInriaDeclinationDeg * kPi / 180;
    for (size_t i = 0; i < headings.t.size(); ++i) {
      if (auto w = TruthWalkingHeading(*truth, headings.t[i])) {
        walk_paper.push_back(WrapPi(headings.paper[i] + decl - *w));
        walk_principal.push_back(WrapPi(headings.principal[i] + decl - *w));
        const double ax = WrapPi(headings.principal[i] + decl - *w);
        walk_axis.push_back(std::abs(ax) > kPi / 2 ? WrapPi(ax + kPi) : ax);
      }
    }
    const std::vector<double> walk_dir_const = ConstantDirectionErrors(*truth);
    std::vector<double> walk_dir, walk_dir_truth;
    for (size_t i = 0; i < headings.direction_t.size(); ++i) {
      if (auto w = TruthWalkingHeading(*truth, headings.direction_t[i]))
        walk_dir.push_back(WrapPi(headings.direction[i] + decl - *w));
    }
    for (size_t i = 0; i < truth_direction_t.size(); ++i) {
      if (auto w = TruthWalkingHeading(*truth, truth_direction_t[i]))
        walk_dir_truth.push_back(WrapPi(truth_direction_rad[i] - *w));
    }
    Struct seq;
    Set(&seq, "name", info.name);
    Set(&seq, "user", info.user);
    Set(&seq, "mode", std::string(CarryingModeName(info.mode)));
    Set(&seq, "motion", info.motion);
    SetBool(&seq, "magnetic_disturbance", info.magnetic_disturbance);
    SetBool(&seq, "running", info.running);
    Set(&seq, "imu_samples", static_cast<double>(merger.stats().imu_out));
    Set(&seq, "rotation_vector_samples", static_cast<double>(android.t.size()));
    Set(&seq, "valid_truth_frames", static_cast<double>(valid));
    Set(&seq, "yaw_frames", static_cast<double>(yaw_err.size()));
    Set(&seq, "android_yaw_rmse_deg", RmsDeg(yaw_err));
    Set(&seq, "android_yaw_mean_deg", MeanDeg(yaw_err));
    Set(&seq, "android_attitude_rmse_deg", RmsDeg(att_err));
    Set(&seq, "attitude_yaw_rmse_deg", RmsDeg(our_yaw));
    Set(&seq, "attitude_yaw_mean_deg", MeanDeg(our_yaw));
    Set(&seq, "attitude_rmse_deg", RmsDeg(our_att));
    Set(&seq, "detected_steps", static_cast<double>(run.detector.steps()));
    Set(&seq, "mode_windows", static_cast<double>(windows));
    Set(&seq, "mode_accuracy", windows ? static_cast<double>(correct) / windows : 0.0);
    SetBool(&seq, "mode_heldout", info.magnetic_disturbance);
    Set(&seq, "walking_heading_steps", static_cast<double>(walk_principal.size()));
    Set(&seq, "walking_heading_rmse_deg", RmsDeg(walk_principal));
    Set(&seq, "walking_heading_paper_rmse_deg", RmsDeg(walk_paper));
    // Direction error ignoring the sign (axis only), diagnostic.
    Set(&seq, "walking_axis_rmse_deg", RmsDeg(walk_axis));
    Set(&seq, "walking_direction_steps", static_cast<double>(walk_dir.size()));
    Set(&seq, "walking_direction_rmse_deg", RmsDeg(walk_dir));
    Set(&seq, "walking_direction_truth_attitude_rmse_deg", RmsDeg(walk_dir_truth));
    Set(&seq, "walking_direction_constant_rmse_deg", RmsDeg(walk_dir_const));
    Set(&seq, "mag_rejected_fraction",
        static_cast<double>(ahrs.diagnostics().mag_rejections) /
            std::max<int64_t>(1,
                              ahrs.diagnostics().mag_rejections + ahrs.diagnostics().mag_updates));
    const calib::OnlineMagQuality& mq = run.chain().online().quality();
    Struct* om = Child(&seq, "online_mag");
    Set(om, "accepted_fits", static_cast<double>(mq.accepted));
    Set(om, "converged_at_s", mq.converged_at_s);
    Set(om, "field_ut", mq.field_ut);
    Set(om, "residual_ut", mq.residual_ut);
    Set(om, "coverage", mq.coverage);
    Set(om, "stale_detections", static_cast<double>(mq.stale_detections));
    if (std::optional<calib::MagCalibration> cur = run.chain().Current()) {
      if (online.enabled) carried[carrier] = *cur;
      absl::StatusOr<Eigen::Vector3d> phone = io::ReadInriaAndroidHardIron(dir.string());
      if (phone.ok()) {
        Set(om, "hard_iron_distance_to_android_ut", (cur->hard_iron_ut - *phone).norm());
      }
    }
    Append(&result, "sequences", std::move(seq));
    ++sequences;
    if (!info.running) {
      for (ModeAcc* target : {&modes[std::string(CarryingModeName(info.mode))],
                              &user_modes[info.user][std::string(CarryingModeName(info.mode))]}) {
        ModeAcc& m = *target;
        auto add = [](std::vector<double>* to, const std::vector<double>& from) {
          to->insert(to->end(), from.begin(), from.end());
        };
        add(info.magnetic_disturbance ? &m.yaw_dist : &m.yaw_nodist, yaw_err);
        add(&m.yaw_all, yaw_err);
        add(&m.att_all, att_err);
        add(info.magnetic_disturbance ? &m.ours_dist : &m.ours_nodist, our_yaw);
        add(&m.ours_all, our_yaw);
        add(&m.ours_att, our_att);
        add(&m.walk_principal, walk_principal);
        add(&m.walk_paper, walk_paper);
        add(info.magnetic_disturbance ? &m.dir_dist : &m.dir_nodist, walk_dir);
        add(info.magnetic_disturbance ? &m.dir_truth_dist : &m.dir_truth_nodist, walk_dir_truth);
        add(info.magnetic_disturbance ? &m.dir_const_dist : &m.dir_const_nodist, walk_dir_const);
        if (info.magnetic_disturbance) {
          m.mode_windows += windows;
          m.mode_correct += correct;
        }
      }
    }
    if (!info.running && info.magnetic_disturbance) {
      heldout_windows += windows;
      heldout_correct += correct;
    }
  }
  if (sequences == 0) {
    return absl::NotFoundError(
        absl::StrCat(o.data_dir, ": no Inria sequence folders with groundtruth.csv"));
  }
  Set(summary, "sequences", sequences);
  // Carrying-mode accuracy on the held-out (Dist) walks, 2 s windows.
  Set(summary, "mode_accuracy",
      heldout_windows ? static_cast<double>(heldout_correct) / heldout_windows : 0.0);
  auto write_modes = [](const std::map<std::string, ModeAcc>& table, Struct* per_mode) {
    for (const auto& [name, m] : table) {
      Struct* ms = Child(per_mode, name);
      Set(ms, "yaw_frames", static_cast<double>(m.yaw_all.size()));
      Set(ms, "android_yaw_rmse_deg", RmsDeg(m.yaw_all));
      Set(ms, "android_attitude_rmse_deg", RmsDeg(m.att_all));
      Set(ms, "attitude_yaw_rmse_deg", RmsDeg(m.ours_all));
      Set(ms, "attitude_rmse_deg", RmsDeg(m.ours_att));
      Set(ms, "mode_accuracy",
          m.mode_windows ? static_cast<double>(m.mode_correct) / m.mode_windows : 0.0);
      Set(ms, "walking_heading_steps", static_cast<double>(m.walk_principal.size()));
      Set(ms, "walking_heading_rmse_deg", RmsDeg(m.walk_principal));
      Set(ms, "walking_heading_paper_rmse_deg", RmsDeg(m.walk_paper));
      auto both = [](const std::vector<double>& a, const std::vector<double>& b) {
        std::vector<double> r = a;
        r.insert(r.end(), b.begin(), b.end());
        return r;
      };
      Set(ms, "walking_direction_rmse_deg", RmsDeg(both(m.dir_nodist, m.dir_dist)));
      Set(ms, "walking_direction_truth_attitude_rmse_deg",
          RmsDeg(both(m.dir_truth_nodist, m.dir_truth_dist)));
      Set(ms, "walking_direction_constant_rmse_deg",
          RmsDeg(both(m.dir_const_nodist, m.dir_const_dist)));
      for (const char* split : {"nodist", "dist"}) {
        const bool d = std::string(split) == "dist";
        Struct* sp = Child(ms, split);
        Set(sp, "walking_direction_rmse_deg", RmsDeg(d ? m.dir_dist : m.dir_nodist));
        Set(sp, "walking_direction_truth_attitude_rmse_deg",
            RmsDeg(d ? m.dir_truth_dist : m.dir_truth_nodist));
        Set(sp, "walking_direction_constant_rmse_deg",
            RmsDeg(d ? m.dir_const_dist : m.dir_const_nodist));
        Set(sp, "android_yaw_rmse_deg", RmsDeg(d ? m.yaw_dist : m.yaw_nodist));
        Set(sp, "attitude_yaw_rmse_deg", RmsDeg(d ? m.ours_dist : m.ours_nodist));
        Set(sp, "yaw_frames", static_cast<double>((d ? m.yaw_dist : m.yaw_nodist).size()));
      }
    }
  };
  write_modes(modes, Child(summary, "per_mode"));
  for (const auto& [user, table] : user_modes) {
    write_modes(table, Child(Child(Child(summary, "per_user"), user), "per_mode"));
  }
  std::vector<PlotSeries> cdf;
  for (const auto& [name, m] : modes) {
    PlotSeries a{name + " android", PlotColor(static_cast<int>(cdf.size())), {}, false};
    for (double r : m.yaw_all) a.points.emplace_back(std::abs(r) * kDegPerRad, 0);
    cdf.push_back(std::move(a));
    PlotSeries b{name + " headway AHRS", PlotColor(static_cast<int>(cdf.size())), {}, false};
    for (double r : m.ours_all) b.points.emplace_back(std::abs(r) * kDegPerRad, 0);
    cdf.push_back(std::move(b));
  }
  if (!o.plots_dir.empty()) {
    absl::Status st = WriteCdfPlot((fs::path(o.plots_dir) / "inria_yaw_cdf.png").string(),
                                   "Inria: |yaw error| per mode, Android vs headway AHRS",
                                   "|yaw error| (deg)", cdf);
    if (!st.ok()) return st;
  }
  return result;
}

// ------------------------------------------------------------------ ilc --
// Positioning errors per filter configuration, pooled over sequences, with
// each sequence's p67 and p95 kept for the spread across sequences.
class FilterTable {
 public:
  void Add(const std::string& name, const PositioningRun& run, Struct* sequence) {
    const ErrorStats e = ComputeErrorStats(run.errors_m);
    Struct* f = Child(Child(sequence, "filters"), name);
    SetStats(f, "", e, "m");
    Set(f, "recoveries", static_cast<double>(run.stats.filter.recoveries));
    Set(f, "estimates", static_cast<double>(run.track.size()));
    Entry& entry = entries_[name];
    entry.errors.insert(entry.errors.end(), run.errors_m.begin(), run.errors_m.end());
    entry.p67.push_back(e.p67);
    entry.p95.push_back(e.p95);
    entry.recoveries += run.stats.filter.recoveries;
    entry.steps += run.stats.steps;
  }
  void Write(Struct* summary) const {
    for (const auto& [name, entry] : entries_) {
      Struct* f = Child(Child(summary, "filters"), name);
      SetStats(f, "", ComputeErrorStats(entry.errors), "m");
      const ErrorStats p67 = ComputeErrorStats(entry.p67), p95 = ComputeErrorStats(entry.p95);
      Set(f, "sequence_p67_median_m", p67.p50);
      Set(f, "sequence_p67_min_m", *std::min_element(entry.p67.begin(), entry.p67.end()));
      Set(f, "sequence_p67_max_m", p67.max);
      Set(f, "sequence_p95_median_m", p95.p50);
      Set(f, "sequence_p95_min_m", *std::min_element(entry.p95.begin(), entry.p95.end()));
      Set(f, "sequence_p95_max_m", p95.max);
      Set(f, "recoveries", static_cast<double>(entry.recoveries));
      Set(f, "recoveries_per_1000_steps",
          entry.steps ? 1000.0 * entry.recoveries / entry.steps : 0.0);
    }
  }
  std::vector<PlotSeries> Cdfs(const std::vector<std::string>& names) const {
    std::vector<PlotSeries> out;
    int color = 0;
    for (const std::string& n : names) {
      auto it = entries_.find(n);
      if (it == entries_.end()) continue;
      PlotSeries s{n, PlotColor(color++), {}, false};
      for (double v : it->second.errors) s.points.emplace_back(v, 0);
      out.push_back(std::move(s));
    }
    return out;
  }

 private:
  struct Entry {
    std::vector<double> errors, p67, p95;
    int64_t recoveries = 0, steps = 0;
  };
  std::map<std::string, Entry> entries_;
};

absl::StatusOr<std::vector<FilterConfig>> SuiteFilters(const AccuracyOptions& o) {
  absl::StatusOr<std::vector<FilterConfig>> configs = StandardFilters(o.filters);
  if (!configs.ok()) return configs.status();
  if (o.ablations) {
    for (FilterConfig& c : MpfAblations()) configs->push_back(std::move(c));
  }
  return configs;
}

absl::StatusOr<CarryingModeClassifier> LoadModes(const AccuracyOptions& o) {
  return CarryingModeClassifier::Load(o.mode_model_path.empty() ? DefaultModeModelPath()
                                                                : o.mode_model_path);
}

absl::StatusOr<Struct> RunIlc(const AccuracyOptions& o) {
  Struct result;
  absl::StatusOr<std::vector<FilterConfig>> filter_configs = SuiteFilters(o);
  if (!filter_configs.ok()) return filter_configs.status();
  const std::vector<FilterConfig>& configs = *filter_configs;
  absl::StatusOr<CarryingModeClassifier> modes = LoadModes(o);
  if (!modes.ok()) return modes.status();
  FilterTable table;
  std::vector<fs::path> floors;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(o.data_dir, ec);
       it != fs::recursive_directory_iterator(); ++it) {
    if (it->is_regular_file() && it->path().filename() == "floor_info.json") {
      floors.push_back(it->path().parent_path());
    }
  }
  std::sort(floors.begin(), floors.end());
  if (floors.empty())
    return absl::NotFoundError(
        absl::StrCat(o.data_dir, ": no ILC floor folders (floor_info.json)"));
  std::vector<double> all_heading_err, all_our_err, all_paper_err, all_principal_err,
      all_direction_err;
  std::vector<double> length_ratio_eq10, length_ratio_weinberg;
  int64_t all_steps = 0;
  int64_t traces = 0, waypoints_total = 0, waypoints_inside = 0;
  int64_t waypoints_checked = 0, waypoints_free = 0;
  for (const fs::path& floor_dir : floors) {
    absl::StatusOr<io::IlcFloor> floor = io::ReadIlcFloor(floor_dir.string());
    if (!floor.ok()) return floor.status();
    const double to_map_rad = (kIlcDeclinationDeg + floor->rotation_deg) * kPi / 180;
    FloorCanvas canvas(floor->image, floor->width_m, floor->height_m, 4.0);
    // The accessible area from the GeoJSON (outline minus shops).
    absl::StatusOr<map::FloorMap> floor_map = io::FloorMapFromIlc(*floor);
    std::optional<filter::MapContext> map_context;
    if (floor_map.ok()) {
      floor_map->declination_deg = kIlcDeclinationDeg;
      floor_map->field_ut = kIlcFieldUt;
      floor_map->dip_deg = kIlcDipDeg;
      map_context.emplace(*floor_map);
    }
    int color = 0;
    for (const fs::path& trace : SortedEntries(floor_dir / "path_data_files", false, ".txt")) {
      absl::StatusOr<std::vector<io::IlcWaypoint>> wps = io::ReadIlcWaypoints(trace.string());
      if (!wps.ok()) return wps.status();
      // No calibration capture exists for these phones: use Android's
      // calibrated magnetometer stream; the raw gyroscope (our AHRS learns
      // the bias).
      io::IlcReaderOptions reader_options;
      reader_options.uncalibrated_mag = false;
      absl::StatusOr<std::unique_ptr<io::IlcReader>> reader =
          io::IlcReader::Open(trace.string(), reader_options);
      if (!reader.ok()) return reader.status();
      ImuMerger merger(*std::move(reader));
      std::vector<int64_t> rv_t, our_t;
      std::vector<double> rv_az, our_az;  // rad, magnetic
      // Android's calibrated stream: a trusted start for the online fit.
      calib::OnlineMagSettings online;
      online.expected_field_ut = kIlcFieldUt;
      online.expected_dip_deg = kIlcDipDeg;
      HeadingRun run(calib::MagCalibrationChain(calib::MagCalibration{}, online), o);
      SensorEvent e;
      int64_t scans = 0;
      std::vector<SensorEvent> events;  // kept for the positioning runs
      while (true) {
        absl::StatusOr<bool> got = merger.Next(&e);
        if (!got.ok()) return got.status();
        if (!*got) break;
        events.push_back(e);
        if (const auto* rv = std::get_if<RotationVectorSample>(&e)) {
          rv_t.push_back(rv->t_ns);
          rv_az.push_back(DeviceYAzimuth(rv->device_to_enu));
        } else if (std::holds_alternative<BeaconScan>(e)) {
          ++scans;
        } else if (const auto* s = std::get_if<ImuSample>(&e)) {
          run.Update(*s);
          if (!run.diagnostics().initialised) continue;
          our_t.push_back(s->t_ns);
          our_az.push_back(DeviceYAzimuth(run.attitude()));
        }
      }
      // Headings vs walking direction on straight waypoint legs: circular
      // mean of each estimate over the leg against the leg's direction.
      auto leg_mean = [](const std::vector<int64_t>& t, const std::vector<double>& h, int64_t a,
                         int64_t b, double* mean) {
        double sx = 0, sy = 0;
        for (size_t k = std::lower_bound(t.begin(), t.end(), a) - t.begin();
             k < t.size() && t[k] <= b; ++k) {
          sx += std::sin(h[k]);
          sy += std::cos(h[k]);
        }
        if (sx == 0 && sy == 0) return false;
        *mean = std::atan2(sx, sy);
        return true;
      };
      std::vector<double> err, our_err, paper_err, principal_err, direction_err;
      // Step length on waypoint legs: estimated / surveyed distance.
      for (size_t i = 0; i + 1 < wps->size(); ++i) {
        const auto& a = (*wps)[i];
        const auto& b = (*wps)[i + 1];
        const double d = std::hypot(b.x_m - a.x_m, b.y_m - a.y_m);
        if (d < 3.0) continue;
        double eq10 = 0, weinberg = 0;
        int n = 0;
        for (const DetectedStep& st : run.steps) {
          if (st.t_ns <= a.t_ns || st.t_ns > b.t_ns) continue;
          eq10 += StepLengthModel().Length(st);
          weinberg += WeinbergModel().Length(st);
          ++n;
        }
        if (n < 3) continue;
        length_ratio_eq10.push_back(eq10 / d);
        length_ratio_weinberg.push_back(weinberg / d);
      }
      for (size_t i = 0; i + 1 < wps->size(); ++i) {
        const auto& a = (*wps)[i];
        const auto& b = (*wps)[i + 1];
        const double dx = b.x_m - a.x_m, dy = b.y_m - a.y_m;
        if (std::hypot(dx, dy) < 2.0 || b.t_ns - a.t_ns < 1'000'000'000) continue;
        const double leg = HeadingOf(dx, dy);
        double m;
        if (!leg_mean(rv_t, rv_az, a.t_ns, b.t_ns, &m)) continue;
        err.push_back(WrapPi(m + to_map_rad - leg));
        if (leg_mean(our_t, our_az, a.t_ns, b.t_ns, &m))
          our_err.push_back(WrapPi(m + to_map_rad - leg));
        if (leg_mean(run.headings.t, run.headings.paper, a.t_ns, b.t_ns, &m))
          paper_err.push_back(WrapPi(m + to_map_rad - leg));
        if (leg_mean(run.headings.t, run.headings.principal, a.t_ns, b.t_ns, &m)) {
          principal_err.push_back(WrapPi(m + to_map_rad - leg));
        }
        if (leg_mean(run.headings.direction_t, run.headings.direction, a.t_ns, b.t_ns, &m))
          direction_err.push_back(WrapPi(m + to_map_rad - leg));
      }
      all_our_err.insert(all_our_err.end(), our_err.begin(), our_err.end());
      all_paper_err.insert(all_paper_err.end(), paper_err.begin(), paper_err.end());
      all_principal_err.insert(all_principal_err.end(), principal_err.begin(), principal_err.end());
      all_direction_err.insert(all_direction_err.end(), direction_err.begin(), direction_err.end());
      all_steps += run.detector.steps();
      all_heading_err.insert(all_heading_err.end(), err.begin(), err.end());
      PlotSeries truth{absl::StrCat(trace.stem().string().substr(0, 10), " waypoints"),
                       PlotColor(color++),
                       {},
                       false};
      for (const auto& w : *wps) {
        truth.points.emplace_back(w.x_m, w.y_m);
        ++waypoints_total;
        waypoints_inside +=
            (w.x_m >= 0 && w.x_m <= floor->width_m && w.y_m >= 0 && w.y_m <= floor->height_m);
        if (floor_map.ok()) {
          ++waypoints_checked;
          waypoints_free += floor_map->IsFree(Eigen::Vector2d(w.x_m, w.y_m));
        }
      }
      canvas.DrawSeries(truth);
      const MergerStats& ms = merger.stats();
      Struct seq;
      // Positioning from the first waypoint (position only: the heading
      // comes from the sensors and the map's north), errors at every later
      // waypoint.
      if (map_context && wps->size() >= 2) {
        std::vector<TrackPoint> truth_points;
        for (const auto& w : *wps) truth_points.push_back({w.t_ns, w.x_m, w.y_m, 0});
        PositioningInput in;
        in.events = &events;
        in.truth = &truth_points;
        in.truth_is_sparse = true;
        in.start_pose = filter::PoseInput{Eigen::Vector2d(wps->front().x_m, wps->front().y_m), 1.0};
        in.start_t_ns = wps->front().t_ns;
        // Android's calibrated magnetometer stream: a trusted (identity)
        // start for the online calibration, as a client that says so gets.
        UserState phone_calibrated;
        phone_calibrated.mag_calibration = calib::MagCalibration{};
        for (const FilterConfig& c : configs) {
          absl::StatusOr<PositioningRun> prun =
              RunPositioning(in, *map_context, &*modes, c, phone_calibrated);
          if (!prun.ok()) return prun.status();
          table.Add(c.name, *prun, &seq);
          if (c.name == "mpf") {
            PlotSeries est{absl::StrCat(trace.stem().string().substr(0, 10), " mpf"),
                           PlotColor(color++),
                           {},
                           false};
            for (const PositionEstimate& p : prun->track) est.points.emplace_back(p.x_m, p.y_m);
            canvas.DrawSeries(est);
          }
        }
      }
      Set(&seq, "name", trace.stem().string());
      Set(&seq, "floor", floor->name);
      Set(&seq, "waypoints", static_cast<double>(wps->size()));
      Set(&seq, "duration_s", wps->empty() ? 0.0 : NsToS(wps->back().t_ns - wps->front().t_ns));
      Set(&seq, "imu_samples", static_cast<double>(ms.imu_out));
      Set(&seq, "gyro_missing", static_cast<double>(ms.gyro_missing));
      Set(&seq, "mag_missing", static_cast<double>(ms.mag_missing));
      Set(&seq, "out_of_order_dropped", static_cast<double>(ms.out_of_order_dropped));
      Set(&seq, "beacon_scans", static_cast<double>(scans));
      Set(&seq, "heading_legs", static_cast<double>(err.size()));
      Set(&seq, "android_walking_heading_rmse_deg", RmsDeg(err));
      Set(&seq, "attitude_walking_heading_rmse_deg", RmsDeg(our_err));
      Set(&seq, "walking_heading_rmse_deg", RmsDeg(principal_err));
      Set(&seq, "walking_heading_paper_rmse_deg", RmsDeg(paper_err));
      Set(&seq, "walking_direction_rmse_deg", RmsDeg(direction_err));
      Set(&seq, "detected_steps", static_cast<double>(run.detector.steps()));
      Append(&result, "sequences", std::move(seq));
      ++traces;
    }
    if (!o.plots_dir.empty()) {
      std::string name = floor->name;
      std::replace(name.begin(), name.end(), '/', '_');
      absl::Status st =
          canvas.Write((fs::path(o.plots_dir) / absl::StrCat("ilc_", name, "_truth.png")).string(),
                       absl::StrCat("ILC ", floor->name, ": surveyed waypoint tracks"));
      if (!st.ok()) return st;
    }
  }
  Struct* summary = Child(&result, "summary");
  Set(summary, "sequences", static_cast<double>(traces));
  Set(summary, "floors", static_cast<double>(floors.size()));
  Set(summary, "waypoints", static_cast<double>(waypoints_total));
  // Waypoints in the accessible area (GeoJSON outline minus shops).
  Set(summary, "waypoints_accessible_fraction",
      waypoints_checked ? static_cast<double>(waypoints_free) / waypoints_checked : 0.0);
  Set(summary, "waypoints_inside_floor_fraction",
      waypoints_total ? static_cast<double>(waypoints_inside) / waypoints_total : 0.0);
  Struct* android = Child(Child(summary, "peers"), "android_rotation_vector");
  Set(android, "heading_legs", static_cast<double>(all_heading_err.size()));
  Set(android, "walking_heading_rmse_deg", RmsDeg(all_heading_err));
  // Ours on the same legs: the AHRS's device +y azimuth (the phone is held
  // flat in front) and the two walking-heading estimators.
  Set(summary, "attitude_walking_heading_rmse_deg", RmsDeg(all_our_err));
  Set(summary, "walking_heading_rmse_deg", RmsDeg(all_principal_err));
  Set(summary, "walking_heading_paper_rmse_deg", RmsDeg(all_paper_err));
  Set(summary, "walking_direction_rmse_deg", RmsDeg(all_direction_err));
  Set(summary, "detected_steps", static_cast<double>(all_steps));
  // Estimated / surveyed leg length (legs >= 3 m). Straight-line legs are a
  // lower bound on the walked distance, so ratios slightly above 1 are right.
  Set(summary, "step_length_legs", static_cast<double>(length_ratio_eq10.size()));
  Set(summary, "step_length_ratio_median_eq10", ComputeErrorStats(length_ratio_eq10).p50);
  Set(summary, "step_length_ratio_median_weinberg", ComputeErrorStats(length_ratio_weinberg).p50);
  table.Write(summary);
  if (!o.plots_dir.empty()) {
    absl::Status st =
        WriteCdfPlot((fs::path(o.plots_dir) / "ilc_position_error_cdf.png").string(),
                     "ILC: position error at waypoints", "error (m)", table.Cdfs(o.filters));
    if (!st.ok()) return st;
  }
  return result;
}

// --------------------------------------------------------- oxford-steps --
absl::StatusOr<Struct> RunOxford(const AccuracyOptions& o) {
  Struct result;
  std::vector<std::string> skipped;
  absl::StatusOr<std::vector<StepWalk>> walks = LoadStepWalks(o.data_dir, &skipped);
  if (!walks.ok()) return walks.status();
  for (const std::string& name : skipped) AppendString(&result, "skipped_walks", name);
  const std::vector<int64_t> detected = CountSteps(*walks, o.step_detector);
  std::map<std::string, MeanOf> per_placement, ours_per_placement;
  std::map<std::string, std::map<std::string, MeanOf>> per_walker;
  int64_t truth_total = 0;
  double app_sum = 0, ours_sum = 0;
  int app_walks = 0;
  for (size_t i = 0; i < walks->size(); ++i) {
    const StepWalk& w = (*walks)[i];
    const StepCountResult ours{detected[i], w.truth_steps};
    Struct seq;
    Set(&seq, "name", w.name);
    Set(&seq, "walker", w.walker);
    Set(&seq, "placement", w.placement);
    Set(&seq, "duration_s",
        w.samples.size() > 1 ? NsToS(w.samples.back().t_ns - w.samples.front().t_ns) : 0.0);
    Set(&seq, "samples", static_cast<double>(w.samples.size()));
    Set(&seq, "out_of_order_dropped", static_cast<double>(w.out_of_order_dropped));
    Set(&seq, "zero_rows_skipped", static_cast<double>(w.zero_rows_skipped));
    Set(&seq, "truth_steps", static_cast<double>(w.truth_steps));
    Set(&seq, "detected_steps", static_cast<double>(ours.detected));
    Set(&seq, "step_count_accuracy", ours.accuracy());
    if (w.app_steps >= 0) {
      const StepCountResult app{w.app_steps, w.truth_steps};
      Set(&seq, "app_steps", static_cast<double>(app.detected));
      Set(&seq, "app_step_count_accuracy", app.accuracy());
      per_placement[w.placement].Add(app.accuracy());
      app_sum += app.accuracy();
      ++app_walks;
    }
    Append(&result, "sequences", std::move(seq));
    ours_per_placement[w.placement].Add(ours.accuracy());
    per_walker[w.walker][w.placement].Add(ours.accuracy());
    truth_total += w.truth_steps;
    ours_sum += ours.accuracy();
  }
  const int files = static_cast<int>(walks->size());
  Struct* summary = Child(&result, "summary");
  Set(summary, "sequences", files);
  Set(summary, "truth_steps", static_cast<double>(truth_total));
  Set(summary, "step_count_accuracy", ours_sum / files);
  Set(summary, "mean_placement_accuracy", MeanPlacementAccuracy(*walks, detected));
  Struct* ours_pp = Child(summary, "per_placement");
  for (const auto& [name, m] : ours_per_placement) {
    Set(Child(ours_pp, name), "step_count_accuracy", m.mean());
    Set(Child(ours_pp, name), "walks", m.n);
  }
  for (const auto& [walker, table] : per_walker) {
    Struct* pw = Child(Child(Child(summary, "per_walker"), walker), "per_placement");
    for (const auto& [name, m] : table) Set(Child(pw, name), "step_count_accuracy", m.mean());
  }
  if (app_walks > 0) {
    Struct* app = Child(Child(summary, "peers"), "oxford_app");
    Set(app, "step_count_accuracy", app_sum / app_walks);
    Struct* pp = Child(app, "per_placement");
    for (const auto& [name, m] : per_placement)
      Set(Child(pp, name), "step_count_accuracy", m.mean());
  }
  return result;
}

// ----------------------------------------------------------------- ipin --
absl::StatusOr<Struct> RunIpin(const AccuracyOptions& o) {
  Struct result;
  int files = 0;
  int64_t landmarks_total = 0;
  // The published layout keeps the logfiles in training/ (and the
  // competition's other folders) beside READMEs: take every *.txt below
  // data_dir that is a logfile, and list what was skipped.
  std::vector<fs::path> candidates;
  std::error_code ec;
  for (fs::recursive_directory_iterator it(o.data_dir, ec), end; !ec && it != end;
       it.increment(ec)) {
    if (it->is_regular_file(ec) && it->path().extension() == ".txt") {
      candidates.push_back(it->path());
    }
  }
  if (ec) return absl::NotFoundError(absl::StrCat(o.data_dir, ": ", ec.message()));
  std::sort(candidates.begin(), candidates.end());
  for (const fs::path& file : candidates) {
    if (!io::LooksLikeIpinLogfile(file.string())) {
      AppendString(&result, "skipped_files", fs::relative(file, o.data_dir).string());
      continue;
    }
    absl::StatusOr<std::vector<io::IpinLandmark>> marks = io::ReadIpinLandmarks(file.string());
    if (!marks.ok()) return marks.status();
    absl::StatusOr<std::unique_ptr<io::IpinReader>> reader = io::IpinReader::Open(file.string());
    if (!reader.ok()) return reader.status();
    io::IpinReader* raw = reader->get();
    ImuMerger merger(*std::move(reader));
    SensorEvent e;
    while (true) {
      absl::StatusOr<bool> got = merger.Next(&e);
      if (!got.ok()) return got.status();
      if (!*got) break;
    }
    Struct seq;
    Set(&seq, "name", file.stem().string());
    Set(&seq, "landmarks", static_cast<double>(marks->size()));
    Set(&seq, "imu_samples", static_cast<double>(merger.stats().imu_out));
    Set(&seq, "other_events", static_cast<double>(merger.stats().other_out));
    Struct* types = Child(&seq, "lines_by_type");
    for (const auto& [t, n] : raw->stats().lines_by_type) Set(types, t, static_cast<double>(n));
    Append(&result, "sequences", std::move(seq));
    landmarks_total += static_cast<int64_t>(marks->size());
    ++files;
  }
  if (files == 0)
    return absl::NotFoundError(
        absl::StrCat(o.data_dir, ": no IPIN logfiles (*.txt with ACCE;/GYRO;/POSI; lines)"));
  Struct* summary = Child(&result, "summary");
  Set(summary, "sequences", files);
  Set(summary, "landmarks", static_cast<double>(landmarks_total));
  return result;
}

// ------------------------------------------------------------------ sim --
absl::StatusOr<Struct> RunSim(const AccuracyOptions& o) {
  Struct result;
  std::vector<double> fix_err_all;
  int64_t steps_truth_all = 0, steps_detected_all = 0;
  std::map<std::string, StepCountResult> mode_steps_all;
  const sim::OfficeLayout& office = sim::BuiltInOffice();
  absl::StatusOr<std::vector<FilterConfig>> filter_configs = SuiteFilters(o);
  if (!filter_configs.ok()) return filter_configs.status();
  const std::vector<FilterConfig>& configs = *filter_configs;
  absl::StatusOr<CarryingModeClassifier> modes = LoadModes(o);
  if (!modes.ok()) return modes.status();
  const filter::MapContext map_context(sim::OfficeFloorMap());
  FilterTable table;
  for (int k = 0; k < o.sim_seeds; ++k) {
    sim::SimOptions so;
    so.seed = o.first_seed + k;
    so.duration_s = o.sim_duration_s;
    std::string err;
    if (!so.IsValid(&err)) return absl::InvalidArgumentError(err);
    sim::Simulator sim(so);
    sim::SimEvent e;
    PoseTruth last_truth;
    bool have_truth = false;
    std::vector<double> fix_err;
    int64_t steps = 0, imu = 0;
    double walked = 0;
    std::map<std::string, int64_t> mode_samples;
    PlotSeries track{"truth", PlotColor(0), {}, false};
    PlotSeries fixes{"beacon fixes", PlotColor(1), {}, true};
    int64_t next_plot_ns = 0;
    StepDetector detector;
    std::map<std::string, StepCountResult> mode_steps;  // by the truth mode
    CarryingMode current = CarryingMode::kUnknown;
    while (sim.Next(&e)) {
      if (const auto* p = std::get_if<PoseTruth>(&e)) {
        last_truth = *p;
        have_truth = true;
        ++mode_samples[std::string(CarryingModeName(p->mode))];
        current = p->mode;
        if (p->t_ns >= next_plot_ns) {
          track.points.emplace_back(p->position_m.x(), p->position_m.y());
          next_plot_ns = p->t_ns + 500'000'000;
        }
      } else if (const auto* s = std::get_if<StepTruth>(&e)) {
        ++mode_steps[std::string(CarryingModeName(current))].truth;
        ++steps;
        walked += s->length_m;
      } else if (const auto* f = std::get_if<BeaconFix>(&e)) {
        if (have_truth) {
          fix_err.push_back(
              std::hypot(f->x_m - last_truth.position_m.x(), f->y_m - last_truth.position_m.y()));
        }
        fixes.points.emplace_back(f->x_m, f->y_m);
      } else if (const auto* sample = std::get_if<ImuSample>(&e)) {
        ++imu;
        if (detector.Update(*sample)) ++mode_steps[std::string(CarryingModeName(current))].detected;
      }
    }
    Struct seq;
    Set(&seq, "name", absl::StrCat("sim-seed", so.seed));
    Set(&seq, "seed", static_cast<double>(so.seed));
    Set(&seq, "duration_s", so.duration_s);
    Set(&seq, "truth_steps", static_cast<double>(steps));
    Set(&seq, "detected_steps", static_cast<double>(detector.steps()));
    Set(&seq, "step_count_accuracy", StepCountResult{detector.steps(), steps}.accuracy());
    for (const auto& [m, r] : mode_steps) {
      Set(Child(Child(&seq, "per_mode"), m), "step_count_accuracy", r.accuracy());
      StepCountResult& all = mode_steps_all[m];
      all.detected += r.detected;
      all.truth += r.truth;
    }
    steps_truth_all += steps;
    steps_detected_all += detector.steps();
    Set(&seq, "walked_m", walked);
    Set(&seq, "imu_and_mag_samples", static_cast<double>(imu));
    Struct* mode_fraction = Child(&seq, "mode_fraction");
    int64_t total = 0;
    for (const auto& [m, n] : mode_samples) total += n;
    for (const auto& [m, n] : mode_samples)
      Set(mode_fraction, m, static_cast<double>(n) / std::max<int64_t>(1, total));
    SetStats(Child(&seq, "beacon_fix_error"), "", ComputeErrorStats(fix_err), "m");
    // Positioning: the Table-5 analogue walk of the same seed.
    SimWalkOptions wo;
    wo.seed = so.seed;
    wo.duration_s = o.sim_duration_s;
    absl::StatusOr<SimWalk> walk = SimulatePositioningWalk(wo);
    if (!walk.ok()) return walk.status();
    FeedOptions feed;
    feed.use_fixes = false;  // fixes from the raw scans and the map's beacons
    Set(&seq, "positioning_walked_m", walk->walked_m);
    FloorCanvas tracks(cv::Mat(), office.width_m, office.height_m, 12.0);
    for (const auto& w : office.walls) tracks.DrawSegment(w.a, w.b, {0, 0, 0}, 2);
    PlotSeries truth_series{"truth", PlotColor(0), {}, false};
    for (size_t i = 0; i < walk->truth.size(); i += 50)
      truth_series.points.emplace_back(walk->truth[i].x_m, walk->truth[i].y_m);
    tracks.DrawSeries(truth_series);
    int color = 1;
    for (const FilterConfig& c : configs) {
      PositioningInput in;
      in.events = &walk->events;
      in.truth = &walk->truth;
      in.feed = feed;
      absl::StatusOr<PositioningRun> run = RunPositioning(in, map_context, &*modes, c, walk->user);
      if (!run.ok()) return run.status();
      table.Add(c.name, *run, &seq);
      if (c.name.find('-') != std::string::npos) continue;  // ablations: numbers only
      PlotSeries est{c.name, PlotColor(color++), {}, false};
      for (const PositionEstimate& p : run->track) est.points.emplace_back(p.x_m, p.y_m);
      tracks.DrawSeries(est);
    }
    if (!o.plots_dir.empty()) {
      absl::Status st = tracks.Write(
          (fs::path(o.plots_dir) / absl::StrCat("sim_seed", so.seed, "_tracks.png")).string(),
          absl::StrCat("sim seed ", so.seed, ": estimated tracks"));
      if (!st.ok()) return st;
    }
    Append(&result, "sequences", std::move(seq));
    fix_err_all.insert(fix_err_all.end(), fix_err.begin(), fix_err.end());
    if (!o.plots_dir.empty()) {
      FloorCanvas canvas(cv::Mat(), office.width_m, office.height_m, 12.0);
      for (const auto& w : office.walls) canvas.DrawSegment(w.a, w.b, {0, 0, 0}, 2);
      canvas.DrawSeries(fixes);
      canvas.DrawSeries(track);
      absl::Status st = canvas.Write(
          (fs::path(o.plots_dir) / absl::StrCat("sim_seed", so.seed, "_truth.png")).string(),
          absl::StrCat("sim seed ", so.seed, ": truth and beacon fixes"));
      if (!st.ok()) return st;
    }
  }
  Struct* summary = Child(&result, "summary");
  Set(summary, "sequences", o.sim_seeds);
  Set(summary, "step_count_accuracy",
      StepCountResult{steps_detected_all, steps_truth_all}.accuracy());
  for (const auto& [m, r] : mode_steps_all) {
    Set(Child(Child(summary, "per_mode"), m), "step_count_accuracy", r.accuracy());
  }
  SetStats(Child(summary, "beacon_fix_error"), "", ComputeErrorStats(fix_err_all), "m");
  table.Write(summary);
  if (!o.plots_dir.empty()) {
    absl::Status st =
        WriteCdfPlot((fs::path(o.plots_dir) / "sim_position_error_cdf.png").string(),
                     "sim: position error at every step", "error (m)", table.Cdfs(o.filters));
    if (!st.ok()) return st;
  }
  if (!o.plots_dir.empty()) {
    PlotSeries s{"beacon fixes", PlotColor(1), {}, false};
    for (double v : fix_err_all) s.points.emplace_back(v, 0);
    absl::Status st = WriteCdfPlot((fs::path(o.plots_dir) / "sim_beacon_fix_cdf.png").string(),
                                   "sim: beacon fix error", "error (m)", {s});
    if (!st.ok()) return st;
  }
  return result;
}

}  // namespace

const std::vector<std::string>& AccuracySuites() {
  static const auto* suites =
      new std::vector<std::string>{"sim", "ilc", "ipin", "inria", "oxford-steps"};
  return *suites;
}

namespace {
// Reads one walk's accelerometer through the merger (which drops, and
// counts, non-increasing timestamps).
absl::Status ReadStepWalk(const std::string& path, io::OxfordFormat format, StepWalk* w) {
  absl::StatusOr<std::unique_ptr<io::OxfordReader>> reader = io::OxfordReader::Open(path, format);
  if (!reader.ok()) return reader.status();
  io::OxfordReader* raw = reader->get();
  ImuMerger merger(*std::move(reader));
  SensorEvent e;
  while (true) {
    absl::StatusOr<bool> got = merger.Next(&e);
    if (!got.ok()) return got.status();
    if (!*got) break;
    if (const auto* s = std::get_if<ImuSample>(&e)) w->samples.push_back(*s);
  }
  w->out_of_order_dropped = merger.stats().out_of_order_dropped;
  w->zero_rows_skipped = raw->zero_rows_skipped();
  return absl::OkStatus();
}
}  // namespace

absl::StatusOr<std::vector<StepWalk>> LoadStepWalks(const std::string& dir,
                                                    std::vector<std::string>* skipped) {
  std::vector<StepWalk> walks;
  if (!fs::is_directory(dir)) return absl::NotFoundError(absl::StrCat(dir, ": not a directory"));
  const fs::path stats = fs::path(dir) / "stats.csv";
  if (fs::exists(stats)) {
    absl::StatusOr<std::vector<io::OxfordWalk>> rows = io::ReadOxfordStats(stats.string());
    if (!rows.ok()) return rows.status();
    for (const io::OxfordWalk& row : *rows) {
      const fs::path acc = fs::path(dir) / row.dir / "accelerometer.csv";
      if (!fs::exists(acc)) {
        skipped->push_back(row.dir);
        continue;
      }
      StepWalk w;
      w.name = row.dir;
      w.walker = row.user;
      w.placement = row.placement;
      w.truth_steps = row.steps;
      if (absl::Status s = ReadStepWalk(acc.string(), io::OxfordFormat::kOptimisation, &w); !s.ok())
        return s;
      walks.push_back(std::move(w));
    }
  } else {
    for (const fs::path& file : SortedEntries(dir, false, ".csv")) {
      absl::StatusOr<io::OxfordSteps> steps = io::ReadOxfordSteps(file.string());
      if (!steps.ok()) return steps.status();
      StepWalk w;
      w.name = file.stem().string();
      w.walker = w.name.substr(0, w.name.find('_'));
      w.placement = steps->placement;
      w.truth_steps = steps->truth_total;
      w.app_steps = steps->algorithm_total;
      if (absl::Status s = ReadStepWalk(file.string(), io::OxfordFormat::kValidation, &w); !s.ok())
        return s;
      walks.push_back(std::move(w));
    }
  }
  if (walks.empty()) {
    return absl::NotFoundError(absl::StrCat(
        dir, ": no Oxford step walks (user*_<placement>_*.csv, or stats.csv with walk folders)"));
  }
  return walks;
}

std::vector<int64_t> CountSteps(const std::vector<StepWalk>& walks,
                                const StepDetectorSettings& settings) {
  std::vector<int64_t> out;
  out.reserve(walks.size());
  for (const StepWalk& w : walks) {
    StepDetector d(settings);
    for (const ImuSample& s : w.samples) d.Update(s);
    out.push_back(d.steps());
  }
  return out;
}

std::map<std::string, double> PlacementAccuracies(const std::vector<StepWalk>& walks,
                                                  const std::vector<int64_t>& detected) {
  std::map<std::string, MeanOf> per;
  for (size_t i = 0; i < walks.size(); ++i) {
    per[walks[i].placement].Add(StepCountResult{detected[i], walks[i].truth_steps}.accuracy());
  }
  std::map<std::string, double> out;
  for (const auto& [name, m] : per) out[name] = m.mean();
  return out;
}

double MeanPlacementAccuracy(const std::vector<StepWalk>& walks,
                             const std::vector<int64_t>& detected) {
  const std::map<std::string, double> per = PlacementAccuracies(walks, detected);
  double sum = 0;
  for (const auto& [name, acc] : per) sum += acc;
  return per.empty() ? 0 : sum / static_cast<double>(per.size());
}

absl::StatusOr<StepLengthFit> FitStepLengthOnSimulation(const StepDetectorSettings& detector,
                                                        int walkers, double duration_s,
                                                        uint64_t first_seed) {
  std::string err;
  if (!detector.IsValid(&err)) return absl::InvalidArgumentError(err);
  if (walkers < 1 || walkers > 1000) return absl::InvalidArgumentError("walkers in [1, 1000]");
  std::vector<Eigen::Vector3d> rows;  // (f, var, 1) per matched step
  std::vector<double> lengths;
  std::vector<DetectedStep> matched;
  for (int w = 0; w < walkers; ++w) {
    for (CarryingMode mode : {CarryingMode::kHandheld, CarryingMode::kCalling,
                              CarryingMode::kSwinging, CarryingMode::kPocket}) {
      sim::SimOptions so;
      so.seed = first_seed + static_cast<uint64_t>(w);
      so.duration_s = duration_s;
      so.modes = {{0, mode}};
      if (!so.IsValid(&err)) return absl::InvalidArgumentError(err);
      sim::Simulator simulator(so);
      StepDetector steps(detector);
      std::vector<StepTruth> truth;
      std::vector<DetectedStep> found;
      sim::SimEvent e;
      while (simulator.Next(&e)) {
        if (const auto* t = std::get_if<StepTruth>(&e)) {
          truth.push_back(*t);
        } else if (const auto* imu = std::get_if<ImuSample>(&e)) {
          if (std::optional<DetectedStep> st = steps.Update(*imu)) found.push_back(*st);
        }
      }
      for (const DetectedStep& st : found) {
        if (st.frequency_hz <= 0 || truth.empty()) continue;
        auto it = std::lower_bound(truth.begin(), truth.end(), st.t_ns,
                                   [](const StepTruth& t, int64_t v) { return t.t_ns < v; });
        if (it == truth.end() ||
            (it != truth.begin() && st.t_ns - (it - 1)->t_ns < it->t_ns - st.t_ns))
          --it;
        if (std::llabs(it->t_ns - st.t_ns) > 250'000'000) continue;
        rows.emplace_back(st.frequency_hz, st.accel_variance, 1.0);
        lengths.push_back(it->length_m);
        matched.push_back(st);
      }
    }
  }
  if (rows.size() < 10) return absl::FailedPreconditionError("fewer than 10 matched steps");
  Eigen::MatrixXd a(rows.size(), 3);
  Eigen::VectorXd b(rows.size());
  for (size_t i = 0; i < rows.size(); ++i) {
    a.row(i) = rows[i].transpose();
    b(i) = lengths[i];
  }
  const Eigen::Vector3d p = a.colPivHouseholderQr().solve(b);
  StepLengthFit fit;
  fit.model.alpha_m_per_hz = p(0);
  fit.model.beta_m_per_var = p(1);
  fit.model.gamma_m = p(2);
  double sum2 = 0;
  for (size_t i = 0; i < matched.size(); ++i) {
    const double r = fit.model.Length(matched[i]) - lengths[i];
    sum2 += r * r;
  }
  fit.steps = static_cast<int64_t>(matched.size());
  fit.rms_m = std::sqrt(sum2 / matched.size());
  return fit;
}

bool AccuracyOptions::IsValid(std::string* error) const {
  const auto& s = AccuracySuites();
  if (std::find(s.begin(), s.end(), suite) == s.end()) {
    *error = absl::StrCat("unknown suite '", suite, "' (one of: ", absl::StrJoin(s, ", "), ")");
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
  if (ahrs != "madgwick" && ahrs != "eskf") {
    *error = absl::StrCat("ahrs must be madgwick or eskf, got '", ahrs, "'");
    return false;
  }
  if (std::string wd; !walking_direction.IsValid(&wd)) {
    *error = absl::StrCat("walking direction: ", wd);
    return false;
  }
  if (sim_seeds < 1 || sim_seeds > 1000) {
    *error = "sim_seeds must be in [1, 1000]";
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
  if (absl::Status s = MaybePlotDir(options); !s.ok()) return s;
  absl::StatusOr<Struct> r;
  if (options.suite == "inria") {
    r = RunInria(options);
  } else if (options.suite == "ilc") {
    r = RunIlc(options);
  } else if (options.suite == "oxford-steps") {
    r = RunOxford(options);
  } else if (options.suite == "ipin") {
    r = RunIpin(options);
  } else {
    r = RunSim(options);
  }
  if (!r.ok()) return r.status();
  Set(&*r, "suite", options.suite);
  Set(&*r, "data_dir", options.data_dir);
  Set(&*r, "schema_version", 1.0);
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
