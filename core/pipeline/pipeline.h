// The per-user positioning pipeline: everything between one user's raw
// sensor stream and a position at every step. No threads, no gRPC; the
// server runs one per session and the offline runner one per log.
//
//   IMU -> magnetometer calibration -> Madgwick AHRS -> step detector
//       -> StepHeading (device yaw over the step + map north, eqs. (16-17))
//       -> ModeChangeResolver (eq. (14) offsets at carrying-mode changes)
//       -> filter (MPF / OPF / KF / PDR; eqs. (5-6) path constraint) <- fixes
//
// Time-ordered input; bounded memory and work per sample whatever the
// session length; the whole state snapshots to bytes and restores.
#ifndef HEADWAY_CORE_PIPELINE_PIPELINE_H_
#define HEADWAY_CORE_PIPELINE_PIPELINE_H_

#include <array>
#include <cstdint>
#include <deque>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "core/calib/mag_calibration.h"
#include "core/calib/online_mag_calibration.h"
#include "core/filter/baselines.h"
#include "core/filter/beacon_fix.h"
#include "core/filter/filter.h"
#include "core/filter/mpf.h"
#include "core/io/sensor_stream.h"
#include "core/pedestrian/barometric_floor.h"
#include "core/pedestrian/carrying_mode_classifier.h"
#include "core/pedestrian/heading_estimator.h"
#include "core/pedestrian/madgwick_ahrs.h"
#include "core/pedestrian/mode_change.h"
#include "core/pedestrian/step_detector.h"
#include "core/pedestrian/step_length.h"
#include "core/pedestrian/walking_direction.h"
#include "core/pipeline/mode_change_resolver.h"
#include "core/pipeline/step_heading.h"
#include "core/radio/survey.h"

namespace headway {

enum class FilterKind { kMpf, kOpf, kKf, kPdr };
absl::string_view FilterKindName(FilterKind kind);
bool ParseFilterKind(absl::string_view name, FilterKind* kind);

// What a server keeps per user between sessions.
struct UserState {
  std::optional<calib::MagCalibration> mag_calibration;  // none: raw magnetometer
  StepLengthModel step_model;
  filter::Mpf::ModeProbabilities p_record = {0.5, 0.5, 0.5, 0.5, 0.5};  // eq. (15)

  // Byte form (snapshots, the server's per-user state).
  template <typename Self, typename Archive>
  static void Serialize(Self& u, Archive& a) {
    a(u.mag_calibration, u.step_model, u.p_record);
  }
};

// The step detector as the positioning uses it: the eq. (10) step-length
// defaults were fitted to its peaks with a 2 Hz low-pass and a 0.35 relative
// threshold. The counting-tuned defaults (step_detector.h) move the peaks
// and cost position on simulation and ILC (docs/heading.md), so positioning
// keeps these until the step-length model is refitted with them.
StepDetectorSettings StepSettingsForPositioning();

// A pocket or a swinging hand can give one detection per stride: in those
// modes a detection below `stride_max_hz` (PipelineOptions) is a stride, and
// these are its two steps, each at twice the cadence.
bool IsStride(const DetectedStep& step, CarryingMode mode, double stride_max_hz);
std::array<DetectedStep, 2> StrideSteps(const DetectedStep& stride);

struct PipelineOptions {
  FilterKind filter = FilterKind::kMpf;
  filter::MpfSettings mpf;
  filter::OpfSettings opf;
  filter::KfSettings kf;
  MadgwickSettings ahrs;
  // Hard iron tracked while walking (its expected field comes from the map
  // when the map states one).
  calib::OnlineMagSettings online_mag;
  StepDetectorSettings steps = StepSettingsForPositioning();
  ModeRecognizerSettings modes;
  filter::BeaconFixSettings beacon_fix;

