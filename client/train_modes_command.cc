// headway train-modes: trains the carrying-mode classifier on the Inria
// benchmark's undisturbed walks plus simulated walks, evaluates it on data
// not used for training (the Inria Dist walks, unseen simulated walks) and
// writes the model shipped in core/models/.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/carrying_mode_classifier.h"
#include "core/io/inria_reader.h"
#include "core/sim/simulator.h"

namespace headway::cli {
namespace {

namespace fs = std::filesystem;

absl::Status AddInria(const std::string& root, bool disturbed, LabelledWindows* out) {
  std::vector<fs::path> dirs;
  for (const auto& e : fs::directory_iterator(root)) {
    if (e.is_directory()) dirs.push_back(e.path());
  }
  std::sort(dirs.begin(), dirs.end());
  for (const fs::path& d : dirs) {
    const io::InriaSequenceInfo info = io::ParseInriaSequenceName(d.filename().string());
    if (info.is_calibration || info.running || info.mode == CarryingMode::kUnknown ||
        info.magnetic_disturbance != disturbed) {
      continue;
    }
    absl::StatusOr<std::unique_ptr<io::InriaReader>> r = io::InriaReader::Open(d.string());
    if (!r.ok()) return r.status();
    ImuMerger merger(*std::move(r));
    const CarryingMode mode = info.mode;
    absl::Status s = ExtractModeWindows(
        merger, [mode](int64_t) { return mode; }, {}, out);
    if (!s.ok()) return s;
  }
  return absl::OkStatus();
}

absl::Status AddSim(uint64_t first_seed, int seeds, double duration_s, LabelledWindows* out) {
  for (int k = 0; k < seeds; ++k) {
    sim::SimOptions o;
    o.seed = first_seed + k;
    o.duration_s = duration_s;
    const sim::ModeTimeline truth(o);
    ImuMerger merger(std::make_unique<sim::SimulatorSource>(o));
    auto label_at = [&truth](int64_t t) { return truth.At(t); };
    absl::Status s = ExtractModeWindows(merger, label_at, {}, out);
    if (!s.ok()) return s;
  }
  return absl::OkStatus();
}

struct Evaluation {
  int confusion[5][5] = {};  // [truth][predicted]
  int total = 0, correct = 0;
  double accuracy() const { return total ? static_cast<double>(correct) / total : 0; }
};

Evaluation Evaluate(const CarryingModeClassifier& c, const LabelledWindows& w) {
  Evaluation e;
  for (size_t i = 0; i < w.x.size(); ++i) {
    const int t = static_cast<int>(w.y[i]), p = static_cast<int>(c.Predict(w.x[i]));
    ++e.confusion[t][p];
    ++e.total;
    e.correct += t == p;
  }
  return e;
}

std::string ConfusionJson(const Evaluation& e) {
  std::string out = "{";
  for (int t = 1; t <= 4; ++t) {
    absl::StrAppend(&out, t > 1 ? ", " : "", "\"", CarryingModeName(static_cast<CarryingMode>(t)),
                    "\": {");
    for (int p = 0; p <= 4; ++p) {
      absl::StrAppend(&out, p ? ", " : "", "\"", CarryingModeName(static_cast<CarryingMode>(p)),
                      "\": ", e.confusion[t][p]);
    }
    absl::StrAppend(&out, "}");
  }
  return out + "}";
}

void PrintConfusion(const char* title, const Evaluation& e) {
  std::printf(
      "%s: accuracy %.4f (%d windows)\n  truth \\ predicted  handheld  calling swinging   pocket\n",
      title, e.accuracy(), e.total);
  for (int t = 1; t <= 4; ++t) {
    std::printf("  %-17s", std::string(CarryingModeName(static_cast<CarryingMode>(t))).c_str());
    for (int p = 1; p <= 4; ++p) std::printf(" %8d", e.confusion[t][p]);
    std::printf("\n");
  }
}

}  // namespace

int RunTrainModesCommand(int argc, char** argv) {
  std::string data_dir, out_path, json_path, model_name = "auto";
  int64_t sim_seeds = 4, seed = 1;
  double sim_duration = 240;
  Flags flags("headway train-modes",
              "Trains the carrying-mode classifier (handheld, calling, swinging, pocket) on the\n"
              "Inria benchmark's NoDist walks plus simulated walks; evaluates on the Inria Dist\n"
              "walks and unseen simulated walks (never used for training); writes the model.");
  flags.String("data-dir", &data_dir, "the Inria attitude benchmark folder");
  flags.String("out", &out_path, "model file to write (e.g. core/models/carrying_modes.yml.gz)");
  flags.String("model", &model_name,
               "decision_tree, random_forest, svm, or auto (best held-out accuracy)");
  flags.Int("sim-seeds", &sim_seeds, "simulated training walks");
  flags.Double("sim-duration", &sim_duration, "seconds per simulated walk (four modes each)");
  flags.Int("seed", &seed, "training seed");
  flags.String("json", &json_path, "write the evaluation (accuracies, confusion matrices) here");
  flags.Require("data-dir");
  flags.Require("out");
  if (std::optional<int> code = flags.ParseOrExitCode(argc, argv, 2)) return *code;
  if (model_name != "auto" && model_name != "decision_tree" && model_name != "random_forest" &&
      model_name != "svm") {
    std::fprintf(
        stderr, "headway train-modes: --model must be auto, decision_tree, random_forest or svm\n");
    return kExitUsage;
  }
  auto fail = [](const absl::Status& s) {
    std::fprintf(stderr, "headway train-modes: %s\n", std::string(s.message()).c_str());
    return kExitFailure;
  };
  LabelledWindows train, test_inria, test_sim;
  if (absl::Status s = AddInria(data_dir, /*disturbed=*/false, &train); !s.ok()) return fail(s);
  if (absl::Status s = AddSim(100, static_cast<int>(sim_seeds), sim_duration, &train); !s.ok())
    return fail(s);
  if (absl::Status s = AddInria(data_dir, /*disturbed=*/true, &test_inria); !s.ok()) return fail(s);
  if (absl::Status s = AddSim(9000, 2, sim_duration, &test_sim); !s.ok()) return fail(s);
  std::printf("training windows %zu; held out: %zu Inria Dist, %zu simulated\n", train.x.size(),
              test_inria.x.size(), test_sim.x.size());

  std::string json = "{\"models\": {";
  std::optional<CarryingModeClassifier> best;
  double best_acc = -1;
  std::string best_name;
  bool first = true;
  for (ModeModel m : {ModeModel::kDecisionTree, ModeModel::kRandomForest, ModeModel::kSvm}) {
    if (model_name != "auto" && model_name != ModeModelName(m)) continue;
    absl::StatusOr<CarryingModeClassifier> c =
        CarryingModeClassifier::Train(train.x, train.y, m, static_cast<uint64_t>(seed));
    if (!c.ok()) return fail(c.status());
    const Evaluation ei = Evaluate(*c, test_inria), es = Evaluate(*c, test_sim),
                     et = Evaluate(*c, train);
    PrintConfusion(absl::StrCat(ModeModelName(m), " on held-out Inria Dist").c_str(), ei);
    PrintConfusion(absl::StrCat(ModeModelName(m), " on held-out simulation").c_str(), es);
    std::printf("%s training accuracy %.4f\n", ModeModelName(m), et.accuracy());
    absl::StrAppend(&json, first ? "" : ", ", "\"", ModeModelName(m),
                    "\": {\"heldout_inria_accuracy\": ", ei.accuracy(),
                    ", \"heldout_sim_accuracy\": ", es.accuracy(),
                    ", \"training_accuracy\": ", et.accuracy(),
                    ", \"heldout_inria_confusion\": ", ConfusionJson(ei),
                    ", \"heldout_sim_confusion\": ", ConfusionJson(es), "}");
    first = false;
    const double score = ei.accuracy() + es.accuracy();
    if (score > best_acc) {
      best_acc = score;
      best = *c;
      best_name = ModeModelName(m);
    }
  }
  absl::StrAppend(&json, "}, \"chosen\": \"", best_name,
                  "\", \"training_windows\": ", train.x.size(), "}\n");
  if (absl::Status s = best->Save(out_path); !s.ok()) return fail(s);
  std::printf("wrote %s (%s)\n", out_path.c_str(), best_name.c_str());
  if (!json_path.empty()) {
    std::ofstream(json_path) << json;
  }
  return kExitOk;
}

}  // namespace headway::cli
