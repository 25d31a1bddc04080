#include "core/pedestrian/carrying_mode_classifier.h"

#include <cmath>
#include <filesystem>

#include "absl/strings/str_cat.h"
#include "opencv2/core.hpp"

namespace headway {

namespace {
// The features of a window: `get(sample, &accel, &gyro)` gives a sample's
// readings (m/s^2, rad/s) and whether it has both. One template for the
// recogniser's compact window and a window of merged samples, so the two
// compute the same numbers.
template <typename Window, typename Get>
ModeFeatures FeaturesOf(const Window& w, Get get) {
  ModeFeatures f{};
  Eigen::Vector3d accel, gyro;
  Eigen::Vector3d dir_sum = Eigen::Vector3d::Zero(), a_sum = Eigen::Vector3d::Zero(),
                  a_sq = Eigen::Vector3d::Zero(), g_sum = Eigen::Vector3d::Zero(),
                  g_sq = Eigen::Vector3d::Zero();
  double an = 0, an2 = 0, gn = 0, gn2 = 0, amin = 1e9, amax = -1e9;
  int n = 0;
  for (const auto& s : w) {
    if (!get(s, &accel, &gyro)) continue;
    const double a = accel.norm(), g = gyro.norm();
    if (a > 1e-6) dir_sum += accel / a;
    a_sum += accel;
    a_sq += accel.cwiseAbs2();
    g_sum += gyro;
    g_sq += gyro.cwiseAbs2();
    an += a;
    an2 += a * a;
    gn += g;
    gn2 += g * g;
    amin = std::min(amin, a);
    amax = std::max(amax, a);
    ++n;
  }
  if (n < 2) return f;
  const Eigen::Vector3d mean_dir = dir_sum / n;
  const Eigen::Vector3d dir = mean_dir.cwiseAbs();
  const Eigen::Vector3d a_std = (a_sq / n - (a_sum / n).cwiseAbs2()).cwiseMax(0).cwiseSqrt();
  const Eigen::Vector3d g_std = (g_sq / n - (g_sum / n).cwiseAbs2()).cwiseMax(0).cwiseSqrt();
  // Rotation about the (mean) vertical vs about horizontal axes: a thigh or
  // a swinging arm pitches about a horizontal axis at every step, a phone in
  // front of the face or at the ear mostly turns with the body.
  const Eigen::Vector3d up =
      mean_dir.norm() > 1e-6 ? mean_dir.normalized() : Eigen::Vector3d::UnitZ();
  double g_vert2 = 0, g_horiz2 = 0;
  for (const auto& s : w) {
    if (!get(s, &accel, &gyro)) continue;
    const double v = gyro.dot(up);
    g_vert2 += v * v;
    g_horiz2 += std::max(0.0, gyro.squaredNorm() - v * v);
  }
  const double a_std_norm = std::max(1e-6, a_std.norm()), g_std_norm = std::max(1e-6, g_std.norm());
  int i = 0;
  for (int k = 0; k < 3; ++k) f[i++] = static_cast<float>(dir[k]);
  f[i++] = static_cast<float>(std::sqrt(std::max(0.0, an2 / n - (an / n) * (an / n))));
  f[i++] = static_cast<float>(gn / n);
  f[i++] = static_cast<float>(std::sqrt(std::max(0.0, gn2 / n - (gn / n) * (gn / n))));
  // Per-axis spreads in device order: they carry how the phone is held.
  for (int k = 0; k < 3; ++k) f[i++] = static_cast<float>(a_std[k]);
  for (int k = 0; k < 3; ++k) f[i++] = static_cast<float>(g_std[k]);
  f[i++] = static_cast<float>(amax - amin);
  // Shape of the motion, independent of how briskly this walker walks.
  for (int k = 0; k < 3; ++k) f[i++] = static_cast<float>(a_std[k] / a_std_norm);
  for (int k = 0; k < 3; ++k) f[i++] = static_cast<float>(g_std[k] / g_std_norm);
  // How much the gravity direction wanders (0: a steady tilt).
  f[i++] = static_cast<float>(1.0 - mean_dir.norm());
  f[i++] = static_cast<float>(std::sqrt(g_vert2 / n));
  f[i++] = static_cast<float>(std::sqrt(g_horiz2 / n));
  f[i++] = static_cast<float>(std::sqrt(g_horiz2 / std::max(1e-9, g_vert2 + g_horiz2)));
  return f;
}
}  // namespace

ModeFeatures ComputeModeFeatures(const std::deque<ImuSample>& window) {
  return FeaturesOf(window, [](const ImuSample& s, Eigen::Vector3d* accel, Eigen::Vector3d* gyro) {
    if (!s.has_accel || !s.has_gyro) return false;
    *accel = s.accel_mps2;
    *gyro = s.gyro_radps;
    return true;
  });
}

const char* ModeModelName(ModeModel m) {
  switch (m) {
    case ModeModel::kDecisionTree:
      return "decision_tree";
    case ModeModel::kRandomForest:
      return "random_forest";
    case ModeModel::kSvm:
      break;
  }
  return "svm";
}

absl::StatusOr<CarryingModeClassifier> CarryingModeClassifier::Train(
    const std::vector<ModeFeatures>& x, const std::vector<CarryingMode>& y, ModeModel model,
    uint64_t seed) {
  if (x.size() != y.size() || x.size() < 20) {
    return absl::InvalidArgumentError(absl::StrCat("need >= 20 labelled windows, got ", x.size()));
  }
  cv::Mat samples(static_cast<int>(x.size()), kNumModeFeatures, CV_32F);
  cv::Mat responses(static_cast<int>(y.size()), 1, CV_32S);
  for (size_t r = 0; r < x.size(); ++r) {
    for (int c = 0; c < kNumModeFeatures; ++c) samples.at<float>(static_cast<int>(r), c) = x[r][c];
    responses.at<int>(static_cast<int>(r)) = static_cast<int>(y[r]);
  }
  cv::theRNG().state = seed;
  cv::Mat mean, scale;
  if (model == ModeModel::kSvm) {
    // Standardise: RBF distances need comparable feature scales.
    cv::Mat sd;
    cv::reduce(samples, mean, 0, cv::REDUCE_AVG);
    const cv::Mat centred = samples - cv::repeat(mean, samples.rows, 1);
    cv::reduce(centred.mul(centred), sd, 0, cv::REDUCE_AVG);
    cv::sqrt(sd, sd);
    cv::divide(1.0, cv::max(sd, 1e-6), scale);
    samples = centred.mul(cv::repeat(scale, samples.rows, 1));
  }
  cv::Ptr<cv::ml::TrainData> data =
      cv::ml::TrainData::create(samples, cv::ml::ROW_SAMPLE, responses);
  if (model == ModeModel::kSvm) {
    cv::Ptr<cv::ml::SVM> svm = cv::ml::SVM::create();
    svm->setType(cv::ml::SVM::C_SVC);
    svm->setKernel(cv::ml::SVM::RBF);
    if (!svm->trainAuto(data, 5)) return absl::InternalError("OpenCV SVM training failed");
    return CarryingModeClassifier(svm, model, mean, scale);
  }
  cv::Ptr<cv::ml::StatModel> m;
  if (model == ModeModel::kDecisionTree) {
    cv::Ptr<cv::ml::DTrees> t = cv::ml::DTrees::create();
    t->setMaxDepth(8);
    t->setMinSampleCount(5);
    t->setCVFolds(0);
    m = t;
  } else {
    cv::Ptr<cv::ml::RTrees> t = cv::ml::RTrees::create();
    t->setMaxDepth(10);
    t->setMinSampleCount(3);
    t->setActiveVarCount(4);
    t->setTermCriteria(cv::TermCriteria(cv::TermCriteria::MAX_ITER, 100, 0));
    m = t;
  }
  if (!m->train(data)) return absl::InternalError("OpenCV training failed");
  return CarryingModeClassifier(m, model, cv::Mat(), cv::Mat());
}

namespace {
const char* NodeName(ModeModel m) {
  return m == ModeModel::kDecisionTree   ? "opencv_ml_dtree"
         : m == ModeModel::kRandomForest ? "opencv_ml_rtrees"
                                         : "opencv_ml_svm";
}
}  // namespace

absl::StatusOr<CarryingModeClassifier> CarryingModeClassifier::Load(const std::string& path) {
  if (!std::filesystem::exists(path)) {
    return absl::NotFoundError(absl::StrCat(path, ": no such model file"));
  }
  cv::Ptr<cv::ml::StatModel> m;
  cv::Mat mean, scale;
  std::vector<std::string> trained_on;
  ModeModel kind;
  try {
    cv::FileStorage fs(path, cv::FileStorage::READ);
    if (!fs.isOpened()) return absl::InvalidArgumentError(absl::StrCat(path, ": cannot read"));
    const std::string name = fs["headway_model"].string();
    if (name == "decision_tree") {
      kind = ModeModel::kDecisionTree;
    } else if (name == "random_forest") {
      kind = ModeModel::kRandomForest;
    } else if (name == "svm") {
      kind = ModeModel::kSvm;
    } else {
      return absl::InvalidArgumentError(absl::StrCat(path, ": not a headway carrying-mode model"));
    }
    if (static_cast<int>(fs["headway_features"]) != kNumModeFeatures) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": made for another feature set"));
    }
    fs["headway_feature_mean"] >> mean;
    fs["headway_feature_scale"] >> scale;
    if (const cv::FileNode names = fs["headway_trained_on"]; names.isSeq()) {
      for (cv::FileNodeIterator it = names.begin(); it != names.end(); ++it)
        trained_on.push_back(static_cast<std::string>(*it));
    }
    if (kind == ModeModel::kDecisionTree) {
      m = cv::Algorithm::load<cv::ml::DTrees>(path, NodeName(kind));
    } else if (kind == ModeModel::kRandomForest) {
      m = cv::Algorithm::load<cv::ml::RTrees>(path, NodeName(kind));
    } else {
      m = cv::Algorithm::load<cv::ml::SVM>(path, NodeName(kind));
      if (mean.cols != kNumModeFeatures || scale.cols != kNumModeFeatures) {
        return absl::InvalidArgumentError(
            absl::StrCat(path, ": SVM model without feature scaling"));
      }
    }
  } catch (const cv::Exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": ", e.what()));
  }
  if (!m || !m->isTrained()) return absl::InvalidArgumentError(absl::StrCat(path, ": empty model"));
  CarryingModeClassifier c(m, kind, mean, scale);
  c.set_trained_on(std::move(trained_on));
  return c;
}

