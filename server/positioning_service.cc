#include "server/positioning_service.h"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <utility>
#include <variant>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "core/io/json.h"
#include "core/io/proto_convert.h"
#include "opencv2/imgcodecs.hpp"
#include "server/log.h"

namespace headway::server {

// One user's positioning session. `mu` guards everything below it.
struct PositioningService::Session {
  std::string id, user, map_id;
  std::mutex mu;
  std::unique_ptr<Pipeline> pipeline;
  uint64_t last_acked_seq = 0;
  uint64_t durable_seq = 0;  // the last batch in a snapshot on disk
  uint64_t samples = 0;
  // The updates of the last kRecentBatches batches applied, serialized, for
  // a client that resumes without having received them.
  std::deque<std::pair<uint64_t, std::vector<std::string>>> recent;
  bool streaming = false;
  bool ended = false;  // removed from the service; never saved again
  std::chrono::steady_clock::time_point last_activity = std::chrono::steady_clock::now();
};

namespace {

constexpr size_t kRecentBatches = 8;
constexpr size_t kMaxPending = 10000;               // beacon/pose messages between two batches
constexpr size_t kMaxStateBytes = size_t{1} << 30;  // a snapshot or users.state file

// Finishes a unary RPC with `st` (the response is filled in or not needed).
grpc::ServerUnaryReactor* Reply(grpc::CallbackServerContext* context, const grpc::Status& st) {
  grpc::ServerUnaryReactor* r = context->DefaultReactor();
  r->Finish(st);
  return r;
}

// Replaces `path` atomically with `bytes`, on disk before it returns (file
// and directory fsynced): what durable_seq promises survives a power loss.
absl::Status WriteFileDurably(const std::string& path, const std::string& bytes) {
  const std::string tmp = path + ".tmp";
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
  if (fd < 0) return absl::DataLossError(absl::StrCat(tmp, ": ", std::strerror(errno)));
  size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    done += static_cast<size_t>(n);
  }
  const bool ok = done == bytes.size() && ::fsync(fd) == 0;
  const int err = errno;
  ::close(fd);
  if (!ok) return absl::DataLossError(absl::StrCat(tmp, ": write failed: ", std::strerror(err)));
  if (::rename(tmp.c_str(), path.c_str()) != 0)
    return absl::DataLossError(absl::StrCat(path, ": ", std::strerror(errno)));
  const std::string dir = std::filesystem::path(path).parent_path().string();
  if (const int dfd = ::open(dir.empty() ? "." : dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
      dfd >= 0) {
    ::fsync(dfd);
    ::close(dfd);
  }
  return absl::OkStatus();
}

filter::PoseInput PoseFromProto(const v1::PoseCorrection& p) {
  return {Eigen::Vector2d(p.x_m(), p.y_m()), p.sigma_m()};
}

grpc::Status Invalid(const std::string& m) {
  return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, m);
}
grpc::Status FromAbsl(const absl::Status& s) {
  return grpc::Status(static_cast<grpc::StatusCode>(s.code()), std::string(s.message()));
}

void ToProto(const PositionEstimate& e, v1::PositionUpdate* u) {
  u->set_t_ns(e.t_ns);
  u->set_step(static_cast<uint64_t>(e.step));
  u->set_x_m(e.x_m);
  u->set_y_m(e.y_m);
  u->set_floor(e.floor);
  u->set_heading_rad(e.heading_rad);
  u->set_heading_std_rad(static_cast<float>(e.heading_std_rad));
  u->set_radius67_m(static_cast<float>(e.radius67_m));
  u->set_radius95_m(static_cast<float>(e.radius95_m));
  u->set_mode(static_cast<v1::CarryingMode>(e.mode));
  u->set_particles(e.particles);
  u->set_step_length_m(static_cast<float>(e.step_length_m));
}

void ToProto(const Eigen::Vector2d& p, v1::Point2* out) {
  out->set_x_m(p.x());
  out->set_y_m(p.y());
}
void ToProto(const map::Segment& s, v1::Segment2* out) {
  ToProto(s.a, out->mutable_a());
  ToProto(s.b, out->mutable_b());
}
void ToProto(const std::string& id, const map::FloorMap& m, v1::MapInfo* info) {
  info->set_map_id(id);
  info->set_floor(m.floor);
  info->set_width_m(m.width_m());
  info->set_height_m(m.height_m());
  info->set_walls(static_cast<int32_t>(m.walls.size()));
  info->set_beacons(static_cast<int32_t>(m.beacons.size()));
}

}  // namespace

bool ServiceOptions::IsValid(std::string* error) const {
  auto bad = [error](const std::string& m) {
    *error = m;
    return false;
  };
  if (max_sessions < 1) return bad(absl::StrCat("max_sessions: must be >= 1, got ", max_sessions));
  if (max_batch_samples < 1)
    return bad(absl::StrCat("max_batch_samples: must be >= 1, got ", max_batch_samples));
  if (worker_threads < 1 || worker_threads > 256)
    return bad(absl::StrCat("workers: must be in [1, 256], got ", worker_threads));
  const std::pair<const char*, double> intervals[] = {{"snapshot_interval_s", snapshot_interval_s},
                                                      {"idle_timeout_s", idle_timeout_s},
                                                      {"stats_interval_s", stats_interval_s}};
  if (!(wedge_timeout_s > 0 && std::isfinite(wedge_timeout_s)))
    return bad(absl::StrCat("wedge_timeout_s: must be a finite number of seconds > 0, got ",
                            wedge_timeout_s));
  for (const auto& [name, v] : intervals)
    if (!(v >= 0 && std::isfinite(v)))
      return bad(absl::StrCat(name, ": must be a finite number of seconds >= 0, got ", v));
  std::string why;
  if (!pipeline.IsValid(&why)) return bad(absl::StrCat("pipeline: ", why));
  return true;
}

