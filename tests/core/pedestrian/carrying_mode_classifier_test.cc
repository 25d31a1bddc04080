#include "core/pedestrian/carrying_mode_classifier.h"

#include <filesystem>
#include <fstream>

#include "core/io/inria_reader.h"
#include "core/sim/simulator.h"
#include "core/state_io.h"
#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway {
namespace {

LabelledWindows SimWindows(uint64_t seed, double duration_s) {
  sim::SimOptions o;
  o.seed = seed;
  o.duration_s = duration_s;
  const sim::ModeTimeline truth(o);
  ImuMerger merger(std::make_unique<sim::SimulatorSource>(o));
  LabelledWindows w;
  EXPECT_TRUE(ExtractModeWindows(
                  merger, [&truth](int64_t t) { return truth.At(t); }, {}, &w)
                  .ok());
  return w;
}

double Accuracy(const CarryingModeClassifier& c, const LabelledWindows& w) {
  int ok = 0;
  for (size_t i = 0; i < w.x.size(); ++i) ok += c.Predict(w.x[i]) == w.y[i];
  return static_cast<double>(ok) / w.x.size();
}

TEST(CarryingModeClassifierTest, LearnsSimulatedModesAndGeneralisesToOtherWalkers) {
  LabelledWindows train = SimWindows(1, 240), more = SimWindows(2, 240);
  train.x.insert(train.x.end(), more.x.begin(), more.x.end());
  train.y.insert(train.y.end(), more.y.begin(), more.y.end());
  const LabelledWindows test = SimWindows(77, 240);
  for (ModeModel m : {ModeModel::kDecisionTree, ModeModel::kRandomForest, ModeModel::kSvm}) {
    auto c = CarryingModeClassifier::Train(train.x, train.y, m, 1);
    ASSERT_TRUE(c.ok()) << c.status();
    const double acc = Accuracy(*c, test);
    std::printf("%s: unseen simulated walker accuracy %.4f\n", ModeModelName(m), acc);
    EXPECT_GT(acc, 0.9) << ModeModelName(m);
    // Save, load, same predictions.
    const std::string path = ::headway::testing::ScratchDir() + "/m.yml.gz";
    ASSERT_TRUE(c->Save(path).ok());
    auto loaded = CarryingModeClassifier::Load(path);
    ASSERT_TRUE(loaded.ok()) << loaded.status();
    for (size_t i = 0; i < test.x.size(); i += 7)
      EXPECT_EQ(loaded->Predict(test.x[i]), c->Predict(test.x[i]));
    EXPECT_TRUE(loaded->trained_on().empty());
  }
}

// A model says what it was trained on, so the suites judge it on the rest.
TEST(CarryingModeClassifierTest, AModelListsTheWalksItWasTrainedOn) {
  const LabelledWindows train = SimWindows(1, 120);
  auto c = CarryingModeClassifier::Train(train.x, train.y, ModeModel::kDecisionTree, 1);
  ASSERT_TRUE(c.ok()) << c.status();
  c->set_trained_on({"Ann_Pixel2_NoDist_Texting", "Ann_Pixel2_NoDist_Swinging"});
  const std::string path = ::headway::testing::ScratchDir() + "/m.yml.gz";
  ASSERT_TRUE(c->Save(path).ok());
  auto loaded = CarryingModeClassifier::Load(path);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  EXPECT_EQ(loaded->trained_on(), c->trained_on());
  // The shipped model: both Inria walkers' undisturbed walks (not running).
  auto shipped = CarryingModeClassifier::Load(DefaultModeModelPath());
  ASSERT_TRUE(shipped.ok()) << shipped.status();
  ASSERT_EQ(shipped->trained_on().size(), 12u);
  for (const std::string& name : shipped->trained_on()) {
    const io::InriaSequenceInfo info = io::ParseInriaSequenceName(name);
    EXPECT_FALSE(info.magnetic_disturbance) << name;
    EXPECT_FALSE(info.running) << name;
  }
}

// After a gap in the stream (an app in the background) the recogniser
// waits for a full window again: the missed hops must not fire one after
// another on windows of one sample, two, ... (three alike confirm a mode).
// And a client's dense timestamps do not grow its window without bound.
TEST(ModeRecognizerTest, AGapStartsAFreshWindowAndDenseSamplesAreBounded) {
  auto shipped = CarryingModeClassifier::Load(DefaultModeModelPath());
  ASSERT_TRUE(shipped.ok()) << shipped.status();
  ModeRecognizer r(&*shipped);
  ImuSample s;
  s.has_accel = s.has_gyro = true;
  auto feed = [&](double from_s, double to_s, double rate_hz) {
    int predictions = 0;
    for (int k = 0; from_s + k / rate_hz < to_s; ++k) {
      s.t_ns = SToNs(from_s + k / rate_hz);
      s.accel_mps2 = Eigen::Vector3d(0.3 * std::sin(k * 0.2), 0, 9.81);
      s.gyro_radps = Eigen::Vector3d(0, 0.1 * std::cos(k * 0.2), 0);
      predictions += r.Update(s).has_value();
    }
    return predictions;
  };
  EXPECT_EQ(feed(0, 10.005, 100), 9);  // one a second once the first 2 s are in
  EXPECT_EQ(feed(70, 71.5, 100), 0);   // a minute later: the window is refilling
  EXPECT_EQ(feed(71.5, 75.005, 100), 4);
  // 1 MHz for 0.1 s: the window keeps at most 1 kHz's worth (it would be
  // 100,000 samples, in every snapshot).
  feed(80, 80.1, 1e6);
  StateWriter w;
  r.SaveState(&w);
  EXPECT_LT(w.bytes().size(), 2001u * 40);
  ModeRecognizer back(&*shipped);
  StateReader rd(w.bytes());
  back.LoadState(&rd);
  EXPECT_FALSE(rd.failed());
}

TEST(CarryingModeClassifierTest, BadModelFilesAreRefused) {
  EXPECT_EQ(CarryingModeClassifier::Load("/nonexistent.yml").status().code(),
            absl::StatusCode::kNotFound);
  const std::string path = ::headway::testing::ScratchDir() + "/junk.yml";
  std::ofstream(path) << "%YAML:1.0\nsomething: 1\n";
  EXPECT_FALSE(CarryingModeClassifier::Load(path).ok());
  EXPECT_FALSE(CarryingModeClassifier::Train({}, {}, ModeModel::kRandomForest, 1).ok());
}

// The shipped model on walks it never saw (the Inria Dist sequences).
TEST(CarryingModeClassifierTest, ShippedModelOnHeldOutInriaWalks) {
  HEADWAY_REQUIRE_DATA("inria-attitude", root);
  auto c = CarryingModeClassifier::Load(DefaultModeModelPath());
  ASSERT_TRUE(c.ok()) << c.status();
  int total = 0, correct = 0;
  for (const auto& d : std::filesystem::directory_iterator(root)) {
    if (!d.is_directory()) continue;
    const auto info = io::ParseInriaSequenceName(d.path().filename().string());
    if (!info.magnetic_disturbance || info.running) continue;
    auto r = io::InriaReader::Open(d.path().string());
    ASSERT_TRUE(r.ok());
    ImuMerger merger(*std::move(r));
    LabelledWindows w;
    const CarryingMode mode = info.mode;
    ASSERT_TRUE(ExtractModeWindows(
                    merger, [mode](int64_t) { return mode; }, {}, &w)
                    .ok());
    for (size_t i = 0; i < w.x.size(); ++i) correct += c->Predict(w.x[i]) == w.y[i];
    total += static_cast<int>(w.x.size());
  }
  std::printf("shipped model, held-out Inria Dist walks: %.4f (%d windows)\n",
              static_cast<double>(correct) / total, total);
  EXPECT_GE(static_cast<double>(correct) / total, 0.95);
}

}  // namespace
}  // namespace headway
