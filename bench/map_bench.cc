// Wall-crossing queries of the particle step (Google Benchmark).
#include <random>
#include <vector>

#include "benchmark/benchmark.h"
#include "core/io/ilc_floor.h"
#include "core/map/extraction.h"
#include "core/map/floor_map.h"
#include "core/map/path_constraint.h"
#include "core/map/wall_index.h"
#include "opencv2/imgproc.hpp"

#include <cstdlib>
#include <filesystem>
#include "core/sim/office.h"

namespace headway::map {
namespace {

struct Query {
  Eigen::Vector2d a, b;
};

std::vector<Query> Steps() {
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> x(0, 60), y(0, 40), d(-0.8, 0.8);
  std::vector<Query> q(4096);
  for (Query& s : q) {
    s.a = Eigen::Vector2d(x(rng), y(rng));
    s.b = s.a + Eigen::Vector2d(d(rng), d(rng));  // one step
  }
  return q;
}

void BM_WallCrossingGrid(benchmark::State& state) {
  const WallIndex index(sim::BuiltInOffice().walls, state.range(0) / 10.0);
  const std::vector<Query> q = Steps();
  size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(index.Crosses(q[i].a, q[i].b));
    i = (i + 1) & 4095;
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_WallCrossingGrid)->Arg(5)->Arg(10)->Arg(20)->ArgName("cell_dm");

void BM_WallCrossingBruteForce(benchmark::State& state) {
  const auto& walls = sim::BuiltInOffice().walls;
  const std::vector<Query> q = Steps();
  size_t i = 0;
  for (auto _ : state) {
    bool hit = false;
    for (const Segment& w : walls) hit |= SegmentsIntersect(q[i].a, q[i].b, w.a, w.b);
    benchmark::DoNotOptimize(hit);
    i = (i + 1) & 4095;
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_WallCrossingBruteForce);

// Wall-crossing queries on a real floor (ILC site1/F1, walls from the
// GeoJSON), random 0.8 m steps inside its extent.
void BM_WallCrossingIlcFloor(benchmark::State& state) {
  const char* env = std::getenv("HEADWAY_DATA_DIR");
  const std::string dir =
      std::string(env && *env ? env : HEADWAY_SOURCE_DIR "/../shared/data") + "/ilc2020/site1/F1";
  absl::StatusOr<FloorMap> m = io::ImportIlcFloor(dir);
  if (!m.ok()) {
    state.SkipWithError("ILC data not found (HEADWAY_DATA_DIR)");
    return;
  }
  const WallIndex index(m->walls, 1.0);
  std::mt19937_64 rng(2);
  std::uniform_real_distribution<double> x(0, m->width_m()), y(0, m->height_m()), d(-0.8, 0.8);
  std::vector<Query> q(4096);
  for (Query& s : q) {
    s.a = Eigen::Vector2d(x(rng), y(rng));
    s.b = s.a + Eigen::Vector2d(d(rng), d(rng));
  }
  size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(index.Crosses(q[i].a, q[i].b));
    i = (i + 1) & 4095;
  }
  state.counters["walls"] = static_cast<double>(m->walls.size());
}
BENCHMARK(BM_WallCrossingIlcFloor);

// Whole map build (morphology, Canny + Hough walls, skeleton + Hough paths)
// on a synthetic plan of state.range(0) x state.range(1) pixels: a grid of
// 2 m corridors every 10 m at 0.05 m/px.
void BM_MapBuild(benchmark::State& state) {
  FloorMap m;
  m.resolution_m = 0.05;
  m.image = cv::Mat(static_cast<int>(state.range(1)), static_cast<int>(state.range(0)), CV_8UC1,
                    cv::Scalar(0));
  for (int x = 100; x < m.image.cols - 50; x += 200)
    cv::line(m.image, {x, 50}, {x, m.image.rows - 50}, 254, 40);
  for (int y = 100; y < m.image.rows - 50; y += 200)
    cv::line(m.image, {50, y}, {m.image.cols - 50, y}, 254, 40);
  for (auto _ : state) benchmark::DoNotOptimize(ExtractWallsAndPaths(m));
}
BENCHMARK(BM_MapBuild)
    ->Args({800, 600})
    ->Args({5000, 5000})
    ->Unit(benchmark::kMillisecond)
    ->Iterations(1);

// The path grid a venue's map needs at its start: corridors every 8 m both
// ways over side x side metres, in 8 m segments (a mall's floor is ~300 m).
void BM_PathConstraintBuild(benchmark::State& state) {
  const double side = static_cast<double>(state.range(0));
  std::vector<Segment> paths;
  for (double u = 0; u <= side; u += 8)
    for (double v = 0; v + 8 <= side; v += 8) {
      paths.push_back({Eigen::Vector2d(u, v), Eigen::Vector2d(u, v + 8)});
      paths.push_back({Eigen::Vector2d(v, u), Eigen::Vector2d(v + 8, u)});
    }
  for (auto _ : state) {
    PathConstraint c(paths, {});
    benchmark::DoNotOptimize(c.empty());
  }
  state.SetLabel(std::to_string(paths.size()) + " paths");
}
BENCHMARK(BM_PathConstraintBuild)->Arg(100)->Arg(300)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace headway::map