absl::StatusOr<std::map<std::string, std::string>> ReadTokensFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat(path, ": cannot open the tokens file"));
  std::map<std::string, std::string> tokens;
  std::string line;
  for (int n = 1; std::getline(in, line); ++n) {
    absl::string_view l = absl::StripAsciiWhitespace(line);
    if (l.empty() || l[0] == '#') continue;
    std::vector<std::string> parts = absl::StrSplit(l, ' ', absl::SkipWhitespace());
    if (parts.size() != 2)
      return absl::InvalidArgumentError(absl::StrCat(path, ":", n, ": expected 'TOKEN USER'"));
    if (!tokens.emplace(parts[0], parts[1]).second)
      return absl::InvalidArgumentError(absl::StrCat(path, ":", n, ": token given twice"));
  }
  return tokens;
}

// The Track stream. Reads one message at a time: the next read starts only
// when the worker has applied the previous message, so a client sending
// faster than it is served meets gRPC flow control, never unbounded memory.
class PositioningService::TrackReactor
    : public grpc::ServerBidiReactor<v1::TrackRequest, v1::TrackResponse> {
 public:
  TrackReactor(PositioningService* service, std::string user)
      : service_(service), user_(std::move(user)) {
    StartRead(&request_);
  }
  // A stream refused before it starts.
  TrackReactor(PositioningService* service, const grpc::Status& refused) : service_(service) {
    Finish(refused);
  }

  void OnReadDone(bool ok) override {
    if (!ok) {  // the client half-closed, or the stream broke: keep the session
      Release(/*end_session=*/false);
      FinishWith(grpc::Status::OK);
      return;
    }
    service_->pool_.Post([this] {
      const grpc::Status st = Handle(request_);
      if (!st.ok()) {
        Log(LogLevel::kWarning, "stream_refused",
            {{"user", user_},
             {"session", session_ ? session_->id : request_.open().session_id()},
             {"code", absl::StrCat(st.error_code())},
             {"error", st.error_message()}});
      }
      if (!st.ok() || closing_) {
        // The session is free (or gone) before the client sees the status,
        // so an immediate reconnect can resume it.
        Release(/*end_session=*/closing_);
        FinishWith(st);
      } else {
        StartRead(&request_);
      }
    });
  }

  void OnWriteDone(bool ok) override {
    std::unique_lock<std::mutex> lock(mu_);
    writes_.pop_front();
    if (!ok) writes_.clear();  // the stream is gone
    if (!writes_.empty()) {
      StartWrite(&writes_.front());
      return;
    }
    writing_ = false;
    if (!finish_pending_) return;
    finish_pending_ = false;
    finished_ = true;
    const grpc::Status st = finish_status_;
    lock.unlock();  // Finish may run OnDone, which deletes this
    Finish(st);
  }

  void OnDone() override {
    Release(/*end_session=*/false);  // a cancelled stream
    delete this;
  }

 private:
  grpc::Status Handle(const v1::TrackRequest& req) {
    if (!session_) {
      if (!req.has_open()) return Invalid("the first message of a Track stream must be 'open'");
      bool resumed = false;
      if (grpc::Status st = service_->Attach(user_, req.open(), &session_, &resumed); !st.ok())
        return st;
      Log(LogLevel::kInfo, resumed ? "session_resumed" : "session_opened",
          {{"user", user_}, {"session", session_->id}, {"map", session_->map_id}});
      v1::TrackResponse r;
      v1::SessionOpened* o = r.mutable_opened();
      o->set_session_id(session_->id);
      o->set_resumed(resumed);
      std::lock_guard<std::mutex> lock(session_->mu);
      o->set_last_acked_seq(session_->last_acked_seq);
      Write(std::move(r));
      if (resumed && req.open().has_client_acked_seq()) ResendRecent(req.open().client_acked_seq());
      return grpc::Status::OK;
    }
    std::lock_guard<std::mutex> lock(session_->mu);
    Pipeline& p = *session_->pipeline;
    switch (req.msg_case()) {
      case v1::TrackRequest::kOpen:
        return Invalid("'open' may only be the first message");
      case v1::TrackRequest::kImu: {
        const v1::ImuBatch& b = req.imu();
        if (b.seq() <= session_->last_acked_seq) {  // a resent batch: already applied
          pending_.clear();                         // so were the messages sent before it
          Ack(b.seq());
          return grpc::Status::OK;
        }
        if (b.seq() != session_->last_acked_seq + 1)
          return Invalid(absl::StrCat("batch seq ", b.seq(), " after ", session_->last_acked_seq,
                                      ": batches must follow each other without gaps"));
        const int64_t n =
            b.has_packed() ? static_cast<int64_t>(b.packed().sensors().size()) : b.samples_size();
        if (n == 0) return Invalid(absl::StrCat("batch ", b.seq(), " is empty"));
        if (n > service_->options_.max_batch_samples)
          return Invalid(absl::StrCat("batch ", b.seq(), " has ", n, " samples; at most ",
                                      service_->options_.max_batch_samples));
        const auto started = std::chrono::steady_clock::now();
        std::vector<ImuSample> samples;
        if (absl::Status st = io::SamplesFromProto(b, &samples); !st.ok())
          return Invalid(absl::StrCat("batch ", b.seq(), ": ", st.message()));
        // All or nothing: a bad sample refuses the batch before any is applied.
        if (absl::Status st = p.CheckImu(samples); !st.ok())
          return Invalid(absl::StrCat("batch ", b.seq(), ": ", st.message()));
        if (grpc::Status st = ApplyPending(p); !st.ok()) return st;
        std::vector<PositionEstimate> out;
        for (size_t i = 0; i < samples.size() && !service_->options_.null_pipeline; ++i) {
          const ImuSample& s = samples[i];
          if (absl::Status st = p.AddImu(s, &out); !st.ok()) return FromAbsl(st);
        }
        session_->samples += samples.size();
        session_->last_acked_seq = b.seq();
        session_->last_activity = std::chrono::steady_clock::now();
        service_->RecordBatch(
            std::chrono::duration<double>(session_->last_activity - started).count(),
            samples.size(), out.size());
        std::vector<std::string> sent;
        for (const PositionEstimate& e : out) {
          v1::TrackResponse r;
          ToProto(e, r.mutable_update());
          sent.push_back(r.SerializeAsString());
          Write(std::move(r));
        }
        session_->recent.emplace_back(b.seq(), std::move(sent));
        if (session_->recent.size() > kRecentBatches) session_->recent.pop_front();
        Ack(b.seq());
        return grpc::Status::OK;
      }
      // Checked now, applied with the next batch (its ack covers them): a
      // resuming client resends what it sent after the last acked batch,
      // and nothing is applied twice.
      case v1::TrackRequest::kBeaconFix:
      case v1::TrackRequest::kBeaconScan:
      case v1::TrackRequest::kPose: {
        PendingInput in;
        absl::Status st;
        if (req.has_beacon_fix()) {
          in = io::FromProto(req.beacon_fix());
          st = Pipeline::CheckBeaconFix(std::get<BeaconFix>(in));
        } else if (req.has_beacon_scan()) {
          in = io::FromProto(req.beacon_scan());
          st = Pipeline::CheckBeaconScan(std::get<BeaconScan>(in));
        } else {
          in = PoseFromProto(req.pose());
          st = Pipeline::CheckPose(std::get<filter::PoseInput>(in));
        }
        if (!st.ok()) return FromAbsl(st);
        if (pending_.size() >= kMaxPending)
          return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                              absl::StrCat("more than ", kMaxPending,
                                           " beacon and pose messages without an IMU batch"));
        pending_.push_back(std::move(in));
        return grpc::Status::OK;
      }
      case v1::TrackRequest::kClose: {
        if (grpc::Status st = ApplyPending(p); !st.ok()) return st;
        v1::TrackResponse r;
        r.mutable_closed()->set_steps(static_cast<uint64_t>(p.stats().steps));
        r.mutable_closed()->set_samples(session_->samples);
        Write(std::move(r));
        closing_ = true;
        return grpc::Status::OK;
      }
      case v1::TrackRequest::MSG_NOT_SET:
        break;
    }
    return Invalid("empty TrackRequest");
  }

  // The beacon and pose messages received since the last batch, in order.
  grpc::Status ApplyPending(Pipeline& p) {
    std::vector<PendingInput> pending = std::move(pending_);
    pending_.clear();
    if (service_->options_.null_pipeline) return grpc::Status::OK;
    for (const PendingInput& in : pending) {
      absl::Status st;
      if (const auto* fix = std::get_if<BeaconFix>(&in)) {
        st = p.AddBeaconFix(*fix);
      } else if (const auto* scan = std::get_if<BeaconScan>(&in)) {
        st = p.AddBeaconScan(*scan);
      } else {
        st = p.SetPose(std::get<filter::PoseInput>(in));
      }
      if (!st.ok()) return FromAbsl(st);
    }
    return grpc::Status::OK;
  }

  // After a resume: the updates and acks of the batches applied after the
  // client's last ack (session mu held).
  void ResendRecent(uint64_t client_acked) {
    if (client_acked >= session_->last_acked_seq) return;
    if (session_->recent.empty() || session_->recent.front().first > client_acked + 1)
      Log(LogLevel::kWarning, "updates_lost",
          {{"user", user_},
           {"session", session_->id},
           {"client_acked_seq", absl::StrCat(client_acked)},
           {"error", "the client missed more batches than the server keeps"}});
    for (const auto& [seq, updates] : session_->recent) {
      if (seq <= client_acked) continue;
      for (const std::string& bytes : updates) {
        v1::TrackResponse r;
        r.ParseFromString(bytes);
        Write(std::move(r));
      }
      Ack(seq);
    }
  }

  void Ack(uint64_t seq) {
    v1::TrackResponse r;
    r.mutable_ack()->set_seq(seq);
    r.mutable_ack()->set_durable_seq(std::min(seq, session_->durable_seq));
    Write(std::move(r));
  }

  void Write(v1::TrackResponse r) {
    std::lock_guard<std::mutex> lock(mu_);
    if (finish_pending_ || finished_) return;
    writes_.push_back(std::move(r));
    if (!writing_) {
      writing_ = true;
      StartWrite(&writes_.front());
    }
  }

  // Detaches from the session (once), ending it when asked.
  void Release(bool end_session) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (released_) return;
      released_ = true;
    }
    if (session_) service_->Detach(session_, end_session);
  }

  // Finishes once the queued writes are out.
  void FinishWith(const grpc::Status& st) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (finish_pending_ || finished_) return;
      if (writing_) {
        finish_pending_ = true;
        finish_status_ = st;
        return;
      }
      finished_ = true;
    }
    // Outside the lock: once Finish is called OnDone may delete this on
    // another thread.
    Finish(st);
  }

  PositioningService* service_;
  std::string user_;
  v1::TrackRequest request_;
  std::shared_ptr<Session> session_;
  bool closing_ = false;
  // Beacon and pose messages, checked and converted on arrival, applied
  // with the next batch.
  using PendingInput = std::variant<BeaconFix, BeaconScan, filter::PoseInput>;
  std::vector<PendingInput> pending_;
  std::mutex mu_;  // guards the write queue and the finish state
  std::deque<v1::TrackResponse> writes_;
  bool writing_ = false, finish_pending_ = false, finished_ = false;
  bool released_ = false;
  grpc::Status finish_status_;
};

