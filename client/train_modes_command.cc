// headway train-modes: trains the carrying-mode classifier on the Inria
// benchmark's undisturbed walks plus simulated walks, judges it leaving one
// walker out and on data never used for training (the Dist walks, unseen
// simulated walks) and writes the model shipped in core/models/.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <optional>
#include <string>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/geometry.h"
#include "core/io/ilc_reader.h"
#include "core/io/inria_reader.h"
#include "core/io/json.h"
#include "core/pedestrian/carrying_mode_classifier.h"
#include "core/pedestrian/mode_change.h"
#include "core/pipeline/mode_change_resolver.h"
#include "core/sim/simulator.h"

ABSL_FLAG(std::string, train_modes_data_dir, "", "the Inria attitude benchmark folder");
ABSL_FLAG(std::string, train_modes_out, "",
          "model file to write (e.g. core/models/carrying_modes.yml.gz)");
ABSL_FLAG(std::string, train_modes_model, "auto",
          "decision_tree, random_forest, svm, or auto (best leave-one-walker-out accuracy\n"
          "on the left-out walkers' NoDist walks)");
ABSL_FLAG(std::string, train_modes_ilc_dir, "",
          "also judge on ILC 2020 traces (another phone, all handheld; never trained on)");
ABSL_FLAG(int64_t, train_modes_sim_seeds, 4, "simulated training walks");
ABSL_FLAG(double, train_modes_sim_duration, 240, "seconds per simulated walk (four modes each)");
ABSL_FLAG(int64_t, train_modes_seed, 1, "training seed");
ABSL_FLAG(std::string, train_modes_json, "",
          "write the evaluation (accuracies, confusion matrices) here");
ABSL_FLAG(
    std::string, train_modes_features_csv, "",
    "also write every Inria window's features here (source,walker,condition,grip,mode,f0..),\n"
    "for looking at what separates the modes");

namespace headway::cli {
namespace {

namespace fs = std::filesystem;

// Windows of the Inria walks (running left out), by walker and condition.
struct UserWindows {
  LabelledWindows nodist, dist;
  LabelledWindows train;  // nodist, plus the swinging walks in other grips
  // The same windows walk by walk, in time order (for ModeChangeDetector).
  std::vector<LabelledWindows> nodist_walks, dist_walks;
  std::vector<std::string> train_names;  // the folders of `train`
};

void Append(const LabelledWindows& from, LabelledWindows* to) {
  to->x.insert(to->x.end(), from.x.begin(), from.x.end());
  to->y.insert(to->y.end(), from.y.begin(), from.y.end());
}

// A source whose device frame is turned by R: the same motion with the
// phone held another way round.
class RotatedSource : public SensorSource {
 public:
  RotatedSource(std::unique_ptr<SensorSource> in, const Eigen::Matrix3d& r)
      : in_(std::move(in)), r_(r) {}
  absl::StatusOr<bool> Next(SensorEvent* event) override {
    absl::StatusOr<bool> got = in_->Next(event);
    if (got.ok() && *got) {
      if (auto* s = std::get_if<ImuSample>(event)) {
        s->accel_mps2 = r_ * s->accel_mps2;
        s->gyro_radps = r_ * s->gyro_radps;
        s->mag_ut = r_ * s->mag_ut;
      }
    }
    return got;
  }

