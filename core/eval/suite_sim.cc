#include "core/eval/suite_util.h"

namespace headway::eval::suite {
namespace {

// A run's walking heading and step lengths against the truth, per true
// carrying mode: the mean heading error (a wrong eq. (14) offset shows
// here), its RMS, and estimated / walked distance between estimates.
struct ModeFigures {
  std::map<std::string, std::vector<double>> heading_error_deg;
  std::map<std::string, double> walked_m, estimated_m;

  void Add(const SimWalk& walk, const PositioningRun& run) {
    size_t last = walk.truth.size();
    for (const PositionEstimate& p : run.track) {
      auto it = std::lower_bound(walk.truth.begin(), walk.truth.end(), p.t_ns,
                                 [](const TrackPoint& t, int64_t v) { return t.t_ns < v; });
      if (it == walk.truth.end()) continue;
      const size_t i = static_cast<size_t>(it - walk.truth.begin());
      const std::string mode(CarryingModeName(walk.truth_modes[i]));
      heading_error_deg[mode].push_back(WrapPi(p.heading_rad - it->heading_rad) * kDegPerRad);
      if (last < i) {
        for (size_t k = last + 1; k <= i; ++k) {
          walked_m[mode] += std::hypot(walk.truth[k].x_m - walk.truth[k - 1].x_m,
                                       walk.truth[k].y_m - walk.truth[k - 1].y_m);
        }
        estimated_m[mode] += p.step_length_m;
      }
      last = i;
    }
  }
  void Add(const ModeFigures& o) {
    for (const auto& [m, e] : o.heading_error_deg)
      heading_error_deg[m].insert(heading_error_deg[m].end(), e.begin(), e.end());
    for (const auto& [m, d] : o.walked_m) walked_m[m] += d;
    for (const auto& [m, d] : o.estimated_m) estimated_m[m] += d;
  }
  void Write(Struct* filter) const {
    for (const auto& [mode, e] : heading_error_deg) {
      double sum = 0, sq = 0;
      for (double v : e) {
        sum += v;
        sq += v * v;
      }
      Struct* m = Child(Child(filter, "per_mode"), mode);
      Set(m, "heading_error_mean_deg", e.empty() ? 0.0 : sum / e.size());
      Set(m, "heading_rmse_deg", e.empty() ? 0.0 : std::sqrt(sq / e.size()));
      const auto w = walked_m.find(mode), est = estimated_m.find(mode);
      if (w != walked_m.end() && w->second > 0 && est != estimated_m.end())
        Set(m, "step_length_ratio", est->second / w->second);
    }
  }
};

}  // namespace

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
  std::map<std::string, ModeFigures> mode_figures;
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
    wo.straight_changes = o.sim_mode_changes == "straight";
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
      absl::StatusOr<std::vector<PositioningRun>> seeded =
          RunSeeds(in, map_context, &*modes, c, walk->user, o.filter_seeds);
      if (!seeded.ok()) return seeded.status();
      const std::vector<PositioningRun>& runs = *seeded;
      ModeFigures figures;
      for (const PositioningRun& r : runs) figures.Add(*walk, r);
      table.AddRuns(c.name, runs, &seq);
      figures.Write(Child(Child(&seq, "filters"), c.name));
      mode_figures[c.name].Add(figures);
      if (c.name.find('-') != std::string::npos) continue;  // ablations: numbers only
      PlotSeries est{c.name, PlotColor(color++), {}, false};
      for (const PositionEstimate& p : runs.front().track) est.points.emplace_back(p.x_m, p.y_m);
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
  Set(summary, "filter_seeds", o.filter_seeds);
  Set(summary, "mode_changes", o.sim_mode_changes);
  for (const auto& [name, f] : mode_figures) f.Write(Child(Child(summary, "filters"), name));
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

}  // namespace headway::eval::suite

namespace headway::eval {

namespace fs = std::filesystem;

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
  double sum2 = 0, default_sum2 = 0;
  const StepLengthModel defaults;
  for (size_t i = 0; i < matched.size(); ++i) {
    const double r = fit.model.Length(matched[i]) - lengths[i];
    const double rd = defaults.Length(matched[i]) - lengths[i];
    sum2 += r * r;
    default_sum2 += rd * rd;
    fit.mean_variance += matched[i].accel_variance / matched.size();
  }
  fit.default_rms_m = std::sqrt(default_sum2 / matched.size());
  fit.steps = static_cast<int64_t>(matched.size());
  fit.rms_m = std::sqrt(sum2 / matched.size());
  return fit;
}

}  // namespace headway::eval
