// Shared by the accuracy suites (one file each: suite_*.cc): result
// building, the sites' constants, the filter table, and the suites' entry
// points for the registry in accuracy.cc. Internal to core/eval.
#ifndef HEADWAY_CORE_EVAL_SUITE_UTIL_H_
#define HEADWAY_CORE_EVAL_SUITE_UTIL_H_

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>

#include "Eigen/QR"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/types/span.h"
#include "core/calib/mag_calibration.h"
#include "core/calib/online_mag_calibration.h"
#include "core/eval/accuracy.h"
#include "core/eval/metrics.h"
#include "core/eval/plot.h"
#include "core/eval/positioning.h"
#include "core/geometry.h"
#include "core/io/ilc_floor.h"
#include "core/io/ilc_reader.h"
#include "core/io/inria_reader.h"
#include "core/io/ipin_reader.h"
#include "core/io/oxford_reader.h"
#include "core/map/floor_map.h"
#include "core/pedestrian/carrying_mode_classifier.h"
#include "core/pedestrian/eskf_ahrs.h"
#include "core/pedestrian/heading_estimator.h"
#include "core/pedestrian/madgwick_ahrs.h"
#include "core/pedestrian/step_detector.h"
#include "core/pedestrian/step_length.h"
#include "core/radio/radio_map.h"
#include "core/radio/survey.h"
#include "core/sim/office.h"
#include "core/sim/simulator.h"
#include "google/protobuf/util/json_util.h"