 private:
  std::unique_ptr<SensorSource> in_;
  Eigen::Matrix3d r_;
};

// How a swinging hand grips the phone varies (the two walkers' grips put
// gravity along -x or -y): swinging walks are also learnt turned about the
// screen normal, so that gravity lies along each in-plane axis. Not with
// gravity along z: a phone swung screen-up is rare, and those turned copies
// looked like a phone held flat (ILC's surveyors' windows came out swinging).
std::vector<Eigen::Matrix3d> SwingingGrips() {
  const double h = kPi / 2;
  std::vector<Eigen::Matrix3d> r;
  for (double z : {0.0, h, 2 * h, 3 * h}) {
    r.push_back(Eigen::AngleAxisd(z, Eigen::Vector3d::UnitZ()).toRotationMatrix());
  }
  return r;
}

// One CSV row per window: where it came from, its label and its features.
void WriteFeatureRows(std::FILE* csv, const std::string& source, const io::InriaSequenceInfo& info,
                      size_t grip, const LabelledWindows& w) {
  if (csv == nullptr) return;
  for (size_t r = 0; r < w.x.size(); ++r) {
    std::fprintf(csv, "%s,%s,%s,%zu,%s", source.c_str(), info.user.c_str(),
                 info.magnetic_disturbance ? "dist" : "nodist", grip,
                 std::string(CarryingModeName(w.y[r])).c_str());
    for (float v : w.x[r]) std::fprintf(csv, ",%.6g", v);
    std::fprintf(csv, "\n");
  }
}

absl::Status AddInria(const std::string& root, std::map<std::string, UserWindows>* out,
                      std::FILE* csv) {
  std::vector<fs::path> dirs;
  for (const auto& e : fs::directory_iterator(root)) {
    if (e.is_directory()) dirs.push_back(e.path());
  }
  std::sort(dirs.begin(), dirs.end());
  for (const fs::path& d : dirs) {
    const io::InriaSequenceInfo info = io::ParseInriaSequenceName(d.filename().string());
    if (info.is_calibration || info.running || info.mode == CarryingMode::kUnknown ||
        info.user.empty()) {
      continue;
    }
    const CarryingMode mode = info.mode;
    UserWindows& u = (*out)[info.user];
    const bool augment = mode == CarryingMode::kSwinging && !info.magnetic_disturbance;
    const std::vector<Eigen::Matrix3d> grips =
        augment ? SwingingGrips() : std::vector<Eigen::Matrix3d>{Eigen::Matrix3d::Identity()};
    for (size_t g = 0; g < grips.size(); ++g) {
      absl::StatusOr<std::unique_ptr<io::InriaReader>> r = io::InriaReader::Open(d.string());
      if (!r.ok()) return r.status();
      ImuMerger merger(std::make_unique<RotatedSource>(*std::move(r), grips[g]));
      LabelledWindows w;
      absl::Status s = ExtractModeWindows(
          merger, [mode](int64_t) { return mode; }, {}, &w);
      if (!s.ok()) return absl::Status(s.code(), absl::StrCat(d.string(), ": ", s.message()));
      WriteFeatureRows(csv, d.filename().string(), info, g, w);
      if (info.magnetic_disturbance) {
        Append(w, &u.dist);
        u.dist_walks.push_back(w);
        continue;
      }
      if (g == 0) {
        Append(w, &u.nodist);
        u.nodist_walks.push_back(w);
        u.train_names.push_back(d.filename().string());
      }
      Append(w, &u.train);
    }
  }
  if (out->empty()) {
    return absl::NotFoundError(
        absl::StrCat(root, ": no Inria walk folders (<User>_<Phone>_<Dist|NoDist>_<Motion>)"));
  }
  return absl::OkStatus();
}

// ILC 2020 traces (another phone, 50 Hz): the surveyor holds the phone flat
// in front of the body, so every window is handheld. Never trained on.
absl::Status AddIlcHandheld(const std::string& root, LabelledWindows* out) {
  std::vector<fs::path> files;
  std::error_code ec;
  for (fs::recursive_directory_iterator it(root, ec), end; !ec && it != end; it.increment(ec)) {
    if (it->is_regular_file(ec) && it->path().extension() == ".txt" &&
        it->path().parent_path().filename() == "path_data_files") {
      files.push_back(it->path());
    }
  }
  if (ec) return absl::NotFoundError(absl::StrCat(root, ": ", ec.message()));
  std::sort(files.begin(), files.end());
  for (const fs::path& f : files) {
    absl::StatusOr<std::unique_ptr<io::IlcReader>> r = io::IlcReader::Open(f.string());
    if (!r.ok()) return r.status();
    ImuMerger merger(*std::move(r));
    absl::Status s = ExtractModeWindows(
        merger, [](int64_t) { return CarryingMode::kHandheld; }, {}, out);
    if (!s.ok()) return s;
  }
  if (files.empty())
    return absl::NotFoundError(absl::StrCat(root, ": no ILC path_data_files/*.txt"));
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
  void Count(CarryingMode truth, CarryingMode predicted) {
    ++confusion[static_cast<int>(truth)][static_cast<int>(predicted)];
    ++total;
    correct += truth == predicted;
  }
  double ModeAccuracy(int t) const {
    int n = 0;
    for (int p = 0; p < 5; ++p) n += confusion[t][p];
    return n ? static_cast<double>(confusion[t][t]) / n : 0;
  }
  void Add(const Evaluation& o) {
    for (int t = 0; t < 5; ++t) {
      for (int p = 0; p < 5; ++p) confusion[t][p] += o.confusion[t][p];
    }
    total += o.total;
    correct += o.correct;
  }
};

Evaluation Evaluate(const CarryingModeClassifier& c, const LabelledWindows& w) {
  Evaluation e;
  for (size_t i = 0; i < w.x.size(); ++i) e.Count(w.y[i], c.Predict(w.x[i]));
  return e;
}

// What the pipeline uses: the mode ModeChangeDetector has confirmed after
// each window, walk by walk (kUnknown until a first mode is confirmed, which
// counts as wrong).
Evaluation EvaluateConfirmed(const CarryingModeClassifier& c,
                             const std::vector<LabelledWindows>& walks) {
  Evaluation e;
  for (const LabelledWindows& w : walks) {
    ModeChangeDetector detector(ModeChangeOptions{}.confirm_windows);  // as the pipeline
    for (size_t i = 0; i < w.x.size(); ++i) {
      detector.Update(c.Predict(w.x[i]));
      e.Count(w.y[i], detector.mode());
    }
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

std::string PerModeJson(const Evaluation& e) {
  std::string out = "{";
  for (int t = 1; t <= 4; ++t) {
    absl::StrAppend(&out, t > 1 ? ", " : "", "\"", CarryingModeName(static_cast<CarryingMode>(t)),
                    "\": ", e.ModeAccuracy(t));
  }
  return out + "}";
}

void PrintConfusion(const char* title, const Evaluation& e) {
  std::printf(
      "%s: accuracy %.4f (%d windows)\n"
      "  truth \\ predicted  handheld  calling swinging   pocket  unknown\n",
      title, e.accuracy(), e.total);
  for (int t = 1; t <= 4; ++t) {
    std::printf("  %-17s", std::string(CarryingModeName(static_cast<CarryingMode>(t))).c_str());
    for (int p = 1; p <= 4; ++p) std::printf(" %8d", e.confusion[t][p]);
    std::printf(" %8d\n", e.confusion[t][0]);
  }
}

}  // namespace

int RunTrainModesCommand(int argc, char** argv) {
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway train-modes",
           "train_modes_",
           "Trains the carrying-mode classifier (handheld, calling, swinging, pocket) on the\n"
           "Inria benchmark's NoDist walks of every walker in --data-dir plus simulated walks, "
           "and\n"
           "writes the model. Judged two ways on data never used for training:\n"
           "  leave one walker out: train on the other walkers' NoDist walks, test on the "
           "left-out\n"
           "    walker's walks (NoDist: used to choose the model kind with --model auto; Dist: "
           "only\n"
           "    reported);\n"
           "  the shipped model on every walker's Dist walks and on unseen simulated walks.",
           {"data-dir", "out"}},
          argc, argv, 2))
    return *code;
  std::string data_dir = absl::GetFlag(FLAGS_train_modes_data_dir);
  std::string out_path = absl::GetFlag(FLAGS_train_modes_out);
  std::string model_name = absl::GetFlag(FLAGS_train_modes_model);
  std::string ilc_dir = absl::GetFlag(FLAGS_train_modes_ilc_dir);
  int64_t sim_seeds = absl::GetFlag(FLAGS_train_modes_sim_seeds);
  double sim_duration = absl::GetFlag(FLAGS_train_modes_sim_duration);
  int64_t seed = absl::GetFlag(FLAGS_train_modes_seed);
  std::string json_path = absl::GetFlag(FLAGS_train_modes_json);
  if (sim_seeds < 0 || sim_seeds > 1000) {
    std::fprintf(stderr, "headway train-modes: --sim-seeds must be in [0, 1000]\n");
    return kExitUsage;
  }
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
  std::map<std::string, UserWindows> users;
  LabelledWindows sim_train, sim_test;
  std::unique_ptr<std::FILE, int (*)(std::FILE*)> csv(nullptr, &std::fclose);
  if (const std::string path = absl::GetFlag(FLAGS_train_modes_features_csv); !path.empty()) {
    csv.reset(std::fopen(path.c_str(), "w"));
    if (!csv) {
      std::fprintf(stderr, "headway train-modes: cannot write %s\n", path.c_str());
      return kExitFailure;
    }
    std::fprintf(csv.get(), "source,walker,condition,grip,mode");
    for (int k = 0; k < kNumModeFeatures; ++k) std::fprintf(csv.get(), ",f%d", k);
    std::fprintf(csv.get(), "\n");
  }
  if (absl::Status s = AddInria(data_dir, &users, csv.get()); !s.ok()) return fail(s);
  if (csv) {  // every row is written now: a full disk is an error, not a short file
    const bool bad = std::ferror(csv.get()) != 0;
    if (std::fclose(csv.release()) != 0 || bad) {
      std::fprintf(stderr, "headway train-modes: writing %s failed\n",
                   absl::GetFlag(FLAGS_train_modes_features_csv).c_str());
      return kExitFailure;
    }
  }
  if (absl::Status s = AddSim(100, static_cast<int>(sim_seeds), sim_duration, &sim_train); !s.ok())
    return fail(s);
  if (absl::Status s = AddSim(9000, 2, sim_duration, &sim_test); !s.ok()) return fail(s);
  LabelledWindows ilc;
  if (!ilc_dir.empty()) {
    if (absl::Status s = AddIlcHandheld(ilc_dir, &ilc); !s.ok()) return fail(s);
  }
  LabelledWindows train = sim_train, test_dist;
  for (const auto& [name, u] : users) {
    Append(u.train, &train);
    Append(u.dist, &test_dist);
    std::printf("walker %s: %zu NoDist, %zu Dist windows\n", name.c_str(), u.nodist.x.size(),
                u.dist.x.size());
  }
  std::printf("training windows %zu (%zu simulated); held out: %zu Dist, %zu simulated\n",
              train.x.size(), sim_train.x.size(), test_dist.x.size(), sim_test.x.size());

