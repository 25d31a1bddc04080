// One snapshot round of the state_dir store: N sessions of real 500-particle
// MPF snapshots written durably. The store writes every file, syncs the file
// system once and renames; the comparison writes and fsyncs file by file, as
// the 2026-12-14 server did (2,016 sessions took 2.7-3.6 s a round there).
// With HEADWAY_REDIS_URL=redis://HOST:PORT (scripts/store-bench.sh starts a
// redis-server for it), the same rounds and single writes through the Redis
// store, fenced, with their latency percentiles and bytes per snapshot.
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "benchmark/benchmark.h"
#include "core/eval/positioning.h"
#include "core/map/floor_map.h"
#include "core/sim/office.h"
#include "server/redis_store.h"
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

// The Redis store of $HEADWAY_REDIS_URL with a lease on every record, or
// null (the benchmark is skipped with a message).
std::unique_ptr<RedisSessionStore> Redis(std::vector<SessionRecord>* records,
                                         benchmark::State& state) {
  const char* url = std::getenv("HEADWAY_REDIS_URL");
  RedisStoreOptions o;
  o.replica = "bench";
  o.lease_ttl_s = 600;
  if (url == nullptr || !ParseRedisUrl(url, &o).ok()) {
    state.SkipWithError("set HEADWAY_REDIS_URL=redis://HOST:PORT (scripts/store-bench.sh)");
    return nullptr;
  }
  auto store = std::make_unique<RedisSessionStore>(o);
  for (SessionRecord& r : *records) {
    absl::StatusOr<std::string> lease = store->Acquire(r.user, r.id);
    if (!lease.ok()) {
      state.SkipWithError(std::string(lease.status().message()).c_str());
      return nullptr;
    }
    r.lease = *lease;
  }
  return store;
}

void BM_RedisSaveRound(benchmark::State& state) {
  std::vector<SessionRecord> records = Records(static_cast<int>(state.range(0)));
  std::unique_ptr<RedisSessionStore> store = Redis(&records, state);
  if (!store) return;
  for (auto _ : state) {
    for (const absl::Status& st : store->Save(records))
      if (!st.ok()) state.SkipWithError(std::string(st.message()).c_str());
  }
  state.counters["sessions"] = static_cast<double>(records.size());
  state.counters["bytes_per_snapshot"] = static_cast<double>(EncodeSession(records[0]).size());
}
BENCHMARK(BM_RedisSaveRound)->Arg(100)->Arg(2016)->Unit(benchmark::kMillisecond)->UseRealTime();

// One session's snapshot at a time (what a hand-over writes), and one
// renewal round of 2,016 leases, with the write's p50 and p99.
void BM_RedisSaveOne(benchmark::State& state) {
  std::vector<SessionRecord> records = Records(1);
  std::unique_ptr<RedisSessionStore> store = Redis(&records, state);
  if (!store) return;
  std::vector<double> us;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    if (!store->Save(records)[0].ok()) state.SkipWithError("save failed");
    us.push_back(
        std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(us.begin(), us.end());
  if (us.empty()) return;
  state.counters["p50_us"] = us[us.size() / 2];
  state.counters["p99_us"] = us[std::min(us.size() - 1, us.size() * 99 / 100)];
}
BENCHMARK(BM_RedisSaveOne)->Unit(benchmark::kMicrosecond)->UseRealTime();

void BM_RedisRenewRound(benchmark::State& state) {
  std::vector<SessionRecord> records = Records(static_cast<int>(state.range(0)));
  std::unique_ptr<RedisSessionStore> store = Redis(&records, state);
  if (!store) return;
  std::vector<SessionStore::LeaseKey> keys;
  for (const SessionRecord& r : records) keys.push_back({r.user, r.id, r.lease});
  for (auto _ : state) {
    for (const absl::Status& st : store->Renew(keys))
      if (!st.ok()) state.SkipWithError(std::string(st.message()).c_str());
  }
  state.counters["leases"] = static_cast<double>(keys.size());
}
BENCHMARK(BM_RedisRenewRound)->Arg(2016)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace headway::server