namespace headway::eval::suite {

namespace fs = std::filesystem;
using google::protobuf::Struct;
using google::protobuf::Value;

// Magnetic declinations (WMM2015, see ../shared/data/README.md), degrees east.
constexpr double kInriaDeclinationDeg = 1.476;  // Grenoble, 2016-05-31
// The sites' field (WMM2015): magnitude uT, dip deg (down).
constexpr double kInriaFieldUt = 46.6, kInriaDipDeg = 60.9;
constexpr double kIlcFieldUt = 49.4, kIlcDipDeg = 46.4;
// Yaw is ill-defined when the device +y axis is within 30 deg of vertical.
constexpr double kMaxYElevationRad = 60.0 * kPi / 180.0;

// A figure that does not exist (an RMS over nothing) is null, not a 0 that
// reads as perfect.
inline void Set(Struct* s, const std::string& key, double v) {
  if (std::isfinite(v)) {
    (*s->mutable_fields())[key].set_number_value(v);
  } else {
    (*s->mutable_fields())[key].set_null_value(google::protobuf::NULL_VALUE);
  }
}
inline void Set(Struct* s, const std::string& key, const std::string& v) {
  (*s->mutable_fields())[key].set_string_value(v);
}
inline void SetBool(Struct* s, const std::string& key, bool v) {
  (*s->mutable_fields())[key].set_bool_value(v);
}
inline Struct* Child(Struct* s, const std::string& key) {
  return (*s->mutable_fields())[key].mutable_struct_value();
}
inline void Append(Struct* s, const std::string& key, Struct item) {
  *(*s->mutable_fields())[key].mutable_list_value()->add_values()->mutable_struct_value() =
      std::move(item);
}
// Mean of per-walk figures (a placement's walks weigh the same whatever
// their length, and over- and under-counts do not cancel).
struct MeanOf {
  double sum = 0;
  int n = 0;
  void Add(double v) {
    sum += v;
    ++n;
  }
  double mean() const { return n ? sum / n : 0; }
};

inline void AppendString(Struct* s, const std::string& key, const std::string& item) {
  (*s->mutable_fields())[key].mutable_list_value()->add_values()->set_string_value(item);
}
// A recording that cannot be read is left out of the figures and said so
// (stderr and `skipped_sequences[]`: name, error with file:line), instead of
// ending the run: one odd file in a folder nothing was tuned on must not
// cost every other recording's figures.
inline void SkipItem(Struct* result, const std::string& list, const std::string& name,
                     const absl::Status& why) {
  std::fprintf(stderr, "skipped %s: %s\n", name.c_str(), std::string(why.message()).c_str());
  Struct item;
  Set(&item, "name", name);
  Set(&item, "error", std::string(why.message()));
  Append(result, list, std::move(item));
}
inline void SkipSequence(Struct* result, const std::string& name, const absl::Status& why) {
  SkipItem(result, "skipped_sequences", name, why);
}
inline int SkippedCount(const Struct& result) {
  auto it = result.fields().find("skipped_sequences");
  return it == result.fields().end() ? 0 : it->second.list_value().values_size();
}
inline void SetStats(Struct* s, const std::string& prefix, const ErrorStats& e,
                     const std::string& unit) {
  Set(s, prefix + "n", static_cast<double>(e.n));
  Set(s, prefix + "mean_" + unit, e.mean);
  Set(s, prefix + "p50_" + unit, e.p50);
  Set(s, prefix + "p67_" + unit, e.p67);
  Set(s, prefix + "p75_" + unit, e.p75);
  Set(s, prefix + "p95_" + unit, e.p95);
  Set(s, prefix + "max_" + unit, e.max);
}
inline double RmsDeg(const std::vector<double>& rad) {
  return rad.empty() ? std::nan("") : WrappedRmse(rad) * kDegPerRad;
}
inline double MeanDeg(const std::vector<double>& rad) {
  if (rad.empty()) return std::nan("");
  double s = 0;
  for (double r : rad) s += WrapPi(r);
  return s / rad.size() * kDegPerRad;
}

// Circular mean of the headings h (rad) stamped t within [a_ns, b_ns];
// false when there are none.
inline bool CircularMeanOver(const std::vector<int64_t>& t, const std::vector<double>& h,
                             int64_t a_ns, int64_t b_ns, double* mean) {
  double sx = 0, sy = 0;
  for (size_t k = std::lower_bound(t.begin(), t.end(), a_ns) - t.begin();
       k < t.size() && t[k] <= b_ns; ++k) {
    sx += std::sin(h[k]);
    sy += std::cos(h[k]);
  }
  if (sx == 0 && sy == 0) return false;
  *mean = std::atan2(sx, sy);
  return true;
}

// A walk's events with its radio scans replaced by the radio map's fixes:
// Wi-Fi scans (when `wifi`) and BLE readings in windows of ble_window_s
// (0: none); scans it cannot place, and other scans, are dropped. Each fix
// also beside where the survey of the same walk puts the walker then
// (`with_events` false: the fixes only, events left empty).
// The online calibration the heading figures use: the site's field, and
// the suite options' gyro pairs and soft iron.
inline calib::OnlineMagSettings SuiteOnlineMag(const AccuracyOptions& o, double field_ut,
                                               double dip_deg) {
  calib::OnlineMagSettings online;
  online.expected_field_ut = field_ut;
  online.expected_dip_deg = dip_deg;
  if (!o.mag_gyro_pairs) online.pair_weight = 0;
  online.soft_iron = o.mag_soft_iron;
  return online;
}

struct RadioFixes {
  std::vector<SensorEvent> events;
  int64_t scans = 0, fixes = 0;
  std::vector<std::pair<BeaconFix, Eigen::Vector2d>> placed;  // fix, truth
};
inline RadioFixes WithRadioFixes(const std::vector<SensorEvent>& events, const radio::RadioMap& map,
                                 const std::vector<radio::SurveyPoint>& walk,
                                 bool with_events = true, bool wifi = true,
                                 double ble_window_s = 0) {
  RadioFixes out;
  if (with_events) out.events.reserve(events.size());
  radio::BleWindow ble(ble_window_s > 0 ? ble_window_s : 1.0);
  for (const SensorEvent& ev : events) {
    const auto* scan = std::get_if<BeaconScan>(&ev);
    const bool is_wifi = scan != nullptr && radio::IsWifiScan(*scan);
    const bool is_ble = scan != nullptr && radio::IsBleScan(*scan);
    if (scan == nullptr || (!is_wifi && !is_ble)) {
      if (with_events) out.events.push_back(ev);
      continue;
    }
    std::optional<BeaconScan> window;
    if (is_ble) {
      if (ble_window_s <= 0 || !(window = ble.Add(*scan))) continue;
      scan = &*window;
    } else if (!wifi) {
      continue;
    }
    ++out.scans;
    std::optional<BeaconFix> fix = map.Locate(*scan);
    if (!fix) continue;
    ++out.fixes;
    if (std::optional<Eigen::Vector2d> at = radio::PlaceAt(walk, scan->t_ns))
      out.placed.emplace_back(*fix, *at);
    if (with_events) out.events.push_back(*fix);
  }
  return out;
}

inline std::vector<fs::path> SortedEntries(const fs::path& dir, bool dirs, const std::string& ext) {
  std::vector<fs::path> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    if (dirs ? e.is_directory() : (e.is_regular_file() && e.path().extension() == ext)) {
      out.push_back(e.path());
    }
  }
  std::sort(out.begin(), out.end());
  return out;
}

