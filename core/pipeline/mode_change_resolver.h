// Eq. (14) at carrying-mode changes, as the pipeline applies it. The
// recogniser confirms a change several windows after the phone moved, so
// the resolver keeps the last steps, finds where the heading jumped, takes
// theta_before / theta_after around it, and either re-runs the filter from
// a checkpoint before the jump with corrected headings or hands the filter
// the steps to correct. A change back to a mode left moments ago restores
// that mode's offset instead.
#ifndef HEADWAY_CORE_PIPELINE_MODE_CHANGE_RESOLVER_H_
#define HEADWAY_CORE_PIPELINE_MODE_CHANGE_RESOLVER_H_

#include <array>
#include <cmath>
#include <cstdint>
#include <deque>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "core/filter/filter.h"
#include "core/filter/mpf.h"
#include "core/geometry.h"
#include "core/state_io.h"
#include "core/types.h"

namespace headway {

struct ModeChangeOptions {
  bool compensation = true;  // eq. (14) offsets at carrying-mode changes
  int confirm_windows = 3;   // recogniser windows that confirm a change
  double lookback_s = 6.0;   // how far back the change's heading jump is sought
  double jump_rad = 0.35;    // a step this far from the steps before starts the change
  // Re-walk the steps between a mode change and its recognition with the
  // corrected heading (moves the filter's estimate).
  bool retro_correction = true;
  // The change is where the phone's tilt (its up vector in the device
  // frame) moved most, when it moved more than jump_rad: a turn of the
  // walker moves the heading but not the tilt. Off (or no such move): where
  // the heading jumped.
  bool tilt_jump = true;
  // Theta_after of eq. (14) from the first steps this long after the
  // heading jump (the phone is still moving into its new place before), s.
  double settle_s = 1.2;
  // ... over this many steps (even: whole gait cycles of a swinging phone).
  int after_steps = 4;
  // A change back to a mode left less than this long ago restores the
  // offset that mode had instead of a new eq. (14) offset, s; 0: off.
  double memory_s = 30;
  // Handheld is the reference mode: a phone held in front (texting,
  // reading, AR) points its +y where the walker goes, so its offset is 0 and
  // a change to handheld restores 0 instead of taking a new eq. (14) offset
  // (which a change made standing still, or mid-turn, gets wrong).
  bool handheld_reference = true;
  // Eq. (14) takes the walker to keep straight through the change; one who
  // turns a corner meanwhile gets the turn as the phone's offset. The
  // pipeline also learns the walking direction from the gait since the
  // phone last moved (WalkingDirectionEstimator): when the direction eq.
  // (14) gives disagrees with it by more than this, the offset takes the
  // gait's; a remembered offset (memory_s) it disagrees with by more than
  // this gives way to eq. (14)'s when that one agrees with it. Far above that
  // direction's error (17-38 deg RMSE on the held-out Inria walker), so
  // only a turn trips it; 0: no check, rad.
  double walking_check_rad = 60 * kPi / 180;
  // ... up to this disagreement: near 180 deg is what a gait direction of
  // the wrong sign looks like (it converges reversed on some short ILC
  // traces), rather than a U-turn made while moving the phone, rad.
  double walking_check_max_rad = 120 * kPi / 180;
  // Steps (the filter's) after eq. (14)'s own that the resolution waits for
  // the gait's direction when it was started afresh at the change but is
  // not known yet (it needs a few steps after the phone settled).
  int walking_wait_steps = 8;

