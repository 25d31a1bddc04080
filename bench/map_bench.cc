// Wall-crossing queries of the particle step (Google Benchmark).
#include <random>
#include <vector>

#include "benchmark/benchmark.h"
#include "core/map/wall_index.h"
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

}  // namespace
}  // namespace headway::map