  HeadingOptions heading;
  ModeChangeOptions mode_change;
  // The floor from the barometer (when the phone sends pressure), starting
  // from the map's floor or the pose's.
  BarometricFloorSettings barometer;
  // While the barometer says the walker is climbing, a step covers at most
  // this much ground: a stair's tread (building codes: 0.25-0.32 m), m.
  double stair_step_m = 0.3;
  // A ride (lift; standing on an escalator) climbs without steps, and the
  // barometer's speed lags its end by seconds: the first steps out of a
  // lift would count as stairs. A step that comes more than ride_gap_s
  // after the previous one, the height having moved ride_rise_m or more in
  // between, ends a ride: no stair steps until the climb is over.
  double ride_gap_s = 1.5;   // s
  double ride_rise_m = 1.0;  // m (a storey is ~3.5 m; a pause on stairs rises nothing)
  // No carrying-mode changes while climbing: stairs read as a swinging or
  // pocketed phone to a model trained on level walks (IPIN trial 51: ten
  // such changes in five minutes).
  bool hold_mode_on_stairs = true;
  // Radio-map fixes surveyed on another floor than the session's are not
  // applied (their coordinates are another floor plan's). Without a
  // barometer, this many consecutive such fixes agreeing on one floor move
  // the session there (0: never). With one, the barometer decides floors.
  // Off by default: on IPIN (docs/positioning.md) the radio floors hit 54 %
  // of landmarks against 76 % for staying on the start floor.
  int radio_floor_votes = 0;
  // BLE readings the map's beacons cannot place are located against the
  // radio map in windows of this many seconds (radio::BleWindow): phones
  // report a beacon or two at a time, a fingerprint needs several. At most
  // the radio map's max_age_s (5 s by default), or its older readings are
  // dropped there as stale.
  double ble_window_s = 2.0;
  // Radio-map locations (a Wi-Fi scan, a BLE window) take a budget that
  // refills by one per this many seconds of IMU time, up to kRadioBurst:
  // beyond it scans are counted (PipelineStats::scans_throttled) and not
  // located. The IMU clock, not the scans' own times (which a client
  // chooses), so held scans cost at most kRadioBurst locations per batch
  // (each up to ~2 ms against a 2,000-scan map). A phone scans Wi-Fi every
  // 2-4 s and closes a BLE window every ble_window_s: well within it.
  // 0: no limit.
  double radio_min_interval_s = 0.5;        // s
  static constexpr double kRadioBurst = 4;  // locations
  // Moving to another level's map (Pipeline::SetLevels): the filter is
  // re-seeded at the new level's nearest transition (stairs, elevator,
  // escalator) when one is within transition_radius_m of the estimate, else
  // where it was, with at least level_change_sigma_m of spread, m.
  double transition_radius_m = 15;
  double level_change_sigma_m = 2;
  // A pocket or a swinging hand can show one acceleration peak per stride:
  // in those modes a cadence below this counts each detection as two steps.
  // Slow walkers step at 1.05-1.3 Hz (Inria's room walks), so a higher
  // value doubles their real steps; chosen on one Inria walker's motion
  // capture, judged on the other (docs/heading.md, "Strides or steps").
  double stride_max_hz = 0.9;
  // Gyro and magnetometer values are held for samples that lack them, for
  // at most this long.
  double max_hold_s = 0.2;
  // A sample this long after the previous one is refused: dead reckoning
  // cannot bridge such a hole, so the client should start a new session
  // (a clock jump is the usual cause), s.
  double max_time_gap_s = 600;

  // Spread of a start from a beacon fix (at least its accuracy), m.
  double init_fix_sigma_m = 4.0;

  uint64_t seed = 1;  // seeds the particle filters

  static PipelineOptions ForFilter(FilterKind kind);
  bool IsValid(std::string* error) const;
};

// One estimate, at a detected step.
struct PositionEstimate {
  int64_t t_ns = 0;
  int64_t step = 0;  // steps since the session started
  double x_m = 0, y_m = 0;
  int floor = 0;
  double heading_rad = 0;  // walking heading, map frame
  double heading_std_rad = 0;
  double radius67_m = 0, radius95_m = 0;
  CarryingMode mode = CarryingMode::kUnknown;  // recognised carrying mode
  int particles = 0;
  double step_length_m = 0;
  double heading_bias_rad = 0;  // eq. (12)