PositioningService::PositioningService(ServiceOptions options,
                                       std::map<std::string, std::unique_ptr<ServedMap>> maps,
                                       const CarryingModeClassifier* modes)
    : options_(std::move(options)),
      maps_(std::move(maps)),
      modes_(modes),
      pool_(options_.worker_threads) {
  snapshotter_ = std::thread([this] { MaintenanceLoop(); });
}

PositioningService::~PositioningService() {
  {
    std::lock_guard<std::mutex> lock(stop_mu_);
    stopping_ = true;
  }
  stop_cv_.notify_all();
  if (snapshotter_.joinable()) snapshotter_.join();
}

bool PositioningService::Healthy() const {
  // Unhealthy only when a queued heartbeat has waited too long: a slow
  // snapshot in the maintenance thread (which queues it) is not a wedge.
  const int64_t queued = heartbeat_queued_ns_.load();
  const int64_t now = std::chrono::steady_clock::now().time_since_epoch().count();
  return queued == 0 || static_cast<double>(now - queued) * 1e-9 < options_.wedge_timeout_s;
}

void PositioningService::MaintenanceLoop() {
  using Clock = std::chrono::steady_clock;
  auto last_snapshot = Clock::now(), last_stats = Clock::now();
  std::unique_lock<std::mutex> lock(stop_mu_);
  while (!stop_cv_.wait_for(lock, std::chrono::seconds(1), [this] { return stopping_; })) {
    lock.unlock();
    const auto now = Clock::now();
    if (heartbeat_queued_ns_.load() == 0) {
      heartbeat_queued_ns_ = now.time_since_epoch().count();
      pool_.Post([this] { heartbeat_queued_ns_ = 0; });
    }
    if (!options_.state_dir.empty() && options_.snapshot_interval_s > 0 &&
        std::chrono::duration<double>(now - last_snapshot).count() >=
            options_.snapshot_interval_s) {
      last_snapshot = now;
      if (absl::Status st = SaveAll(); !st.ok())
        Log(LogLevel::kError, "snapshot_failed", {{"error", std::string(st.message())}});
    }
    if (options_.idle_timeout_s > 0) ExpireIdle();
    const double since = std::chrono::duration<double>(now - last_stats).count();
    if (options_.stats_interval_s > 0 && since >= options_.stats_interval_s) {
      last_stats = now;
      LogStats(since);
    }
    lock.lock();
  }
}

