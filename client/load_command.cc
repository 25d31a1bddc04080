// headway load: N simulated users streaming to headwayd in real time, each
// its own Track stream (gRPC's completion-queue client: one thread for any N,
// or --threads).
// Latency: from an IMU batch sent to its acknowledgement (the server acks a
// batch once it is applied, after the batch's position updates).
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <functional>
#include <map>
#include <optional>
#include <queue>
#include <sstream>
#include <thread>
#include <utility>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "client/replay.h"
#include "core/eval/metrics.h"
#include "core/eval/positioning.h"
#include "core/types.h"

ABSL_FLAG(std::string, load_server, "127.0.0.1:50051",
          "headwayd address (started with --insecure)");
ABSL_FLAG(std::string, load_token, "", "bearer token");
ABSL_FLAG(int64_t, load_users, 10, "simulated users");
ABSL_FLAG(double, load_duration, 30, "seconds each user streams");
ABSL_FLAG(double, load_ramp, 5,
          "seconds over which the users open their streams and start walking");
ABSL_FLAG(int64_t, load_server_pid, 0, "headwayd's pid, for CPU and memory figures");
ABSL_FLAG(double, load_grace_s, 30,
          "after the run, seconds the server has to end the streams before they are cancelled "
          "(each cancelled stream counts as an error)");
ABSL_FLAG(int64_t, load_connections, 1,
          "TCP connections the users are spread over (phones have one each; more costs "
          "both sides CPU)");
ABSL_FLAG(std::string, load_tls_ca, "",
          "connect with TLS, trusting these PEM root certificates (default: plaintext)");
ABSL_FLAG(int64_t, load_threads, 1,
          "threads driving the streams, each its own completion queue (one keeps up with "
          "10,000 users in plaintext and leaves the other core to the server)");
ABSL_FLAG(bool, load_step_updates, false,
          "ask for each step's update as its own message (the older protocol) instead of "
          "inside the batch's ack, to compare their cost");

namespace headway::cli {
namespace {

using Clock = std::chrono::steady_clock;

// One user's stream, driven with the other users' by a single thread through
// a completion queue (`Drive` below): no locks, and no hand-off to another
// thread per event, which on this VM costs more than the event (a
// thread wake-up enters the hypervisor). Writes are paced by the driver;
// reads drain the replies. With updates in acks each request that is
// answered (open, a batch, close) has one reply, and a read is outstanding
// only while one is due: Debian's gRPC searches the completion queue's list
// of outstanding operations at every completion (docs/performance.md).
// Per-step updates come in unknown numbers: there a read is always
// outstanding. The status is asked for once the stream is over, so an idle
// stream holds no operation at all.
class User {
 public:
  // A completion's tag: the user's address with the operation in its low bits.
  enum Op : uintptr_t { kWrite = 1, kWritesDone = 2, kRead = 3, kFinish = 4 };
  static constexpr uintptr_t kOpMask = 7;

  User(v1::Positioning::Stub* stub, grpc::CompletionQueue* cq, const std::string& id,
       const std::string& token, const client::Messages* msgs, bool step_updates,
       Clock::time_point start)
      : stub_(stub), cq_(cq), msgs_(msgs), step_updates_(step_updates), start_(start) {
    static_assert(alignof(User) > kOpMask, "the tag's low bits hold the operation");
    if (!token.empty()) ctx_.AddMetadata("authorization", "Bearer " + token);
    ctx_.AddMetadata("x-headway-session", client::SessionRouteKey(id));  // balancers hash on it
    open_.mutable_open()->set_session_id(id);
    open_.mutable_open()->set_map_id("office");
    open_.mutable_open()->set_updates_in_ack(!step_updates);
    close_.mutable_close();
  }

  // When the next request is due (the stream opens at the user's start), if
  // one waits to be sent.
  std::optional<Clock::time_point> NextDue() const {
    if (!begun_) return start_;
    if (writing_ || stopping_ || Over() || next_ >= msgs_->requests.size()) return std::nullopt;
    return start_ + std::chrono::duration_cast<Clock::duration>(
                        std::chrono::nanoseconds(msgs_->t_ns[next_] - msgs_->t_ns[0]));
  }
  // Sends the next request (the driver calls it once NextDue() has passed).
  void SendNext() {
    if (!begun_) {
      Begin();
      return;
    }
    const std::optional<Clock::time_point> due = NextDue();
    if (!due) return;
    const v1::TrackRequest& r = msgs_->requests[next_++];
    if (r.has_imu()) {
      sent_[r.imu().seq()] = {Clock::now(), *due};
      ++replies_due_;  // its Ack
      ReadIfDue();
    }
    Write(r);
  }
  // No more requests: `close`, then the half-close, once no write is in flight.
  void Stop() {
    if (!begun_) Begin();  // a user the run ended before it began still opens and closes
    if (stopping_ || Over()) return;
    stopping_ = true;
    if (!writing_) SendCloseOrWritesDone();
  }
  // After a grace period: the server did not end the stream.
  void Cancel() {
    if (done_) return;
    cancelled_ = true;
    ctx_.TryCancel();
  }
  bool cancelled() const { return cancelled_; }