  bool IsValid(std::string* error) const;
};

// One step as the filter took it (or would have, before it started).
struct StepRecord {
  int64_t t_ns;
  double base_rad;     // device heading over the step, map frame
  double applied_rad;  // what the filter was given
  double length_m;
  double frequency_hz, accel_variance;
  bool turning;
  // On stairs: the cap on the particles' own lengths (filter::StepInput),
  // m. Kept in snapshots apart (ModeChangeResolver::SerializeStairCaps).
  double max_length_m = std::numeric_limits<double>::infinity();
  // Up in the device frame at the step (unit; zero: unknown), and the
  // device heading over this step alone (base_rad may span a gait cycle;
  // NaN: unknown), map frame. Kept in snapshots apart
  // (ModeChangeResolver::SerializeStepTilts).
  Eigen::Vector3f gravity_device = Eigen::Vector3f::Zero();
  double own_rad = std::numeric_limits<double>::quiet_NaN();
  template <typename Self, typename Archive>
  static void Serialize(Self& r, Archive& a) {
    a(r.t_ns, r.base_rad, r.applied_rad, r.length_m, r.frequency_hz, r.accel_variance, r.turning);
  }
};

// The walking direction the gait gives (WalkingDirectionEstimator): the
// heading at the latest step (map frame; nullopt: not known yet), learnt
// from the steps since since_ns (when it was last started afresh; the
// default, never, makes it speak for no change).
struct GaitDirection {
  std::optional<double> heading_rad;
  int64_t since_ns = std::numeric_limits<int64_t>::min();
};

class ModeChangeResolver {
 public:
  static constexpr size_t kHistorySteps = 24;  // look-back + eq. (14) windows
  static constexpr size_t kMaxCheckpoints = 2;
  // Steps before a heading jump that give theta_before (the consensus).
  static constexpr int kStepsBefore = 4;

  // `recognising`: a carrying-mode recogniser runs (else no change comes).
  ModeChangeResolver(const ModeChangeOptions& options, bool recognising)
      : o_(options), recognising_(recognising) {}

  // A confirmed change between two known modes at t_ns.
  void OnModeChange(CarryingMode from, CarryingMode to, int64_t t_ns);
  // Eq. (14) offsets accepted so far: added to every step's heading, rad.
  double offset_rad() const { return offset_rad_; }
  // The MPF moved `rad` of the offset into its particles' biases.
  void OnOffsetTaken(double rad) { offset_rad_ -= rad; }

  // Before the filter takes the step at t_ns: a step whose heading jumped
  // may be where a change began, so the filter's state is kept to re-run
  // from.
  // `own_rad`: the step's own heading (StepRecord::own_rad).
  void BeforeStep(int64_t t_ns, double own_rad, const Eigen::Vector3f& gravity_device,
                  const filter::PositionFilter& filter);
  // Every step, taken by the filter or not (before it started).
  void Record(const StepRecord& step);
  // The filter was re-seeded (a pose, a level change): states kept from
  // before must not be re-run from, nor the steps walked before it
  // corrected, or the resolution would undo it.
  void ForgetCheckpoints() {
    checkpoints_.clear();
    if (!history_.empty()) reseed_t_ns_ = history_.back().t_ns;
  }

  struct Outcome {
    bool offset = false;            // an eq. (14) offset was applied
    bool remembered = false;        // ... restored from the mode's last visit
    bool replayed = false;          // ... by re-running the filter from a checkpoint
    bool walking = false;           // ... taken from the gait's walking direction
    bool memory_overruled = false;  // ... eq. (14)'s, the gait contradicting the memory
  };
  // After each step the filter took: resolves a pending change once the
  // steps after it have arrived. `labelled` is the MPF when it carries
  // motion labels (the offset then goes into the changed set's biases).
  Outcome Resolve(filter::PositionFilter* filter, const filter::Mpf* labelled,
                  const GaitDirection& walking = {});

  // Filter states held to re-run from (each is a serialized filter).
  size_t checkpoints() const { return checkpoints_.size(); }