absl::Status CarryingModeClassifier::Save(const std::string& path) const {
  try {
    cv::FileStorage fs(path, cv::FileStorage::WRITE);
    if (!fs.isOpened()) return absl::PermissionDeniedError(absl::StrCat(path, ": cannot write"));
    fs << "headway_model" << ModeModelName(kind_);
    fs << "headway_features" << kNumModeFeatures;
    if (!mean_.empty()) fs << "headway_feature_mean" << mean_ << "headway_feature_scale" << scale_;
    if (!trained_on_.empty()) {
      fs << "headway_trained_on"
         << "[";
      for (const std::string& n : trained_on_) cv::write(fs, "", n);  // never a "[" marker
      fs << "]";
    }
    fs << NodeName(kind_) << "{";
    model_->write(fs);
    fs << "}";
  } catch (const cv::Exception& e) {
    return absl::InternalError(absl::StrCat(path, ": ", e.what()));
  }
  return absl::OkStatus();
}

CarryingMode CarryingModeClassifier::Predict(const ModeFeatures& f) const {
  cv::Mat row(1, kNumModeFeatures, CV_32F);
  for (int i = 0; i < kNumModeFeatures; ++i) row.at<float>(i) = f[i];
  if (!mean_.empty()) row = (row - mean_).mul(scale_);
  int label;
  {
    std::lock_guard<std::mutex> lock(*predict_mu_);
    label = static_cast<int>(model_->predict(row));
  }
  return label >= 1 && label <= 4 ? static_cast<CarryingMode>(label) : CarryingMode::kUnknown;
}

