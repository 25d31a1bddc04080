#include "core/eval/suite_util.h"

namespace headway::eval::suite {

absl::StatusOr<Struct> RunOxford(const AccuracyOptions& o) {
  Struct result;
  std::vector<std::string> skipped;
  absl::StatusOr<std::vector<StepWalk>> walks = LoadStepWalks(o.data_dir, &skipped);
  if (!walks.ok()) return walks.status();
  for (const std::string& name : skipped) AppendString(&result, "skipped_walks", name);
  const std::vector<std::vector<int64_t>> detections = DetectSteps(*walks, o.step_detector);
  // The figure is the step counter's (bouts of walking); the detections
  // themselves are reported beside it.
  const std::vector<int64_t> detected = CountInBouts(detections, o.step_counter);
  const std::vector<int64_t> raw = DetectionCounts(detections);
  std::map<std::string, MeanOf> raw_per_placement;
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
    const StepCountResult all{raw[i], w.truth_steps};
    Set(&seq, "detected_steps", static_cast<double>(all.detected));
    Set(&seq, "counted_steps", static_cast<double>(ours.detected));
    Set(&seq, "step_count_accuracy", ours.accuracy());
    Set(&seq, "detected_step_count_accuracy", all.accuracy());
    raw_per_placement[w.placement].Add(all.accuracy());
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
  Set(summary, "skipped_sequences", static_cast<double>(skipped.size()));
  Set(summary, "truth_steps", static_cast<double>(truth_total));
  Set(summary, "step_count_accuracy", ours_sum / files);
  Set(summary, "mean_placement_accuracy", MeanPlacementAccuracy(*walks, detected));
  Struct* ours_pp = Child(summary, "per_placement");
  for (const auto& [name, m] : ours_per_placement) {
    Set(Child(ours_pp, name), "step_count_accuracy", m.mean());
    Set(Child(ours_pp, name), "detected_step_count_accuracy", raw_per_placement[name].mean());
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

}  // namespace headway::eval::suite

namespace headway::eval {

namespace fs = std::filesystem;
using suite::MeanOf;
using suite::SortedEntries;

namespace {
// Reads one walk's accelerometer through the merger (which drops, and
// counts, non-increasing timestamps).
absl::Status ReadStepWalk(const std::string& path, io::OxfordFormat format, StepWalk* w) {
  absl::StatusOr<std::unique_ptr<io::OxfordReader>> reader = io::OxfordReader::Open(path, format);
  if (!reader.ok()) return reader.status();
  io::OxfordReader* raw = reader->get();
  ImuMerger merger(*std::move(reader));
  absl::StatusOr<std::vector<SensorEvent>> events = ReadAll(merger);
  if (!events.ok()) return events.status();
  for (const SensorEvent& e : *events)
    if (const auto* s = std::get_if<ImuSample>(&e)) w->samples.push_back(*s);
  w->out_of_order_dropped = merger.stats().out_of_order_dropped;
  w->zero_rows_skipped = raw->zero_rows_skipped();
  return absl::OkStatus();
}
}  // namespace

absl::StatusOr<std::vector<StepWalk>> LoadStepWalks(const std::string& dir,
                                                    std::vector<std::string>* skipped) {
  std::vector<StepWalk> walks;
  const size_t first_skipped = skipped->size();
  if (!fs::is_directory(dir)) return absl::NotFoundError(absl::StrCat(dir, ": not a directory"));
  const fs::path stats = fs::path(dir) / "stats.csv";
  if (fs::exists(stats)) {
    absl::StatusOr<std::vector<io::OxfordWalk>> rows = io::ReadOxfordStats(stats.string());
    if (!rows.ok()) return rows.status();
    for (const io::OxfordWalk& row : *rows) {
      const fs::path acc = fs::path(dir) / row.dir / "accelerometer.csv";
      if (!fs::exists(acc)) {
        skipped->push_back(absl::StrCat(row.dir, ": ", acc.string(), " missing"));
        continue;
      }
      StepWalk w;
      w.name = row.dir;
      w.walker = row.user;
      w.placement = row.placement;
      w.truth_steps = row.steps;
      if (absl::Status s = ReadStepWalk(acc.string(), io::OxfordFormat::kOptimisation, &w);
          !s.ok()) {
        skipped->push_back(absl::StrCat(row.dir, ": ", s.message()));
        continue;
      }
      walks.push_back(std::move(w));
    }
  } else {
    for (const fs::path& file : SortedEntries(dir, false, ".csv")) {
      // The validation layout names each walk user<N>_<placement>_<ms>.csv.
      const std::string stem = file.stem().string();
      if (!absl::StartsWith(stem, "user") || std::count(stem.begin(), stem.end(), '_') < 2) {
        skipped->push_back(
            absl::StrCat(file.filename().string(), ": not a walk (user<N>_<placement>_<ms>.csv)"));
        continue;
      }
      absl::StatusOr<io::OxfordSteps> steps = io::ReadOxfordSteps(file.string());
      if (!steps.ok()) {
        skipped->push_back(absl::StrCat(file.filename().string(), ": ", steps.status().message()));
        continue;
      }
      StepWalk w;
      w.name = file.stem().string();
      w.walker = w.name.substr(0, w.name.find('_'));
      w.placement = steps->placement;
      w.truth_steps = steps->truth_total;
      w.app_steps = steps->algorithm_total;
      if (absl::Status s = ReadStepWalk(file.string(), io::OxfordFormat::kValidation, &w);
          !s.ok()) {
        skipped->push_back(absl::StrCat(file.filename().string(), ": ", s.message()));
        continue;
      }
      walks.push_back(std::move(w));
    }
  }
  for (size_t i = first_skipped; i < skipped->size(); ++i)  // this folder's only
    std::fprintf(stderr, "skipped %s\n", (*skipped)[i].c_str());
  if (walks.empty()) {
    return absl::NotFoundError(absl::StrCat(
        dir, ": no readable Oxford step walks (user*_<placement>_*.csv, or stats.csv with walk ",
        "folders; ", skipped->size(), " skipped)"));
  }
  return walks;
}

std::vector<std::vector<int64_t>> DetectSteps(const std::vector<StepWalk>& walks,
                                              const StepDetectorSettings& settings) {
  std::vector<std::vector<int64_t>> out(walks.size());
  for (size_t i = 0; i < walks.size(); ++i) {
    StepDetector d(settings);
    for (const ImuSample& s : walks[i].samples) {
      if (std::optional<DetectedStep> step = d.Update(s)) out[i].push_back(step->t_ns);
    }
  }
  return out;
}

std::vector<int64_t> DetectionCounts(const std::vector<std::vector<int64_t>>& detections) {
  std::vector<int64_t> out;
  out.reserve(detections.size());
  for (const std::vector<int64_t>& d : detections) out.push_back(static_cast<int64_t>(d.size()));
  return out;
}

std::vector<int64_t> CountSteps(const std::vector<StepWalk>& walks,
                                const StepDetectorSettings& settings) {
  return DetectionCounts(DetectSteps(walks, settings));
}

std::vector<int64_t> CountInBouts(const std::vector<std::vector<int64_t>>& detections,
                                  const StepCounterSettings& settings) {
  std::vector<int64_t> out;
  out.reserve(detections.size());
  for (const std::vector<int64_t>& walk : detections) {
    StepCounter c(settings);
    for (int64_t t : walk) c.OnStep(t);
    out.push_back(c.steps());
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

}  // namespace headway::eval