  void SaveState(StateWriter* w) const { Serialize(*this, *w); }
  void LoadState(StateReader* r) {
    Serialize(*this, *r);
    r->Require(history_.size() <= kHistorySteps && checkpoints_.size() <= kMaxCheckpoints &&
               IsCarryingMode(from_) && IsCarryingMode(to_));
  }
  // The mode memory, kept apart: snapshots written before it end before it.
  template <typename Self, typename Archive>
  static void SerializeMemory(Self& m, Archive& a) {
    for (size_t i = 0; i < m.offset_left_rad_.size(); ++i) a(m.offset_left_rad_[i], m.left_ns_[i]);
  }
  // The history's up vectors and own headings, kept apart likewise; then
  // the last resolved change's end.
  template <typename Self, typename Archive>
  static void SerializeStepTilts(Self& m, Archive& a) {
    uint64_t count = m.history_.size();
    a(count);
    if constexpr (Archive::kLoading) a.Require(count == m.history_.size());
    for (size_t i = 0; i < m.history_.size(); ++i) {
      auto& r = m.history_[i];
      a(r.gravity_device.x(), r.gravity_device.y(), r.gravity_device.z(), r.own_rad);
      if constexpr (Archive::kLoading) {
        a.Require(r.gravity_device.allFinite() && r.gravity_device.norm() <= 1.01f &&
                  (std::isnan(r.own_rad) || std::abs(r.own_rad) <= 10));
        if (a.failed()) return;
      }
    }
    a(m.resolved_t_ns_);
  }
  // The history's stair caps, kept apart likewise: (index, cap) of the
  // steps that have one; then the last re-seed's time.
  template <typename Self, typename Archive>
  static void SerializeStairCaps(Self& m, Archive& a) {
    std::vector<uint64_t> index;
    std::vector<double> cap;
    if constexpr (!Archive::kLoading) {
      for (size_t i = 0; i < m.history_.size(); ++i) {
        if (!std::isfinite(m.history_[i].max_length_m)) continue;
        index.push_back(i);
        cap.push_back(m.history_[i].max_length_m);
      }
    }
    a(index, cap, m.reseed_t_ns_);
    if constexpr (Archive::kLoading) {
      a.Require(index.size() == cap.size());
      for (size_t k = 0; k < index.size() && !a.failed(); ++k) {
        a.Require(index[k] < m.history_.size() && cap[k] > 0 && std::isfinite(cap[k]));
        if (!a.failed()) m.history_[index[k]].max_length_m = cap[k];
      }
    }
  }

 private:
  // Whether `step` departs from the one two steps before it: its own
  // heading, or (tilt_jump) its up vector, moved by more than jump_rad.
  bool HeadingDeparts(const StepRecord& step, const StepRecord& two_back) const;
  bool TiltDeparts(const StepRecord& step, const StepRecord& two_back) const;
  // The history's headings (base, or each step's own) of steps [from, to).
  std::deque<double> BaseHeadings(int from, int to) const;
  std::deque<double> OwnHeadings(int from, int to) const;
  // The filter's state before a step whose heading jumped.
  struct Checkpoint {
    int64_t t_ns;  // of the step it precedes
    std::string state;
    template <typename Self, typename Archive>
    static void Serialize(Self& c, Archive& a) {
      a(c.t_ns, c.state);
    }
  };
  template <typename Self, typename Archive>
  static void Serialize(Self& m, Archive& a) {
    a(m.history_, m.checkpoints_, m.pending_, m.from_, m.to_, m.change_t_ns_, m.offset_rad_);
  }
  static std::array<double, kNumCarryingModes> NoOffsets() {
    std::array<double, kNumCarryingModes> a;
    a.fill(std::numeric_limits<double>::quiet_NaN());
    return a;
  }

  ModeChangeOptions o_;
  bool recognising_;
  std::deque<StepRecord> history_;      // at most kHistorySteps
  std::deque<Checkpoint> checkpoints_;  // at most kMaxCheckpoints
  bool pending_ = false;
  CarryingMode from_ = CarryingMode::kUnknown, to_ = CarryingMode::kUnknown;
  int64_t change_t_ns_ = 0;
  double offset_rad_ = 0;
  int64_t reseed_t_ns_ = INT64_MIN;    // the last step before the filter's last re-seed
  int64_t resolved_t_ns_ = INT64_MIN;  // where the last resolved change's theta_after began
  // The offset in use when each mode was last left, and when (NaN / 0: never).
  std::array<double, kNumCarryingModes> offset_left_rad_ = NoOffsets();
  std::array<int64_t, kNumCarryingModes> left_ns_{};
};

}  // namespace headway

#endif  // HEADWAY_CORE_PIPELINE_MODE_CHANGE_RESOLVER_H_