  // A completion for this user. Returns true once the stream is over.
  bool OnEvent(Op op, bool ok) {
    switch (op) {
      case kWrite:
      case kWritesDone:
        writing_ = false;
        if (!ok) {
          Broken();
        } else if (stopping_ && op == kWrite) {
          SendCloseOrWritesDone();
        }
        break;
      case kRead:
        reading_ = false;
        if (!ok) {
          read_failed_ = true;  // the stream is over: no more reads
          break;
        }
        OnResponse();
        ReadIfDue();
        break;
      case kFinish:
        done_ = true;
        return true;
    }
    MaybeFinish();
    return false;
  }

  std::vector<double> latencies_ms_;  // from each batch's send to its ack
  int64_t late_ = 0;                  // batches acknowledged more than 1 s after they were due
  int64_t updates_ = 0;
  grpc::Status status_;

 private:
  void Begin() {
    begun_ = true;
    // The headers go with `open`, in one write.
    ctx_.set_initial_metadata_corked(true);
    stream_ = stub_->PrepareAsyncTrack(&ctx_, cq_);
    stream_->StartCall(nullptr);  // corked: no completion
    replies_due_ = 1;             // SessionOpened
    ReadIfDue();
    Write(open_);
  }
  // The stream broke or the server ended it: nothing more is sent.
  bool Over() const { return broken_ || read_failed_ || finishing_ || done_; }
  void* Tag(Op op) { return reinterpret_cast<void*>(reinterpret_cast<uintptr_t>(this) | op); }
  void Write(const v1::TrackRequest& r) {
    writing_ = true;
    stream_->Write(r, Tag(kWrite));
  }
  void SendCloseOrWritesDone() {
    if (Over()) return;
    if (close_sent_) {
      writing_ = true;
      stream_->WritesDone(Tag(kWritesDone));
      return;
    }
    close_sent_ = true;
    ++replies_due_;  // SessionClosed
    ReadIfDue();
    Write(close_);
  }
  // A failed write: read until the stream's end, then the status.
  void Broken() {
    broken_ = true;
    ReadIfDue();
  }
  void OnResponse() {
    if (resp_.has_ack()) {
      updates_ += resp_.ack().updates_size();
      auto it = sent_.find(resp_.ack().seq());
      if (it != sent_.end()) {
        const Clock::time_point now = Clock::now();
        latencies_ms_.push_back(
            std::chrono::duration<double, std::milli>(now - it->second.sent).count());
        // Real time is judged from when the batch was due: a send held up
        // behind the stream's previous write is late too.
        late_ += now - it->second.due > std::chrono::seconds(1);
        sent_.erase(it);
      }
    } else if (resp_.has_update()) {
      ++updates_;
    }
    if (!resp_.has_update() && replies_due_ > 0) --replies_due_;
  }
  // Starts the next read when a reply is due and none is outstanding. With
  // per-step updates, once `close` is sent and once the stream broke, a read
  // is always outstanding until the stream ends: gRPC holds the status back
  // while a message waits unread.
  void ReadIfDue() {
    if (reading_ || read_failed_) return;
    if (!step_updates_ && !close_sent_ && !broken_ && replies_due_ == 0) return;
    reading_ = true;
    stream_->Read(&resp_, Tag(kRead));
  }
  // The status, once nothing is in flight and the server has ended the stream.
  void MaybeFinish() {
    if (finishing_ || writing_ || reading_ || !read_failed_) return;
    finishing_ = true;
    stream_->Finish(&status_, Tag(kFinish));
  }