  template <typename Self, typename Archive>
  static void Serialize(Self& e, Archive& a) {
    a(e.t_ns, e.step, e.x_m, e.y_m, e.heading_rad, e.heading_std_rad, e.radius67_m, e.radius95_m,
      e.step_length_m, e.heading_bias_rad);
    a.template As<int32_t>(e.floor);
    a.template As<int32_t>(e.particles);
    a(e.mode);
  }
};

struct PipelineStats {
  int64_t imu_samples = 0, steps = 0, steps_before_init = 0;
  int64_t beacon_fixes = 0, scan_fixes = 0, scans_unusable = 0;
  int64_t mode_changes = 0, mode_offsets = 0;
  int64_t mode_replays = 0;             // mode changes applied by re-running the filter
  int64_t mode_offsets_remembered = 0;  // of mode_offsets: restored by mode_memory_s
  int64_t mode_offsets_walking = 0;     // of mode_offsets: from the gait (a turn in the change)
  int64_t pose_inputs = 0;
  int64_t pressure_samples = 0, floor_changes = 0;
  int64_t pressure_refused = 0;     // readings AddPressure refused
  int64_t stair_steps = 0;          // steps shortened to stair_step_m
  int64_t fixes_other_floor = 0;    // radio-map fixes not applied: another floor's
  int64_t scans_throttled = 0;      // scans not located: the radio budget was spent
  int64_t radio_floor_changes = 0;  // floor changes on radio evidence (no barometer)
  int64_t level_changes = 0;        // moves to another level's map
  filter::FilterCounters filter;
  int64_t mag_rejections = 0;
  calib::OnlineMagQuality online_mag;  // the online calibration's state
  BeaconFix last_fix;                  // the last fix applied (t_ns 0: none yet)
};

class Pipeline {
 public:
  // `map` and `modes` (may be null: no carrying-mode recognition) must
  // outlive the pipeline; both are shared read-only between sessions.
  // options must be valid.
  Pipeline(const filter::MapContext* map, const CarryingModeClassifier* modes,
           const PipelineOptions& options, const UserState& user = {});

  // A manual pose or a correction: (re)initialises the filter.
  absl::Status SetPose(const filter::PoseInput& pose);
  // One IMU sample (any sensor may be absent). Appends an estimate to `out`
  // when the sample completes a step. Rejected samples (not finite, time not
  // after the previous one) leave the state untouched.
  absl::Status AddImu(const ImuSample& sample, std::vector<PositionEstimate>* out);
  // Would every sample of `batch` be accepted, in order? Checks without
  // changing anything, so a bad batch can be refused whole.
  absl::Status CheckImu(const std::vector<ImuSample>& batch) const;
  // A barometer reading: the floor of later estimates, and whether steps
  // are on stairs. Refused (nothing changes but pressure_refused) when not
  // plausible, not after the previous reading, or more than max_time_gap_s
  // from the IMU samples.
  absl::Status AddPressure(const PressureSample& sample);
  // Would every reading of `batch` be accepted, in order? With the batch's
  // first IMU time, readings are held to the IMU clock even before the
  // session's first sample (AddPressure cannot check them then).
  absl::Status CheckPressure(const std::vector<PressureSample>& batch,
                             std::optional<int64_t> first_imu_t_ns = std::nullopt) const;
  absl::Status AddBeaconFix(const BeaconFix& fix);
  // A raw scan: a fix from the map's beacons when enough of them are heard,
  // else from the floor's radio map (fingerprints) when it has one.
  absl::Status AddBeaconScan(const BeaconScan& scan);
  // What SetPose, AddBeaconFix and AddBeaconScan refuse, checked without
  // applying (they depend on the message alone).
  // Positions must lie within kInputMarginM of the map's extent, spreads
  // and accuracies within (0, kMaxInputSigmaM].
  static constexpr double kInputMarginM = 100, kMaxInputSigmaM = 1000;
  // `on_floor`: checked as if the session were on that floor's level (a
  // held pose before it names one), when the venue has it.
  absl::Status CheckPose(const filter::PoseInput& pose,
                         std::optional<int> on_floor = std::nullopt) const;
  absl::Status CheckBeaconFix(const BeaconFix& fix,
                              std::optional<int> on_floor = std::nullopt) const;
  static absl::Status CheckBeaconScan(const BeaconScan& scan);
  static constexpr size_t kMaxScanObservations = 1024, kMaxBeaconIdBytes = 128;

  bool initialised() const { return initialised_; }
  // The floor the session is on (the barometer's, a pose's or radio
  // evidence's; the map's before any).
  int floor() const;
  // The venue's levels: maps of one venue (one frame), this session's among
  // them; each must outlive the pipeline. When the floor changes the
  // session moves to that floor's map (none: it stays on the one it has).
  // Given after construction or Restore; a restored session is put on its
  // floor's level at once.
  void SetLevels(std::vector<const filter::MapContext*> levels);
  // The map the session is on now.
  const std::string& map_id() const { return map_->id; }
  const PipelineStats& stats() const;
  const PipelineOptions& options() const { return options_; }
  // What to keep for the user: the magnetometer calibration (with the
  // online fit folded in), the learnt step model and p_record.
  UserState user_state() const;
  // The last estimate (also between steps).
  std::optional<PositionEstimate> last_estimate() const { return last_; }
  // The MPF's live particles (empty for the other filters).
  std::vector<filter::Mpf::ParticleView> particles() const {
    return mpf_ ? mpf_->Particles() : std::vector<filter::Mpf::ParticleView>{};
  }

