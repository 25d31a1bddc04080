// Carrying-mode recognition (paper section III.B): handheld, calling,
// swinging or pocket, from 2 s windows of accelerometer and gyroscope with
// an OpenCV ml classifier (a decision tree as in the paper, or a random
// forest). Features are invariant to which way round the phone sits (hand,
// pocket side): absolute gravity direction components and magnitudes.
#ifndef HEADWAY_CORE_PEDESTRIAN_CARRYING_MODE_CLASSIFIER_H_
#define HEADWAY_CORE_PEDESTRIAN_CARRYING_MODE_CLASSIFIER_H_

#include <array>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/io/sensor_stream.h"
#include "core/state_io.h"
#include "core/types.h"
#include "opencv2/ml.hpp"

namespace headway {

inline constexpr int kNumModeFeatures = 23;
using ModeFeatures = std::array<float, kNumModeFeatures>;

// Features of a window of merged samples (needs accel and gyro).
ModeFeatures ComputeModeFeatures(const std::deque<ImuSample>& window);

enum class ModeModel { kDecisionTree, kRandomForest, kSvm };
const char* ModeModelName(ModeModel m);

class CarryingModeClassifier {
 public:
  // Trains on rows of features with labels (handheld..pocket). Deterministic
  // for a seed (OpenCV's RNG is seeded).
  static absl::StatusOr<CarryingModeClassifier> Train(const std::vector<ModeFeatures>& x,
                                                      const std::vector<CarryingMode>& y,
                                                      ModeModel model, uint64_t seed);
  static absl::StatusOr<CarryingModeClassifier> Load(const std::string& path);
  absl::Status Save(const std::string& path) const;
  // Safe to call from several threads (sessions share one classifier).
  CarryingMode Predict(const ModeFeatures& f) const;
  // The recordings the model was trained on (folder names), so a suite can
  // judge it only on the others; empty when the file does not say.
  const std::vector<std::string>& trained_on() const { return trained_on_; }
  void set_trained_on(std::vector<std::string> names) { trained_on_ = std::move(names); }

 private:
  CarryingModeClassifier(cv::Ptr<cv::ml::StatModel> m, ModeModel kind, cv::Mat mean, cv::Mat scale)
      : model_(std::move(m)), kind_(kind), mean_(std::move(mean)), scale_(std::move(scale)) {}
  cv::Ptr<cv::ml::StatModel> model_;
  ModeModel kind_;
  // Feature standardisation (x - mean) * scale, used by the SVM; empty for
  // trees, which do not need it.
  cv::Mat mean_, scale_;
  std::vector<std::string> trained_on_;
  // OpenCV does not promise concurrent predict(); copies share the lock.
  std::shared_ptr<std::mutex> predict_mu_ = std::make_shared<std::mutex>();
};

// Streams samples and classifies the last window_s every hop_s.
struct ModeRecognizerSettings {
  double window_s = 2.0;
  double hop_s = 1.0;
  bool IsValid(std::string* error) const;
};

class ModeRecognizer {
 public:
  ModeRecognizer(const CarryingModeClassifier* classifier, ModeRecognizerSettings settings = {});
  // A new estimate when a hop completes; nullopt otherwise.
  std::optional<CarryingMode> Update(const ImuSample& sample);
  // Snapshot support: the mutable state (settings are not included).
  void SaveState(StateWriter* w) const;
  void LoadState(StateReader* r);

 private:
  // What the features need, compactly (a session keeps window_s of it).
  struct WindowSample {
    int64_t t_ns;
    float accel[3], gyro[3];
    template <typename Self, typename Archive>
    static void Serialize(Self& self, Archive& a) {
      a(self.t_ns, self.accel, self.gyro);
    }
  };
  // window_s at 1 kHz.
  size_t MaxWindowSamples() const { return static_cast<size_t>(s_.window_s * 1000) + 1; }
  const CarryingModeClassifier* classifier_;
  ModeRecognizerSettings s_;
  std::deque<WindowSample> window_;
  int64_t next_ns_ = INT64_MIN;
};

// Default location of the shipped model (core/models/ in the source tree).
std::string DefaultModeModelPath();

// Labelled feature windows of a merged stream; label_at(t) is the true mode
// at time t (kUnknown: unlabelled). Windows spanning a change are skipped.
struct LabelledWindows {
  std::vector<ModeFeatures> x;
  std::vector<CarryingMode> y;
};
absl::Status ExtractModeWindows(SensorSource& merged,
                                const std::function<CarryingMode(int64_t)>& label_at,
                                const ModeRecognizerSettings& settings, LabelledWindows* out);

}  // namespace headway

#endif  // HEADWAY_CORE_PEDESTRIAN_CARRYING_MODE_CLASSIFIER_H_
