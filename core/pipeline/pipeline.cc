#include "core/pipeline/pipeline.h"

#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"
#include "core/geometry.h"

namespace headway {
namespace {

constexpr char kSnapshotMagic[] = "HWPIPE";
constexpr uint32_t kSnapshotVersion = 1;

// Per axis, past any phone's full scale (accelerometers +-16-32 g, gyros
// +-35-70 rad/s, magnetometers +-4,900 uT with their hard iron): what is
// beyond is a glitch or a unit error (a magnetometer in nT), and one such
// sample would upset the AHRS and the step detector's amplitude for tens of
// seconds.
constexpr double kMaxAccelMps2 = 1000, kMaxGyroRadps = 100, kMaxMagUt = 10'000;

absl::Status CheckSensorValue(const ImuSample& in, const Eigen::Vector3d& v, const char* sensor,
                              double limit, const char* unit) {
  if (!v.allFinite())
    return absl::InvalidArgumentError(
        absl::StrCat("IMU sample at t=", in.t_ns, " ns: ", sensor, " values must be finite"));
  if (v.cwiseAbs().maxCoeff() >= limit)
    return absl::InvalidArgumentError(absl::StrCat(
        "IMU sample at t=", in.t_ns, " ns: ", sensor, " value ", v.cwiseAbs().maxCoeff(), " ", unit,
        " is beyond any phone's range (each axis below ", limit, " ", unit, ")"));
  return absl::OkStatus();
}

// Times within +-2^62 ns (146 years) of their epoch, so that the difference
// of any two never overflows; INT64_MIN is also the "no time yet" mark.
constexpr int64_t kMaxAbsTimeNs = int64_t{1} << 62;
inline bool TimeInRange(int64_t t_ns) { return t_ns > -kMaxAbsTimeNs && t_ns < kMaxAbsTimeNs; }

absl::Status CheckTime(absl::string_view what, int64_t t_ns) {
  if (TimeInRange(t_ns)) return absl::OkStatus();
  return absl::InvalidArgumentError(absl::StrCat(what, " at t=", t_ns,
                                                 " ns: times must be within +-", kMaxAbsTimeNs,
                                                 " ns (146 years) of their epoch"));
}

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
  return o;
}

StepDetectorSettings StepSettingsForPositioning() {
  StepDetectorSettings s;
  s.lowpass_hz = 2.0;
  s.relative_threshold = 0.35;
  // Chosen by the mean placement accuracy on oxford-steps-optimisation/
  // (0.9448 -> 0.9695; best of 0.5-0.8 s); oxford-steps/ unchanged (0.9941).
  s.cadence_max_interval_s = 0.7;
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
  } else if (!heading.IsValid(&e)) {
    *error = "heading: " + e;
  } else if (!mode_change.IsValid(&e)) {
    *error = "mode_change: " + e;
  } else if (!barometer.IsValid(&e)) {
    *error = "barometer: " + e;
  } else if (!(stair_step_m > 0 && stair_step_m <= 2)) {
    *error = "stair_step_m must be in (0, 2] m";
  } else if (!(ble_window_s > 0 && ble_window_s <= 60)) {
    *error = "ble_window_s must be in (0, 60] s";
  } else if (!(radio_min_interval_s >= 0 && radio_min_interval_s <= 3600)) {
    *error = "radio_min_interval_s must be in [0, 3600] s";
  } else if (!(ride_gap_s > 0 && ride_gap_s <= 60)) {
    *error = "ride_gap_s must be in (0, 60] s";
  } else if (!(ride_rise_m > 0 && ride_rise_m <= 100)) {
    *error = "ride_rise_m must be in (0, 100] m";
  } else if (radio_floor_votes < 0 || radio_floor_votes > 1000) {
    *error = "radio_floor_votes must be in [0, 1000]";
  } else if (!(transition_radius_m >= 0 && transition_radius_m <= 1000)) {
    *error = "transition_radius_m must be in [0, 1000] m";
  } else if (!(level_change_sigma_m > 0 && level_change_sigma_m <= 100)) {
    *error = "level_change_sigma_m must be in (0, 100] m";
  } else if (!(init_fix_sigma_m > 0)) {
    *error = "init_fix_sigma_m must be > 0";
  } else if (!(max_time_gap_s > 0 && max_time_gap_s < 1e9)) {
    *error = "max_time_gap_s must be in (0, 1e9) s";
  } else if (!(max_hold_s >= 0)) {
    *error = "max_hold_s must be >= 0";
  } else if (!(stride_max_hz >= 0)) {
    *error = "stride_max_hz must be >= 0";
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
      mode_detector_(options.mode_change.confirm_windows),
      heading_(options.heading),
      mode_change_(options.mode_change, modes != nullptr),
      walking_on_(modes != nullptr && options.mode_change.compensation &&
                  options.mode_change.walking_check_rad > 0 &&
                  !(options.filter == FilterKind::kMpf && options.mpf.motion_labels)),
      barometer_(options.barometer),
      ble_window_(options.ble_window_s) {
  barometer_.Reset(map_->floor);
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
  mode_change_.ForgetCheckpoints();
  initialised_ = true;
}

absl::Status Pipeline::CheckNearMap(absl::string_view what, const Eigen::Vector2d& p,
                                    std::optional<int> on_floor) const {
  const filter::MapContext* map = on_floor ? LevelOf(*on_floor) : nullptr;
  if (map == nullptr) map = map_;  // no level of that floor: positions stay on this one
  if (map->Near(p, kInputMarginM)) return absl::OkStatus();
  return absl::InvalidArgumentError(
      absl::StrCat(what, ": position (", p.x(), ", ", p.y(), ") m is not within ", kInputMarginM,
                   " m of the map (x ", map->lo_m.x(), "..", map->hi_m.x(), ", y ", map->lo_m.y(),
                   "..", map->hi_m.y(), ")"));
}

const filter::MapContext* Pipeline::LevelOf(int floor) const {
  if (map_->floor == floor) return map_;
  const filter::MapContext* level = nullptr;
  for (const filter::MapContext* l : levels_) {
    if (l->floor == floor && l->venue == map_->venue) level = l;
  }
  return level;
}

absl::Status Pipeline::CheckPose(const filter::PoseInput& pose, std::optional<int> on_floor) const {
  // A pose that names its floor is on that floor's level (a basement may lie
  // under another part of the venue).
  if (absl::Status st = CheckNearMap("pose", pose.xy_m, pose.floor ? pose.floor : on_floor);
      !st.ok())
    return st;
  if (!(pose.sigma_m > 0 && pose.sigma_m <= kMaxInputSigmaM))
    return absl::InvalidArgumentError(
        absl::StrCat("pose: sigma_m must be in (0, ", kMaxInputSigmaM, "] m, got ", pose.sigma_m));
  if (pose.floor && !(*pose.floor >= -BarometricFloorTracker::kMaxFloor &&
                      *pose.floor <= BarometricFloorTracker::kMaxFloor))
    return absl::InvalidArgumentError(absl::StrCat(
        "pose: floor must be within +-", BarometricFloorTracker::kMaxFloor, ", got ", *pose.floor));
  return absl::OkStatus();
}

absl::Status Pipeline::CheckBeaconFix(const BeaconFix& fix, std::optional<int> on_floor) const {
  if (absl::Status st = CheckTime("beacon fix", fix.t_ns); !st.ok()) return st;
  if (absl::Status st = CheckNearMap("beacon fix", Eigen::Vector2d(fix.x_m, fix.y_m), on_floor);
      !st.ok())
    return st;
  if (!(fix.accuracy_m >= 0 && fix.accuracy_m <= kMaxInputSigmaM))
    return absl::InvalidArgumentError(absl::StrCat("beacon fix: accuracy_m must be in [0, ",
                                                   kMaxInputSigmaM, "] m, got ", fix.accuracy_m));
  return absl::OkStatus();
}

absl::Status Pipeline::CheckBeaconScan(const BeaconScan& scan) {
  if (absl::Status st = CheckTime("beacon scan", scan.t_ns); !st.ok()) return st;
  if (scan.observations.size() > kMaxScanObservations)
    return absl::InvalidArgumentError(absl::StrCat("beacon scan: ", scan.observations.size(),
                                                   " observations, at most ",
                                                   kMaxScanObservations));
  for (const BeaconObservation& o : scan.observations) {
    // Ids are kept (the BLE window, snapshots): bounded like session ids.
    if (o.id.empty() || o.id.size() > kMaxBeaconIdBytes)
      return absl::InvalidArgumentError(absl::StrCat("beacon scan: an observation id must be 1-",
                                                     kMaxBeaconIdBytes, " bytes, got ",
                                                     o.id.size()));
    if (!std::isfinite(o.rssi_dbm) || o.rssi_dbm > 50 || o.rssi_dbm < -200)
      return absl::InvalidArgumentError(
          absl::StrCat("beacon scan: RSSI of '", o.id, "' is not a plausible dBm value"));
    if (!std::isfinite(o.tx_power_dbm) || o.tx_power_dbm > 50 || o.tx_power_dbm < -200)
      return absl::InvalidArgumentError(absl::StrCat(
          "beacon scan: tx power of '", o.id, "' is not a plausible dBm value (0: unknown)"));
  }
  return absl::OkStatus();
}

absl::Status Pipeline::SetPose(const filter::PoseInput& pose) {
  if (absl::Status st = CheckPose(pose); !st.ok()) return st;
  ++stats_.pose_inputs;
  if (pose.floor) barometer_.Reset(*pose.floor);
  FollowFloor(/*reseed=*/false, /*count=*/true);  // the pose is on its floor's level
  Initialize(pose);
  last_.reset();
  return absl::OkStatus();
}

absl::Status Pipeline::CheckPressureTime(const PressureSample& sample,
                                         std::optional<int64_t> imu_t_ns) const {
  if (absl::Status st = CheckTime("pressure", sample.t_ns); !st.ok()) return st;
  // Within max_time_gap_s of the IMU's clock: a reading on another clock
  // (wall time against boot time) would refuse every later one.
  const int64_t ref = last_t_ns_ != INT64_MIN ? last_t_ns_ : imu_t_ns.value_or(INT64_MIN);
  if (ref == INT64_MIN) return absl::OkStatus();  // no IMU time yet to compare with
  const uint64_t gap = AbsDiffNs(sample.t_ns, ref);
  if (static_cast<double>(gap) * 1e-9 > options_.max_time_gap_s)
    return absl::InvalidArgumentError(
        absl::StrCat("pressure at t_ns ", sample.t_ns, " is more than ", options_.max_time_gap_s,
                     " s from the IMU samples (t_ns ", ref, "): another clock?"));
  return absl::OkStatus();
}

absl::Status Pipeline::AddPressure(const PressureSample& sample) {
  absl::Status st = CheckPressureTime(sample);
  if (st.ok()) st = barometer_.Check(sample);
  if (!st.ok()) {
    ++stats_.pressure_refused;
    return st;
  }
  const std::optional<int> before = barometer_.floor();
  barometer_.Update(sample).IgnoreError();  // checked above
  ++stats_.pressure_samples;
  if (before && barometer_.floor() != before) {
    ++stats_.floor_changes;
    FollowFloor(/*reseed=*/true, /*count=*/true);
  }
  return absl::OkStatus();
}

void Pipeline::SetLevels(std::vector<const filter::MapContext*> levels) {
  levels_ = std::move(levels);
  // A restored session's particles are on its floor's level already, and
  // the move was counted when it happened.
  FollowFloor(/*reseed=*/false, /*count=*/false);
}

void Pipeline::FollowFloor(bool reseed, bool count) {
  const filter::MapContext* level = LevelOf(floor());
  if (level == nullptr || level == map_) return;  // no map of that floor: positions stay here
  map_ = level;
  filter_->SetMap(level);
  stats_.level_changes += count;
  if (!reseed || !initialised_) return;
  // Floors change on stairs, in elevators and on escalators.
  const filter::FilterEstimate e = filter_->Estimate();
  filter::PoseInput pose(e.xy_m, std::max(e.radius67_m, options_.level_change_sigma_m));
  double nearest = options_.transition_radius_m;
  for (const Eigen::Vector2d& t : level->transitions) {
    const double d = (t - e.xy_m).norm();
    if (d <= nearest) {
      nearest = d;
      pose = filter::PoseInput(t, options_.level_change_sigma_m);
    }
  }
  Initialize(pose);
}

absl::Status Pipeline::CheckPressure(const std::vector<PressureSample>& batch,
                                     std::optional<int64_t> first_imu_t_ns) const {
  std::optional<int64_t> after;
  for (const PressureSample& p : batch) {
    if (absl::Status st = CheckPressureTime(p, first_imu_t_ns); !st.ok()) return st;
    if (absl::Status st = barometer_.Check(p, after); !st.ok()) return st;
    after = p.t_ns;
  }
  return absl::OkStatus();
}

absl::Status Pipeline::AddBeaconFix(const BeaconFix& fix) {
  if (absl::Status st = CheckBeaconFix(fix); !st.ok()) return st;
  ++stats_.beacon_fixes;
  stats_.last_fix = fix;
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

int Pipeline::floor() const { return barometer_.floor().value_or(map_->floor); }

bool Pipeline::AcceptRadioFloor(const BeaconFix& fix) {
  if (fix.floor == floor()) {
    radio_floor_count_ = 0;
    return true;
  }
  if (stats_.pressure_samples > 0 || options_.radio_floor_votes == 0) return false;
  const int to =
      std::clamp(fix.floor, -BarometricFloorTracker::kMaxFloor, BarometricFloorTracker::kMaxFloor);
  radio_floor_count_ = to == radio_floor_ ? radio_floor_count_ + 1 : 1;
  radio_floor_ = to;
  if (radio_floor_count_ < options_.radio_floor_votes) return false;
  barometer_.Reset(to);
  ++stats_.radio_floor_changes;
  ++stats_.floor_changes;
  radio_floor_count_ = 0;
  FollowFloor(/*reseed=*/true, /*count=*/true);
  return true;
}

bool Pipeline::TakeRadioBudget() {
  const double interval_s = options_.radio_min_interval_s;
  if (interval_s <= 0) return true;
  if (last_t_ns_ != INT64_MIN) {  // IMU time only moves forward
    if (radio_budget_ns_ != INT64_MIN)
      radio_budget_ = std::min(PipelineOptions::kRadioBurst,
                               radio_budget_ + NsToS(last_t_ns_ - radio_budget_ns_) / interval_s);
    radio_budget_ns_ = last_t_ns_;
  }
  if (radio_budget_ < 1) return false;
  radio_budget_ -= 1;
  return true;
}

absl::Status Pipeline::AddBeaconScan(const BeaconScan& scan) {
  if (absl::Status st = CheckBeaconScan(scan); !st.ok()) return st;
  std::optional<BeaconFix> fix =
      filter::FixFromScan(scan, map_->beacons, floor(), options_.beacon_fix);
  // A fix whose stated accuracy is past what a fix may have (FixFromScan
  // returns the centroid for beacons nearly on a line, but a max_range_m
  // above that limit lets one through): unusable, not the client's error.
  if (fix && !CheckBeaconFix(*fix).ok()) fix.reset();
  if (!fix && map_->radio) {
    const BeaconScan* query = &scan;
    std::optional<BeaconScan> window;
    if (radio::IsBleScan(scan)) {
      window = ble_window_.Add(scan);
      if (!window) return absl::OkStatus();  // gathered for the next window
      query = &*window;
    }
    if (!TakeRadioBudget()) {
      ++stats_.scans_throttled;
      return absl::OkStatus();
    }
    fix = map_->radio->Locate(*query);
    if (fix && !CheckBeaconFix(*fix).ok()) fix.reset();  // a survey of another floor plan
    // A one-floor survey (headway radiomap build) is of the map's floor,
    // whatever number its scans were given.
    if (fix && map_->radio->single_floor()) fix->floor = map_->floor;
    if (fix && !AcceptRadioFloor(*fix)) {
      ++stats_.fixes_other_floor;
      return absl::OkStatus();
    }
  }
  if (!fix) {
    ++stats_.scans_unusable;
    return absl::OkStatus();
  }
  ++stats_.scan_fixes;
  --stats_.beacon_fixes;  // counted as a scan fix, not a given one
  return AddBeaconFix(*fix);
}

namespace {

// Every axis finite and below limit (false for NaN and infinities).
inline bool Within(const Eigen::Vector3d& v, double limit) {
  return std::abs(v.x()) < limit && std::abs(v.y()) < limit && std::abs(v.z()) < limit;
}

// The acceptance rule of one sample after (last_t_ns, last_sensors); on
// success it advances them.
absl::Status CheckSample(const ImuSample& in, int64_t max_gap_ns, int64_t* last_t_ns,
                         uint8_t* last_sensors) {
  // Every sample of every batch passes here: the detailed checks (and their
  // statuses) run only for a value the quick test refuses.
  if (!TimeInRange(in.t_ns)) return CheckTime("IMU sample", in.t_ns);
  if (in.has_accel && !Within(in.accel_mps2, kMaxAccelMps2))
    return CheckSensorValue(in, in.accel_mps2, "accelerometer", kMaxAccelMps2, "m/s^2");
  if (in.has_gyro && !Within(in.gyro_radps, kMaxGyroRadps))
    return CheckSensorValue(in, in.gyro_radps, "gyroscope", kMaxGyroRadps, "rad/s");
  if (in.has_mag && !Within(in.mag_ut, kMaxMagUt))
    return CheckSensorValue(in, in.mag_ut, "magnetometer", kMaxMagUt, "uT");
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
  const bool fresh_mag = s.has_mag;
  CalibrateForAhrs(&s, &mag_, &ahrs_);
  if (fresh_mag) {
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
    heading_.OnAttitude(q);
    if (walking_on_) walking_.AddSample(s, q);
    if (s.has_gyro && prev_accel_ns > 0) {
      const double dt = std::min(0.1, NsToS(s.t_ns - prev_accel_ns));
      const Eigen::Vector3d w = q * (s.gyro_radps - ahrs_.gyro_bias_radps());
      heading_.OnRotation(std::abs(w.z()) * dt);
    }
  }
  if (recognizer_) {
    std::optional<CarryingMode> m = recognizer_->Update(s);
    // On stairs the gait is not the level walking the model learnt: hold
    // the mode (a window is taken as the current mode) until level again.
    if (m && options_.hold_mode_on_stairs && barometer_.climbing(s.t_ns) &&
        mode_detector_.mode() != CarryingMode::kUnknown)
      m = mode_detector_.mode();
    if (m) {
      const CarryingMode before = mode_detector_.mode();
      if (std::optional<CarryingMode> changed = mode_detector_.Update(*m)) {
        ++stats_.mode_changes;
        if (before == CarryingMode::kUnknown) {
          if (mpf_) mpf_->set_mode(*changed);
        } else if (options_.mode_change.compensation) {
          mode_change_.OnModeChange(before, *changed, s.t_ns);
        }
      }
    }
  }
  if (std::optional<DetectedStep> step = detector_.Update(s)) OnStep(*step, out);
  return absl::OkStatus();
}

bool IsStride(const DetectedStep& step, CarryingMode mode, double stride_max_hz) {
  const bool cycle = mode == CarryingMode::kSwinging || mode == CarryingMode::kPocket;
  return cycle && step.frequency_hz > 0 && step.frequency_hz < stride_max_hz;
}

std::array<DetectedStep, 2> StrideSteps(const DetectedStep& stride) {
  DetectedStep half = stride;
  half.frequency_hz = 2 * stride.frequency_hz;
  half.interval_s = stride.interval_s / 2;
  half.t_ns = stride.t_ns - SToNs(half.interval_s);
  DetectedStep second = half;
  second.t_ns = stride.t_ns;
  return {half, second};
}

void Pipeline::OnStep(const DetectedStep& step, std::vector<PositionEstimate>* out) {
  if (!heading_.HasAttitude()) {
    ++stats_.steps;
    ++stats_.steps_before_init;  // no attitude yet
    return;
  }
  const CarryingMode mode = mode_detector_.mode();
  const bool cycle = mode == CarryingMode::kSwinging || mode == CarryingMode::kPocket;
  const StepHeading::Step h = heading_.OnStep(cycle, map_->map_from_magnetic_rad);
  if (walking_on_) UpdateWalkingDirection(step.t_ns);
  if (IsStride(step, mode, options_.stride_max_hz)) {
    for (const DetectedStep& half : StrideSteps(step)) FilterStep(half, h, out);
    return;
  }
  FilterStep(step, h, out);
}

Eigen::Vector3f Pipeline::DeviceUp() const {
  return (ahrs_.attitude().conjugate() * Eigen::Vector3d::UnitZ()).normalized().cast<float>();
}

void Pipeline::UpdateWalkingDirection(int64_t t_ns) {
  // The phone moved to another place (its up vector turned by more than the
  // resolver's jump over two detections): what was learnt is the old one's.
  const Eigen::Vector3f up = DeviceUp();
  walking_up_.push_back(up);
  if (walking_up_.size() > 3) walking_up_.pop_front();
  const float turned = std::acos(std::clamp(walking_up_.front().dot(up), -1.0f, 1.0f));
  if (walking_up_.size() == 3 && turned > options_.mode_change.jump_rad) {
    walking_.Reset();
    walking_now_.since_ns = t_ns;
  }
  walking_now_.heading_rad.reset();
  if (std::optional<double> w = walking_.OnStep())
    walking_now_.heading_rad = WrapPi(*w + map_->map_from_magnetic_rad);
}

void Pipeline::FilterStep(const DetectedStep& step, const StepHeading::Step& sh,
                          std::vector<PositionEstimate>* out) {
  const double base = sh.base_rad;
  const bool turning = sh.turning;
  ++stats_.steps;
  ++step_index_;
  // Stairs: climbing, unless the climb was a ride (see ride_gap_s).
  const bool climbing = barometer_.climbing(step.t_ns);
  const double height_m = barometer_.height_m();
  if (!climbing) {
    riding_ = false;
  } else if (last_step_ns_ != INT64_MIN && step.t_ns > last_step_ns_ &&
             NsToS(step.t_ns - last_step_ns_) > options_.ride_gap_s &&
             std::abs(height_m - last_step_height_m_) >= options_.ride_rise_m) {
    riding_ = true;
  }
  const bool stairs = climbing && !riding_;
  last_step_ns_ = step.t_ns;
  last_step_height_m_ = height_m;
  double length = user_.step_model.Length(step);
  if (stairs && length > options_.stair_step_m) {
    length = options_.stair_step_m;
    ++stats_.stair_steps;
  }
  const double applied = base + mode_change_.offset_rad() + heading_.correction_rad();
  const double cap = stairs ? options_.stair_step_m : std::numeric_limits<double>::infinity();
  const Eigen::Vector3f up = DeviceUp();
  if (!initialised_) {
    ++stats_.steps_before_init;
    mode_change_.Record({step.t_ns, base, applied, length, step.frequency_hz, step.accel_variance,
                         turning, cap, up, sh.own_rad});
    return;
  }
  const double h = WrapPi(applied);
  filter::StepInput in;
  in.t_ns = step.t_ns;
  in.frequency_hz = step.frequency_hz;
  in.accel_variance = step.accel_variance;
  in.length_m = length;
  in.heading_rad = h;
  in.turning = turning;
  in.max_length_m = cap;
  mode_change_.BeforeStep(step.t_ns, sh.own_rad, up, *filter_);
  filter_->OnStep(in);
  mode_change_.Record({step.t_ns, base, h, length, step.frequency_hz, step.accel_variance, turning,
                       cap, up, sh.own_rad});
  const bool labels = mpf_ && options_.mpf.motion_labels;
  const ModeChangeResolver::Outcome mc =
      mode_change_.Resolve(filter_.get(), labels ? mpf_ : nullptr, walking_now_);
  stats_.mode_offsets += mc.offset;
  stats_.mode_offsets_remembered += mc.remembered;
  stats_.mode_offsets_walking += mc.walking;
  stats_.mode_replays += mc.replayed;
  if (mpf_) {
    if (std::optional<double> d = mpf_->TakeAcceptedOffset()) mode_change_.OnOffsetTaken(*d);
  }
  filter::FilterEstimate fe = filter_->Estimate();
  if (std::optional<double> shift = heading_.Feedback(fe, turning)) {
    filter_->ShiftHeadingBias(*shift);
    fe.heading_bias_rad -= *shift;
  }
  PositionEstimate e;
  e.t_ns = step.t_ns;
  e.step = step_index_;
  e.x_m = fe.xy_m.x();
  e.y_m = fe.xy_m.y();
  e.floor = floor();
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
    p.gyro_t_ns_, p.mag_t_ns_, p.heading_, p.mode_change_, p.step_index_, p.last_);
  auto& st = p.stats_;
  a(st.imu_samples, st.steps, st.steps_before_init, st.beacon_fixes, st.scan_fixes,
    st.scans_unusable, st.mode_changes, st.mode_offsets, st.pose_inputs);
  if constexpr (Archive::kLoading) {
    if (a.failed() || a.at_end()) return;  // written before the online calibration
  }
  a(p.mag_);
  if constexpr (Archive::kLoading) {
    if (a.failed() || a.at_end()) return;  // written before the mode memory
  }
  ModeChangeResolver::SerializeMemory(p.mode_change_, a);
  a(st.mode_offsets_remembered);
  if constexpr (Archive::kLoading) {
    if (a.failed() || a.at_end()) return;  // written before the barometer
  }
  a(p.barometer_, st.pressure_samples, st.floor_changes, st.stair_steps);
  if constexpr (Archive::kLoading) {
    if (a.failed() || a.at_end()) return;  // written before pressure_refused
  }
  a(st.pressure_refused);
  if constexpr (Archive::kLoading) {
    if (a.failed() || a.at_end()) return;  // written before the gyro pairs
  }
  if constexpr (Archive::kLoading) {
    p.mag_.LoadGyroState(&a);
  } else {
    p.mag_.SaveGyroState(&a);
  }
  if constexpr (Archive::kLoading) {
    if (a.failed() || a.at_end()) return;  // written before the radio floors
  }
  a.template As<int32_t>(p.radio_floor_);
  a.template As<int32_t>(p.radio_floor_count_);
  a(st.fixes_other_floor, st.radio_floor_changes, st.level_changes);
  if constexpr (Archive::kLoading) {
    a.Require(p.radio_floor_ >= -BarometricFloorTracker::kMaxFloor &&
              p.radio_floor_ <= BarometricFloorTracker::kMaxFloor && p.radio_floor_count_ >= 0 &&
              p.radio_floor_count_ <= 1000);
    if (a.failed() || a.at_end()) return;  // written before the replay's stair caps
  }
  ModeChangeResolver::SerializeStairCaps(p.mode_change_, a);
  if constexpr (Archive::kLoading) {
    if (a.failed() || a.at_end()) return;  // written before the steps' tilts
  }
  ModeChangeResolver::SerializeStepTilts(p.mode_change_, a);
  if constexpr (Archive::kLoading) {
    if (a.failed() || a.at_end()) return;  // written before the settled fit cadence
    p.mag_.LoadCadenceState(&a);
    if (a.failed() || a.at_end()) return;  // written before the online soft iron
    p.mag_.LoadSoftIronState(&a);
    if (a.failed() || a.at_end()) return;  // written before the steps' heights
  } else {
    p.mag_.SaveCadenceState(&a);
    p.mag_.SaveSoftIronState(&a);
  }
  a(p.last_step_ns_, p.last_step_height_m_, p.riding_);
  if constexpr (Archive::kLoading) {
    a.Require(std::isfinite(p.last_step_height_m_));
    if (a.failed() || a.at_end()) return;  // written before the BLE window
  }
  a(p.ble_window_);
  if constexpr (Archive::kLoading) {
    if (a.failed() || a.at_end()) return;  // written before the last fix
  }
  BeaconFix& f = st.last_fix;
  a(f.t_ns, f.x_m, f.y_m, f.accuracy_m);
  a.template As<int32_t>(f.floor);
  if constexpr (Archive::kLoading) {
    a.Require(std::isfinite(f.x_m) && std::isfinite(f.y_m) && std::isfinite(f.accuracy_m) &&
              f.accuracy_m >= 0);
    if (a.failed() || a.at_end()) return;  // written before the gait's walking direction
  }
  a(p.walking_, p.walking_up_, p.walking_now_.heading_rad, p.walking_now_.since_ns,
    st.mode_offsets_walking);
  if constexpr (Archive::kLoading) {
    const std::optional<double>& h = p.walking_now_.heading_rad;
    a.Require(p.walking_up_.size() <= 3 && (!h || std::abs(*h) <= 10));
    for (const Eigen::Vector3f& u : p.walking_up_) a.Require(u.allFinite() && u.norm() <= 1.01f);
    if (a.failed() || a.at_end()) return;  // written before the pair gate's time-out
    p.mag_.LoadPairGateState(&a);
  } else {
    p.mag_.SavePairGateState(&a);
  }
  if constexpr (Archive::kLoading) {
    if (a.failed() || a.at_end()) return;  // written before the radio throttle
  }
  a(p.radio_budget_, p.radio_budget_ns_, st.scans_throttled);
  if constexpr (Archive::kLoading) {
    a.Require(st.scans_throttled >= 0 && p.radio_budget_ >= 0 &&
              p.radio_budget_ <= PipelineOptions::kRadioBurst &&
              (p.radio_budget_ns_ == INT64_MIN ||
               (TimeInRange(p.radio_budget_ns_) && p.radio_budget_ns_ <= p.last_t_ns_)));
    if (a.failed() || a.at_end()) return;  // written before the AHRS's carried gravity
    p.ahrs_.LoadGravityState(&a);
  } else {
    p.ahrs_.SaveGravityState(&a);
  }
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