// The plots and traces folders, created before any suite runs.
inline absl::Status MakeOutputDirs(const AccuracyOptions& o) {
  for (const std::string& dir : {o.plots_dir, o.traces_dir}) {
    if (dir.empty()) continue;
    std::error_code ec;
    fs::create_directories(dir, ec);
    if (ec) return absl::PermissionDeniedError(absl::StrCat(dir, ": ", ec.message()));
  }
  return absl::OkStatus();
}

// Positioning errors per filter configuration, pooled over sequences, with
// each sequence's p67 and p95 kept for the spread across sequences. A
// sequence may be run several times with different filter seeds (the
// particles' random draws): its figures pool the runs, and the summary
// also gives the spread of the pooled p67 / p95 across the seeds.
class FilterTable {
 public:
  void Add(const std::string& name, const PositioningRun& run, Struct* sequence) {
    AddRuns(name, absl::MakeConstSpan(&run, 1), sequence);
  }
  void AddRuns(const std::string& name, absl::Span<const PositioningRun> runs, Struct* sequence) {
    const PositioningRun& first = runs.front();
    std::vector<double> errors;
    int64_t recoveries = 0;
    Entry& entry = entries_[name];
    entry.by_seed.resize(std::max(entry.by_seed.size(), runs.size()));
    for (size_t k = 0; k < runs.size(); ++k) {
      const PositioningRun& r = runs[k];
      errors.insert(errors.end(), r.errors_m.begin(), r.errors_m.end());
      entry.by_seed[k].insert(entry.by_seed[k].end(), r.errors_m.begin(), r.errors_m.end());
      recoveries += r.stats.filter.recoveries;
      entry.steps += r.stats.steps;
      ++entry.runs;
      // A run without a single estimate lost the sequence too.
      entry.runs_over_5m += r.errors_m.empty() || ComputeErrorStats(r.errors_m).p67 > 5.0;
    }
    const ErrorStats e = ComputeErrorStats(errors);
    Struct* f = Child(Child(sequence, "filters"), name);
    SetStats(f, "", e, "m");
    Set(f, "recoveries", static_cast<double>(recoveries) / runs.size());
    Set(f, "estimates", static_cast<double>(first.track.size()));
    Set(f, "mode_changes", static_cast<double>(first.stats.mode_changes));
    Set(f, "mode_offsets", static_cast<double>(first.stats.mode_offsets));
    if (runs.size() > 1) Set(f, "filter_seeds", static_cast<double>(runs.size()));
    if (first.stats.pressure_samples > 0) {
      Set(f, "floor_changes", static_cast<double>(first.stats.floor_changes));
      Set(f, "stair_steps", static_cast<double>(first.stats.stair_steps));
    }
    if (first.stats.pressure_refused > 0)
      Set(f, "pressure_refused", static_cast<double>(first.stats.pressure_refused));
    entry.errors.insert(entry.errors.end(), errors.begin(), errors.end());
    entry.p67.push_back(e.p67);
    entry.p95.push_back(e.p95);
    entry.recoveries += static_cast<double>(recoveries) / runs.size();
    entry.recoveries_total += recoveries;
  }
  void Write(Struct* summary) const {
    for (const auto& [name, entry] : entries_) {
      Struct* f = Child(Child(summary, "filters"), name);
      SetStats(f, "", ComputeErrorStats(entry.errors), "m");
      const ErrorStats p67 = ComputeErrorStats(entry.p67), p95 = ComputeErrorStats(entry.p95);
      Set(f, "sequence_p67_median_m", p67.p50);
      Set(f, "sequence_p67_min_m", *std::min_element(entry.p67.begin(), entry.p67.end()));
      Set(f, "sequence_p67_max_m", p67.max);
      Set(f, "sequence_p95_median_m", p95.p50);
      Set(f, "sequence_p95_min_m", *std::min_element(entry.p95.begin(), entry.p95.end()));
      Set(f, "sequence_p95_max_m", p95.max);
      Set(f, "recoveries", entry.recoveries);  // per run, summed over the sequences
      Set(f, "recoveries_per_1000_steps",
          entry.steps ? 1000.0 * entry.recoveries_total / entry.steps : 0.0);
      Set(f, "runs_p67_over_5m_fraction",
          entry.runs ? static_cast<double>(entry.runs_over_5m) / entry.runs : 0.0);
      if (entry.by_seed.size() > 1) {
        std::vector<double> seed_p67, seed_p95;
        for (const std::vector<double>& e : entry.by_seed) {
          const ErrorStats st = ComputeErrorStats(e);
          seed_p67.push_back(st.p67);
          seed_p95.push_back(st.p95);
        }
        const ErrorStats a = ComputeErrorStats(seed_p67), b = ComputeErrorStats(seed_p95);
        Set(f, "filter_seeds", static_cast<double>(entry.by_seed.size()));
        Set(f, "filter_seed_p67_min_m", *std::min_element(seed_p67.begin(), seed_p67.end()));
        Set(f, "filter_seed_p67_median_m", a.p50);
        Set(f, "filter_seed_p67_max_m", a.max);
        Set(f, "filter_seed_p95_min_m", *std::min_element(seed_p95.begin(), seed_p95.end()));
        Set(f, "filter_seed_p95_median_m", b.p50);
        Set(f, "filter_seed_p95_max_m", b.max);
      }
    }
  }
  std::vector<PlotSeries> Cdfs(const std::vector<std::string>& names) const {
    std::vector<PlotSeries> out;
    int color = 0;
    for (const std::string& n : names) {
      auto it = entries_.find(n);
      if (it == entries_.end()) continue;
      PlotSeries s{n, PlotColor(color++), {}, false};
      for (double v : it->second.errors) s.points.emplace_back(v, 0);
      out.push_back(std::move(s));
    }
    return out;
  }