void PositioningService::RecordBatch(double seconds, size_t samples, size_t updates) {
  std::lock_guard<std::mutex> lock(stats_mu_);
  if (batch_ms_.size() < 100000) batch_ms_.push_back(static_cast<float>(seconds * 1000));
  ++stat_batches_;
  stat_samples_ += static_cast<int64_t>(samples);
  stat_updates_ += static_cast<int64_t>(updates);
}

void PositioningService::LogStats(double interval_s) {
  std::vector<float> ms;
  int64_t batches, samples, updates;
  {
    std::lock_guard<std::mutex> lock(stats_mu_);
    ms.swap(batch_ms_);
    batches = stat_batches_;
    samples = stat_samples_;
    updates = stat_updates_;
    stat_batches_ = stat_samples_ = stat_updates_ = 0;
  }
  size_t sessions = 0, streaming = 0;
  {
    std::lock_guard<std::mutex> lock(mu_);
    sessions = sessions_.size();
    for (const auto& [id, s] : sessions_) {
      std::lock_guard<std::mutex> slock(s->mu);
      streaming += s->streaming;
    }
  }
  std::sort(ms.begin(), ms.end());
  auto pct = [&](double q) {
    return ms.empty() ? 0.0 : ms[std::min(ms.size() - 1, static_cast<size_t>(q * ms.size()))];
  };
  Log(LogLevel::kInfo, "stats",
      {{"sessions", absl::StrCat(sessions)},
       {"streaming", absl::StrCat(streaming)},
       {"batches_per_s", absl::StrFormat("%.1f", batches / interval_s)},
       {"samples_per_s", absl::StrFormat("%.0f", samples / interval_s)},
       {"updates_per_s", absl::StrFormat("%.1f", updates / interval_s)},
       {"queue", absl::StrCat(pool_.pending())},
       {"batch_ms_p50", absl::StrFormat("%.2f", pct(0.5))},
       {"batch_ms_p99", absl::StrFormat("%.2f", pct(0.99))}});
}

