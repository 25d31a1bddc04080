// headway load: N simulated users streaming to headwayd in real time, each
// its own Track stream (gRPC callback client: a few threads for any N).
// Latency: from an IMU batch sent to its acknowledgement (the server acks a
// batch once it is applied, after the batch's position updates).
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <fstream>
#include <map>
#include <mutex>
#include <sstream>
#include <thread>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "client/replay.h"
#include "core/eval/metrics.h"
#include "core/eval/positioning.h"

ABSL_FLAG(std::string, load_server, "127.0.0.1:50051",
          "headwayd address (started with --insecure)");
ABSL_FLAG(std::string, load_token, "", "bearer token");
ABSL_FLAG(int64_t, load_users, 10, "simulated users");
ABSL_FLAG(double, load_duration, 30, "seconds each user streams");
ABSL_FLAG(double, load_ramp, 5, "seconds over which the users start");
ABSL_FLAG(int64_t, load_server_pid, 0, "headwayd's pid, for CPU and memory figures");
ABSL_FLAG(int64_t, load_connections, 1,
          "TCP connections the users are spread over (phones have one each; more costs "
          "both sides CPU)");
ABSL_FLAG(std::string, load_tls_ca, "",
          "connect with TLS, trusting these PEM root certificates (default: plaintext)");
ABSL_FLAG(bool, load_step_updates, false,
          "ask for each step's update as its own message (the older protocol) instead of "
          "inside the batch's ack, to compare their cost");

namespace headway::cli {
namespace {

using Clock = std::chrono::steady_clock;

// One user's stream: writes are paced by the scheduler, reads drain the
// replies. With updates in acks each request that is answered (open, a
// batch, close) has one reply, and a read is outstanding only while one is
// due. Debian's gRPC searches the completion queue's list of outstanding
// operations at every completion (docs/performance.md), and an idle stream
// then adds one entry to it (its status) instead of two. Per-step updates
// come in unknown numbers: there a read is always outstanding.
class User : public grpc::ClientBidiReactor<v1::TrackRequest, v1::TrackResponse> {
 public:
  User(v1::Positioning::Stub* stub, const std::string& id, const std::string& token,
       const client::Messages* msgs, bool step_updates)
      : msgs_(msgs), step_updates_(step_updates) {
    if (!token.empty()) ctx_.AddMetadata("authorization", "Bearer " + token);
    ctx_.AddMetadata("x-headway-session", client::SessionRouteKey(id));  // balancers hash on it
    open_.mutable_open()->set_session_id(id);
    open_.mutable_open()->set_map_id("office");
    open_.mutable_open()->set_updates_in_ack(!step_updates);
    stub->async()->Track(&ctx_, this);
    // The scheduler thread starts operations until Stop(): the stream must
    // outlive them (gRPC frees it before OnDone once nothing is held).
    AddHold();
    replies_due_ = 1;  // SessionOpened
    reading_ = true;
    StartRead(&resp_);
    in_flight_ = true;
    StartWrite(&open_);
    StartCall();
  }
  // Called by the scheduler: sends everything due by `elapsed`.
  void Pump(double elapsed_s) {
    std::lock_guard<std::mutex> lock(mu_);
    if (in_flight_ || done_ || stopping_ || next_ >= msgs_->requests.size()) return;
    const double due = static_cast<double>(msgs_->t_ns[next_] - msgs_->t_ns[0]) * 1e-9;
    if (due > elapsed_s) return;
    const v1::TrackRequest& r = msgs_->requests[next_++];
    if (r.has_imu()) {
      sent_[r.imu().seq()] = Clock::now();
      ++replies_due_;  // its Ack
      ReadIfDueLocked();
    }
    in_flight_ = true;
    StartWrite(&r);
  }
  // Called once, after the last Pump.
  void Stop() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (stopping_) return;
      stopping_ = true;
      if (!in_flight_) SendCloseOrFinishLocked();
    }
    RemoveHold();  // from here only the reactions start operations
  }
  void OnWriteDone(bool ok) override {
    std::lock_guard<std::mutex> lock(mu_);
    in_flight_ = false;
    if (!ok) return;
    if (stopping_) SendCloseOrFinishLocked();
  }
  void OnReadDone(bool ok) override {
    std::lock_guard<std::mutex> lock(mu_);
    reading_ = false;
    if (!ok) {
      read_failed_ = true;  // the stream is over: no more reads
      return;
    }
    if (resp_.has_ack()) {
      updates_ += resp_.ack().updates_size();
      auto it = sent_.find(resp_.ack().seq());
      if (it != sent_.end()) {
        latencies_ms_.push_back(
            std::chrono::duration<double, std::milli>(Clock::now() - it->second).count());
        sent_.erase(it);
      }
    } else if (resp_.has_update()) {
      ++updates_;
    }
    if (!resp_.has_update() && replies_due_ > 0) --replies_due_;
    ReadIfDueLocked();
  }
  void OnDone(const grpc::Status& s) override {
    std::lock_guard<std::mutex> lock(mu_);
    status_ = s;
    done_ = true;
    cv_.notify_all();
  }
  void Wait() {
    std::unique_lock<std::mutex> lock(mu_);
    cv_.wait(lock, [this] { return done_; });
  }
  std::vector<double> latencies_ms_;
  int64_t updates_ = 0;
  grpc::Status status_;

