// Speed and memory of the positioning pipeline (issue 5 figures):
//   BM_MpfStep          one MPF step, 500 particles, on the shipped office map
//                       (fix:1: and a beacon fix after it)
//   BM_PipelineRealTime the whole per-user pipeline on a 100 Hz simulated walk;
//                       the "rtf" counter is simulated seconds per wall second
//   BM_SessionMemory    heap bytes one session holds (500-particle MPF)
//   BM_RadioLocate      one Wi-Fi fingerprint fix against a floor's radio map
//   BM_FloorUpdate      one barometer reading through the floor tracker
//                       of N survey scans (ILC-like: ~100 of 600 access points
//                       heard per scan); "map_bytes" is the map's heap size
#include <malloc.h>

#include <atomic>
#include <cstdlib>
#include <new>
#include <random>

#include "benchmark/benchmark.h"
#include "core/eval/positioning.h"
#include "core/filter/mpf.h"
#include "core/geometry.h"
#include "core/map/floor_map.h"
#include "core/pedestrian/barometric_floor.h"
#include "core/radio/radio_map.h"
#include "core/sim/office.h"

// Live heap bytes, for the memory figures: every operator new of this
// binary counted at its usable size. (glibc's own statistics count the
// chunks its per-thread cache holds as in use, so they moved by 25 KiB with
// what had run before in the process.)
namespace {
std::atomic<int64_t> g_live_bytes{0};
void* Counted(void* p) {
  if (p == nullptr) throw std::bad_alloc();
  g_live_bytes.fetch_add(static_cast<int64_t>(malloc_usable_size(p)), std::memory_order_relaxed);
  return p;
}
void Uncount(void* p) {
  if (p == nullptr) return;
  g_live_bytes.fetch_sub(static_cast<int64_t>(malloc_usable_size(p)), std::memory_order_relaxed);
  std::free(p);
}
void* Aligned(std::size_t n, std::align_val_t a) {
  const std::size_t align = static_cast<std::size_t>(a);
  return std::aligned_alloc(align, (n + align - 1) / align * align);
}
}  // namespace
void* operator new(std::size_t n) { return Counted(std::malloc(n ? n : 1)); }
void* operator new[](std::size_t n) { return Counted(std::malloc(n ? n : 1)); }
void* operator new(std::size_t n, std::align_val_t a) { return Counted(Aligned(n ? n : 1, a)); }
void* operator new[](std::size_t n, std::align_val_t a) { return Counted(Aligned(n ? n : 1, a)); }
void operator delete(void* p) noexcept { Uncount(p); }
void operator delete[](void* p) noexcept { Uncount(p); }
void operator delete(void* p, std::size_t) noexcept { Uncount(p); }
void operator delete[](void* p, std::size_t) noexcept { Uncount(p); }
void operator delete(void* p, std::align_val_t) noexcept { Uncount(p); }
void operator delete[](void* p, std::align_val_t) noexcept { Uncount(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { Uncount(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { Uncount(p); }
static int64_t LiveHeapBytes() { return g_live_bytes.load(std::memory_order_relaxed); }

namespace headway {
namespace {

const filter::MapContext& OfficeContext() {
  static const auto* map = new filter::MapContext(sim::OfficeFloorMap());
  return *map;
}

const CarryingModeClassifier& Modes() {
  static const auto* c =
      new CarryingModeClassifier(*CarryingModeClassifier::Load(DefaultModeModelPath()));
  return *c;
}

// Steps of 0.7 m around the office's standard lap.
std::vector<filter::StepInput> LapSteps() {
  const sim::OfficeLayout& office = sim::BuiltInOffice();
  std::vector<filter::StepInput> steps;
  for (size_t i = 0; i + 1 < office.lap.size(); ++i) {
    const Eigen::Vector2d a = office.nodes[office.lap[i]], b = office.nodes[office.lap[i + 1]];
    const Eigen::Vector2d d = b - a;
    const int n = static_cast<int>(d.norm() / 0.7);
    for (int k = 0; k < n; ++k) {
      filter::StepInput s;
      s.frequency_hz = 1.8;
      s.length_m = d.norm() / n;
      s.heading_rad = HeadingOf(d.x(), d.y());
      steps.push_back(s);
    }
  }
  return steps;
}

// Steps around the office lap, each followed, with range(1) = 1, by a beacon
// fix (3 m accuracy, 1.5 m from the walker, as a phone hearing beacons every
// second gets): /N/1 against /N/0 in the same run is a fix's cost.
void BM_MpfStep(benchmark::State& state) {
  filter::MpfSettings s;
  s.max_particles = static_cast<int>(state.range(0));
  const bool with_fixes = state.range(1) != 0;
  // The walk's step lengths: the model gives 0.7 m at 1.8 Hz with gamma adjusted.
  StepLengthModel model;
  model.gamma_m = 0.7 - model.alpha_m_per_hz * 1.8;
  filter::Mpf mpf(&OfficeContext(), s, model);
  const std::vector<filter::StepInput> steps = LapSteps();
  std::vector<BeaconFix> fixes;
  Eigen::Vector2d at = sim::BuiltInOffice().nodes[sim::BuiltInOffice().lap[0]];
  for (size_t k = 0; k < steps.size(); ++k) {
    at += steps[k].length_m *
          Eigen::Vector2d(std::sin(steps[k].heading_rad), std::cos(steps[k].heading_rad));
    BeaconFix f;
    f.t_ns = static_cast<int64_t>(k) * 550'000'000;
    f.x_m = at.x() + 1.5 * std::cos(0.7 * static_cast<double>(k));
    f.y_m = at.y() + 1.5 * std::sin(0.7 * static_cast<double>(k));
    f.accuracy_m = 3;
    fixes.push_back(f);
  }
  mpf.Initialize({sim::BuiltInOffice().nodes[sim::BuiltInOffice().lap[0]], 0.5});
  size_t k = 0;
  for (auto _ : state) {
    mpf.OnStep(steps[k]);
    if (with_fixes) mpf.OnFix(fixes[k]);
    if (++k == steps.size()) k = 0;
  }
  state.counters["live"] = mpf.live();
  state.counters["recoveries"] = static_cast<double>(mpf.counters().recoveries);
}
BENCHMARK(BM_MpfStep)
    ->Args({500, 0})
    ->Args({150, 0})
    ->Args({500, 1})
    ->ArgNames({"particles", "fix"})
    ->Unit(benchmark::kMicrosecond);

const eval::SimWalk& Walk() {
  static const auto* walk = [] {
    eval::SimWalkOptions o;
    o.seed = 1;
    o.duration_s = 600;
    return new eval::SimWalk(*eval::SimulatePositioningWalk(o));
  }();
  return *walk;
}

void BM_PipelineRealTime(benchmark::State& state) {
  const eval::SimWalk& walk = Walk();
  const FilterKind kind = static_cast<FilterKind>(state.range(0));
  const double seconds = NsToS(walk.truth.back().t_ns - walk.truth.front().t_ns);
  eval::FeedOptions feed;
  feed.use_fixes = false;
  PipelineOptions options = PipelineOptions::ForFilter(kind);
  // Second argument 0: without eq. (14)'s walking-direction check (and the
  // gait's direction it feeds every sample), for its cost.
  if (state.range(1) == 0) options.mode_change.walking_check_rad = 0;
  // Third argument 0: without the calibration's gyro-pair consistency check.
  if (state.range(2) == 0) options.online_mag.check_pairs = false;
  for (auto _ : state) {
    Pipeline p(&OfficeContext(), &Modes(), options, walk.user);
    std::vector<PositionEstimate> out;
    out.reserve(2000);
    for (const SensorEvent& e : walk.events)
      benchmark::DoNotOptimize(eval::FeedEvent(e, feed, &p, &out));
    benchmark::DoNotOptimize(out.data());
  }
  state.SetLabel(std::string(FilterKindName(kind)) + (state.range(1) ? "" : ", no walking check") +
                 (state.range(2) ? "" : ", no pair check"));
  // Per accelerometer sample, everything included: with the PDR (whose steps
  // cost next to nothing) this is the per-sample chain as the pipeline runs it.
  int64_t accel_samples = 0;
  for (const SensorEvent& e : walk.events) {
    const auto* s = std::get_if<ImuSample>(&e);
    accel_samples += s != nullptr && s->has_accel;
  }
  // Seconds per sample in the JSON (the console shows it in ns).
  state.counters["time_per_sample"] = benchmark::Counter(
      static_cast<double>(accel_samples) * static_cast<double>(state.iterations()),
      benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
  state.counters["rtf"] =
      benchmark::Counter(seconds * state.iterations(), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_PipelineRealTime)
    ->Args({static_cast<int>(FilterKind::kMpf), 1, 1})
    ->Args({static_cast<int>(FilterKind::kMpf), 0, 1})
    ->Args({static_cast<int>(FilterKind::kPdr), 1, 1})
    ->Args({static_cast<int>(FilterKind::kPdr), 1, 0})
    ->Args({static_cast<int>(FilterKind::kPdr), 0, 1})
    ->Unit(benchmark::kMillisecond);

void BM_SessionMemory(benchmark::State& state) {
  const eval::SimWalk& walk = Walk();
  OfficeContext();
  Modes();
  eval::FeedOptions feed;
  feed.use_fixes = false;
  // What one more session costs: the whole walk through another session
  // first, so the per-thread scratch (a server has one per worker thread)
  // has grown to what a full calibration buffer needs (a minute left the
  // gyro pairs' scratch, 65 KB, to be counted as the session's).
  {
    Pipeline warm(&OfficeContext(), &Modes(), PipelineOptions::ForFilter(FilterKind::kMpf),
                  walk.user);
    std::vector<PositionEstimate> out;
    for (size_t i = 0; i < walk.events.size(); ++i) {
      out.clear();
      benchmark::DoNotOptimize(eval::FeedEvent(walk.events[i], feed, &warm, &out));
    }
  }
  int64_t bytes = 0, snapshot = 0, peak = 0;
  double sum = 0;
  int samples = 0;
  for (auto _ : state) {
    std::vector<PositionEstimate> out;
    out.reserve(16);  // the harness's, before the count starts
    const int64_t before = LiveHeapBytes();
    auto p = std::make_unique<Pipeline>(&OfficeContext(), &Modes(),
                                        PipelineOptions::ForFilter(FilterKind::kMpf), walk.user);
    // Ten minutes of data: what the session holds must not grow with it.
    // Sampled every 1,000 events (~7 s) for the mean and the sampled peak,
    // past the first minute (the start-up's buffers are still filling).
    for (size_t i = 0; i < walk.events.size(); ++i) {
      out.clear();
      benchmark::DoNotOptimize(eval::FeedEvent(walk.events[i], feed, p.get(), &out));
      if (i % 1000 == 999 &&
          EventTimeNs(walk.events[i]) - EventTimeNs(walk.events.front()) > SToNs(60)) {
        const int64_t now = LiveHeapBytes() - before;
        sum += static_cast<double>(now);
        ++samples;
        peak = std::max(peak, now);
      }
    }
    bytes = LiveHeapBytes() - before;
    snapshot = static_cast<int64_t>(p->Snapshot().size());
  }
  state.counters["session_KiB"] = static_cast<double>(bytes) / 1024;
  state.counters["mean_KiB"] = samples > 0 ? sum / samples / 1024 : 0;
  state.counters["peak_KiB"] = static_cast<double>(peak) / 1024;
  state.counters["snapshot_KiB"] = static_cast<double>(snapshot) / 1024;
}
BENCHMARK(BM_SessionMemory)->Iterations(1)->Unit(benchmark::kMillisecond);

BeaconScan RandomScan(std::mt19937_64* rng, int64_t t_ns) {
  std::uniform_int_distribution<int> ap(0, 599);
  std::uniform_real_distribution<double> rssi(-95, -40);
  BeaconScan scan;
  scan.t_ns = t_ns;
  for (int i = 0; i < 100; ++i) {
    BeaconObservation o;
    o.t_ns = t_ns;
    o.id = "ap" + std::to_string(ap(*rng));
    o.kind = BeaconKind::kWifi;
    o.rssi_dbm = rssi(*rng);
    scan.observations.push_back(o);
  }
  return scan;
}

void BM_RadioLocate(benchmark::State& state) {
  std::mt19937_64 rng(1);
  const int64_t before = LiveHeapBytes();
  auto map = std::make_unique<radio::RadioMap>();
  for (int i = 0; i < state.range(0); ++i)
    map->Add(RandomScan(&rng, 0), Eigen::Vector2d(i % 60, i / 60), 0);
  const int64_t map_bytes = LiveHeapBytes() - before;
  std::vector<BeaconScan> queries;
  for (int i = 0; i < 64; ++i) queries.push_back(RandomScan(&rng, 0));
  size_t q = 0, fixes = 0;
  for (auto _ : state) {
    std::optional<BeaconFix> fix = map->Locate(queries[q++ % queries.size()]);
    fixes += fix.has_value();
    benchmark::DoNotOptimize(fix);
  }
  state.counters["map_bytes"] = static_cast<double>(map_bytes);
  state.counters["fix_rate"] = static_cast<double>(fixes) / state.iterations();
}
BENCHMARK(BM_RadioLocate)->Arg(165)->Arg(2000)->Unit(benchmark::kMicrosecond);

// One barometer reading through the floor tracker (smoothing, height,
// floor decision), as Pipeline::AddPressure applies it.
void BM_FloorUpdate(benchmark::State& state) {
  BarometricFloorTracker tracker;
  tracker.Reset(0);
  std::mt19937_64 rng(1);
  std::normal_distribution<double> noise(0, 0.03);  // hPa
  int64_t t_ns = 0;
  for (auto _ : state) {
    t_ns += 40'000'000;  // 25 Hz
    benchmark::DoNotOptimize(tracker.Update({t_ns, 1013.0 + noise(rng)}));
  }
  benchmark::DoNotOptimize(tracker.floor());
}
BENCHMARK(BM_FloorUpdate);

}  // namespace
}  // namespace headway