void PositioningService::EndLocked(const std::shared_ptr<Session>& s) {
  s->ended = true;
  users_[s->user] = s->pipeline->user_state();
  sessions_.erase(s->id);
  std::error_code ec;
  if (!options_.state_dir.empty()) std::filesystem::remove(SessionPath(s->id), ec);
}

void PositioningService::ExpireIdle() {
  const auto now = std::chrono::steady_clock::now();
  std::lock_guard<std::mutex> lock(mu_);
  std::vector<std::shared_ptr<Session>> idle;
  for (const auto& [id, s] : sessions_) {
    std::lock_guard<std::mutex> slock(s->mu);
    if (!s->streaming &&
        std::chrono::duration<double>(now - s->last_activity).count() > options_.idle_timeout_s)
      idle.push_back(s);
  }
  for (const auto& s : idle) {
    std::lock_guard<std::mutex> slock(s->mu);
    EndLocked(s);
    Log(LogLevel::kInfo, "session_expired", {{"user", s->user}, {"session", s->id}});
  }
}

std::string PositioningService::SessionPath(const std::string& id) const {
  // Hex: any id becomes a safe file name.
  std::string name;
  for (unsigned char c : id) absl::StrAppend(&name, absl::Hex(c, absl::kZeroPad2));
  return (std::filesystem::path(options_.state_dir) / (name + ".session")).string();
}

absl::Status PositioningService::Save(Session& s) {
  StateWriter w;
  w.Raw("HWSESS2", 8);
  w.Put(s.id);
  w.Put(s.user);
  w.Put(s.map_id);
  w.Put(s.last_acked_seq);
  w.Put(s.samples);
  w.Put(s.pipeline->Snapshot());
  w.Put<uint64_t>(s.recent.size());
  for (const auto& [seq, updates] : s.recent) {
    w.Put(seq);
    w.Put(updates);
  }
  if (absl::Status st = WriteFileDurably(SessionPath(s.id), w.bytes()); !st.ok()) return st;
  s.durable_seq = s.last_acked_seq;
  return absl::OkStatus();
}

absl::Status PositioningService::SaveAll() {
  if (options_.state_dir.empty()) return absl::OkStatus();
  // The maintenance thread and shutdown may both save; users.state is one file.
  std::lock_guard<std::mutex> save_lock(save_mu_);
  std::error_code ec;
  std::filesystem::create_directories(options_.state_dir, ec);
  if (ec) return absl::UnavailableError(absl::StrCat(options_.state_dir, ": ", ec.message()));
  std::vector<std::shared_ptr<Session>> all;
  {
    std::lock_guard<std::mutex> lock(mu_);
    for (const auto& [id, s] : sessions_) all.push_back(s);
  }
  absl::Status first;
  for (const auto& s : all) {
    std::lock_guard<std::mutex> lock(s->mu);
    if (s->ended) continue;  // ended since the list was taken: its file is gone
    if (absl::Status st = Save(*s); !st.ok() && first.ok()) first = st;
  }
  // What each user's ended sessions learnt.
  StateWriter w;
  w.Raw("HWUSER1", 8);
  {
    std::lock_guard<std::mutex> lock(mu_);
    w.Put<uint64_t>(users_.size());
    for (const auto& [user, u] : users_) {
      w.Put(user);
      SaveUserState(u, &w);
    }
  }
  const std::string path = (std::filesystem::path(options_.state_dir) / "users.state").string();
  if (absl::Status st = WriteFileDurably(path, w.bytes()); !st.ok() && first.ok()) first = st;
  return first;
}

absl::StatusOr<int> PositioningService::LoadAll() {
  if (options_.state_dir.empty()) return 0;
  std::error_code ec;
  if (!std::filesystem::is_directory(options_.state_dir, ec)) return 0;
  int restored = 0;
  const std::string users_path =
      (std::filesystem::path(options_.state_dir) / "users.state").string();
  if (absl::StatusOr<std::string> bytes = io::ReadFileToString(users_path, kMaxStateBytes);
      !bytes.ok() && !absl::IsNotFound(bytes.status())) {
    Log(LogLevel::kError, "user_state_not_restored",
        {{"file", users_path}, {"error", std::string(bytes.status().message())}});
  } else if (bytes.ok()) {
    StateReader r(*bytes);
    char magic[8];
    r.Raw(magic, 8);
    uint64_t n = 0;
    r.Get(&n);
    std::map<std::string, UserState> users;
    for (uint64_t i = 0; i < n && !r.failed(); ++i) {
      std::string user;
      UserState u;
      r.Get(&user);
      LoadUserState(&r, &u);
      users[user] = u;
    }
    if (r.failed() || !r.at_end() || std::memcmp(magic, "HWUSER1", 8) != 0) {
      Log(LogLevel::kError, "user_state_not_restored",
          {{"file", users_path}, {"error", "corrupt"}});
    } else {
      std::lock_guard<std::mutex> lock(mu_);
      users_ = std::move(users);
    }
  }
  for (const auto& e : std::filesystem::directory_iterator(options_.state_dir, ec)) {
    if (e.path().extension() != ".session") continue;
    absl::StatusOr<std::string> bytes = io::ReadFileToString(e.path().string(), kMaxStateBytes);
    if (!bytes.ok()) {
      Log(LogLevel::kError, "session_not_restored",
          {{"file", e.path().string()}, {"error", std::string(bytes.status().message())}});
      continue;
    }
    StateReader r(*bytes);
    char magic[8];
    r.Raw(magic, 8);
    auto s = std::make_shared<Session>();
    std::string snapshot;
    r.Get(&s->id);
    r.Get(&s->user);
    r.Get(&s->map_id);
    r.Get(&s->last_acked_seq);
    s->durable_seq = s->last_acked_seq;  // it was read from disk
    r.Get(&s->samples);
    r.Get(&snapshot);
    // HWSESS1 (before the recent updates were kept) loads with none.
    const bool v1_file = std::memcmp(magic, "HWSESS1", 8) == 0;
    const bool known = v1_file || std::memcmp(magic, "HWSESS2", 8) == 0;
    uint64_t batches = 0;
    if (!v1_file) r.Get(&batches);
    for (uint64_t b = 0; b < batches && b < kRecentBatches && !r.failed(); ++b) {
      uint64_t seq = 0;
      std::vector<std::string> updates;
      r.Get(&seq);
      r.Get(&updates);
      s->recent.emplace_back(seq, std::move(updates));
    }
    auto m = maps_.find(s->map_id);
    absl::Status st;
    if (r.failed() || !r.at_end() || batches > kRecentBatches || !known) {
      st = absl::DataLossError("not a session snapshot, or truncated");
    } else if (m == maps_.end()) {
      st = absl::NotFoundError(absl::StrCat("map '", s->map_id, "' is not served"));
    } else {
      absl::StatusOr<std::unique_ptr<Pipeline>> p =
          Pipeline::Restore(snapshot, &m->second->context, modes_, options_.pipeline);
      if (p.ok()) {
        s->pipeline = *std::move(p);
      } else {
        st = p.status();
      }
    }
    if (!st.ok()) {
      Log(LogLevel::kError, "session_not_restored",
          {{"file", e.path().string()}, {"error", std::string(st.message())}});
      continue;
    }
    std::lock_guard<std::mutex> lock(mu_);
    sessions_[s->id] = s;
    ++restored;
  }
  return restored;
}