 private:
  // A session ends with `close`, then the half-close (mu_ held).
  void SendCloseOrFinishLocked() {
    if (close_sent_) {
      StartWritesDone();
      return;
    }
    close_sent_ = in_flight_ = true;
    close_.mutable_close();
    ++replies_due_;  // SessionClosed
    ReadIfDueLocked();
    StartWrite(&close_);
  }
  // Starts the next read when a reply is due and none is outstanding (mu_
  // held). With per-step updates, and once `close` is sent, a read is
  // always outstanding until the stream ends: gRPC holds back an OK status
  // while a message waits unread.
  void ReadIfDueLocked() {
    if (reading_ || read_failed_ || done_) return;
    if (!step_updates_ && !close_sent_ && replies_due_ == 0) return;
    reading_ = true;
    StartRead(&resp_);
  }

  const client::Messages* msgs_;
  const bool step_updates_;
  grpc::ClientContext ctx_;
  v1::TrackRequest open_, close_;
  v1::TrackResponse resp_;
  std::mutex mu_;
  std::condition_variable cv_;
  size_t next_ = 0;
  bool in_flight_ = false, done_ = false, stopping_ = false, close_sent_ = false;
  bool reading_ = false, read_failed_ = false;  // a read is outstanding; one failed
  int64_t replies_due_ = 0;                     // requests sent whose reply has not been read
  std::map<uint64_t, Clock::time_point> sent_;
};

// utime + stime (s) and resident memory (KiB) of a process.
bool ProcessUsage(int pid, double* cpu_s, double* rss_kib) {
  std::ifstream stat(absl::StrCat("/proc/", pid, "/stat"));
  std::string line;
  if (!std::getline(stat, line)) return false;
  std::istringstream in(line.substr(line.rfind(')') + 2));
  std::string f;
  double utime = 0, stime = 0;
  for (int i = 3; i <= 15 && in >> f; ++i) {
    if (i == 14) utime = std::stod(f);
    if (i == 15) stime = std::stod(f);
  }
  *cpu_s = (utime + stime) / static_cast<double>(sysconf(_SC_CLK_TCK));
  std::ifstream status(absl::StrCat("/proc/", pid, "/status"));
  while (std::getline(status, line)) {
    if (line.rfind("VmRSS:", 0) == 0) *rss_kib = std::stod(line.substr(6));
  }
  return true;
}

}  // namespace