  std::string Snapshot() const;
  // A pipeline that continues exactly as the snapshotted one would. The
  // same map, classifier and options must be given.
  static absl::StatusOr<std::unique_ptr<Pipeline>> Restore(const std::string& bytes,
                                                           const filter::MapContext* map,
                                                           const CarryingModeClassifier* modes,
                                                           const PipelineOptions& options);

 private:
  // Everything after the snapshot's header (magic, version, filter kind,
  // recogniser, user state), which Restore needs to build the pipeline.
  template <typename Self, typename Archive>
  static void Serialize(Self& p, Archive& a);
  void OnStep(const DetectedStep& step, std::vector<PositionEstimate>* out);
  void FilterStep(const DetectedStep& step, const StepHeading::Step& h,
                  std::vector<PositionEstimate>* out);

  void Initialize(const filter::PoseInput& pose);
  absl::Status CheckPressureTime(const PressureSample& sample,
                                 std::optional<int64_t> imu_t_ns = std::nullopt) const;
  // INVALID_ARGUMENT naming `what` unless p is within kInputMarginM of the map.
  // Within kInputMarginM of the level of `on_floor` (none, or no such
  // level: the session's).
  absl::Status CheckNearMap(absl::string_view what, const Eigen::Vector2d& p,
                            std::optional<int> on_floor = std::nullopt) const;
  // The venue's level of `floor` (the current one first); nullptr: none.
  const filter::MapContext* LevelOf(int floor) const;
  // Whether a radio-map fix is on the session's floor or (without a
  // barometer, by radio_floor_votes) moves the session to its floor.
  bool AcceptRadioFloor(const BeaconFix& fix);
  // After the floor may have changed: onto its level's map (of the same
  // venue), re-seeding the filter there when `reseed` (a pose re-seeds it
  // itself), counted in level_changes when `count`.
  void FollowFloor(bool reseed, bool count);

  const filter::MapContext* map_;  // the current level's
  std::vector<const filter::MapContext*> levels_;
  const CarryingModeClassifier* modes_;
  PipelineOptions options_;
  UserState user_;
  std::unique_ptr<filter::PositionFilter> filter_;
  filter::Mpf* mpf_ = nullptr;  // filter_ when it is an MPF

  calib::MagCalibrationChain mag_;
  MadgwickAhrs ahrs_;
  StepDetector detector_;
  std::optional<ModeRecognizer> recognizer_;
  ModeChangeDetector mode_detector_;

  bool initialised_ = false;
  int64_t last_t_ns_ = INT64_MIN;
  uint8_t last_sensors_ = 0;  // sensors seen at last_t_ns_
  ImuSample held_;            // last gyro / magnetometer values and their times
  int64_t gyro_t_ns_ = INT64_MIN, mag_t_ns_ = INT64_MIN;
  StepHeading heading_;
  ModeChangeResolver mode_change_;
  // The walking direction learnt from the gait since the phone last moved,
  // for eq. (14)'s check (ModeChangeOptions::walking_check_rad); fed only
  // when that check can run (not with the MPF's motion labels).
  void UpdateWalkingDirection(int64_t t_ns);  // at the detection at t_ns
  Eigen::Vector3f DeviceUp() const;           // up in the device frame, from the attitude
  bool walking_on_ = false;
  WalkingDirectionEstimator walking_;
  std::deque<Eigen::Vector3f> walking_up_;  // device-frame up at the last three detections
  GaitDirection walking_now_;               // at the last detection
  BarometricFloorTracker barometer_;
  // Consecutive radio-map fixes on radio_floor_ (another floor), count.
  int radio_floor_ = 0, radio_floor_count_ = 0;
  radio::BleWindow ble_window_;
  // Radio-map locations left (radio_min_interval_s), as of IMU time
  // radio_budget_ns_ (INT64_MIN: before the first sample).
  double radio_budget_ = PipelineOptions::kRadioBurst;
  int64_t radio_budget_ns_ = INT64_MIN;
  bool TakeRadioBudget();
  int64_t step_index_ = 0;
  // The previous step's time and barometric height, and whether the
  // current climb was a ride (stair steps: PipelineOptions::ride_gap_s).
  int64_t last_step_ns_ = INT64_MIN;
  double last_step_height_m_ = 0;
  bool riding_ = false;
  std::optional<PositionEstimate> last_;
  mutable PipelineStats stats_;
};

}  // namespace headway

#endif  // HEADWAY_CORE_PIPELINE_PIPELINE_H_