grpc::Status PositioningService::Authenticate(const grpc::CallbackServerContext* context,
                                              std::string* user) const {
  if (options_.tokens.empty()) {
    *user = "anonymous";
    return grpc::Status::OK;
  }
  const auto& md = context->client_metadata();
  auto it = md.find("authorization");
  if (it == md.end())
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                        "missing 'authorization: Bearer TOKEN' metadata");
  const std::string value(it->second.data(), it->second.size());
  constexpr absl::string_view kBearer = "Bearer ";
  auto t = absl::StartsWith(value, kBearer) ? options_.tokens.find(value.substr(kBearer.size()))
                                            : options_.tokens.end();
  if (t == options_.tokens.end())
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED, "unknown bearer token");
  *user = t->second;
  return grpc::Status::OK;
}

grpc::Status PositioningService::Attach(const std::string& user, const v1::OpenSession& open,
                                        std::shared_ptr<Session>* out, bool* resumed) {
  if (open.session_id().empty() || open.session_id().size() > 128)
    return Invalid("open: session_id must be 1-128 characters");
  std::lock_guard<std::mutex> lock(mu_);
  auto it = sessions_.find(open.session_id());
  if (it != sessions_.end()) {
    std::shared_ptr<Session> s = it->second;
    if (s->user != user)
      return grpc::Status(grpc::StatusCode::PERMISSION_DENIED,
                          absl::StrCat("session '", s->id, "' belongs to another user"));
    std::lock_guard<std::mutex> slock(s->mu);
    // A second stream is refused rather than taking over: the first may
    // still be applying a batch, and silently cutting a live phone off
    // would hide a client bug.
    if (s->streaming)
      return grpc::Status(grpc::StatusCode::ABORTED,
                          absl::StrCat("session '", s->id,
                                       "' is streaming on another connection; end that stream "
                                       "first"));
    if (!open.map_id().empty() && open.map_id() != s->map_id)
      return Invalid(absl::StrCat("session '", s->id, "' is on map '", s->map_id, "'"));
    s->streaming = true;
    *out = s;
    *resumed = true;
    return grpc::Status::OK;
  }
  auto m = maps_.find(open.map_id());
  if (m == maps_.end())
    return grpc::Status(grpc::StatusCode::NOT_FOUND,
                        absl::StrCat("unknown map '", open.map_id(), "'"));
  if (static_cast<int>(sessions_.size()) >= options_.max_sessions)
    return grpc::Status(
        grpc::StatusCode::RESOURCE_EXHAUSTED,
        absl::StrCat("the server holds its maximum of ", options_.max_sessions, " sessions"));
  auto s = std::make_shared<Session>();
  s->id = open.session_id();
  s->user = user;
  s->map_id = open.map_id();
  // What earlier sessions of this user learnt (step length, p_record, the
  // calibration), unless the phone sends a calibration now.
  UserState user_state;
  if (auto u = users_.find(user); u != users_.end()) user_state = u->second;
  if (open.has_mag_calibration()) {
    const v1::MagCalibration& c = open.mag_calibration();
    if (c.soft_iron_inv_size() != 9)
      return Invalid("open: mag_calibration.soft_iron_inv must have 9 values (row-major 3x3)");
    calib::MagCalibration cal;
    for (int i = 0; i < 9; ++i) cal.soft_iron_inv(i / 3, i % 3) = c.soft_iron_inv(i);
    cal.hard_iron_ut =
        Eigen::Vector3d(c.hard_iron_ut().x(), c.hard_iron_ut().y(), c.hard_iron_ut().z());
    cal.field_ut = c.field_ut();
    if (!cal.soft_iron_inv.allFinite() || !cal.hard_iron_ut.allFinite() ||
        std::abs(cal.soft_iron_inv.determinant()) < 1e-6)
      return Invalid("open: mag_calibration must be finite with an invertible soft-iron matrix");
    user_state.mag_calibration = cal;
  }
  s->pipeline =
      std::make_unique<Pipeline>(&m->second->context, modes_, options_.pipeline, user_state);
  if (open.has_initial_pose()) {
    const v1::PoseCorrection& pose = open.initial_pose();
    if (absl::Status st = s->pipeline->SetPose(PoseFromProto(pose)); !st.ok())
      return Invalid(absl::StrCat("open: initial_pose: ", st.message()));
  }
  s->streaming = true;
  sessions_[s->id] = s;
  *out = s;
  *resumed = false;
  return grpc::Status::OK;
}

