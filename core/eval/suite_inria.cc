#include "core/eval/suite_util.h"

#include <cmath>
#include <fstream>
#include <limits>

#include "Eigen/Eigenvalues"
#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_format.h"

namespace headway::eval::suite {
namespace {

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

// An attitude track's errors at each motion-capture frame with an attitude
// (seconds from the walk's first frame): the yaw of device +y (only where +y
// is > 30 deg from vertical), the whole-attitude angle and the tilt (the
// estimated vs the true vertical in the device frame, whatever the yaw).
// No estimate within 50 ms: has_estimate false.
struct FrameError {
  double t_s = 0;
  bool has_estimate = false, has_yaw = false;
  double yaw = 0, attitude = 0, tilt = 0;  // rad
};
std::vector<FrameError> CompareAttitude(const AttitudeTrack& track,
                                        const std::vector<PoseTruth>& truth,
                                        const Eigen::Quaterniond& to_true) {
  std::vector<FrameError> out;
  for (const PoseTruth& p : truth) {
    if (!p.has_attitude) continue;
    FrameError& f = out.emplace_back();
    f.t_s = NsToS(p.t_ns - truth.front().t_ns);
    auto q = InterpolateAttitude(track.t, track.q, p.t_ns, 50'000'000);
    if (!q) continue;
    const Eigen::Quaterniond est = to_true * *q;
    f.has_estimate = true;
    f.attitude = est.angularDistance(p.device_to_map);
    const Eigen::Vector3d a = est.conjugate() * Eigen::Vector3d::UnitZ();
    const Eigen::Vector3d b = p.device_to_map.conjugate() * Eigen::Vector3d::UnitZ();
    f.tilt = std::atan2(a.cross(b).norm(), a.dot(b));
    if (DeviceYElevation(p.device_to_map) < kMaxYElevationRad) {
      f.has_yaw = true;
      f.yaw = WrapPi(DeviceYAzimuth(est) - DeviceYAzimuth(p.device_to_map));
    }
  }
  return out;
}

// The figures' error lists from the frames: every yaw, the yaws from
// `from_s` into the walk on (the start-up left out), every attitude angle.
std::vector<double> Yaws(const std::vector<FrameError>& frames, double from_s = 0) {
  std::vector<double> v;
  for (const FrameError& f : frames)
    if (f.has_yaw && f.t_s >= from_s) v.push_back(f.yaw);
  return v;
}
std::vector<double> AttitudeAngles(const std::vector<FrameError>& frames) {
  std::vector<double> v;
  for (const FrameError& f : frames)
    if (f.has_estimate) v.push_back(f.attitude);
  return v;
}
// The settled figures leave out the walk's first kSettledS: the start-up of
// an AHRS starting at the walk's first sample, with a calibration carried
// from another walk.
constexpr double kSettledS = 30;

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

// The steps positioning moves on (Pipeline::OnStep): in swinging and pocket
// modes a detection below stride_max_hz is a stride, two steps at twice the
// cadence. Here the walk's true mode decides, not the recogniser's.
std::vector<DetectedStep> PositioningSteps(const std::vector<DetectedStep>& detections,
                                           CarryingMode mode, double stride_max_hz) {
  std::vector<DetectedStep> out;
  for (const DetectedStep& d : detections) {
    if (IsStride(d, mode, stride_max_hz)) {
      for (const DetectedStep& half : StrideSteps(d)) out.push_back(half);
    } else {
      out.push_back(d);
    }
  }
  return out;
}

// Estimated / true length over a set of segments, and the RMS of the
// per-segment mean step length's error (m).
struct LengthFit {  // NaN: no segment
  double ratio = std::nan(""), step_rms_m = std::nan(""), true_step_m = std::nan("");
  int64_t segments = 0, steps = 0;
};
LengthFit JudgeLengths(const std::vector<KnownWalk>& walks, const StepLengthModel& model) {
  LengthFit r;
  double est = 0, dist = 0, sq = 0;
  for (const KnownWalk& w : walks) {
    double e = 0;
    for (const DetectedStep& s : w.steps) e += model.Length(s);
    est += e;
    dist += w.distance_m;
    const double n = static_cast<double>(w.steps.size());
    sq += std::pow((e - w.distance_m) / n, 2);
    r.steps += static_cast<int64_t>(w.steps.size());
  }
  r.segments = static_cast<int64_t>(walks.size());
  if (r.segments == 0) return r;
  r.ratio = est / dist;
  r.step_rms_m = std::sqrt(sq / r.segments);
  r.true_step_m = dist / r.steps;
  return r;
}

void SetLengthFit(Struct* s, const LengthFit& f) {
  Set(s, "segments", static_cast<double>(f.segments));
  Set(s, "steps", static_cast<double>(f.steps));
  Set(s, "ratio_eq10", f.ratio);
  Set(s, "segment_step_rms_m", f.step_rms_m);
  Set(s, "true_step_m", f.true_step_m);
}

// One row per motion-capture frame with an attitude: seconds since the
// walk's first frame, ours and Android's yaw (empty where +y is steep or
// there is no estimate) and tilt errors, degrees.
absl::Status WriteAttitudeTrace(const fs::path& path, const std::vector<FrameError>& ours,
                                const std::vector<FrameError>& android) {
  std::ofstream out(path);
  if (!out) return absl::UnavailableError(absl::StrCat(path.string(), ": cannot write"));
  out << "t_s,yaw_error_deg,tilt_error_deg,android_yaw_error_deg,android_tilt_error_deg\n";
  auto cells = [](const FrameError& f) -> std::string {
    if (!f.has_estimate) return ",";
    return absl::StrCat(f.has_yaw ? absl::StrFormat("%.2f", f.yaw * kDegPerRad) : "", ",",
                        absl::StrFormat("%.2f", f.tilt * kDegPerRad));
  };
  for (size_t i = 0; i < ours.size(); ++i) {
    out << absl::StrFormat("%.3f,", ours[i].t_s) << cells(ours[i]) << ',' << cells(android[i])
        << '\n';
  }
  out.close();  // flushes: a full disk shows here
  return out.fail() ? absl::UnavailableError(absl::StrCat(path.string(), ": write failed"))
                    : absl::OkStatus();
}

}  // namespace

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
    // A capture that cannot be read or fitted is listed and not used.
    const std::string set = dir.filename().string();
    absl::StatusOr<std::vector<Eigen::Vector3d>> raw = ReadRawMag(dir);
    if (!raw.ok()) {
      SkipItem(&result, "skipped_captures", set, raw.status());
      continue;
    }
    absl::StatusOr<calib::MagCalibrationReport> rep = calib::CalibrateMagnetometer(*raw);
    if (!rep.ok()) {
      SkipItem(&result, "skipped_captures", set,
               absl::Status(rep.status().code(),
                            absl::StrCat(dir.string(), ": ", rep.status().message())));
      continue;
    }
    absl::StatusOr<Eigen::Vector3d> android = io::ReadInriaAndroidHardIron(dir.string());
    Struct* c = Child(mag_cal, set);
    Set(c, "samples", rep->samples_used);
    Set(c, "variance_reduction_pct", rep->variance_reduction_pct);
    Set(c, "residual_rms_ut", rep->residual_rms_ut);
    Set(c, "field_ut", rep->calibration.field_ut);
    if (android.ok()) {  // Android's own estimate: a comparison, not an input
      Set(c, "hard_iron_distance_to_android_ut", (rep->calibration.hard_iron_ut - *android).norm());
    }
    calibrations[set] = rep->calibration;
    vr_sum += rep->variance_reduction_pct;
    ++n_cal;
  }
  if (n_cal > 0) Set(mag_cal, "variance_reduction_pct", vr_sum / n_cal);
  // What the AHRS starts from: a capture of the walk's phone
  // (calib_mag_<phone>_<day>), else the first capture in the folder (any
  // name), unless --calibration none; auto also tracks the hard iron online.
  auto capture_for = [&](const std::string& phone) -> std::string {
    if (o.calibration == "none" || calibrations.empty()) return "none";
    for (const auto& [name, cal] : calibrations) {
      if (absl::AsciiStrToLower(io::ParseInriaSequenceName(name).phone) ==
          absl::AsciiStrToLower(phone))
        return name;
    }
    return calibrations.begin()->first;
  };
  const std::string capture_name = capture_for("");
  calib::OnlineMagSettings online = SuiteOnlineMag(o, kInriaFieldUt, kInriaDipDeg);
  online.enabled = o.calibration == "auto";
  struct Carried {
    calib::MagCalibration calibration;
    std::string from;  // the walk that learnt it
  };
  std::map<std::string, Carried> carried;  // by walker and phone
  Struct* cal_used = Child(summary, "calibration");
  Set(cal_used, "mode", o.calibration);
  Set(cal_used, "capture", capture_name);
  std::printf("inria: calibration %s, capture %s\n", o.calibration.c_str(), capture_name.c_str());

  // The mode figures are on walks the model was not trained on (its file
  // lists those it was).
  absl::StatusOr<CarryingModeClassifier> classifier = CarryingModeClassifier::Load(
      o.mode_model_path.empty() ? DefaultModeModelPath() : o.mode_model_path);
  if (!classifier.ok()) return classifier.status();
  int64_t heldout_windows = 0, heldout_correct = 0;
  int64_t unseen_windows = 0, unseen_correct = 0;  // walkers the model never saw
  struct ModeAcc {
    int64_t mode_windows = 0, mode_correct = 0;
    std::vector<double> yaw_all, yaw_nodist, yaw_dist, att_all;
    std::vector<double> ours_all, ours_nodist, ours_dist, ours_att;
    std::vector<double> settled_nodist, settled_dist;  // ours after kSettledS
    std::vector<double> android_settled_nodist, android_settled_dist;
    std::vector<double> calibrated_nodist, calibrated_dist;  // ours once calibrated
    std::vector<double> walk_principal, walk_paper;
    std::vector<double> dir_nodist, dir_dist, dir_truth_nodist, dir_truth_dist;
    std::vector<double> dir_const_nodist, dir_const_dist;
  };
  std::map<std::string, ModeAcc> modes;
  std::map<std::string, std::map<std::string, ModeAcc>> user_modes;
  // Motion-capture step-length segments of the walks (not the running ones).
  std::map<std::string, std::vector<KnownWalk>> user_segments;
  std::map<std::string, std::map<std::string, std::vector<KnownWalk>>> user_mode_segments;
  const Eigen::Quaterniond to_true = HeadingRotation(kInriaDeclinationDeg * kPi / 180);
  int sequences = 0;
  // auto carries a walker's calibration from one recording to the next, so
  // the walks run in the order they were recorded (record.properties'
  // StartTime), as a phone's sessions reach the server; in name order when
  // a walk does not say when it was recorded.
  std::vector<fs::path> walks = SortedEntries(o.data_dir, /*dirs=*/true, "");
  std::string order = "recording start";
  {
    std::vector<std::pair<double, fs::path>> timed;
    std::vector<fs::path> untimed;  // captures and folders the loop skips, kept after the walks
    bool by_time = true;
    for (const fs::path& dir : walks) {
      // Only the walks decide the order, not a stray folder.
      if (io::ParseInriaSequenceName(dir.filename().string()).is_calibration ||
          !fs::exists(dir / "groundtruth.csv")) {
        untimed.push_back(dir);
        continue;
      }
      absl::StatusOr<double> t = io::ReadInriaStartTime(dir.string());
      if (!t.ok()) {
        by_time = false;
        order = absl::StrCat("name (", t.status().message(), ")");
        break;
      }
      timed.emplace_back(*t, dir);
    }
    if (by_time) {
      std::stable_sort(timed.begin(), timed.end(),
                       [](const auto& a, const auto& b) { return a.first < b.first; });
      walks.clear();
      for (auto& [t, dir] : timed) walks.push_back(std::move(dir));
      walks.insert(walks.end(), untimed.begin(), untimed.end());
    }
  }
  Set(cal_used, "carry_order", order);
  std::printf("inria: walk order: %s\n", order.c_str());
  for (const fs::path& dir : walks) {
    const io::InriaSequenceInfo info = io::ParseInriaSequenceName(dir.filename().string());
    if (info.is_calibration) continue;
    if (!fs::exists(dir / "groundtruth.csv")) {
      SkipSequence(
          &result, info.name,
          absl::NotFoundError(absl::StrCat((dir / "groundtruth.csv").string(), ": missing")));
      continue;
    }
    if (info.mode == CarryingMode::kUnknown) {
      std::printf("inria: %s: motion '%s' names no carrying mode; not in the mode figures\n",
                  info.name.c_str(), info.motion.c_str());
    }
    // The mode figures judge the model on walks it was not trained on: those
    // its file does not list, or (a file that does not say) the Dist walks.
    const std::vector<std::string>& trained = classifier->trained_on();
    const bool mode_heldout =
        trained.empty() ? info.magnetic_disturbance
                        : std::find(trained.begin(), trained.end(), info.name) == trained.end();
    // A walker none of whose walks trained the model.
    const bool walker_unseen =
        !trained.empty() && std::none_of(trained.begin(), trained.end(), [&](const std::string& t) {
          return absl::StartsWith(t, info.user + "_");
        });
    absl::StatusOr<std::vector<PoseTruth>> truth = io::ReadInriaGroundTruth(dir.string());
    if (truth.ok() && truth->empty()) {
      truth = absl::InvalidArgumentError(
          absl::StrCat((dir / "groundtruth.csv").string(), ": no ground-truth rows"));
    }
    if (!truth.ok()) {
      SkipSequence(&result, info.name, truth.status());
      continue;
    }
    absl::StatusOr<std::unique_ptr<io::InriaReader>> reader = io::InriaReader::Open(dir.string());
    if (!reader.ok()) {
      SkipSequence(&result, info.name, reader.status());
      continue;
    }
    ImuMerger merger(*std::move(reader));
    ModeRecognizer recognizer(&*classifier);
    int64_t windows = 0, correct = 0;
    // auto: a walker's next recording starts from what the last one learnt
    // (as the server's UserState does).
    const std::string carrier = info.user + "_" + info.phone;
    const auto carried_it = carried.find(carrier);
    const std::string walk_capture = capture_for(info.phone);
    std::optional<calib::MagCalibration> capture;
    if (walk_capture != "none") capture = calibrations.at(walk_capture);
    const bool carries = online.enabled && carried_it != carried.end();
    const std::optional<calib::MagCalibration>& start =
        carries ? carried_it->second.calibration : capture;
    const std::string start_name = carries   ? "carried from " + carried_it->second.from
                                   : capture ? "capture " + walk_capture
                                             : "none";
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
    int64_t rejected_since_ns = INT64_MIN;
    // The calibrated figures leave out what comes before the magnetometer
    // has any calibration (a walk from nothing, before its first fit): raw
    // readings with a phone's hard iron give no yaw to judge. From the
    // first motion-capture frame, as FrameError::t_s.
    double calibrated_from_s = std::numeric_limits<double>::infinity();
    double longest_rejection_s = 0;
    // --traces: the calibration and the AHRS's rejection once a second.
    std::string mag_trace;
    int64_t mag_trace_next_ns = INT64_MIN;
    SensorEvent e;
    absl::Status read = absl::OkStatus();
    while (true) {
      absl::StatusOr<bool> got = merger.Next(&e);
      if (!got.ok()) {
        read = got.status();
        break;
      }
      if (!*got) break;
      if (const auto* rv = std::get_if<RotationVectorSample>(&e)) {
        android.t.push_back(rv->t_ns);
        android.q.push_back(rv->device_to_enu);
      } else if (const auto* c = std::get_if<ImuSample>(&e)) {
        // A motion that names no carrying mode has no right answer.
        if (auto mode = recognizer.Update(*c); mode && info.mode != CarryingMode::kUnknown) {
          ++windows;
          correct += *mode == info.mode;
        }
        while (truth_i + 1 < truth->size() && (*truth)[truth_i + 1].t_ns <= c->t_ns) ++truth_i;
        const PoseTruth& pt = (*truth)[truth_i];
        if (pt.has_attitude && std::llabs(pt.t_ns - c->t_ns) < 20'000'000)
          truth_direction.AddSample(*c, pt.device_to_map);
        const size_t steps_before = run.steps.size();
        run.Update(*c);
        if (std::isinf(calibrated_from_s) && run.chain().calibrated())
          calibrated_from_s = NsToS(c->t_ns - truth->front().t_ns);
        if (run.steps.size() > steps_before) {
          if (auto d = truth_direction.OnStep()) {
            truth_direction_t.push_back(run.steps.back().t_ns);
            truth_direction_rad.push_back(*d);
          }
        }
        if (!o.traces_dir.empty() && c->has_mag && c->t_ns >= mag_trace_next_ns) {
          if (mag_trace_next_ns == INT64_MIN) mag_trace_next_ns = c->t_ns;
          mag_trace_next_ns += 1'000'000'000;
          const calib::OnlineMagQuality& q = run.chain().online().quality();
          absl::StrAppendFormat(&mag_trace, "%.3f,%.2f,%.2f,%.2f,%.2f,%.2f,%d,%d,%d,%d,%d\n",
                                NsToS(c->t_ns - truth->front().t_ns), q.offset_ut.x(),
                                q.offset_ut.y(), q.offset_ut.z(), q.field_ut, q.residual_ut,
                                q.samples, static_cast<int>(q.accepted), q.trusted ? 1 : 0,
                                q.stale ? 1 : 0, ahrs.diagnostics().magnetic_rejected ? 1 : 0);
        }
        if (ahrs.diagnostics().initialised) {
          ours.t.push_back(c->t_ns);
          ours.q.push_back(ahrs.attitude());
        }
        // How long the AHRS coasts on the gyro: the longest run of
        // magnetometer samples it rejected.
        if (c->has_mag) {
          if (!ahrs.diagnostics().magnetic_rejected) {
            rejected_since_ns = INT64_MIN;
          } else if (rejected_since_ns == INT64_MIN) {
            rejected_since_ns = c->t_ns;
          } else {
            longest_rejection_s = std::max(longest_rejection_s, NsToS(c->t_ns - rejected_since_ns));
          }
        }
      }
    }
    if (!read.ok()) {
      SkipSequence(&result, info.name, read);
      continue;
    }
    const std::vector<FrameError> android_frames = CompareAttitude(android, *truth, to_true);
    const std::vector<FrameError> our_frames = CompareAttitude(ours, *truth, to_true);
    const std::vector<double> yaw_err = Yaws(android_frames),
                              att_err = AttitudeAngles(android_frames);
    const std::vector<double> our_yaw = Yaws(our_frames), our_att = AttitudeAngles(our_frames);
    const std::vector<double> our_settled = Yaws(our_frames, kSettledS);
    const std::vector<double> android_settled = Yaws(android_frames, kSettledS);
    const std::vector<double> our_calibrated = Yaws(our_frames, calibrated_from_s);
    if (!o.traces_dir.empty()) {  // created by RunAccuracySuite
      const fs::path dir_out(o.traces_dir);
      absl::Status st =
          WriteAttitudeTrace(dir_out / (info.name + "_attitude.csv"), our_frames, android_frames);
      if (!st.ok()) return st;
      const fs::path mag_path = dir_out / (info.name + "_magnetometer.csv");
      std::ofstream mag_out(mag_path);
      mag_out << "t_s,offset_x_ut,offset_y_ut,offset_z_ut,field_ut,residual_ut,readings,"
                 "accepted_fits,trusted,stale,ahrs_rejects_field\n"
              << mag_trace;
      mag_out.close();
      if (mag_out.fail())
        return absl::UnavailableError(absl::StrCat(mag_path.string(), ": cannot write"));
    }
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
    Set(&seq, "phone", info.phone);
    Set(&seq, "calibration_capture", walk_capture);
    Set(&seq, "calibration_start", start_name);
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
    Set(&seq, "attitude_yaw_after_30s_rmse_deg", RmsDeg(our_settled));
    Set(&seq, "android_yaw_after_30s_rmse_deg", RmsDeg(android_settled));
    Set(&seq, "attitude_yaw_calibrated_rmse_deg", RmsDeg(our_calibrated));
    if (!std::isinf(calibrated_from_s)) Set(&seq, "calibrated_from_s", calibrated_from_s);
    Set(&seq, "attitude_rmse_deg", RmsDeg(our_att));
    Set(&seq, "detected_steps", static_cast<double>(run.detector.steps()));
    Set(&seq, "mode_windows", static_cast<double>(windows));
    Set(&seq, "mode_accuracy", windows ? static_cast<double>(correct) / windows : std::nan(""));
    SetBool(&seq, "mode_heldout", mode_heldout);
    Set(&seq, "walking_heading_steps", static_cast<double>(walk_principal.size()));
    Set(&seq, "walking_heading_rmse_deg", RmsDeg(walk_principal));
    Set(&seq, "walking_heading_paper_rmse_deg", RmsDeg(walk_paper));
    // Direction error ignoring the sign (axis only), diagnostic.
    Set(&seq, "walking_axis_rmse_deg", RmsDeg(walk_axis));
    Set(&seq, "walking_direction_steps", static_cast<double>(walk_dir.size()));
    Set(&seq, "walking_direction_rmse_deg", RmsDeg(walk_dir));
    Set(&seq, "walking_direction_truth_attitude_rmse_deg", RmsDeg(walk_dir_truth));
    Set(&seq, "walking_direction_constant_rmse_deg", RmsDeg(walk_dir_const));
    Set(&seq, "mag_rejected_longest_s", longest_rejection_s);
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
    Set(om, "soft_iron_accepted_fits", static_cast<double>(mq.soft_accepted));
    Set(om, "soft_iron_max_axis_deviation",
        (Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(mq.soft_iron).eigenvalues().array() - 1)
            .abs()
            .maxCoeff());
    if (std::optional<calib::MagCalibration> cur = run.chain().Current()) {
      if (online.enabled) {
        carried[carrier] = Carried{*cur, info.name};
      }
      absl::StatusOr<Eigen::Vector3d> phone = io::ReadInriaAndroidHardIron(dir.string());
      if (phone.ok()) {
        Set(om, "hard_iron_distance_to_android_ut", (cur->hard_iron_ut - *phone).norm());
      }
    }
    const std::vector<KnownWalk> segments =
        MocapStepSegments(*truth, PositioningSteps(run.steps, info.mode, o.stride_max_hz));
    SetLengthFit(Child(&seq, "step_length"), JudgeLengths(segments, StepLengthModel()));
    if (!info.running) {
      for (auto* to : {&user_segments[info.user],
                       &user_mode_segments[info.user][std::string(CarryingModeName(info.mode))]})
        to->insert(to->end(), segments.begin(), segments.end());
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
        add(info.magnetic_disturbance ? &m.settled_dist : &m.settled_nodist, our_settled);
        add(info.magnetic_disturbance ? &m.android_settled_dist : &m.android_settled_nodist,
            android_settled);
        add(info.magnetic_disturbance ? &m.calibrated_dist : &m.calibrated_nodist, our_calibrated);
        add(&m.ours_all, our_yaw);
        add(&m.ours_att, our_att);
        add(&m.walk_principal, walk_principal);
        add(&m.walk_paper, walk_paper);
        add(info.magnetic_disturbance ? &m.dir_dist : &m.dir_nodist, walk_dir);
        add(info.magnetic_disturbance ? &m.dir_truth_dist : &m.dir_truth_nodist, walk_dir_truth);
        add(info.magnetic_disturbance ? &m.dir_const_dist : &m.dir_const_nodist, walk_dir_const);
        if (mode_heldout) {
          m.mode_windows += windows;
          m.mode_correct += correct;
        }
      }
    }
    if (!info.running && mode_heldout) {
      heldout_windows += windows;
      heldout_correct += correct;
      if (walker_unseen) {
        unseen_windows += windows;
        unseen_correct += correct;
      }
    }
  }
  if (sequences == 0) {
    return absl::NotFoundError(absl::StrCat(o.data_dir,
                                            ": no readable Inria sequence folders with "
                                            "groundtruth.csv (",
                                            SkippedCount(result), " skipped)"));
  }
  Set(summary, "sequences", sequences);
  Set(summary, "skipped_sequences", static_cast<double>(SkippedCount(result)));
  // Carrying-mode accuracy on the walks the model was not trained on, 2 s windows.
  Set(summary, "mode_accuracy",
      heldout_windows ? static_cast<double>(heldout_correct) / heldout_windows : std::nan(""));
  Set(summary, "mode_accuracy_unseen_walkers",
      unseen_windows ? static_cast<double>(unseen_correct) / unseen_windows : std::nan(""));
  auto write_modes = [](const std::map<std::string, ModeAcc>& table, Struct* per_mode) {
    for (const auto& [name, m] : table) {
      Struct* ms = Child(per_mode, name);
      Set(ms, "yaw_frames", static_cast<double>(m.yaw_all.size()));
      Set(ms, "android_yaw_rmse_deg", RmsDeg(m.yaw_all));
      Set(ms, "android_attitude_rmse_deg", RmsDeg(m.att_all));
      Set(ms, "attitude_yaw_rmse_deg", RmsDeg(m.ours_all));
      Set(ms, "attitude_rmse_deg", RmsDeg(m.ours_att));
      Set(ms, "mode_accuracy",
          m.mode_windows ? static_cast<double>(m.mode_correct) / m.mode_windows : std::nan(""));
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
        Set(sp, "attitude_yaw_after_30s_rmse_deg", RmsDeg(d ? m.settled_dist : m.settled_nodist));
        Set(sp, "android_yaw_after_30s_rmse_deg",
            RmsDeg(d ? m.android_settled_dist : m.android_settled_nodist));
        Set(sp, "attitude_yaw_calibrated_rmse_deg",
            RmsDeg(d ? m.calibrated_dist : m.calibrated_nodist));
        Set(sp, "yaw_frames", static_cast<double>((d ? m.yaw_dist : m.yaw_nodist).size()));
      }
    }
  };
  write_modes(modes, Child(summary, "per_mode"));
  for (const auto& [user, table] : user_modes) {
    write_modes(table, Child(Child(Child(summary, "per_user"), user), "per_mode"));
  }
  // Step length: the shipped eq. (10) defaults on each walker, and a fit on
  // the other walkers judged on each (leave one walker out).
  Struct* length = Child(summary, "step_length");
  auto set_model = [](Struct* s, const StepLengthModel& m) {
    Set(s, "alpha_m_per_hz", m.alpha_m_per_hz);
    Set(s, "beta_m_per_var", m.beta_m_per_var);
    Set(s, "gamma_m", m.gamma_m);
  };
  std::vector<KnownWalk> all_segments;
  for (const auto& [user, segs] : user_segments) {
    Struct* u = Child(Child(length, "per_user"), user);
    SetLengthFit(u, JudgeLengths(segs, StepLengthModel()));
    for (const auto& [mode, ms] : user_mode_segments[user])
      SetLengthFit(Child(Child(u, "per_mode"), mode), JudgeLengths(ms, StepLengthModel()));
    all_segments.insert(all_segments.end(), segs.begin(), segs.end());
  }
  for (const auto& [user, segs] : user_segments) {
    std::vector<KnownWalk> others;
    for (const auto& [other, os] : user_segments)
      if (other != user) others.insert(others.end(), os.begin(), os.end());
    if (others.empty() || segs.empty()) continue;
    absl::StatusOr<StepLengthModel> fit = FitStepLengthModel(others);
    if (!fit.ok()) return fit.status();
    Struct* u = Child(Child(length, "leave_one_walker_out"), user);
    set_model(u, *fit);
    SetLengthFit(u, JudgeLengths(segs, *fit));
    for (const auto& [mode, ms] : user_mode_segments[user])
      SetLengthFit(Child(Child(u, "per_mode"), mode), JudgeLengths(ms, *fit));
  }
  if (!all_segments.empty()) {
    absl::StatusOr<StepLengthModel> fit = FitStepLengthModel(all_segments);
    if (!fit.ok()) return fit.status();
    Struct* f = Child(length, "fit_all_walkers");  // in-sample: a candidate, not a result
    set_model(f, *fit);
    SetLengthFit(f, JudgeLengths(all_segments, *fit));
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

}  // namespace headway::eval::suite