bool ModeRecognizerSettings::IsValid(std::string* error) const {
  if (!(window_s >= 0.5 && window_s <= 10 && hop_s > 0 && hop_s <= window_s)) {
    *error = "need 0.5 <= window_s <= 10 and 0 < hop_s <= window_s";
    return false;
  }
  return true;
}

ModeRecognizer::ModeRecognizer(const CarryingModeClassifier* classifier,
                               ModeRecognizerSettings settings)
    : classifier_(classifier), s_(settings) {}

std::optional<CarryingMode> ModeRecognizer::Update(const ImuSample& sample) {
  if (sample.has_accel && sample.has_gyro) {
    WindowSample w{sample.t_ns, {}, {}};
    for (int k = 0; k < 3; ++k) {
      w.accel[k] = static_cast<float>(sample.accel_mps2[k]);
      w.gyro[k] = static_cast<float>(sample.gyro_radps[k]);
    }
    window_.push_back(w);
  }
  // By time, and by count past 1 kHz (a client's dense timestamps must not
  // grow the window, nor every snapshot, without bound).
  while (!window_.empty() && (NsToS(sample.t_ns - window_.front().t_ns) > s_.window_s ||
                              window_.size() > MaxWindowSamples()))
    window_.pop_front();
  // The first window, and the first after a gap of more than a hop: wait
  // until it has filled (else the gap's missed hops would fire at once, on
  // windows of one sample and more).
  if (next_ns_ == INT64_MIN || sample.t_ns - next_ns_ >= SToNs(s_.hop_s))
    next_ns_ = sample.t_ns + SToNs(s_.window_s);
  if (sample.t_ns < next_ns_) return std::nullopt;
  next_ns_ += SToNs(s_.hop_s);
  return classifier_->Predict(
      FeaturesOf(window_, [](const WindowSample& w, Eigen::Vector3d* accel, Eigen::Vector3d* gyro) {
        *accel = Eigen::Vector3f(w.accel[0], w.accel[1], w.accel[2]).cast<double>();
        *gyro = Eigen::Vector3f(w.gyro[0], w.gyro[1], w.gyro[2]).cast<double>();
        return true;
      }));
}

