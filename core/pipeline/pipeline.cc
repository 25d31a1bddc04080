#include "core/pipeline/pipeline.h"

#include <cmath>

#include "absl/strings/str_cat.h"
#include "core/geometry.h"

namespace headway {
namespace {

constexpr char kSnapshotMagic[] = "HWPIPE";
constexpr uint32_t kSnapshotVersion = 1;
constexpr size_t kHistorySteps = 24;  // look-back + eq. (14) windows
constexpr size_t kMaxCheckpoints = 2;

bool Finite(const Eigen::Vector3d& v) { return v.allFinite() && v.cwiseAbs().maxCoeff() < 1e6; }

}  // namespace

absl::string_view FilterKindName(FilterKind kind) {
  switch (kind) {
    case FilterKind::kMpf:
      return "mpf";
    case FilterKind::kOpf:
      return "opf";
    case FilterKind::kKf:
      return "kf";
    case FilterKind::kPdr:
      return "pdr";
  }
  return "?";
}

bool ParseFilterKind(absl::string_view name, FilterKind* kind) {
  for (FilterKind k : {FilterKind::kMpf, FilterKind::kOpf, FilterKind::kKf, FilterKind::kPdr}) {
    if (name == FilterKindName(k)) {
      *kind = k;
      return true;
    }
  }
  return false;
}

PipelineOptions PipelineOptions::ForFilter(FilterKind kind) {
  PipelineOptions o;
  o.filter = kind;
  // Eqs. (16-17) feedback is measured but off by default: on the simulated
  // walks the filtered track steers the heading wrong as often as right
  // (docs/positioning.md, ablations).
  o.heading_feedback = false;
  return o;
}

StepDetectorSettings StepSettingsForPositioning() {
  StepDetectorSettings s;
  s.lowpass_hz = 2.0;
  s.relative_threshold = 0.35;
  return s;
}

bool PipelineOptions::IsValid(std::string* error) const {
  std::string e;
  if (filter == FilterKind::kMpf && !mpf.IsValid(&e)) {
    *error = "mpf: " + e;
  } else if (filter == FilterKind::kOpf && !opf.IsValid(&e)) {
    *error = "opf: " + e;
  } else if (filter == FilterKind::kKf && !kf.IsValid(&e)) {
    *error = "kf: " + e;
  } else if (!ahrs.IsValid(&e)) {
    *error = "ahrs: " + e;
  } else if (!online_mag.IsValid(&e)) {
    *error = "online_mag: " + e;
  } else if (!steps.IsValid(&e)) {
    *error = "steps: " + e;
  } else if (!modes.IsValid(&e)) {
    *error = "modes: " + e;
  } else if (!beacon_fix.IsValid(&e)) {
    *error = "beacon_fix: " + e;
  } else if (!feedback.IsValid(&e)) {
    *error = "feedback: " + e;
  } else if (!(max_heading_std_rad > 0)) {
    *error = "max_heading_std_rad must be > 0";
  } else if (!(init_fix_sigma_m > 0)) {
    *error = "init_fix_sigma_m must be > 0";
  } else if (!(max_feedback_rad > 0)) {
    *error = "max_feedback_rad must be > 0";
  } else if (mode_confirm_windows < 1) {
    *error = "mode_confirm_windows must be >= 1";
  } else if (!(max_time_gap_s > 0 && max_time_gap_s < 1e9)) {
    *error = "max_time_gap_s must be in (0, 1e9) s";
  } else if (!(mode_lookback_s > 0 && max_hold_s >= 0 && mode_settle_s >= 0)) {
    *error = "mode_lookback_s must be > 0, max_hold_s and mode_settle_s >= 0";
  } else if (!(stride_max_hz >= 0)) {
    *error = "stride_max_hz must be >= 0";
  } else if (!(mode_memory_s >= 0)) {
    *error = "mode_memory_s must be >= 0";
  } else {
    return true;
  }
  return false;
}

namespace {
// The map's field, unless the options state one.
calib::OnlineMagSettings WithSiteField(calib::OnlineMagSettings s, const filter::MapContext* map) {
  if (s.expected_field_ut == 0 && map != nullptr && map->field_ut > 0) {
    s.expected_field_ut = map->field_ut;
    s.expected_dip_deg = map->dip_deg;
  }
  return s;
}
}  // namespace

Pipeline::Pipeline(const filter::MapContext* map, const CarryingModeClassifier* modes,
                   const PipelineOptions& options, const UserState& user)
    : map_(map),
      modes_(modes),
      options_(options),
      user_(user),
      mag_(user.mag_calibration, WithSiteField(options.online_mag, map)),
      ahrs_(options.ahrs),
      detector_(options.steps),
      mode_detector_(options.mode_confirm_windows) {
  switch (options_.filter) {
    case FilterKind::kMpf: {
      filter::MpfSettings s = options_.mpf;
      s.seed = options_.seed;
      auto mpf = std::make_unique<filter::Mpf>(map_, s, user_.step_model);
      mpf->set_p_record(user_.p_record);
      mpf_ = mpf.get();
      filter_ = std::move(mpf);
      break;
    }
    case FilterKind::kOpf: {
      filter::OpfSettings s = options_.opf;
      s.seed = options_.seed;
      filter_ = std::make_unique<filter::Opf>(map_, s);
      break;
    }
    case FilterKind::kKf:
      filter_ = std::make_unique<filter::Kf>(options_.kf);
      break;
    case FilterKind::kPdr:
      filter_ = std::make_unique<filter::Pdr>();
      break;
  }
  if (modes_) recognizer_.emplace(modes_, options_.modes);
}

void Pipeline::Initialize(const filter::PoseInput& pose) {
  if (mpf_) mpf_->set_mode(mode_detector_.mode());
  filter_->Initialize(pose);
  initialised_ = true;
}

absl::Status Pipeline::CheckNearMap(absl::string_view what, const Eigen::Vector2d& p) const {
  if (map_->Near(p, kInputMarginM)) return absl::OkStatus();
  return absl::InvalidArgumentError(
      absl::StrCat(what, ": position (", p.x(), ", ", p.y(), ") m is not within ", kInputMarginM,
                   " m of the map (x ", map_->lo_m.x(), "..", map_->hi_m.x(), ", y ",
                   map_->lo_m.y(), "..", map_->hi_m.y(), ")"));
}

absl::Status Pipeline::CheckPose(const filter::PoseInput& pose) const {
  if (absl::Status st = CheckNearMap("pose", pose.xy_m); !st.ok()) return st;
  if (!(pose.sigma_m > 0 && pose.sigma_m <= kMaxInputSigmaM))
    return absl::InvalidArgumentError(
        absl::StrCat("pose: sigma_m must be in (0, ", kMaxInputSigmaM, "] m, got ", pose.sigma_m));
  return absl::OkStatus();
}

absl::Status Pipeline::CheckBeaconFix(const BeaconFix& fix) const {
  if (absl::Status st = CheckNearMap("beacon fix", Eigen::Vector2d(fix.x_m, fix.y_m)); !st.ok())
    return st;
  if (!(fix.accuracy_m >= 0 && fix.accuracy_m <= kMaxInputSigmaM))
    return absl::InvalidArgumentError(absl::StrCat("beacon fix: accuracy_m must be in [0, ",
                                                   kMaxInputSigmaM, "] m, got ", fix.accuracy_m));
  return absl::OkStatus();
}

absl::Status Pipeline::CheckBeaconScan(const BeaconScan& scan) {
  for (const BeaconObservation& o : scan.observations) {
    if (!std::isfinite(o.rssi_dbm) || o.rssi_dbm > 50 || o.rssi_dbm < -200)
      return absl::InvalidArgumentError(
          absl::StrCat("beacon scan: RSSI of '", o.id, "' is not a plausible dBm value"));
  }
  return absl::OkStatus();
}

absl::Status Pipeline::SetPose(const filter::PoseInput& pose) {
  if (absl::Status st = CheckPose(pose); !st.ok()) return st;
  ++stats_.pose_inputs;
  Initialize(pose);
  last_.reset();
  return absl::OkStatus();
}

absl::Status Pipeline::AddBeaconFix(const BeaconFix& fix) {
  if (absl::Status st = CheckBeaconFix(fix); !st.ok()) return st;
  ++stats_.beacon_fixes;
  if (!initialised_) {
    // A single fix can be far off (multipath, a blocked beacon): start wide
    // and let the following fixes narrow the cloud.
    Initialize(
        {Eigen::Vector2d(fix.x_m, fix.y_m), std::max(fix.accuracy_m, options_.init_fix_sigma_m)});
    return absl::OkStatus();
  }
  filter_->OnFix(fix);
  return absl::OkStatus();
}

absl::Status Pipeline::AddBeaconScan(const BeaconScan& scan) {
  if (absl::Status st = CheckBeaconScan(scan); !st.ok()) return st;
  std::optional<BeaconFix> fix = filter::FixFromScan(scan, map_->beacons, options_.beacon_fix);
  if (!fix) {
    ++stats_.scans_unusable;
    return absl::OkStatus();
  }
  ++stats_.scan_fixes;
  --stats_.beacon_fixes;  // counted as a scan fix, not a given one
  return AddBeaconFix(*fix);
}

namespace {

// The acceptance rule of one sample after (last_t_ns, last_sensors); on
// success it advances them.
absl::Status CheckSample(const ImuSample& in, int64_t max_gap_ns, int64_t* last_t_ns,
                         uint8_t* last_sensors) {
  if ((in.has_accel && !Finite(in.accel_mps2)) || (in.has_gyro && !Finite(in.gyro_radps)) ||
      (in.has_mag && !Finite(in.mag_ut)))
    return absl::InvalidArgumentError(
        absl::StrCat("IMU sample at t=", in.t_ns, " ns: values must be finite"));
  if (!in.has_accel && !in.has_gyro && !in.has_mag)
    return absl::InvalidArgumentError(
        absl::StrCat("IMU sample at t=", in.t_ns, " ns: no sensor present"));
  // Sensors on their own clocks may share a timestamp; the same sensor
  // twice at one time is a duplicate.
  const uint8_t sensors = in.has_accel | in.has_gyro << 1 | in.has_mag << 2;
  if (in.t_ns < *last_t_ns || (in.t_ns == *last_t_ns && (sensors & *last_sensors) != 0))
    return absl::InvalidArgumentError(absl::StrCat(
        "IMU sample at t=", in.t_ns, " ns ", in.t_ns == *last_t_ns ? "duplicates" : "is before",
        " the previous one (t=", *last_t_ns, " ns)"));
  // Unsigned: in.t_ns >= *last_t_ns here, and the difference of any two
  // int64 values fits in uint64.
  const uint64_t gap_ns = static_cast<uint64_t>(in.t_ns) - static_cast<uint64_t>(*last_t_ns);
  if (*last_t_ns != INT64_MIN && gap_ns > static_cast<uint64_t>(max_gap_ns))
    return absl::InvalidArgumentError(
        absl::StrCat("IMU sample at t=", in.t_ns, " ns is ", gap_ns / 1'000'000'000,
                     " s after the previous one (more than max_time_gap_s ",
                     max_gap_ns / 1'000'000'000, " s): start a new session"));
  *last_sensors = in.t_ns == *last_t_ns ? (*last_sensors | sensors) : sensors;
  *last_t_ns = in.t_ns;
  return absl::OkStatus();
}

}  // namespace

absl::Status Pipeline::CheckImu(const std::vector<ImuSample>& batch) const {
  int64_t t = last_t_ns_;
  uint8_t sensors = last_sensors_;
  for (const ImuSample& s : batch) {
    if (absl::Status st = CheckSample(s, SToNs(options_.max_time_gap_s), &t, &sensors); !st.ok())
      return st;
  }
  return absl::OkStatus();
}

absl::Status Pipeline::AddImu(const ImuSample& in, std::vector<PositionEstimate>* out) {
  if (absl::Status st =
          CheckSample(in, SToNs(options_.max_time_gap_s), &last_t_ns_, &last_sensors_);
      !st.ok())
    return st;
  ++stats_.imu_samples;
  ImuSample s = in;
  const int64_t hold_ns = SToNs(options_.max_hold_s);
  if (s.has_gyro) {
    held_.gyro_radps = s.gyro_radps;
    gyro_t_ns_ = s.t_ns;
  } else if (gyro_t_ns_ != INT64_MIN && s.t_ns - gyro_t_ns_ <= hold_ns) {
    s.gyro_radps = held_.gyro_radps;
    s.has_gyro = true;
  }
  if (s.has_mag) {
    s.mag_ut = CalibrateForAhrs(s.t_ns, s.mag_ut, &mag_, &ahrs_);
    held_.mag_ut = s.mag_ut;
    mag_t_ns_ = s.t_ns;
  } else if (mag_t_ns_ != INT64_MIN && s.t_ns - mag_t_ns_ <= hold_ns) {
    s.mag_ut = held_.mag_ut;
    s.has_mag = true;
  }
  if (!s.has_accel) return absl::OkStatus();  // held for the next accelerometer sample
  const int64_t prev_accel_ns = held_.t_ns;
  held_.t_ns = s.t_ns;
  ahrs_.Update(s);
  if (ahrs_.diagnostics().initialised) {
    const Eigen::Quaterniond& q = ahrs_.attitude();
    // The yaw of the attitude's twist about the vertical: for a phone
    // carried in a fixed way it is the walking heading plus a constant,
    // whatever the tilt (eq. (14) learns the constant).
    const double h = -2 * std::atan2(q.z(), q.w());
    yaw_s_ += std::sin(h);
    yaw_c_ += std::cos(h);
    if (s.has_gyro && prev_accel_ns > 0) {
      const double dt = std::min(0.1, NsToS(s.t_ns - prev_accel_ns));
      const Eigen::Vector3d w = q * (s.gyro_radps - ahrs_.gyro_bias_radps());
      yaw_rotation_rad_ += std::abs(w.z()) * dt;
    }
  }
  if (recognizer_) {
    if (std::optional<CarryingMode> m = recognizer_->Update(s)) {
      const CarryingMode before = mode_detector_.mode();
      if (std::optional<CarryingMode> changed = mode_detector_.Update(*m)) {
        ++stats_.mode_changes;
        if (before == CarryingMode::kUnknown) {
          if (mpf_) mpf_->set_mode(*changed);
        } else if (options_.mode_compensation) {
          change_pending_ = true;
          mode_offset_left_rad_[static_cast<int>(before)] = mode_offset_rad_;
          mode_left_ns_[static_cast<int>(before)] = s.t_ns;
          change_from_ = before;
          change_to_ = *changed;
          change_t_ns_ = s.t_ns;
        }
      }
    }
  }
  if (std::optional<DetectedStep> step = detector_.Update(s)) OnStep(*step, out);
  return absl::OkStatus();
}

void Pipeline::OnStep(const DetectedStep& step, std::vector<PositionEstimate>* out) {
  if (yaw_s_ == 0 && yaw_c_ == 0) {
    ++stats_.steps;
    ++stats_.steps_before_init;  // no attitude yet
    return;
  }
  // Swinging hands and pockets alternate left and right of the walking
  // direction: there the device heading is taken over the gait cycle (two
  // steps); elsewhere over the step, which follows turns without lag.
  const CarryingMode mode = mode_detector_.mode();
  const bool cycle = mode == CarryingMode::kSwinging || mode == CarryingMode::kPocket;
  const double base = WrapPi(
      std::atan2(yaw_s_ + (cycle ? prev_yaw_s_ : 0.0), yaw_c_ + (cycle ? prev_yaw_c_ : 0.0)) +
      map_->map_from_magnetic_rad);
  prev_yaw_s_ = yaw_s_;
  prev_yaw_c_ = yaw_c_;
  yaw_s_ = yaw_c_ = 0;
  // Eq. (17): a turn (no feedback) when the yaw rotated or the heading moved.
  const bool turning = options_.feedback.IsTurn(
      yaw_rotation_rad_, last_base_rad_ ? WrapPi(base - *last_base_rad_) : 0.0);
  yaw_rotation_rad_ = 0;
  last_base_rad_ = base;
  if (cycle && step.frequency_hz > 0 && step.frequency_hz < options_.stride_max_hz) {
    // One detection per stride: two steps, each at twice the cadence.
    DetectedStep half = step;
    half.frequency_hz = 2 * step.frequency_hz;
    half.interval_s = step.interval_s / 2;
    half.t_ns = step.t_ns - SToNs(half.interval_s);
    FilterStep(half, base, turning, out);
    half.t_ns = step.t_ns;
    FilterStep(half, base, turning, out);
    return;
  }
  FilterStep(step, base, turning, out);
}

void Pipeline::FilterStep(const DetectedStep& step, double base, bool turning,
                          std::vector<PositionEstimate>* out) {
  ++stats_.steps;
  ++step_index_;
  const double length = user_.step_model.Length(step);
  if (!initialised_) {
    ++stats_.steps_before_init;
    history_.push_back({step.t_ns, base, base + mode_offset_rad_ + correction_rad_, length,
                        step.frequency_hz, step.accel_variance, turning});
    if (history_.size() > kHistorySteps) history_.pop_front();
    return;
  }
  filter::FilterEstimate fe = filter_->Estimate();
  double h = WrapPi(base + mode_offset_rad_ + correction_rad_);
  filter::StepInput in;
  in.t_ns = step.t_ns;
  in.frequency_hz = step.frequency_hz;
  in.accel_variance = step.accel_variance;
  in.length_m = length;
  in.heading_rad = h;
  in.turning = turning;
  if (options_.mode_compensation && modes_ && !history_.empty() &&
      std::abs(WrapPi(base - history_.back().base_rad)) > options_.mode_jump_rad) {
    StateWriter w;
    filter_->SaveState(&w);
    checkpoints_.push_back({step.t_ns, w.Take()});
    checkpoints_.back().state.shrink_to_fit();  // held for a while: no slack
    if (checkpoints_.size() > kMaxCheckpoints) checkpoints_.pop_front();
  }
  filter_->OnStep(in);
  history_.push_back({step.t_ns, base, h, length, step.frequency_hz, step.accel_variance, turning});
  if (history_.size() > kHistorySteps) history_.pop_front();
  if (change_pending_) ResolveModeChange();
  if (mpf_) {
    if (std::optional<double> d = mpf_->TakeAcceptedOffset()) mode_offset_rad_ -= *d;
  }
  fe = filter_->Estimate();
  if (options_.heading_feedback && !turning && fe.heading_std_rad < options_.max_heading_std_rad) {
    // Eq. (16) with theta_last from the filtered track: move part of the
    // filter's heading bias into the PDR heading.
    // Bounded: the feedback corrects compass error, which is small; a lost
    // cloud must not steer the heading anywhere.
    const double t =
        std::clamp(correction_rad_ + (1 - options_.feedback.alpha) * fe.heading_bias_rad,
                   -options_.max_feedback_rad, options_.max_feedback_rad) -
        correction_rad_;
    correction_rad_ += t;
    filter_->ShiftHeadingBias(t);
    fe.heading_bias_rad -= t;
  }
  PositionEstimate e;
  e.t_ns = step.t_ns;
  e.step = step_index_;
  e.x_m = fe.xy_m.x();
  e.y_m = fe.xy_m.y();
  e.floor = map_->floor;
  e.heading_rad = WrapPi(fe.heading_rad);
  e.heading_std_rad = fe.heading_std_rad;
  e.radius67_m = fe.radius67_m;
  e.radius95_m = fe.radius95_m;
  e.mode = mode_detector_.mode();
  e.particles = fe.particles;
  e.step_length_m = length;
  e.heading_bias_rad = fe.heading_bias_rad;
  last_ = e;
  out->push_back(e);
}

void Pipeline::ResolveModeChange() {
  // Wait for two steps after the confirmation: they give theta_after.
  change_pending_ = false;
  // The change started at the first step (within the look-back window, with
  // four steps before it) that leaves the consensus of the four before it by
  // more than mode_jump_rad; failing that, where the heading jumped most.
  const int64_t from_ns = change_t_ns_ - SToNs(options_.mode_lookback_s);
  const int n = static_cast<int>(history_.size());
  int jump = -1, biggest = -1;
  double best = -1;
  for (int j = 4; j < n - 2; ++j) {
    if (history_[j].t_ns < from_ns) continue;
    ModeChangeOffset probe;
    for (int k = j - 4; k < j; ++k) probe.OnStepHeading(history_[k].base_rad);
    probe.OnModeChange();
    probe.OnStepHeading(history_[j].base_rad);
    probe.OnStepHeading(history_[j].base_rad);
    const std::optional<double> dev = probe.TakeOffset();
    if (dev && std::abs(*dev) > options_.mode_jump_rad) {
      jump = j;
      break;
    }
    const double d = std::abs(WrapPi(history_[j].base_rad - history_[j - 1].base_rad));
    if (d > best) {
      best = d;
      biggest = j;
    }
  }
  if (jump < 0) jump = biggest;
  if (jump < 0) return;
  // Eq. (14): theta_before from the four steps before the jump (the three
  // that agree best), theta_after from the first two steps once the phone
  // has settled (mode_settle_s after the jump; later steps may be a turn).
  int after_start = jump;
  while (after_start < n &&
         history_[after_start].t_ns < history_[jump].t_ns + SToNs(options_.mode_settle_s))
    ++after_start;
  if (after_start + 1 >= n) {
    change_pending_ = true;  // wait for them
    return;
  }
  ModeChangeOffset offset;
  for (int j = jump - 4; j < jump; ++j) offset.OnStepHeading(history_[j].base_rad);
  offset.OnModeChange();
  offset.OnStepHeading(history_[after_start].base_rad);
  offset.OnStepHeading(history_[after_start + 1].base_rad);
  std::optional<double> d = offset.TakeOffset();
  // Back in a mode left moments ago (a misrecognised blip, or the phone
  // checked and put back): its old offset holds, whatever eq. (14) makes of
  // a change that may have happened in a turn. (With motion labels the
  // offsets live in the particles' biases, not in mode_offset_rad_.)
  const int to = static_cast<int>(change_to_);
  const bool labels = mpf_ && options_.mpf.motion_labels;
  if (!labels && !std::isnan(mode_offset_left_rad_[to]) &&
      NsToS(change_t_ns_ - mode_left_ns_[to]) < options_.mode_memory_s) {
    d = WrapPi(mode_offset_rad_ - mode_offset_left_rad_[to]);
    ++stats_.mode_offsets_remembered;
  }
  if (!d) return;
  ++stats_.mode_offsets;
  filter::ModeChange mc;
  mc.from = change_from_;
  mc.to = change_to_;
  mc.offset_rad = *d;
  mc.p_motion = labels ? mpf_->p_record()[static_cast<int>(change_to_)] : 1.0;
  // Without a split the pipeline compensates later headings at once.
  if (!labels) mode_offset_rad_ = WrapPi(mode_offset_rad_ - *d);
  // Through the transition each step is corrected by its own deviation from
  // theta_before (the walker is taken to walk straight, as eq. 14 assumes),
  // after it by the offset.
  const double theta_before =
      std::atan2(
          std::sin(history_[after_start].base_rad) + std::sin(history_[after_start + 1].base_rad),
          std::cos(history_[after_start].base_rad) + std::cos(history_[after_start + 1].base_rad)) -
      *d;
  std::vector<double> own(n, 0.0);
  for (int j = jump; j < n; ++j)
    own[j] = j < after_start ? WrapPi(history_[j].base_rad - theta_before) : *d;
  // Best: re-run the filter from before the jump with corrected headings.
  const Checkpoint* cp = nullptr;
  for (const Checkpoint& c : checkpoints_) {
    if (c.t_ns == history_[jump].t_ns) cp = &c;
  }
  if (cp && options_.mode_retro_correction) {
    StateReader r(cp->state);
    filter_->LoadState(&r);
    filter_->OnModeChange(mc);  // no steps to correct: they are replayed
    for (int j = jump; j < n; ++j) {
      const StepRecord& h = history_[j];
      filter::StepInput in;
      in.t_ns = h.t_ns;
      in.frequency_hz = h.frequency_hz;
      in.accel_variance = h.accel_variance;
      in.length_m = h.length_m;
      // With motion labels the changed set's biases carry the offset.
      in.heading_rad = labels ? h.applied_rad : WrapPi(h.applied_rad - own[j]);
      in.turning = h.turning;
      filter_->OnStep(in);
    }
    ++stats_.mode_replays;
    checkpoints_.clear();
    return;
  }
  for (int j = jump; j < n && options_.mode_retro_correction; ++j)
    mc.since_change.push_back({history_[j].length_m, history_[j].applied_rad, own[j]});
  filter_->OnModeChange(mc);
}

const PipelineStats& Pipeline::stats() const {
  stats_.filter = filter_->counters();
  stats_.mag_rejections = ahrs_.diagnostics().mag_rejections;
  stats_.online_mag = mag_.online().quality();
  return stats_;
}

UserState Pipeline::user_state() const {
  UserState u = user_;
  u.mag_calibration = mag_.Current();
  if (std::optional<StepLengthModel> m = filter_->LearntStepModel()) u.step_model = *m;
  if (mpf_) u.p_record = mpf_->p_record();
  return u;
}

template <typename Self, typename Archive>
void Pipeline::Serialize(Self& p, Archive& a) {
  a(p.ahrs_, p.detector_);
  if (p.recognizer_) a(*p.recognizer_);
  a(p.mode_detector_, *p.filter_, p.initialised_, p.last_t_ns_, p.last_sensors_, p.held_,
    p.gyro_t_ns_, p.mag_t_ns_, p.yaw_s_, p.yaw_c_, p.prev_yaw_s_, p.prev_yaw_c_,
    p.yaw_rotation_rad_, p.correction_rad_, p.last_base_rad_, p.history_, p.checkpoints_,
    p.change_pending_, p.change_from_, p.change_to_, p.change_t_ns_, p.mode_offset_rad_,
    p.step_index_, p.last_);
  auto& st = p.stats_;
  a(st.imu_samples, st.steps, st.steps_before_init, st.beacon_fixes, st.scan_fixes,
    st.scans_unusable, st.mode_changes, st.mode_offsets, st.pose_inputs);
  if constexpr (Archive::kLoading) {
    a.Require(p.history_.size() <= kHistorySteps && p.checkpoints_.size() <= kMaxCheckpoints);
    if (a.failed() || a.at_end()) return;  // written before the online calibration
  }
  a(p.mag_);
  if constexpr (Archive::kLoading) {
    if (a.failed() || a.at_end()) return;  // written before the mode memory
  }
  for (size_t i = 0; i < p.mode_offset_left_rad_.size(); ++i)
    a(p.mode_offset_left_rad_[i], p.mode_left_ns_[i]);
  a(st.mode_offsets_remembered);
}

std::string Pipeline::Snapshot() const {
  StateWriter w;
  w.Raw(kSnapshotMagic, sizeof kSnapshotMagic);
  w(kSnapshotVersion, options_.filter, static_cast<uint8_t>(recognizer_.has_value()), user_);
  Serialize(*this, w);
  return w.Take();
}

absl::StatusOr<std::unique_ptr<Pipeline>> Pipeline::Restore(const std::string& bytes,
                                                            const filter::MapContext* map,
                                                            const CarryingModeClassifier* modes,
                                                            const PipelineOptions& options) {
  StateReader r(bytes);
  char magic[sizeof kSnapshotMagic];
  r.Raw(magic, sizeof magic);
  uint32_t version = 0;
  r.Get(&version);
  if (r.failed() || std::memcmp(magic, kSnapshotMagic, sizeof magic) != 0)
    return absl::DataLossError("not a pipeline snapshot");
  if (version != kSnapshotVersion)
    return absl::FailedPreconditionError(
        absl::StrCat("snapshot version ", version, ", this build reads ", kSnapshotVersion));
  FilterKind kind{};
  r.Get(&kind);
  if (kind != options.filter)
    return absl::FailedPreconditionError(absl::StrCat("snapshot of a ", FilterKindName(kind),
                                                      " pipeline, options ask for ",
                                                      FilterKindName(options.filter)));
  uint8_t has_recognizer = 0;
  r.Get(&has_recognizer);
  if ((has_recognizer != 0) != (modes != nullptr))
    return absl::FailedPreconditionError(
        "snapshot and restore disagree on carrying-mode recognition");
  UserState user;
  r.Get(&user);
  auto p = std::make_unique<Pipeline>(map, modes, options, user);
  Serialize(*p, r);
  if (r.failed() || !r.at_end())
    return absl::DataLossError("pipeline snapshot is truncated or corrupt");
  return p;
}

}  // namespace headway
