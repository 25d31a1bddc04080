#include "core/eval/positioning.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "core/calib/mag_calibration.h"
#include "core/geometry.h"
#include "core/sim/simulator.h"

namespace headway::eval {

absl::StatusOr<std::vector<FilterConfig>> StandardFilters(const std::vector<std::string>& names) {
  std::vector<FilterConfig> out;
  for (const std::string& n : names) {
    FilterKind kind;
    if (!ParseFilterKind(n, &kind))
      return absl::InvalidArgumentError(
          absl::StrCat("unknown filter '", n, "' (mpf, opf, kf, pdr)"));
    out.push_back({n, PipelineOptions::ForFilter(kind)});
  }
  return out;
}

std::vector<FilterConfig> MpfAblations() {
  std::vector<FilterConfig> out;
  auto add = [&](const std::string& name, auto&& change) {
    FilterConfig c{name, PipelineOptions::ForFilter(FilterKind::kMpf)};
    change(c.options);
    out.push_back(std::move(c));
  };
  add("mpf-no-path-constraint", [](PipelineOptions& o) { o.mpf.path_constraint = false; });
  add("mpf-no-lifetime", [](PipelineOptions& o) { o.mpf.lifetime_weighting = false; });
  add("mpf-no-divergence-radius", [](PipelineOptions& o) { o.mpf.divergence_radius = false; });
  add("mpf-no-mode-replay", [](PipelineOptions& o) { o.mode_change.retro_correction = false; });
  add("mpf-no-mode-memory", [](PipelineOptions& o) { o.mode_change.memory_s = 0; });
  add("mpf-no-handheld-reference",
      [](PipelineOptions& o) { o.mode_change.handheld_reference = false; });
  add("mpf-no-mag-gyro-pairs", [](PipelineOptions& o) { o.online_mag.pair_weight = 0; });
  add("mpf-no-tilt-jump", [](PipelineOptions& o) { o.mode_change.tilt_jump = false; });
  add("mpf-two-steps-after", [](PipelineOptions& o) { o.mode_change.after_steps = 2; });
  add("mpf-no-walking-check", [](PipelineOptions& o) { o.mode_change.walking_check_rad = 0; });
  // Measured, and off by default (they did not earn their place).
  add("mpf-with-motion-labels", [](PipelineOptions& o) { o.mpf.motion_labels = true; });
  add("mpf-with-heading-feedback", [](PipelineOptions& o) { o.heading.feedback = true; });
  add("mpf-variable-count", [](PipelineOptions& o) { o.mpf.variable_count = true; });
  add("mpf-with-mag-soft-iron", [](PipelineOptions& o) { o.online_mag.soft_iron = true; });
  return out;
}

absl::StatusOr<SimWalk> SimulatePositioningWalk(const SimWalkOptions& wo) {
  sim::SimOptions so;
  so.seed = wo.seed;
  so.duration_s = wo.duration_s;
  so.beacons_until_s = wo.beacons_until_s;
  std::string err;
  if (!so.IsValid(&err)) return absl::InvalidArgumentError(err);
  // People change how they carry the phone while walking straight (paper
  // III.B): a first pass finds, near each quarter of the walk, a moment
  // with a straight stretch of walk around it.
  if (!wo.four_modes || wo.duration_s < 120) {  // too short for four laps' worth
    so.modes = {{0, CarryingMode::kHandheld}};
  } else if (!wo.straight_changes) {
    so.modes.clear();  // the simulator's own: four equal quarters
  } else {
    std::vector<TrackPoint> first;
    sim::Simulator pass(so);
    sim::SimEvent e;
    while (pass.Next(&e)) {
      if (const auto* p = std::get_if<PoseTruth>(&e))
        first.push_back({p->t_ns, p->position_m.x(), p->position_m.y(), 0});
    }
    const CarryingMode order[] = {CarryingMode::kHandheld, CarryingMode::kCalling,
                                  CarryingMode::kSwinging, CarryingMode::kPocket};
    so.modes = {{0, order[0]}};
    auto straight = [&](double t_s) {
      const int64_t t = so.start_time_ns + SToNs(t_s);
      std::optional<double> dir;
      for (double dt = -3; dt <= 5; dt += 1) {
        const auto a = InterpolateTrack(first, t + SToNs(dt));
        const auto b = InterpolateTrack(first, t + SToNs(dt + 1));
        if (!a || !b || (*b - *a).norm() < 0.6) return false;
        const double h = std::atan2((*b - *a).x(), (*b - *a).y());
        if (dir && std::abs(std::remainder(h - *dir, 2 * kPi)) > 0.15) return false;
        if (!dir) dir = h;
      }
      return true;
    };
    for (int k = 1; k < 4; ++k) {
      const double quarter = wo.duration_s * k / 4;
      double chosen = quarter;
      for (double d = 0; d < 60; d += 0.5) {
        if (straight(quarter + d)) {
          chosen = quarter + d;
          break;
        }
        if (straight(quarter - d)) {
          chosen = quarter - d;
          break;
        }
      }
      so.modes.push_back({chosen, order[k]});
    }
    if (!so.IsValid(&err)) return absl::InvalidArgumentError(err);
  }
  SimWalk walk;
  sim::Simulator sim(so);
  sim::SimEvent e;
  while (sim.Next(&e)) {
    if (const auto* p = std::get_if<PoseTruth>(&e)) {
      walk.truth.push_back({p->t_ns, p->position_m.x(), p->position_m.y(), p->walking_heading_rad});
      walk.truth_modes.push_back(p->mode);
    } else if (const auto* st = std::get_if<StepTruth>(&e)) {
      walk.walked_m += st->length_m;
      ++walk.truth_steps;
    } else if (const auto* s = std::get_if<ImuSample>(&e)) {
      walk.events.emplace_back(*s);
    } else if (const auto* scan = std::get_if<BeaconScan>(&e)) {
      walk.events.emplace_back(*scan);
    } else if (const auto* fix = std::get_if<BeaconFix>(&e)) {
      walk.events.emplace_back(*fix);
    }
  }
  // The user calibrated this phone first (paper section II.A): a two-axis
  // rotation capture of the same phone, fitted like `headway calib mag`.
  const sim::MagCapture cap = sim::SimulateMagCapture(sim::CaptureOptionsFor(so, sim.walker()));
  std::vector<Eigen::Vector3d> raw;
  for (const ImuSample& s : cap.samples) raw.push_back(s.mag_ut);
  absl::StatusOr<calib::MagCalibrationReport> report = calib::CalibrateMagnetometer(raw);
  if (!report.ok()) return report.status();
  walk.user.mag_calibration = report->calibration;
  return walk;
}

std::optional<Eigen::Vector2d> EstimateAt(const std::vector<PositionEstimate>& track,
                                          int64_t t_ns) {
  if (track.empty()) return std::nullopt;
  auto after = std::lower_bound(track.begin(), track.end(), t_ns,
                                [](const PositionEstimate& p, int64_t t) { return p.t_ns < t; });
  if (after == track.begin()) return Eigen::Vector2d(after->x_m, after->y_m);
  if (after == track.end()) return Eigen::Vector2d(track.back().x_m, track.back().y_m);
  const PositionEstimate& before = *(after - 1);
  const double f =
      static_cast<double>(t_ns - before.t_ns) / static_cast<double>(after->t_ns - before.t_ns);
  return Eigen::Vector2d(before.x_m + f * (after->x_m - before.x_m),
                         before.y_m + f * (after->y_m - before.y_m));
}

absl::StatusOr<PositioningRun> RunPositioning(const PositioningInput& in,
                                              const filter::MapContext& map,
                                              const CarryingModeClassifier* modes,
                                              const FilterConfig& config, const UserState& user) {
  std::string err;
  if (!config.options.IsValid(&err))
    return absl::InvalidArgumentError(absl::StrCat(config.name, ": ", err));
  Pipeline pipeline(&map, modes, config.options, user);
  PositioningRun run;
  bool started = !in.start_pose.has_value();
  for (const SensorEvent& e : *in.events) {
    if (!started && EventTimeNs(e) >= in.start_t_ns) {
      absl::Status st = pipeline.SetPose(*in.start_pose);
      if (!st.ok()) return st;
      started = true;
    }
    absl::Status st = FeedEvent(e, in.feed, &pipeline, &run.track);
    if (!st.ok()) return st;
  }
  if (in.truth_is_sparse) {
    for (const TrackPoint& t : *in.truth) {
      if (t.t_ns <= in.start_t_ns) continue;  // the start is given, not estimated
      if (std::optional<Eigen::Vector2d> p = EstimateAt(run.track, t.t_ns))
        run.errors_m.push_back(std::hypot(p->x() - t.x_m, p->y() - t.y_m));
    }
  } else {
    for (const PositionEstimate& p : run.track) {
      if (std::optional<Eigen::Vector2d> t = InterpolateTrack(*in.truth, p.t_ns))
        run.errors_m.push_back(std::hypot(p.x_m - t->x(), p.y_m - t->y()));
    }
  }
  run.stats = pipeline.stats();
  return run;
}

}  // namespace headway::eval