  std::string json = "{\"models\": {";
  ModeModel best_kind = ModeModel::kRandomForest;
  std::optional<CarryingModeClassifier> best;  // trained on every walker
  double best_score = -1;
  bool first = true;
  for (ModeModel m : {ModeModel::kDecisionTree, ModeModel::kRandomForest, ModeModel::kSvm}) {
    if (model_name != "auto" && model_name != ModeModelName(m)) continue;
    absl::StrAppend(&json, first ? "" : ", ", "\"", ModeModelName(m), "\": {");
    first = false;
    // Leave one walker out.
    Evaluation louo_nodist, louo_dist, louo_nodist_confirmed, louo_dist_confirmed;
    if (users.size() >= 2) {
      absl::StrAppend(&json, "\"leave_one_walker_out\": {");
      bool first_user = true;
      for (const auto& [held, u] : users) {
        LabelledWindows fold = sim_train;
        for (const auto& [name, other] : users) {
          if (name != held) Append(other.train, &fold);
        }
        absl::StatusOr<CarryingModeClassifier> c =
            CarryingModeClassifier::Train(fold.x, fold.y, m, static_cast<uint64_t>(seed));
        if (!c.ok()) return fail(c.status());
        const Evaluation en = Evaluate(*c, u.nodist), ed = Evaluate(*c, u.dist);
        PrintConfusion(
            absl::StrCat(ModeModelName(m), " trained without ", held, ", on ", held, " NoDist")
                .c_str(),
            en);
        PrintConfusion(
            absl::StrCat(ModeModelName(m), " trained without ", held, ", on ", held, " Dist")
                .c_str(),
            ed);
        const Evaluation cn = EvaluateConfirmed(*c, u.nodist_walks),
                         cd = EvaluateConfirmed(*c, u.dist_walks);
        PrintConfusion(absl::StrCat(ModeModelName(m), " trained without ", held, ", on ", held,
                                    " Dist, confirmed modes")
                           .c_str(),
                       cd);
        louo_nodist.Add(en);
        louo_dist.Add(ed);
        louo_nodist_confirmed.Add(cn);
        louo_dist_confirmed.Add(cd);
        absl::StrAppend(
            &json, first_user ? "" : ", ", io::JsonQuote(held),
            ": {\"nodist_accuracy\": ", en.accuracy(), ", \"dist_accuracy\": ", ed.accuracy(),
            ", \"nodist_per_mode\": ", PerModeJson(en), ", \"dist_per_mode\": ", PerModeJson(ed),
            ", \"dist_confusion\": ", ConfusionJson(ed),
            ", \"nodist_confirmed_per_mode\": ", PerModeJson(cn),
            ", \"dist_confirmed_per_mode\": ", PerModeJson(cd),
            ", \"dist_confirmed_confusion\": ", ConfusionJson(cd), "}");
        first_user = false;
      }
      absl::StrAppend(&json, ", \"nodist_accuracy\": ", louo_nodist.accuracy(),
                      ", \"dist_accuracy\": ", louo_dist.accuracy(),
                      ", \"nodist_confirmed_accuracy\": ", louo_nodist_confirmed.accuracy(),
                      ", \"dist_confirmed_accuracy\": ", louo_dist_confirmed.accuracy(), "}, ");
    }
    // The model trained on every walker.
    absl::StatusOr<CarryingModeClassifier> c =
        CarryingModeClassifier::Train(train.x, train.y, m, static_cast<uint64_t>(seed));
    if (!c.ok()) return fail(c.status());
    const Evaluation ei = Evaluate(*c, test_dist), es = Evaluate(*c, sim_test),
                     et = Evaluate(*c, train);
    PrintConfusion(absl::StrCat(ModeModelName(m), " (all walkers) on held-out Dist").c_str(), ei);
    PrintConfusion(absl::StrCat(ModeModelName(m), " on held-out simulation").c_str(), es);
    std::printf("%s training accuracy %.4f\n", ModeModelName(m), et.accuracy());
    if (!ilc.x.empty()) {
      const Evaluation eilc = Evaluate(*c, ilc);
      PrintConfusion(absl::StrCat(ModeModelName(m), " on ILC (another phone, handheld)").c_str(),
                     eilc);
      absl::StrAppend(&json, "\"heldout_ilc_handheld_accuracy\": ", eilc.accuracy(), ", ");
    }
    absl::StrAppend(&json, "\"heldout_inria_accuracy\": ", ei.accuracy(),
                    ", \"heldout_sim_accuracy\": ", es.accuracy(),
                    ", \"training_accuracy\": ", et.accuracy(),
                    ", \"heldout_inria_per_mode\": ", PerModeJson(ei),
                    ", \"heldout_inria_confusion\": ", ConfusionJson(ei),
                    ", \"heldout_sim_confusion\": ", ConfusionJson(es), "}");
    // The choice looks only at the left-out walkers' NoDist walks (or, with
    // one walker, at simulation): the Dist figures stay unseen by it.
    const double score = users.size() >= 2 ? louo_nodist.accuracy() : es.accuracy();
    if (score > best_score) {
      best_score = score;
      best_kind = m;
      best = *std::move(c);
    }
  }
  absl::StrAppend(&json, "}, \"chosen\": \"", ModeModelName(best_kind),
                  "\", \"training_windows\": ", train.x.size(), "}\n");
  std::vector<std::string> trained_on;  // the shipped model's walks, for the suites
  for (const auto& [name, u] : users)
    trained_on.insert(trained_on.end(), u.train_names.begin(), u.train_names.end());
  best->set_trained_on(std::move(trained_on));
  if (absl::Status s = best->Save(out_path); !s.ok()) return fail(s);
  std::printf("wrote %s (%s)\n", out_path.c_str(), ModeModelName(best_kind));
  if (!json_path.empty()) {
    std::ofstream out(json_path);
    out << json;
    if (!out) return fail(absl::InternalError(absl::StrCat(json_path, ": cannot write")));
  }
  return kExitOk;
}

}  // namespace headway::cli