std::string DefaultModeModelPath() { return HEADWAY_MODE_MODEL_PATH; }

absl::Status ExtractModeWindows(SensorSource& merged,
                                const std::function<CarryingMode(int64_t)>& label_at,
                                const ModeRecognizerSettings& settings, LabelledWindows* out) {
  std::deque<ImuSample> window;
  int64_t next_ns = INT64_MIN;
  SensorEvent e;
  while (true) {
    absl::StatusOr<bool> got = merged.Next(&e);
    if (!got.ok()) return got.status();
    if (!*got) return absl::OkStatus();
    const auto* s = std::get_if<ImuSample>(&e);
    if (!s) continue;
    window.push_back(*s);
    while (NsToS(s->t_ns - window.front().t_ns) > settings.window_s) window.pop_front();
    if (next_ns == INT64_MIN) next_ns = s->t_ns + SToNs(settings.window_s);
    if (s->t_ns < next_ns) continue;
    next_ns += SToNs(settings.hop_s);
    const CarryingMode first = label_at(window.front().t_ns), last = label_at(s->t_ns);
    if (first == CarryingMode::kUnknown || first != last) continue;  // transitions
    out->x.push_back(ComputeModeFeatures(window));
    out->y.push_back(first);
  }
}

}  // namespace headway

namespace headway {

void ModeRecognizer::SaveState(StateWriter* w) const { (*w)(window_, next_ns_); }
void ModeRecognizer::LoadState(StateReader* r) {
  (*r)(window_, next_ns_);
  // An earlier build kept the window by time only: keep its newest samples.
  while (window_.size() > MaxWindowSamples()) window_.pop_front();
}

}  // namespace headway