int RunLoadCommand(int argc, char** argv) {
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway load",
           "load_",
           "N simulated users stream a 100 Hz walk to headwayd in real time (1 s batches),\n"
           "each on its own Track stream. Reports batch-to-acknowledgement latency\n"
           "(p50/p99), late batches (> 1 s), errors and, with --server-pid, the server's\n"
           "CPU use and resident memory per session, and the load generator's own CPU.\n"
           "Plaintext unless --tls-ca is given.",
           {}},
          argc, argv, 2))
    return *code;
  std::string server = absl::GetFlag(FLAGS_load_server);
  std::string token = absl::GetFlag(FLAGS_load_token);
  int64_t users = absl::GetFlag(FLAGS_load_users);
  double duration = absl::GetFlag(FLAGS_load_duration);
  double ramp = absl::GetFlag(FLAGS_load_ramp);
  int64_t server_pid = absl::GetFlag(FLAGS_load_server_pid);
  int64_t connections = absl::GetFlag(FLAGS_load_connections);
  const bool step_updates = absl::GetFlag(FLAGS_load_step_updates);
  if (users < 1 || users > 100000 || !(duration > 0) || !(ramp >= 0) || connections < 1 ||
      connections > users) {
    std::fprintf(stderr,
                 "headway load: need 1 <= --users <= 100000, --duration > 0, --ramp >= 0 and "
                 "1 <= --connections <= --users\n");
    return kExitUsage;
  }
  eval::SimWalkOptions wo;
  wo.duration_s = duration + 2;
  wo.four_modes = duration >= 120;
  absl::StatusOr<eval::SimWalk> walk = eval::SimulatePositioningWalk(wo);
  if (!walk.ok()) {
    std::fprintf(stderr, "headway load: %s\n", std::string(walk.status().message()).c_str());
    return kExitFailure;
  }
  const client::Messages msgs = client::BuildTrackMessages(walk->events, 1.0);
  const std::string tls_ca = absl::GetFlag(FLAGS_load_tls_ca);
  absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> creds =
      client::ClientCredentials(tls_ca.empty(), tls_ca);
  if (!creds.ok()) {
    std::fprintf(stderr, "headway load: %s\n", std::string(creds.status().message()).c_str());
    return kExitUsage;
  }
  // A local subchannel pool per channel: each gets its own TCP connection
  // instead of gRPC sharing one between identical channels.
  std::vector<std::unique_ptr<v1::Positioning::Stub>> stubs;
  for (int64_t c = 0; c < connections; ++c) {
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
    stubs.push_back(v1::Positioning::NewStub(grpc::CreateCustomChannel(server, *creds, args)));
  }
  double cpu0 = 0, rss0 = 0, cpu1 = 0, rss1 = 0, self0 = 0, self1 = 0, self_rss = 0;
  ProcessUsage(static_cast<int>(getpid()), &self0, &self_rss);
  if (server_pid > 0 && !ProcessUsage(static_cast<int>(server_pid), &cpu0, &rss0)) {
    std::fprintf(stderr, "headway load: no process %lld\n", static_cast<long long>(server_pid));
    return kExitUsage;
  }
  const std::string run = absl::StrCat("load-", getpid(), "-", time(nullptr));
  std::vector<std::unique_ptr<User>> all;
  std::vector<Clock::time_point> start;
  const auto t0 = Clock::now();
  for (int64_t k = 0; k < users; ++k) {
    all.push_back(std::make_unique<User>(stubs[k % connections].get(), absl::StrCat(run, "-", k),
                                         token, &msgs, step_updates));
    start.push_back(t0 + std::chrono::duration_cast<Clock::duration>(
                             std::chrono::duration<double>(ramp * k / users)));
  }
  // Scheduler: every 5 ms, send what is due.
  const auto end = t0 + std::chrono::duration_cast<Clock::duration>(
                            std::chrono::duration<double>(ramp + duration));
  while (Clock::now() < end) {
    const auto now = Clock::now();
    for (size_t k = 0; k < all.size(); ++k) {
      if (now < start[k]) continue;
      all[k]->Pump(std::chrono::duration<double>(now - start[k]).count());
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  for (auto& u : all) u->Stop();
  for (auto& u : all) u->Wait();
  if (server_pid > 0) ProcessUsage(static_cast<int>(server_pid), &cpu1, &rss1);
  ProcessUsage(static_cast<int>(getpid()), &self1, &self_rss);
  std::vector<double> lat;
  int64_t errors = 0, updates = 0;
  for (auto& u : all) {
    lat.insert(lat.end(), u->latencies_ms_.begin(), u->latencies_ms_.end());
    updates += u->updates_;
    if (!u->status_.ok()) {
      if (errors++ == 0)
        std::fprintf(stderr, "headway load: first error: %s\n", u->status_.error_message().c_str());
    }
  }
  // Batches due during the run that were never acknowledged: a user whose
  // stream could not even open (a proxy's stream limit) sends none, and has
  // no late batch to show for it. One per user is the scheduler's slack at
  // the end.
  int64_t due = 0;
  for (size_t i = 0; i < msgs.requests.size(); ++i)
    due += msgs.requests[i].has_imu() &&
           static_cast<double>(msgs.t_ns[i] - msgs.t_ns[0]) * 1e-9 <= duration;
  int64_t missing = 0;
  for (auto& u : all)
    missing += std::max<int64_t>(0, due - static_cast<int64_t>(u->latencies_ms_.size()) - 1);
  const eval::ErrorStats s = eval::ComputeErrorStats(lat);
  const int64_t late = std::count_if(lat.begin(), lat.end(), [](double v) { return v > 1000; });
  std::printf("users %lld, %.0f s each: %lld batches acknowledged, %lld updates, %lld errors\n",
              static_cast<long long>(users), duration, static_cast<long long>(s.n),
              static_cast<long long>(updates), static_cast<long long>(errors));
  std::vector<double> sorted = lat;
  std::sort(sorted.begin(), sorted.end());
  const double p99 = sorted.empty() ? 0.0 : eval::PercentileSorted(sorted, 0.99);
  std::printf("batch -> ack latency: p50 %.1f ms, p99 %.1f ms, max %.1f ms; late (> 1 s): %lld\n",
              s.p50, p99, s.max, static_cast<long long>(late));
  std::printf("batches due but never acknowledged: %lld\n", static_cast<long long>(missing));
  if (server_pid > 0) {
    std::printf(
        "server: %.2f CPU-s over %.0f s (%.2f cores), RSS %.0f -> %.0f MiB, %.1f KiB per "
        "session\n",
        cpu1 - cpu0, ramp + duration, (cpu1 - cpu0) / (ramp + duration), rss0 / 1024, rss1 / 1024,
        (rss1 - rss0) / users);
  }
  std::printf("load generator: %.2f CPU-s (%.2f cores)\n", self1 - self0,
              (self1 - self0) / (ramp + duration));
  const bool held = errors == 0 && late == 0 && missing == 0 && s.n > 0;
  std::printf("held in real time: %s\n", held ? "yes" : "no");
  return held ? kExitOk : kExitFailure;
}

}  // namespace headway::cli