 private:
  struct Entry {
    std::vector<double> errors, p67, p95;
    std::vector<std::vector<double>> by_seed;  // errors of the k-th filter seed's runs
    double recoveries = 0;                     // mean per run, summed over the sequences
    int64_t recoveries_total = 0, steps = 0, runs = 0, runs_over_5m = 0;  // over all runs
  };
  std::map<std::string, Entry> entries_;
};

// A configuration's runs with filter seeds 1..filter_seeds (one run for
// the filters that draw nothing: KF and PDR).
inline absl::StatusOr<std::vector<PositioningRun>> RunSeeds(const PositioningInput& in,
                                                            const filter::MapContext& map,
                                                            const CarryingModeClassifier* modes,
                                                            const FilterConfig& c,
                                                            const UserState& user, int seeds) {
  const bool random = c.options.filter == FilterKind::kMpf || c.options.filter == FilterKind::kOpf;
  std::vector<PositioningRun> runs;
  for (int k = 1; k <= (random ? seeds : 1); ++k) {
    FilterConfig seeded = c;
    seeded.options.seed = static_cast<uint64_t>(k);
    absl::StatusOr<PositioningRun> run = RunPositioning(in, map, modes, seeded, user);
    if (!run.ok()) return run.status();
    runs.push_back(*std::move(run));
  }
  return runs;
}

