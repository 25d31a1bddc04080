#include "core/pipeline/mode_change_resolver.h"

#include <algorithm>
#include <cmath>
#include <optional>
#include <vector>

#include "core/geometry.h"
#include "core/pedestrian/mode_change.h"

namespace headway {

bool ModeChangeOptions::IsValid(std::string* error) const {
  if (confirm_windows < 1) {
    *error = "confirm_windows must be >= 1";
  } else if (!(lookback_s > 0 && settle_s >= 0)) {
    *error = "lookback_s must be > 0 and settle_s >= 0";
  } else if (!(after_steps >= 1 && after_steps <= 8)) {
    *error = "after_steps must be in [1, 8]";
  } else if (!(memory_s >= 0)) {
    *error = "memory_s must be >= 0";
  } else if (!(walking_check_rad >= 0 && walking_check_max_rad >= walking_check_rad &&
               walking_check_max_rad <= kPi)) {
    *error = "need 0 <= walking_check_rad <= walking_check_max_rad <= pi";
  } else if (!(walking_wait_steps >= 0 && after_steps + walking_wait_steps <= 12)) {
    // The jump must stay in the history until the change resolves:
    // kStepsBefore before it, the settle and after_steps, then the wait.
    *error = "walking_wait_steps must be >= 0 and after_steps + walking_wait_steps <= 12";
  } else {
    return true;
  }
  return false;
}

void ModeChangeResolver::OnModeChange(CarryingMode from, CarryingMode to, int64_t t_ns) {
  // A change still pending (waiting for its steps or for the gait's
  // direction) gives way to this one: the offset resolved next spans both
  // (a blip, hand -> ear -> hand within seconds, then applies none).
  pending_ = true;
  offset_left_rad_[static_cast<int>(from)] = offset_rad_;
  left_ns_[static_cast<int>(from)] = t_ns;
  from_ = from;
  to_ = to;
  change_t_ns_ = t_ns;
}

namespace {
// Angle between two device-frame up vectors; 0 when either is unknown.
double TiltBetween(const Eigen::Vector3f& a, const Eigen::Vector3f& b) {
  if (a.isZero() || b.isZero()) return 0;
  return std::acos(std::clamp(static_cast<double>(a.normalized().dot(b.normalized())), -1.0, 1.0));
}
// The step's own heading (the gait-cycle mean starts when a swinging or
// pocket mode is recognised, a jump of half the swing that is no event).
double Own(const StepRecord& r) { return std::isnan(r.own_rad) ? r.base_rad : r.own_rad; }
}  // namespace

std::deque<double> ModeChangeResolver::BaseHeadings(int from, int to) const {
  std::deque<double> h;
  for (int j = from; j < to; ++j) h.push_back(history_[j].base_rad);
  return h;
}

std::deque<double> ModeChangeResolver::OwnHeadings(int from, int to) const {
  std::deque<double> h;
  for (int j = from; j < to; ++j) h.push_back(Own(history_[j]));
  return h;
}

bool ModeChangeResolver::HeadingDeparts(const StepRecord& step, const StepRecord& two_back) const {
  // Against the step before last: a swinging phone alternates left and
  // right of the path from step to step.
  return std::abs(WrapPi(Own(step) - Own(two_back))) > o_.jump_rad;
}

bool ModeChangeResolver::TiltDeparts(const StepRecord& step, const StepRecord& two_back) const {
  return o_.tilt_jump && TiltBetween(step.gravity_device, two_back.gravity_device) > o_.jump_rad;
}

void ModeChangeResolver::BeforeStep(int64_t t_ns, double own_rad,
                                    const Eigen::Vector3f& gravity_device,
                                    const filter::PositionFilter& filter) {
  if (!o_.compensation || !recognising_ || history_.size() < 2) return;
  StepRecord now{};
  now.base_rad = now.own_rad = own_rad;
  now.gravity_device = gravity_device;
  const size_t n = history_.size();
  // Kept at the first step of a run of steps whose heading departs, and at
  // the first of a run whose tilt does: where a turn or a change starts (the
  // steps that follow are the same event). A turn's run does not hide the
  // tilt of a phone moved a step later.
  const StepRecord* prev2 = n >= 3 ? &history_[n - 3] : nullptr;
  const bool heading =
      HeadingDeparts(now, history_[n - 2]) && !(prev2 && HeadingDeparts(history_[n - 1], *prev2));
  const bool tilt =
      TiltDeparts(now, history_[n - 2]) && !(prev2 && TiltDeparts(history_[n - 1], *prev2));
  if (!heading && !tilt) return;
  StateWriter w;
  filter.SaveState(&w);
  checkpoints_.push_back({t_ns, w.Take()});
  checkpoints_.back().state.shrink_to_fit();  // held for a while: no slack
  if (checkpoints_.size() > kMaxCheckpoints) checkpoints_.pop_front();
}

void ModeChangeResolver::Record(const StepRecord& step) {
  history_.push_back(step);
  if (history_.size() > kHistorySteps) history_.pop_front();
  // A change's jump is sought from the history's kStepsBefore-th step on,
  // so a state kept before an older step can never be re-run from: free it
  // (it is most of a session's memory while it is held).
  while (!checkpoints_.empty() && history_.size() > static_cast<size_t>(kStepsBefore) &&
         checkpoints_.front().t_ns < history_[kStepsBefore].t_ns) {
    checkpoints_.pop_front();
  }
}

ModeChangeResolver::Outcome ModeChangeResolver::Resolve(filter::PositionFilter* filter,
                                                        const filter::Mpf* labelled,
                                                        const GaitDirection& walking) {
  Outcome out;
  if (!pending_) return out;
  // Wait for two steps after the confirmation: they give theta_after.
  pending_ = false;
  // The change started at the first step (within the look-back window, with
  // four steps before it) that leaves the consensus of the four before it by
  // more than jump_rad; failing that, where the heading jumped most.
  // Not before the last change resolved: its jump is done with.
  const int64_t from_ns = std::max(change_t_ns_ - SToNs(o_.lookback_s), resolved_t_ns_ + 1);
  const int n = static_cast<int>(history_.size());
  int jump = -1, biggest = -1;
  double best = -1;
  for (int j = kStepsBefore; j < n - 2; ++j) {
    if (history_[j].t_ns < from_ns) continue;
    const double dev =
        WrapPi(history_[j].base_rad - ConsensusHeading(BaseHeadings(j - kStepsBefore, j)));
    if (std::abs(dev) > o_.jump_rad) {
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
  bool by_tilt = false;
  if (o_.tilt_jump) {
    // Where the phone moved to its new place: the largest change of the
    // device-frame up vector between the two steps before and the two from.
    int tilt_at = -1;
    double tilt_best = 0;
    for (int j = kStepsBefore; j < n - 2; ++j) {
      if (history_[j].t_ns < from_ns) continue;
      const Eigen::Vector3f before =
          history_[j - 2].gravity_device + history_[j - 1].gravity_device;
      const Eigen::Vector3f after = history_[j].gravity_device + history_[j + 1].gravity_device;
      const double t = TiltBetween(before, after);
      if (t > tilt_best) {
        tilt_best = t;
        tilt_at = j;
      }
    }
    if (tilt_at >= 0 && tilt_best > o_.jump_rad) {
      jump = tilt_at;
      by_tilt = true;
    }
  }
  if (jump < 0) return out;
  // The phone starts to move a step or two before the largest change: the
  // change starts where the filter's state was kept, if that step departs
  // the same way (a checkpoint at a turn's first step is not the change's).
  for (const Checkpoint& c : checkpoints_) {
    for (int j = std::max(kStepsBefore, jump - 2); j < jump; ++j) {
      const bool same = by_tilt ? TiltDeparts(history_[j], history_[j - 2])
                                : HeadingDeparts(history_[j], history_[j - 2]);
      if (history_[j].t_ns == c.t_ns && same) {
        jump = j;
        break;
      }
    }
  }
  // Eq. (14): theta_before from the four steps before the jump, theta_after
  // from the after_steps steps once the phone has settled (settle_s after
  // the jump; later steps may be a turn). A swinging or pocketed phone
  // alternates left and right of the path from step to step, so there each
  // side is a whole number of gait cycles of the steps' own headings; in
  // the other modes theta_before is the three of the four that agree best
  // (one may be the start of a turn).
  int after_start = jump;
  while (after_start < n && history_[after_start].t_ns < history_[jump].t_ns + SToNs(o_.settle_s))
    ++after_start;
  if (after_start + o_.after_steps > n) {
    pending_ = true;  // wait for them
    return out;
  }
  const double theta_after = CircularMean(OwnHeadings(after_start, after_start + o_.after_steps));
  const bool cycles = from_ == CarryingMode::kSwinging || from_ == CarryingMode::kPocket;
  std::optional<double> d =
      WrapPi(theta_after - (cycles ? CircularMean(OwnHeadings(jump - kStepsBefore, jump))
                                   : ConsensusHeading(BaseHeadings(jump - kStepsBefore, jump))));
  // Back in a mode left moments ago (a misrecognised blip, or the phone
  // checked and put back): its old offset holds, whatever eq. (14) makes of
  // a change that may have happened in a turn. (With motion labels the
  // offsets live in the particles' biases, not in offset_rad_.)
  const int to = static_cast<int>(to_);
  const bool labels = labelled != nullptr;
  const double eq14 = *d;
  if (!labels && !std::isnan(offset_left_rad_[to]) &&
      NsToS(change_t_ns_ - left_ns_[to]) < o_.memory_s) {
    d = WrapPi(offset_rad_ - offset_left_rad_[to]);
    out.remembered = true;
  }
  // Only a direction started afresh as the phone moved speaks for the new
  // carry (one learnt across the change mixes the old one's in).
  const bool fresh = walking.since_ns >= history_[std::max(0, jump - 2)].t_ns;
  const bool checking = o_.walking_check_rad > 0 && !labels && fresh;
  // An offset's walking heading at the latest step against the gait's.
  auto disagreement = [&](double offset) {
    return WrapPi(*walking.heading_rad - (history_[n - 1].applied_rad - offset));
  };
  // The memory can hold a wrong offset too (a blip's, resolved in a turn):
  // when the gait's direction is far from it and agrees with eq. (14)'s,
  // eq. (14) is taken. Either way it is one of the two IMU answers, so a
  // gait direction of the wrong sign cannot turn it round. (No wait for the
  // gait's direction here: without it the memory stands.)
  if (checking && out.remembered && walking.heading_rad &&
      std::abs(disagreement(*d)) > o_.walking_check_rad &&
      std::abs(disagreement(eq14)) <= o_.walking_check_rad) {
    d = eq14;
    out.remembered = false;
    out.memory_overruled = true;
  }
  const bool reference = !labels && o_.handheld_reference && to_ == CarryingMode::kHandheld;
  if (reference) {
    d = offset_rad_;  // back to the reference: no offset
    out.remembered = false;
  }
  if (!d) return out;
  const double straight = *d;  // the offset if the walker kept straight
  // Eq. (14)'s own offset against the gait's walking direction: a turn
  // during the change shows as a disagreement far beyond that direction's
  // error. (A memory that stands, the reference and motion labels are not
  // checked; an overruled memory's eq. (14) already agrees.)
  if (checking && !out.remembered && !out.memory_overruled && !reference) {
    if (!walking.heading_rad && n - (after_start + o_.after_steps) < o_.walking_wait_steps) {
      pending_ = true;  // the gait's direction needs a few more steps
      return out;
    }
    if (walking.heading_rad) {
      const double off = disagreement(*d);
      if (std::abs(off) > o_.walking_check_rad && std::abs(off) <= o_.walking_check_max_rad) {
        d = WrapPi(*d - off);
        out.walking = true;
      }
    }
  }
  out.offset = true;
  resolved_t_ns_ = history_[after_start].t_ns;
  filter::ModeChange mc;
  mc.from = from_;
  mc.to = to_;
  mc.offset_rad = *d;
  mc.p_motion = labels ? labelled->p_record()[to] : 1.0;
  // Without a split the pipeline compensates later headings at once.
  if (!labels) offset_rad_ = WrapPi(offset_rad_ - *d);
  // Through the transition each step is corrected by its own deviation from
  // theta_before (the walker is taken to walk straight, as eq. 14 assumes;
  // one who turned is taken to turn once the phone settled), after it by
  // the offset.
  const double theta_before = theta_after - straight;
  std::vector<double> correction(n, 0.0);
  for (int j = jump; j < n; ++j)
    correction[j] = j < after_start ? WrapPi(history_[j].base_rad - theta_before) : *d;
  // Best: re-run the filter from before the jump with corrected headings.
  const Checkpoint* cp = nullptr;
  for (const Checkpoint& c : checkpoints_) {
    if (c.t_ns == history_[jump].t_ns) cp = &c;
  }
  if (cp && o_.retro_correction) {
    // A checkpoint restored from a damaged snapshot may not load: then the
    // filter goes back to where it was and the steps are corrected instead.
    StateWriter now;
    filter->SaveState(&now);
    StateReader r(cp->state);
    filter->LoadState(&r);
    if (r.failed() || !r.at_end()) {
      StateReader back(now.bytes());
      filter->LoadState(&back);
      cp = nullptr;
      checkpoints_.clear();
    }
  }
  if (cp && o_.retro_correction) {
    filter->OnModeChange(mc);  // no steps to correct: they are replayed
    for (int j = jump; j < n; ++j) {
      const StepRecord& h = history_[j];
      filter::StepInput in;
      in.t_ns = h.t_ns;
      in.frequency_hz = h.frequency_hz;
      in.accel_variance = h.accel_variance;
      in.length_m = h.length_m;
      in.max_length_m = h.max_length_m;
      // With motion labels the changed set's biases carry the offset.
      in.heading_rad = labels ? h.applied_rad : WrapPi(h.applied_rad - correction[j]);
      in.turning = h.turning;
      filter->OnStep(in);
    }
    out.replayed = true;
    checkpoints_.clear();
    return out;
  }
  for (int j = jump; j < n && o_.retro_correction; ++j) {
    if (history_[j].t_ns <= reseed_t_ns_) continue;  // walked before the re-seed: gone
    mc.since_change.push_back({history_[j].length_m, history_[j].applied_rad, correction[j]});
  }
  filter->OnModeChange(mc);
  // States kept before this correction must not come back through a later
  // replay: it would undo it.
  checkpoints_.clear();
  return out;
}

}  // namespace headway