void PositioningService::Detach(const std::shared_ptr<Session>& s, bool end) {
  std::lock_guard<std::mutex> lock(mu_);
  std::lock_guard<std::mutex> slock(s->mu);
  s->streaming = false;
  s->last_activity = std::chrono::steady_clock::now();
  if (end) EndLocked(s);
  Log(LogLevel::kInfo, end ? "session_closed" : "session_detached",
      {{"user", s->user}, {"session", s->id}, {"acked_seq", absl::StrCat(s->last_acked_seq)}});
}

grpc::Status PositioningService::Find(const std::string& user, const std::string& id,
                                      std::shared_ptr<Session>* out) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = sessions_.find(id);
  if (it == sessions_.end())
    return grpc::Status(grpc::StatusCode::NOT_FOUND, absl::StrCat("no session '", id, "'"));
  if (it->second->user != user)
    return grpc::Status(grpc::StatusCode::PERMISSION_DENIED,
                        absl::StrCat("session '", id, "' belongs to another user"));
  *out = it->second;
  return grpc::Status::OK;
}

grpc::Status PositioningService::CallersSession(const grpc::CallbackServerContext* context,
                                                const std::string& id,
                                                std::shared_ptr<Session>* session) {
  std::string user;
  grpc::Status st = Authenticate(context, &user);
  return st.ok() ? Find(user, id, session) : st;
}

void PositioningService::Describe(const Session& s, v1::SessionInfo* info) const {
  info->set_session_id(s.id);
  info->set_map_id(s.map_id);
  info->set_streaming(s.streaming);
  info->set_last_acked_seq(s.last_acked_seq);
  const PipelineStats& stats = s.pipeline->stats();
  info->set_steps(static_cast<uint64_t>(stats.steps));
  if (std::optional<PositionEstimate> last = s.pipeline->last_estimate())
    ToProto(*last, info->mutable_last());
  const calib::OnlineMagQuality& q = stats.online_mag;
  v1::MagnetometerQuality* m = info->mutable_magnetometer();
  m->mutable_offset_ut()->set_x(q.offset_ut.x());
  m->mutable_offset_ut()->set_y(q.offset_ut.y());
  m->mutable_offset_ut()->set_z(q.offset_ut.z());
  m->set_field_ut(q.field_ut);
  m->set_residual_ut(q.residual_ut);
  m->set_coverage(q.coverage);
  m->set_accepted_fits(static_cast<uint64_t>(q.accepted));
  m->set_stale(q.stale);
  m->set_trusted(q.trusted);
}

grpc::ServerBidiReactor<v1::TrackRequest, v1::TrackResponse>* PositioningService::Track(
    grpc::CallbackServerContext* context) {
  std::string user;
  if (grpc::Status st = Authenticate(context, &user); !st.ok()) {
    Log(LogLevel::kWarning, "stream_refused",
        {{"peer", context->peer()},
         {"code", absl::StrCat(st.error_code())},
         {"error", st.error_message()}});
    return new TrackReactor(this, st);
  }
  return new TrackReactor(this, user);
}

grpc::ServerUnaryReactor* PositioningService::ListSessions(grpc::CallbackServerContext* context,
                                                           const v1::ListSessionsRequest*,
                                                           v1::ListSessionsResponse* response) {
  std::string user;
  if (grpc::Status st = Authenticate(context, &user); !st.ok()) return Reply(context, st);
  std::lock_guard<std::mutex> lock(mu_);
  for (const auto& [id, s] : sessions_) {
    if (s->user != user) continue;
    std::lock_guard<std::mutex> slock(s->mu);
    Describe(*s, response->add_sessions());
  }
  return Reply(context, grpc::Status::OK);
}

grpc::ServerUnaryReactor* PositioningService::GetSession(grpc::CallbackServerContext* context,
                                                         const v1::GetSessionRequest* request,
                                                         v1::SessionInfo* response) {
  std::shared_ptr<Session> s;
  grpc::Status st = CallersSession(context, request->session_id(), &s);
  if (st.ok()) {
    std::lock_guard<std::mutex> slock(s->mu);
    Describe(*s, response);
  }
  return Reply(context, st);
}

grpc::ServerUnaryReactor* PositioningService::EndSession(grpc::CallbackServerContext* context,
                                                         const v1::EndSessionRequest* request,
                                                         v1::SessionInfo* response) {
  std::shared_ptr<Session> s;
  grpc::Status st = CallersSession(context, request->session_id(), &s);
  if (st.ok()) {
    std::lock_guard<std::mutex> lock(mu_);
    std::lock_guard<std::mutex> slock(s->mu);
    if (s->streaming) {
      st = grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                        absl::StrCat("session '", s->id, "' is streaming; close its stream"));
    } else {
      Describe(*s, response);
      EndLocked(s);
    }
  }
  return Reply(context, st);
}