// What of the suite options reaches positioning: the stride rule.
inline void ApplySuiteOptions(const AccuracyOptions& o, PipelineOptions* p) {
  p->stride_max_hz = o.stride_max_hz;
}
inline PipelineOptions SuitePipeline(const AccuracyOptions& o, FilterKind kind) {
  PipelineOptions p = PipelineOptions::ForFilter(kind);
  ApplySuiteOptions(o, &p);
  return p;
}
inline absl::StatusOr<std::vector<FilterConfig>> SuiteFilters(const AccuracyOptions& o) {
  absl::StatusOr<std::vector<FilterConfig>> configs = StandardFilters(o.filters);
  if (!configs.ok()) return configs.status();
  if (o.ablations) {
    for (FilterConfig& c : MpfAblations()) configs->push_back(std::move(c));
  }
  for (FilterConfig& c : *configs) ApplySuiteOptions(o, &c.options);
  return configs;
}

inline absl::StatusOr<CarryingModeClassifier> LoadModes(const AccuracyOptions& o) {
  return CarryingModeClassifier::Load(o.mode_model_path.empty() ? DefaultModeModelPath()
                                                                : o.mode_model_path);
}

// The heading pipeline's per-step output, for both heading methods.
struct StepHeadings {
  std::vector<int64_t> t;
  std::vector<double> paper, principal;  // rad, magnetic north
  // WalkingDirectionEstimator, at the steps where it has an answer.
  std::vector<int64_t> direction_t;
  std::vector<double> direction;  // rad, magnetic north
};

// Magnetometer calibration -> AHRS -> step detection -> both walking-heading
// estimators, fed sample by sample (raw samples); what the suites compare
// against their ground truth.
class HeadingRun {
 public:
  HeadingRun(calib::MagCalibrationChain chain, const AccuracyOptions& o)
      : chain_(std::move(chain)),
        eskf_(o.ahrs == "eskf"),
        paper_(HeadingSettings::Paper()),
        direction_(o.walking_direction) {}
  void Update(const ImuSample& in) {
    ImuSample s = in;
    if (eskf_) {
      CalibrateForAhrs(&s, &chain_, &eskf_ahrs_);
      eskf_ahrs_.Update(s);
    } else {
      CalibrateForAhrs(&s, &chain_, &madgwick_);
      madgwick_.Update(s);
    }
    if (diagnostics().initialised) {
      paper_.AddSample(s, attitude());
      principal_.AddSample(s, attitude());
      direction_.AddSample(s, attitude());
    }
    if (auto step = detector.Update(s)) {
      steps.push_back(*step);
      const auto h1 = paper_.OnStep(*step);
      const auto h2 = principal_.OnStep(*step);
      if (const auto d = direction_.OnStep()) {
        headings.direction_t.push_back(step->t_ns);
        headings.direction.push_back(*d);
      }
      if (h1 && h2) {
        headings.t.push_back(step->t_ns);
        headings.paper.push_back(*h1);
        headings.principal.push_back(*h2);
      }
    }
  }
  const calib::MagCalibrationChain& chain() const { return chain_; }
  // Of the AHRS chosen by AccuracyOptions::ahrs.
  const Eigen::Quaterniond& attitude() const {
    return eskf_ ? eskf_ahrs_.attitude() : madgwick_.attitude();
  }
  const AhrsDiagnostics& diagnostics() const {
    return eskf_ ? eskf_ahrs_.diagnostics() : madgwick_.diagnostics();
  }

  // As the positioning uses it: the eq. (10) step lengths on ILC legs are
  // computed from these steps.
  StepDetector detector{StepSettingsForPositioning()};
  std::vector<DetectedStep> steps;
  StepHeadings headings;

 private:
  calib::MagCalibrationChain chain_;
  bool eskf_;
  MadgwickAhrs madgwick_;
  EskfAhrs eskf_ahrs_;
  HeadingEstimator paper_, principal_;
  WalkingDirectionEstimator direction_;
};

absl::StatusOr<Struct> RunInria(const AccuracyOptions& o);
absl::StatusOr<Struct> RunIlc(const AccuracyOptions& o);
absl::StatusOr<Struct> RunOxford(const AccuracyOptions& o);
absl::StatusOr<Struct> RunIpin(const AccuracyOptions& o);
absl::StatusOr<Struct> RunSim(const AccuracyOptions& o);

}  // namespace headway::eval::suite

#endif  // HEADWAY_CORE_EVAL_SUITE_UTIL_H_
