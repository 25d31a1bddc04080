// headway tune-steps: grid search of the step detector's settings on one
// step data set, judged on another that the search never sees.
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <map>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/eval/accuracy.h"
#include "core/io/json.h"
#include "core/pipeline/pipeline.h"

ABSL_FLAG(std::string, tune_steps_data_dir, "", "the data set to tune on");
ABSL_FLAG(std::string, tune_steps_eval_dir, "", "the held-out data set to judge on");
ABSL_FLAG(std::string, tune_steps_json, "", "write the search's result here");
ABSL_FLAG(std::string, tune_steps_lowpass_hz, "2,2.5,3",
          "low-pass cut-offs to try, comma-separated, Hz");
ABSL_FLAG(bool, tune_steps_positioning, false,
          "instead: the positioning pipeline's detector (its low-pass and threshold are the "
          "step-length model's), searching only the cap of its cadence rule");

namespace headway::cli {
namespace {

std::string SettingsJson(const StepDetectorSettings& s) {
  return absl::StrCat(
      "{\"lowpass_hz\": ", s.lowpass_hz, ", \"relative_threshold\": ", s.relative_threshold,
      ", \"min_rise_mps2\": ", s.min_rise_mps2, ", \"min_peak_mps2\": ", s.min_peak_mps2,
      ", \"cadence_fraction\": ", s.cadence_fraction, "}");
}

std::string CounterJson(const StepCounterSettings& c) {
  return absl::StrCat("{\"bout_min_steps\": ", c.bout_min_steps, ", \"bout_gap_s\": ", c.bout_gap_s,
                      ", \"bout_max_interval_ratio\": ", c.bout_max_interval_ratio, "}");
}

std::string PlacementsJson(const std::map<std::string, double>& m) {
  std::string out = "{";
  for (const auto& [p, v] : m)
    absl::StrAppend(&out, out.size() > 1 ? ", " : "", io::JsonQuote(p), ": ", v);
  return out + "}";
}

void Print(const char* title, const std::map<std::string, double>& m, double mean) {
  std::printf("%s: mean over placements %.4f\n", title, mean);
  for (const auto& [p, v] : m) std::printf("  %-12s %.4f\n", p.c_str(), v);
}

// The positioning detector's one free setting, the cadence rule's cap:
// each value's score on both sets (the held-out one is printed, never
// chosen on), and the tuning winner.
int TunePositioningCap(const std::vector<eval::StepWalk>& tune,
                       const std::vector<eval::StepWalk>& held, const std::string& json_path) {
  double best_score = -1, best_cap = 0;
  auto cap_json = [](double cap) { return std::isfinite(cap) ? absl::StrCat(cap) : "null"; };
  std::string rows;
  std::printf("positioning detector, cadence cap: tuning set / held-out set\n");
  for (double cap :
       {std::numeric_limits<double>::infinity(), 1.0, 0.9, 0.8, 0.75, 0.7, 0.65, 0.6, 0.55, 0.5}) {
    StepDetectorSettings s = StepSettingsForPositioning();
    s.cadence_max_interval_s = cap;
    const double score = eval::MeanPlacementAccuracy(tune, eval::CountSteps(tune, s));
    const double held_score = eval::MeanPlacementAccuracy(held, eval::CountSteps(held, s));
    std::printf("  cap %-5s %.4f / %.4f\n", std::isfinite(cap) ? absl::StrCat(cap).c_str() : "none",
                score, held_score);
    absl::StrAppend(&rows, rows.empty() ? "" : ", ", "{\"cadence_max_interval_s\": ", cap_json(cap),
                    ", \"tuning_score\": ", score, ", \"heldout_score\": ", held_score, "}");
    if (score > best_score) {
      best_score = score;
      best_cap = cap;
    }
  }
  std::printf("best on the tuning set: cap %s (shipped: %s)\n",
              std::isfinite(best_cap) ? absl::StrCat(best_cap).c_str() : "none",
              absl::StrCat(StepSettingsForPositioning().cadence_max_interval_s).c_str());
  if (!json_path.empty()) {
    std::ofstream out(json_path);
    out << "{\"detector\": \"positioning\", \"caps\": [" << rows
        << "], \"best_cadence_max_interval_s\": " << cap_json(best_cap)
        << ", \"shipped_cadence_max_interval_s\": "
        << cap_json(StepSettingsForPositioning().cadence_max_interval_s) << "}\n";
    if (!out) {
      std::fprintf(stderr, "headway tune-steps: %s: cannot write\n", json_path.c_str());
      return kExitFailure;
    }
  }
  return kExitOk;
}

}  // namespace

int RunTuneStepsCommand(int argc, char** argv) {
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway tune-steps",
           "tune_steps_",
           "Grid search of the step detector's settings (low-pass, thresholds, cadence gate)\n"
           "on --data-dir, maximising the mean over placements of the step-count accuracy;\n"
           "then, over the best detector's detections, a search of the step counter's bouts\n"
           "(opening steps, pause, interval ratio) for the same accuracy; then the best and\n"
           "the shipped settings on --eval-dir, which the search never sees. Both folders\n"
           "in either Oxford layout (oxford-steps/, or a stats.csv with one folder per walk\n"
           "as oxford-steps-optimisation/). --positioning searches the positioning\n"
           "pipeline's detector instead, whose only free setting is its cadence cap\n"
           "(--lowpass-hz does not apply: its low-pass belongs to the step-length model).",
           {"data-dir", "eval-dir"}},
          argc, argv, 2))
    return *code;
  std::string tune_dir = absl::GetFlag(FLAGS_tune_steps_data_dir);
  std::string eval_dir = absl::GetFlag(FLAGS_tune_steps_eval_dir);
  std::string json_path = absl::GetFlag(FLAGS_tune_steps_json);
  std::string lowpass_list = absl::GetFlag(FLAGS_tune_steps_lowpass_hz);
  auto fail = [](const absl::Status& s) {
    std::fprintf(stderr, "headway tune-steps: %s\n", std::string(s.message()).c_str());
    return kExitFailure;
  };
  std::vector<double> lowpasses;
  for (absl::string_view f : absl::StrSplit(lowpass_list, ',', absl::SkipEmpty())) {
    double v = 0;
    if (!absl::SimpleAtod(f, &v) || !(v > 0 && v < 50)) {
      std::fprintf(stderr,
                   "headway tune-steps: --lowpass-hz: '%s' is not a cut-off in (0, 50) Hz\n",
                   std::string(f).c_str());
      return kExitUsage;
    }
    lowpasses.push_back(v);
  }
  if (lowpasses.empty()) {
    std::fprintf(stderr, "headway tune-steps: --lowpass-hz: no value\n");
    return kExitUsage;
  }
  std::vector<std::string> skipped;
  absl::StatusOr<std::vector<eval::StepWalk>> tune = eval::LoadStepWalks(tune_dir, &skipped);
  if (!tune.ok()) return fail(tune.status());
  absl::StatusOr<std::vector<eval::StepWalk>> held = eval::LoadStepWalks(eval_dir, &skipped);
  if (!held.ok()) return fail(held.status());
  std::printf("tuning on %zu walks, judging on %zu (%zu walks or files skipped, listed above)\n",
              tune->size(), held->size(), skipped.size());
  if (absl::GetFlag(FLAGS_tune_steps_positioning))
    return TunePositioningCap(*tune, *held, json_path);

  StepDetectorSettings best;
  double best_score = -1;
  int tried = 0;
  for (double lowpass : lowpasses) {
    for (double rel : {0.2, 0.25, 0.3, 0.35, 0.45}) {
      for (double rise : {0.3, 0.45, 0.6}) {
        for (double peak : {0.25, 0.5}) {
          for (double cadence : {0.5, 0.6, 0.7}) {
            StepDetectorSettings s;
            s.lowpass_hz = lowpass;
            s.relative_threshold = rel;
            s.min_rise_mps2 = rise;
            s.min_peak_mps2 = peak;
            s.cadence_fraction = cadence;
            std::string error;
            if (!s.IsValid(&error)) continue;
            ++tried;
            const double score = eval::MeanPlacementAccuracy(*tune, eval::CountSteps(*tune, s));
            if (score > best_score) {
              best_score = score;
              best = s;
            }
          }
        }
      }
    }
  }
  std::printf("%d settings tried; best on the tuning set %.4f (not a result): %s\n", tried,
              best_score, SettingsJson(best).c_str());
  // Then the step counter's bouts over the best detector's detections.
  const std::vector<std::vector<int64_t>> tune_detections = eval::DetectSteps(*tune, best);
  StepCounterSettings best_counter;
  best_counter.bout_min_steps = 1;  // every detection: the first stage's score
  double best_counter_score = best_score;
  int counters_tried = 0;
  for (int min_steps : {3, 4, 5, 6, 8, 10}) {
    for (double gap : {1.0, 1.2, 1.6}) {
      for (double ratio : {1.6, 2.0, 2.5, 3.0, 1e9}) {
        StepCounterSettings c;
        c.bout_min_steps = min_steps;
        c.bout_gap_s = gap;
        c.bout_max_interval_ratio = ratio;
        ++counters_tried;
        const double score =
            eval::MeanPlacementAccuracy(*tune, eval::CountInBouts(tune_detections, c));
        if (score > best_counter_score) {
          best_counter_score = score;
          best_counter = c;
        }
      }
    }
  }
  std::printf("%d step counters tried; best on the tuning set %.4f (not a result): %s\n",
              counters_tried, best_counter_score, CounterJson(best_counter).c_str());
  // One detection pass per detector on the held-out set, counted both ways.
  const std::vector<std::vector<int64_t>> best_detections = eval::DetectSteps(*held, best),
                                          shipped_detections =
                                              eval::DetectSteps(*held, StepDetectorSettings{});
  const std::vector<int64_t> held_best = eval::DetectionCounts(best_detections);
  const std::vector<int64_t> held_shipped = eval::DetectionCounts(shipped_detections);
  const std::vector<int64_t> held_best_counted = eval::CountInBouts(best_detections, best_counter);
  const std::vector<int64_t> held_shipped_counted =
      eval::CountInBouts(shipped_detections, StepCounterSettings{});
  const auto pb = eval::PlacementAccuracies(*held, held_best),
             ps = eval::PlacementAccuracies(*held, held_shipped),
             pbc = eval::PlacementAccuracies(*held, held_best_counted),
             psc = eval::PlacementAccuracies(*held, held_shipped_counted);
  const double mb = eval::MeanPlacementAccuracy(*held, held_best),
               ms = eval::MeanPlacementAccuracy(*held, held_shipped),
               mbc = eval::MeanPlacementAccuracy(*held, held_best_counted),
               msc = eval::MeanPlacementAccuracy(*held, held_shipped_counted);
  Print("tuned detector on the held-out set, every detection", pb, mb);
  Print("tuned detector and step counter on the held-out set", pbc, mbc);
  Print("shipped detector on the held-out set, every detection", ps, ms);
  Print("shipped detector and step counter on the held-out set", psc, msc);
  if (!json_path.empty()) {
    std::ofstream out(json_path);
    out << "{\"tune_dir\": " << io::JsonQuote(tune_dir)
        << ", \"eval_dir\": " << io::JsonQuote(eval_dir) << ", \"settings_tried\": " << tried
        << ", \"best\": " << SettingsJson(best) << ", \"tuning_score\": " << best_score
        << ", \"counters_tried\": " << counters_tried
        << ", \"best_counter\": " << CounterJson(best_counter)
        << ", \"counter_tuning_score\": " << best_counter_score
        << ", \"heldout\": {\"tuned\": {\"mean\": " << mb
        << ", \"per_placement\": " << PlacementsJson(pb) << "}, \"shipped\": {\"mean\": " << ms
        << ", \"per_placement\": " << PlacementsJson(ps)
        << "}, \"tuned_counted\": {\"mean\": " << mbc
        << ", \"per_placement\": " << PlacementsJson(pbc)
        << "}, \"shipped_counted\": {\"mean\": " << msc
        << ", \"per_placement\": " << PlacementsJson(psc) << "}}}\n";
    if (!out) return fail(absl::InternalError(absl::StrCat(json_path, ": cannot write")));
  }
  return kExitOk;
}

}  // namespace headway::cli