grpc::ServerUnaryReactor* PositioningService::ListMaps(grpc::CallbackServerContext* context,
                                                       const v1::ListMapsRequest*,
                                                       v1::ListMapsResponse* response) {
  std::string user;
  if (grpc::Status st = Authenticate(context, &user); !st.ok()) return Reply(context, st);
  for (const auto& [id, m] : maps_) ToProto(id, m->floor_map, response->add_maps());
  return Reply(context, grpc::Status::OK);
}

grpc::ServerUnaryReactor* PositioningService::GetMap(grpc::CallbackServerContext* context,
                                                     const v1::GetMapRequest* request,
                                                     v1::MapDescriptor* response) {
  std::string user;
  if (grpc::Status st = Authenticate(context, &user); !st.ok()) return Reply(context, st);
  auto it = maps_.find(request->map_id());
  if (it == maps_.end()) {
    return Reply(context, grpc::Status(grpc::StatusCode::NOT_FOUND,
                                       absl::StrCat("unknown map '", request->map_id(), "'")));
  }
  const map::FloorMap& m = it->second->floor_map;
  ToProto(it->first, m, response->mutable_info());
  constexpr double kRadPerDeg = M_PI / 180;
  response->set_resolution_m(m.resolution_m);
  ToProto(m.origin_m, response->mutable_origin());
  response->set_north_rotation_rad(m.north_rotation_deg * kRadPerDeg);
  response->set_declination_rad(m.declination_deg * kRadPerDeg);
  for (const map::Segment& w : m.walls) ToProto(w, response->add_walls());
  for (const map::Segment& p : m.paths) ToProto(p, response->add_paths());
  for (const map::MapBeacon& b : m.beacons) {
    v1::MapBeacon* out = response->add_beacons();
    out->set_beacon_id(b.id);
    ToProto(b.xy_m, out->mutable_position());
    out->set_floor(b.floor);
    out->set_tx_power_dbm(b.tx_power_dbm);
    out->set_path_loss_exponent(b.path_loss_exponent);
  }
  for (const map::InitialPoseHint& h : m.initial_poses) {
    v1::InitialPoseHint* out = response->add_initial_poses();
    ToProto(h.xy_m, out->mutable_position());
    out->set_radius_m(h.radius_m);
    out->set_has_heading(h.has_heading);
    if (h.has_heading) out->set_heading_rad(h.heading_deg * kRadPerDeg);
  }
  if (request->include_image()) {
    std::vector<uchar> png;
    if (m.image.empty() || !cv::imencode(".png", m.image, png)) {
      return Reply(context,
                   grpc::Status(grpc::StatusCode::INTERNAL,
                                absl::StrCat("map '", it->first, "': cannot encode its image")));
    }
    response->set_image_png(png.data(), png.size());
  }
  return Reply(context, grpc::Status::OK);
}

grpc::ServerUnaryReactor* PositioningService::CalibrateMagnetometer(
    grpc::CallbackServerContext* context, const v1::CalibrateMagnetometerRequest* request,
    v1::CalibrateMagnetometerResponse* response) {
  std::string user;
  if (grpc::Status st = Authenticate(context, &user); !st.ok()) return Reply(context, st);
  if (request->raw_mag_ut_size() > 200000) {
    return Reply(context, Invalid("at most 200000 readings"));
  }
  std::vector<Eigen::Vector3d> raw;
  raw.reserve(request->raw_mag_ut_size());
  for (const v1::Vector3& v : request->raw_mag_ut()) raw.emplace_back(v.x(), v.y(), v.z());
  calib::MagCalibrationOptions o;
  o.reference_field_ut = request->reference_field_ut();
  std::string err;
  if (!o.IsValid(&err)) {
    return Reply(context, Invalid(err));
  }
  // A few milliseconds of fitting: fine on the RPC thread.
  absl::StatusOr<calib::MagCalibrationReport> rep = calib::CalibrateMagnetometer(raw, o);
  if (!rep.ok()) {
    return Reply(context, FromAbsl(rep.status()));
  }
  v1::MagCalibration* c = response->mutable_calibration();
  for (int i = 0; i < 9; ++i) c->add_soft_iron_inv(rep->calibration.soft_iron_inv(i / 3, i % 3));
  c->mutable_hard_iron_ut()->set_x(static_cast<float>(rep->calibration.hard_iron_ut.x()));
  c->mutable_hard_iron_ut()->set_y(static_cast<float>(rep->calibration.hard_iron_ut.y()));
  c->mutable_hard_iron_ut()->set_z(static_cast<float>(rep->calibration.hard_iron_ut.z()));
  c->set_field_ut(rep->calibration.field_ut);
  response->set_samples_used(rep->samples_used);
  response->set_outliers_rejected(rep->outliers_rejected);
  response->set_raw_magnitude_std_ut(rep->raw_magnitude_std_ut);
  response->set_calibrated_magnitude_std_ut(rep->calibrated_magnitude_std_ut);
  response->set_variance_reduction_pct(rep->variance_reduction_pct);
  response->set_summary(rep->summary);
  return Reply(context, grpc::Status::OK);
}

}  // namespace headway::server