  v1::Positioning::Stub* const stub_;
  grpc::CompletionQueue* const cq_;
  const client::Messages* msgs_;
  const bool step_updates_;
  const Clock::time_point start_;  // when this user's stream opens and its walk begins
  grpc::ClientContext ctx_;
  std::unique_ptr<grpc::ClientAsyncReaderWriter<v1::TrackRequest, v1::TrackResponse>> stream_;
  v1::TrackRequest open_, close_;
  v1::TrackResponse resp_;
  size_t next_ = 0;
  bool begun_ = false, writing_ = false, reading_ = false, stopping_ = false;
  bool close_sent_ = false, broken_ = false, read_failed_ = false, finishing_ = false;
  bool done_ = false, cancelled_ = false;
  int64_t replies_due_ = 0;  // requests sent whose reply has not been read
  struct Sent {
    Clock::time_point sent, due;
  };
  std::map<uint64_t, Sent> sent_;
};

// Runs users on one completion queue from the calling thread: sends each
// request when it is due (a heap of due times, so only due users are
// touched, on a 5 ms tick), handles completions in between, stops every
// user at `end` and waits for their streams to end (cancelling those still
// open `grace` later).
void Drive(grpc::CompletionQueue* cq, const std::vector<std::unique_ptr<User>>& users,
           Clock::time_point end, Clock::duration grace) {
  using Due = std::pair<Clock::time_point, User*>;
  std::priority_queue<Due, std::vector<Due>, std::greater<Due>> due;
  auto schedule = [&due](User* u) {
    if (std::optional<Clock::time_point> t = u->NextDue()) due.push({*t, u});
  };
  // Requests go out on a 5 ms tick, as the callback client's scheduler sent
  // them (docs/performance.md compares the two).
  constexpr auto kTick = std::chrono::milliseconds(5);
  Clock::time_point tick = Clock::now();
  for (const auto& u : users) schedule(u.get());
  size_t open = users.size();
  bool stopped = false, cancelled = false;
  while (open > 0) {
    const Clock::time_point now = Clock::now();
    if (!stopped && now >= end) {
      stopped = true;
      due = {};
      for (const auto& u : users) u->Stop();
    }
    if (stopped && !cancelled && now >= end + grace) {
      cancelled = true;
      for (const auto& u : users) u->Cancel();
    }
    if (now >= tick) {
      while (!due.empty() && due.top().first <= now) {  // emptied once stopped
        User* u = due.top().second;
        due.pop();
        u->SendNext();
      }
      while (tick <= now) tick += kTick;
    }
    Clock::time_point wake = stopped ? end + grace : end;
    if (!due.empty()) wake = std::min(wake, std::max(tick, due.top().first));
    const Clock::time_point before_wait = Clock::now();  // the sends took time
    if (cancelled) wake = before_wait + std::chrono::seconds(1);
    void* tag = nullptr;
    bool ok = false;
    const int64_t wait_ns = std::max<int64_t>(
        0, std::chrono::duration_cast<std::chrono::nanoseconds>(wake - before_wait).count());
    const grpc::CompletionQueue::NextStatus st = cq->AsyncNext(
        &tag, &ok,
        gpr_time_add(gpr_now(GPR_CLOCK_MONOTONIC), gpr_time_from_nanos(wait_ns, GPR_TIMESPAN)));
    if (st == grpc::CompletionQueue::SHUTDOWN) break;
    if (st != grpc::CompletionQueue::GOT_EVENT) continue;
    const auto bits = reinterpret_cast<uintptr_t>(tag);
    User* u = reinterpret_cast<User*>(bits & ~User::kOpMask);
    const auto op = static_cast<User::Op>(bits & User::kOpMask);
    if (u->OnEvent(op, ok)) {
      --open;
    } else if (!stopped && op == User::kWrite) {
      schedule(u);
    }
  }
  cq->Shutdown();
  void* tag = nullptr;
  bool ok = false;
  while (cq->Next(&tag, &ok)) {
  }
}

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
           "(p50/p99, from each batch's send), late batches (acknowledged > 1 s after they\n"
           "were due), batches due but never acknowledged, errors and, with --server-pid,\n"
           "the server's CPU use and resident memory per session (its growth to its peak\n"
           "while the users stream), and the load generator's own CPU. Held in real time:\n"
           "no batch late or missing, no error. Exit 0 if held,\n"
           "1 if not. Plaintext unless --tls-ca is given.",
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
  const int64_t threads = absl::GetFlag(FLAGS_load_threads);
  const bool step_updates = absl::GetFlag(FLAGS_load_step_updates);
  const double grace_s = absl::GetFlag(FLAGS_load_grace_s);
  if (users < 1 || users > 100000 || !(duration > 0 && duration <= 86400) ||
      !(ramp >= 0 && ramp <= 86400) || !(grace_s >= 0 && grace_s <= 3600) || server_pid < 0 ||
      connections < 1 || connections > users || threads < 1 || threads > 64) {
    std::fprintf(stderr,
                 "headway load: need 1 <= --users <= 100000, 0 < --duration <= 86400, "
                 "0 <= --ramp <= 86400, 0 <= --grace-s <= 3600, --server-pid >= 0, "
                 "1 <= --connections <= --users and 1 <= --threads <= 64\n");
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
  // Users k, k + threads, ... share thread k's completion queue.
  std::vector<std::unique_ptr<grpc::CompletionQueue>> cqs;
  std::vector<std::vector<std::unique_ptr<User>>> shares(static_cast<size_t>(threads));
  for (int64_t t = 0; t < threads; ++t) cqs.push_back(std::make_unique<grpc::CompletionQueue>());
  const auto seconds = [](double s) { return std::chrono::nanoseconds(SToNs(s)); };
  const auto t0 = Clock::now();
  for (int64_t k = 0; k < users; ++k) {
    const auto start = t0 + seconds(ramp * static_cast<double>(k) / static_cast<double>(users));
    shares[static_cast<size_t>(k % threads)].push_back(std::make_unique<User>(
        stubs[k % connections].get(), cqs[static_cast<size_t>(k % threads)].get(),
        absl::StrCat(run, "-", k), token, &msgs, step_updates, start));
  }
  const Clock::time_point end = t0 + seconds(ramp + duration);
  // A server that has not ended a stream grace_s after the run is cancelled.
  const Clock::duration grace = seconds(grace_s);
  // The server's resident memory at its peak while the users stream,
  // sampled every 250 ms until the run's end: read once after the streams
  // have closed, it was what the allocator kept of the ended sessions, 73
  // or 86 KiB per session from one run to the next for the same server.
  std::atomic<bool> streaming{true};
  double rss_peak = rss0;
  std::thread sampler;
  if (server_pid > 0) {
    sampler = std::thread([&] {
      while (streaming.load() && Clock::now() < end) {
        double cpu = 0, rss = 0;
        if (ProcessUsage(static_cast<int>(server_pid), &cpu, &rss))
          rss_peak = std::max(rss_peak, rss);
        std::this_thread::sleep_for(std::chrono::milliseconds(250));
      }
    });
  }
  std::vector<std::thread> drivers;
  for (int64_t t = 0; t < threads; ++t) {
    drivers.emplace_back(Drive, cqs[static_cast<size_t>(t)].get(),
                         std::cref(shares[static_cast<size_t>(t)]), end, grace);
  }
  for (std::thread& d : drivers) d.join();
  streaming = false;
  if (sampler.joinable()) sampler.join();
  std::vector<User*> all;
  for (const auto& share : shares)
    for (const auto& u : share) all.push_back(u.get());
  if (server_pid > 0) ProcessUsage(static_cast<int>(server_pid), &cpu1, &rss1);
  ProcessUsage(static_cast<int>(getpid()), &self1, &self_rss);
  std::vector<double> lat;
  int64_t errors = 0, updates = 0, late = 0;
  for (auto& u : all) {
    lat.insert(lat.end(), u->latencies_ms_.begin(), u->latencies_ms_.end());
    updates += u->updates_;
    late += u->late_;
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
  std::printf("users %lld, %.0f s each: %lld batches acknowledged, %lld updates, %lld errors\n",
              static_cast<long long>(users), duration, static_cast<long long>(s.n),
              static_cast<long long>(updates), static_cast<long long>(errors));
  std::vector<double> sorted = lat;
  std::sort(sorted.begin(), sorted.end());
  const double p99 = sorted.empty() ? 0.0 : eval::PercentileSorted(sorted, 0.99);
  std::printf("batch -> ack latency: p50 %.1f ms, p99 %.1f ms, max %.1f ms; late (> 1 s): %lld\n",
              s.p50, p99, s.max, static_cast<long long>(late));
  std::printf("batches due but never acknowledged: %lld\n", static_cast<long long>(missing));
  const int64_t cancelled =
      std::count_if(all.begin(), all.end(), [](User* u) { return u->cancelled(); });
  if (cancelled > 0)
    std::printf("streams the server had not ended %.0f s after the run, cancelled: %lld\n", grace_s,
                static_cast<long long>(cancelled));
  if (server_pid > 0) {
    std::printf(
        "server: %.2f CPU-s over %.0f s (%.2f cores), RSS %.0f -> %.0f MiB at its peak while "
        "streaming (%.0f MiB after), %.1f KiB per session\n",
        cpu1 - cpu0, ramp + duration, (cpu1 - cpu0) / (ramp + duration), rss0 / 1024,
        rss_peak / 1024, rss1 / 1024, (rss_peak - rss0) / users);
  }
  std::printf("load generator: %.2f CPU-s (%.2f cores)\n", self1 - self0,
              (self1 - self0) / (ramp + duration));
  const bool held = errors == 0 && late == 0 && missing == 0 && s.n > 0;
  std::printf("held in real time: %s\n", held ? "yes" : "no");
  return held ? kExitOk : kExitFailure;
}

}  // namespace headway::cli
