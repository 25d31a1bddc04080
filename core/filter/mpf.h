// The multidimensional particle filter of paper section III.A-B. Each
// particle carries the eq. (9) state: position, heading bias, eq. (10)
// step-length parameters, motion label, lifetime and beacon factor; the
// weight is omega = c * t (eq. 11). Particles are stored as arrays of
// floats (structure of arrays) and nothing allocates per step.
#ifndef HEADWAY_CORE_FILTER_MPF_H_
#define HEADWAY_CORE_FILTER_MPF_H_

#include <algorithm>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "core/filter/filter.h"
#include "core/filter/rng.h"

namespace headway::filter {

struct MpfSettings {
  int max_particles = 500;
  // Variable particle count (paper: fewer particles where walls are few):
  // the target grows linearly from min_particles with no wall near the
  // estimate to max_particles at full_count_walls walls.
  bool variable_count = false;
  int min_particles = 150;
  int full_count_walls = 6;

  // Initialisation spreads (Fig. 19).
  double init_heading_sigma_rad = 0.26;  // heading bias, 1-sigma (15 deg)
  double param_spread = 0.08;            // relative spread of alpha, beta at start
  double gamma_spread_m = 0.04;          // spread of gamma at start, m
  // Propagation noise per step (eq. 7).
  double step_heading_sigma_rad = 0.035;  // 2 deg
  double turn_heading_sigma_rad = 0.1;    // on turning steps (turn timing is uncertain)
  double bias_walk_sigma_rad = 0.01;      // heading-bias random walk
  double step_length_sigma_m = 0.03;
  double param_walk = 0.003;  // relative random walk of alpha, beta, gamma

  // Eqs. (5-6), per particle: each particle's heading is pulled towards the
  // accessible path near it.
  bool path_constraint = true;

  // Lifetime (eq. 11): +1 per step up to max_lifetime; off = constant 1.
  bool lifetime_weighting = true;
  int max_lifetime = 30;

  // Divergence radius (eq. 13): R_max = c3 * exp(-c4 * N_wall) + R_min,
  // N_wall = walls within wall_count_radius_m of the estimate.
  bool divergence_radius = true;
  double c3_m = 6.0;
  double c4 = 0.3;
  double r_min_m = 2.0;
  double wall_count_radius_m = 2.0;

  // Beacon factor c = exp(-d^2 / 2 s^2), s = max(fix accuracy,
  // fix_sigma_floor_m); particles with c < min_factor die. Between fixes c
  // relaxes towards 1 (stale fixes fade): 1 - c shrinks by factor_relax per step.
  double fix_sigma_floor_m = 1.0;
  double min_factor = 0.02;
  // A fix that would kill more than this fraction of the particles is an
  // outlier and ignored, unless fixes_to_relocalise such fixes come in a
  // row: then the particles re-seed at the fix.
  double outlier_fix_fraction = 0.95;
  int fixes_to_relocalise = 3;
  double factor_relax = 0.9;

  // Motion labels (Fig. 23): on a mode change the living set splits
  // p_motion : 1 - p_motion; a label set whose weight share falls below
  // label_min_share is eliminated, and the weaker one after
  // label_resolve_steps. Off: every particle takes the change. Off by
  // default: on the simulated Table-5 walks it loses more often than it
  // helps (docs/positioning.md, ablations).
  bool motion_labels = false;
  double label_min_share = 0.2;
  int label_resolve_steps = 25;
  double p_motion_cap = 0.9;  // eq. (15)

  // Recovery when fewer than trap_survivor_fraction of the particles
  // survive a step: re-seed around where the estimate would have gone,
  // sigma growing by recovery_growth per recovery within
  // recovery_memory_steps of the last (an initialisation, or a re-seed at
  // the fixes, counts as one and restarts the growth). The memory is long: a
  // cloud in the wrong room lives tens of steps between traps, and
  // re-seeding it at 1 m each time keeps it there (chosen on simulated walks
  // 1-10; docs/positioning.md).
  double trap_survivor_fraction = 0.1;
  int recovery_memory_steps = 1000;
  double recovery_sigma_m = 1.0;
  double recovery_growth = 2.0;
  double recovery_max_sigma_m = 8.0;
  double recovery_heading_sigma_rad = 0.35;

  uint64_t seed = 1;
  bool IsValid(std::string* error) const;
};

class Mpf : public PositionFilter {
 public:
  // `map` must outlive the filter. `step_model` centres the particles'
  // eq. (10) parameters.
  Mpf(const MapContext* map, const MpfSettings& settings, const StepLengthModel& step_model);

  const char* name() const override { return "mpf"; }
  void SetMap(const MapContext* map) override { map_ = map; }
  void Initialize(const PoseInput& pose) override;
  void OnStep(const StepInput& step) override;
  void OnFix(const BeaconFix& fix) override;
  void OnModeChange(const ModeChange& change) override;
  void ShiftHeadingBias(double rad) override;
  FilterEstimate Estimate() const override {
    FreshenRadii();
    return estimate_;
  }
  FilterCounters counters() const override { return counters_; }
  std::optional<StepLengthModel> LearntStepModel() const override;
  void SaveState(StateWriter* w) const override;
  void LoadState(StateReader* r) override;

