// One snapshot round of the state_dir store: N sessions of real 500-particle
// MPF snapshots written durably. The store writes every file, syncs the file
// system once and renames; the comparison writes and fsyncs file by file, as
// the 2026-12-14 server did (2,016 sessions took 2.7-3.6 s a round there).
#include <fcntl.h>
#include <unistd.h>

#include <filesystem>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "benchmark/benchmark.h"
#include "core/eval/positioning.h"
#include "core/map/floor_map.h"
#include "core/sim/office.h"
#include "server/session_store.h"

namespace headway::server {
namespace {

std::vector<SessionRecord> Records(int n) {
  static const std::string snapshot = [] {
    filter::MapContext map(sim::OfficeFloorMap());
    eval::SimWalkOptions o;
    o.duration_s = 60;
    const eval::SimWalk walk = *eval::SimulatePositioningWalk(o);
    Pipeline p(&map, nullptr, PipelineOptions::ForFilter(FilterKind::kMpf), walk.user);
    std::vector<PositionEstimate> out;
    eval::FeedOptions feed;
    for (const SensorEvent& e : walk.events) (void)eval::FeedEvent(e, feed, &p, &out);
    return p.Snapshot();
  }();
  std::vector<SessionRecord> records(n);
  for (int i = 0; i < n; ++i) {
    records[i].id = absl::StrCat("session-", i);
    records[i].user = "user";
    records[i].map_id = "office";
    records[i].last_acked_seq = 100;
    records[i].pipeline = snapshot;
  }
  return records;
}

std::string Dir() {
  const std::string dir = absl::StrCat("/var/tmp/headway_store_bench_", getpid());
  std::filesystem::create_directories(dir);
  return dir;
}

void BM_SaveRound(benchmark::State& state) {
  const std::vector<SessionRecord> records = Records(static_cast<int>(state.range(0)));
  const std::string dir = Dir();
  FileSessionStore store(dir);
  for (auto _ : state) {
    for (const absl::Status& st : store.Save(records))
      if (!st.ok()) state.SkipWithError(std::string(st.message()).c_str());
  }
  state.counters["sessions"] = static_cast<double>(records.size());
  std::filesystem::remove_all(dir);
}
BENCHMARK(BM_SaveRound)->Arg(100)->Arg(2016)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_SaveRoundFsyncEachFile(benchmark::State& state) {
  const std::vector<SessionRecord> records = Records(static_cast<int>(state.range(0)));
  const std::string dir = Dir();
  for (auto _ : state) {
    for (const SessionRecord& r : records) {
      const std::string path = absl::StrCat(dir, "/", r.id, ".session");
      const int fd = ::open((path + ".tmp").c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
      benchmark::DoNotOptimize(::write(fd, r.pipeline.data(), r.pipeline.size()));
      ::fsync(fd);
      ::close(fd);
      ::rename((path + ".tmp").c_str(), path.c_str());
      const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY);
      ::fsync(dfd);
      ::close(dfd);
    }
  }
  std::filesystem::remove_all(dir);
}
BENCHMARK(BM_SaveRoundFsyncEachFile)
    ->Arg(100)
    ->Arg(2016)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

}  // namespace
}  // namespace headway::server