namespace headway::eval {

std::vector<KnownWalk> MocapStepSegments(const std::vector<PoseTruth>& truth,
                                         const std::vector<DetectedStep>& steps) {
  // A swinging hand or a thigh moves the phone back and forth once per
  // stride: the position averaged over one follows the walker.
  constexpr double kStrideS = 1.2, kGridS = 0.1, kSegmentS = 10;
  std::vector<KnownWalk> out;
  if (truth.empty()) return out;
  const int64_t grid_ns = SToNs(kGridS), half_ns = SToNs(kStrideS / 2);
  // Rows the window should hold at the capture's own rate: absent rows count
  // as missing frames, as rows marked invalid do.
  std::vector<double> gaps_s;
  for (size_t i = 1; i < truth.size() && i < 1000; ++i)
    gaps_s.push_back(NsToS(truth[i].t_ns - truth[i - 1].t_ns));
  const double frame_s = gaps_s.empty() ? 0 : ComputeErrorStats(gaps_s).p50;
  const double expected = frame_s > 0 ? kStrideS / frame_s : 0;
  const int64_t per_segment = static_cast<int64_t>(std::lround(kSegmentS / kGridS));
  size_t lo = 0, hi = 0, step_i = 0;  // frames in [t - half, t + half)
  Eigen::Vector2d sum = Eigen::Vector2d::Zero();
  int valid = 0;
  std::optional<Eigen::Vector2d> last;
  KnownWalk seg;
  int64_t seg_points = 0, seg_start_ns = 0;
  auto restart = [&](int64_t t) {
    seg = KnownWalk();
    seg_points = 0;
    seg_start_ns = t;
    last.reset();
  };
  restart(truth.front().t_ns);
  for (int64_t t = truth.front().t_ns + half_ns; t + half_ns <= truth.back().t_ns; t += grid_ns) {
    for (; hi < truth.size() && truth[hi].t_ns < t + half_ns; ++hi) {
      if (truth[hi].has_attitude) sum += truth[hi].position_m.head<2>(), ++valid;
    }
    for (; lo < hi && truth[lo].t_ns < t - half_ns; ++lo) {
      if (truth[lo].has_attitude) sum -= truth[lo].position_m.head<2>(), --valid;
    }
    // Frames missing on one side would shift the mean in time: at most 10 %.
    if (10 * valid < 9 * static_cast<int>(hi - lo) || valid < 0.9 * expected || valid == 0) {
      restart(t);
      continue;
    }
    const Eigen::Vector2d p = sum / valid;
    if (last) seg.distance_m += (p - *last).norm();
    last = p;
    if (seg_points == 0) seg_start_ns = t;
    if (++seg_points == per_segment + 1) {  // kSegmentS of path ends at t
      while (step_i < steps.size() && steps[step_i].t_ns < seg_start_ns) ++step_i;
      for (size_t k = step_i; k < steps.size() && steps[k].t_ns < t; ++k)
        seg.steps.push_back(steps[k]);
      if (seg.steps.size() >= 5) out.push_back(seg);
      restart(t);  // the next segment starts here
      last = p;
      seg_points = 1;
    }
  }
  return out;
}

}  // namespace headway::eval