  // Eq. (15) recognition probabilities, by CarryingMode value.
  using ModeProbabilities = std::array<double, kNumCarryingModes>;
  const ModeProbabilities& p_record() const { return p_record_; }
  void set_p_record(const ModeProbabilities& p) { p_record_ = p; }
  // The filter's carrying mode: the label the particles start with, and
  // every particle's label while no motion-label split is open (the
  // pipeline sets it when the recogniser first knows the mode).
  void set_mode(CarryingMode m) {
    mode_ = m;
    if (!split_open_) std::fill(label_.begin(), label_.end(), static_cast<uint8_t>(m));
  }
  int live() const { return n_; }
  // Live particle positions (tests, diagnostics).
  std::vector<Eigen::Vector2d> positions() const {
    std::vector<Eigen::Vector2d> p;
    for (int i = 0; i < n_; ++i) p.emplace_back(x_[i], y_[i]);
    return p;
  }
  // Live particles for display (the live map page): position, eq. (11)
  // weight and motion label (a carrying mode's index; kNumCarryingModes for
  // the set that took an unconfirmed mode change).
  struct ParticleView {
    float x_m, y_m, weight;
    uint8_t label;
  };
  std::vector<ParticleView> Particles() const {
    std::vector<ParticleView> p;
    p.reserve(n_);
    for (int i = 0; i < n_; ++i) p.push_back({x_[i], y_[i], Weight(i), label_[i]});
    return p;
  }
  bool split_open() const { return split_open_; }
  // The carrying-mode recogniser confirmed a change to `to`: the open split
  // (if any) resolves for the changed set. False when no split was open.
  bool ConfirmModeChange(CarryingMode to);
  // The offset of a split the changed set won, once (the pipeline then
  // compensates the headings it gives).
  std::optional<double> TakeAcceptedOffset() {
    std::optional<double> v = accepted_offset_rad_;
    accepted_offset_rad_.reset();
    return v;
  }

 private:
  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a);
  // Eq. (11): omega = c * t (float, as the arrays: estimates stay bit-exact).
  float Weight(int i) const { return factor_[i] * (s_.lifetime_weighting ? life_[i] : 1); }
  // Fig. 19 (wall_check): a particle must be reachable from the centre.
  void Seed(const Eigen::Vector2d& centre, double sigma_m, double heading_sigma_rad,
            const StepLengthModel& params, bool wall_check);
  void KillDead();  // compacts the live particles to [0, n_)
  void ClearDead() {
    for (int i = 0; i < n_; ++i) dead_[i] = 0;
  }
  void Refill(int target);
  // The estimate from the particles; with `radii` false its 67 % and 95 %
  // radii are left for the first read (after a fix they are mostly not read
  // before the next step recomputes them). Estimate() and SaveState() then
  // write them: const only because a session's calls never overlap.
  void UpdateEstimate(bool radii = true);
  void ComputeRadii() const;  // into estimate_, about its centre
  void FreshenRadii() const {
    if (radii_stale_) ComputeRadii();
  }
  Eigen::Vector2d WeightedMean() const;
  double SplitShare() const;  // weight share of the changed set
  void CheckLabelShares();
  void EndSplit(bool keep_changed, CarryingMode to, double share);
  int TargetCount() const;
  void Move(int from, int to);

  const MapContext* map_;
  MpfSettings s_;
  StepLengthModel model_;
  Rng rng_;
  // Particles [0, n_) are alive; capacity max_particles.
  int n_ = 0;
  std::vector<float> x_, y_, bias_, alpha_, beta_, gamma_, factor_, heading_;
  // sin, cos of heading_ while a step runs: computed once for the motion
  // and carried through its deaths and copies, in per-thread scratch (4 KB
  // a session need not hold between steps). Null outside a step, where
  // UpdateEstimate computes them from heading_, bit for bit the same.
  float* hs_ = nullptr;
  float* hc_ = nullptr;
  std::vector<uint16_t> life_;
  std::vector<uint8_t> label_, dead_;
  bool initialised_ = false;
  CarryingMode mode_ = CarryingMode::kUnknown;
  ModeProbabilities p_record_;
  // The open split of the last mode change.
  bool split_open_ = false;
  CarryingMode split_to_ = CarryingMode::kUnknown;  // kUnknown: a heading-jump hypothesis
  // Label of the changed set while a split is open.
  static constexpr uint8_t kChangedLabel = kNumCarryingModes;
  uint8_t split_label_ = kChangedLabel;
  double split_offset_rad_ = 0;
  std::optional<double> accepted_offset_rad_;
  int split_steps_ = 0;
  int consecutive_recoveries_ = 0;
  int steps_since_recovery_ = 0;
  int disagreeing_fixes_ = 0;
  StepLengthModel
      learnt_;  // the particles' weighted mean eq. (10) parameters, per UpdateEstimate()
  // Mutable for the radii computed when first read: the particles do not
  // change in between, so they are the ones an eager update would give.
  mutable FilterEstimate estimate_;
  mutable bool radii_stale_ = false;
  FilterCounters counters_;
};

}  // namespace headway::filter

#endif  // HEADWAY_CORE_FILTER_MPF_H_
