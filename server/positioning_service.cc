#include "server/positioning_service.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/api_convert.h"
#include "server/log.h"
#include "server/status.h"
#include "server/track_reactor.h"

namespace headway::server {
namespace {

// Finishes a unary RPC with `st` (the response is filled in or not needed).
grpc::ServerUnaryReactor* Reply(grpc::CallbackServerContext* context, const grpc::Status& st) {
  grpc::ServerUnaryReactor* r = context->DefaultReactor();
  r->Finish(st);
  return r;
}

}  // namespace

grpc::Status CheckId(absl::string_view id, absl::string_view field) {
  // UTF-8 itself is checked by protobuf, which refuses a TrackRequest whose
  // strings are not; what is left are the control characters.
  const bool control = std::any_of(id.begin(), id.end(), [](char c) {
    return static_cast<unsigned char>(c) < 0x20 || c == 0x7f;
  });
  if (id.empty() || id.size() > 128 || control)
    return Invalid(absl::StrCat(field,
                                ": must be 1-128 bytes of UTF-8 without control "
                                "characters, got '",
                                Echo(id), "'"));
  return grpc::Status::OK;
}

bool ServiceOptions::IsValid(std::string* error) const {
  auto bad = [error](const std::string& m) {
    *error = m;
    return false;
  };
  if (max_sessions < 1) return bad(absl::StrCat("max_sessions: must be >= 1, got ", max_sessions));
  if (max_sessions_per_user < 1)
    return bad(absl::StrCat("max_sessions_per_user: must be >= 1, got ", max_sessions_per_user));
  if (max_batch_samples < 1)
    return bad(absl::StrCat("max_batch_samples: must be >= 1, got ", max_batch_samples));
  if (worker_threads < 1 || worker_threads > 256)
    return bad(absl::StrCat("workers: must be in [1, 256], got ", worker_threads));
  const std::pair<const char*, double> intervals[] = {
      {"snapshot_interval_s", snapshot_interval_s},
      {"idle_timeout_s", idle_timeout_s},
      {"stream_idle_timeout_s", stream_idle_timeout_s},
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

PositioningService::PositioningService(ServiceOptions options,
                                       std::map<std::string, std::unique_ptr<ServedMap>> maps,
                                       const CarryingModeClassifier* modes)
    : options_(std::move(options)),
      maps_(std::move(maps)),
      modes_(modes),
      sessions_(options_.max_sessions, options_.max_sessions_per_user),
      store_(options_.state_dir.empty() ? nullptr
                                        : std::make_unique<FileSessionStore>(options_.state_dir)),
      pool_(options_.worker_threads) {
  maintenance_ = std::thread([this] { MaintenanceLoop(); });
}

PositioningService::~PositioningService() {
  {
    std::lock_guard<std::mutex> lock(stop_mu_);
    stopping_ = true;
  }
  stop_cv_.notify_all();
  if (maintenance_.joinable()) maintenance_.join();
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
    if (store_ && options_.snapshot_interval_s > 0 &&
        std::chrono::duration<double>(now - last_snapshot).count() >=
            options_.snapshot_interval_s) {
      last_snapshot = now;
      if (absl::Status st = SaveAll(); !st.ok())
        Log(LogLevel::kError, "snapshot_failed", {{"error", std::string(st.message())}});
    }
    if (options_.idle_timeout_s > 0) ExpireIdle();
    if (options_.stream_idle_timeout_s > 0)
      if (const int n = streams_.CancelSilent(options_.stream_idle_timeout_s); n > 0)
        Log(LogLevel::kInfo, "silent_streams_cut", {{"streams", absl::StrCat(n)}});
    const double since = std::chrono::duration<double>(now - last_stats).count();
    if (options_.stats_interval_s > 0 && since >= options_.stats_interval_s) {
      last_stats = now;
      size_t streaming = 0;
      const std::vector<std::shared_ptr<Session>> all = sessions_.All();
      for (const auto& s : all) streaming += s->stream.load() != 0;
      stats_.LogAndReset(since, all.size(), streaming, pool_.pending());
    }
    lock.lock();
  }
}

void PositioningService::EndLocked(Session& s) {
  s.ended = true;
  sessions_.SetLearnt(s.user, s.pipeline->user_state());
}

void PositioningService::Forget(const Session& s) {
  // The file goes first: until the registry lets go of the id no new
  // session of the same id can be opened (and saved under the same name).
  RemoveStored(s);
  sessions_.Erase(s);
}

void PositioningService::RemoveStored(const Session& s) {
  if (!store_) return;
  if (absl::Status st = store_->Remove(s.user, s.id); !st.ok())
    Log(LogLevel::kError, "snapshot_not_removed", {{"error", std::string(st.message())}});
}

void PositioningService::ExpireIdle() {
  const auto now = std::chrono::steady_clock::now();
  for (const std::shared_ptr<Session>& s : sessions_.All()) {
    // A session busy with a batch is not idle: never wait for it here.
    std::unique_lock<std::mutex> lock(s->mu, std::try_to_lock);
    if (!lock.owns_lock() || s->ended || s->stream.load() != 0 ||
        std::chrono::duration<double>(now - s->last_activity).count() <= options_.idle_timeout_s)
      continue;
    EndLocked(*s);
    lock.unlock();
    Forget(*s);
    Log(LogLevel::kInfo, "session_expired", {{"user", s->user}, {"session", s->id}});
  }
}

absl::Status PositioningService::SaveAll() {
  if (!store_) return absl::OkStatus();
  // The maintenance thread and shutdown may both save.
  std::lock_guard<std::mutex> save_lock(save_mu_);
  // Only what changed since its last snapshot. Each session is locked
  // while its state is serialized, not while the store writes it.
  std::vector<std::shared_ptr<Session>> changed;
  std::vector<SessionRecord> records;
  for (const std::shared_ptr<Session>& s : sessions_.All()) {
    std::lock_guard<std::mutex> lock(s->mu);
    if (s->ended || (s->saved && s->durable_seq == s->last_acked_seq)) continue;
    SessionRecord r;
    r.id = s->id;
    r.user = s->user;
    r.map_id = s->map_id;
    r.last_acked_seq = s->last_acked_seq;
    r.samples = s->samples;
    r.pipeline = s->pipeline->Snapshot();
    r.recent.assign(s->recent.begin(), s->recent.end());
    records.push_back(std::move(r));
    changed.push_back(s);
  }
  const std::vector<absl::Status> saved = store_->Save(records);
  absl::Status first;
  for (size_t i = 0; i < changed.size(); ++i) {
    if (!saved[i].ok()) {
      if (first.ok()) first = saved[i];
      continue;
    }
    std::unique_lock<std::mutex> lock(changed[i]->mu);
    if (changed[i]->ended) {
      // Ended while its file was being written: that removal may have come
      // first, so the file must go again.
      lock.unlock();
      RemoveStored(*changed[i]);
      continue;
    }
    changed[i]->durable_seq = records[i].last_acked_seq;
    changed[i]->saved = true;
  }
  if (absl::Status st = store_->SaveUsers(sessions_.AllLearnt()); !st.ok() && first.ok())
    first = st;
  return first;
}

std::vector<const filter::MapContext*> PositioningService::LevelsOf(
    const filter::MapContext& map) const {
  std::vector<const filter::MapContext*> out;
  if (map.venue.empty()) return out;
  for (const auto& [id, served] : maps_) {
    if (served->context.venue == map.venue) out.push_back(&served->context);
  }
  return out;
}

absl::StatusOr<int> PositioningService::LoadAll() {
  if (!store_) return 0;
  if (absl::StatusOr<std::map<std::string, UserState>> users = store_->LoadUsers(); users.ok()) {
    sessions_.SetAllLearnt(*std::move(users));
  } else if (!absl::IsNotFound(users.status())) {
    Log(LogLevel::kError, "user_state_not_restored",
        {{"error", std::string(users.status().message())}});
  }
  std::vector<std::pair<std::string, std::string>> errors;
  std::vector<SessionRecord> records = store_->LoadAll(&errors);
  for (const auto& [where, why] : errors)
    Log(LogLevel::kError, "session_not_restored", {{"file", where}, {"error", why}});
  int restored = 0;
  for (SessionRecord& r : records) {
    auto s = std::make_shared<Session>();
    s->id = r.id;
    s->user = r.user;
    s->map_id = r.map_id;
    s->last_acked_seq = s->durable_seq = r.last_acked_seq;  // it was read from the store
    s->saved = true;
    s->samples = r.samples;
    s->recent.assign(r.recent.begin(), r.recent.end());
    absl::Status st;
    auto m = maps_.find(s->map_id);
    if (m == maps_.end()) {
      st = absl::NotFoundError(absl::StrCat("map '", Echo(s->map_id), "' is not served"));
    } else if (absl::StatusOr<std::unique_ptr<Pipeline>> p =
                   Pipeline::Restore(r.pipeline, &m->second->context, modes_, options_.pipeline);
               p.ok()) {
      s->pipeline = *std::move(p);
      s->pipeline->SetLevels(LevelsOf(m->second->context));
      st = sessions_.Insert(s);
    } else {
      st = p.status();
    }
    if (!st.ok()) {
      Log(LogLevel::kError, "session_not_restored",
          {{"user", s->user}, {"session", s->id}, {"error", std::string(st.message())}});
      continue;
    }
    ++restored;
  }
  return restored;
}

grpc::Status PositioningService::Attach(const std::string& user, uint64_t stream,
                                        const v1::OpenSession& open, std::shared_ptr<Session>* out,
                                        bool* resumed) {
  if (grpc::Status st = CheckId(open.session_id(), "open.session_id"); !st.ok()) return st;
  if (!open.map_id().empty())
    if (grpc::Status st = CheckId(open.map_id(), "open.map_id"); !st.ok()) return st;
  for (int attempt = 0; attempt < 2; ++attempt) {
    if (std::shared_ptr<Session> s = sessions_.Find(user, open.session_id())) {
      std::unique_lock<std::mutex> lock(s->mu);
      if (s->ended) continue;  // ended meanwhile: open a new one
      // The map it was opened on, or the venue level it is on now.
      if (!open.map_id().empty() && open.map_id() != s->map_id &&
          open.map_id() != s->pipeline->map_id())
        return Invalid(
            absl::StrCat("session '", Echo(s->id), "' is on map '", Echo(s->map_id), "'"));
      // The phone's newest stream wins: a connection that died without a
      // FIN (a network switch, a frozen app) must not lock the session.
      // The older stream is cut off and refuses what it still receives.
      const uint64_t old = s->stream.exchange(stream);
      lock.unlock();
      if (old != 0) {
        streams_.Cancel(old);
        Log(LogLevel::kInfo, "session_taken_over", {{"user", user}, {"session", s->id}});
      }
      *out = s;
      *resumed = true;
      return grpc::Status::OK;
    }
    auto m = maps_.find(open.map_id());
    if (m == maps_.end())
      return grpc::Status(grpc::StatusCode::NOT_FOUND,
                          absl::StrCat("unknown map '", Echo(open.map_id()), "'"));
    auto s = std::make_shared<Session>();
    s->id = open.session_id();
    s->user = user;
    s->map_id = open.map_id();
    // What earlier sessions of this user learnt (step length, p_record, the
    // calibration), unless the phone sends a calibration now.
    UserState user_state = sessions_.LearntBy(user);
    if (open.has_mag_calibration()) {
      absl::StatusOr<calib::MagCalibration> cal = api::FromProto(open.mag_calibration());
      if (!cal.ok()) return Invalid(absl::StrCat("open: ", cal.status().message()));
      user_state.mag_calibration = *cal;
    }
    s->pipeline =
        std::make_unique<Pipeline>(&m->second->context, modes_, options_.pipeline, user_state);
    s->pipeline->SetLevels(LevelsOf(m->second->context));
    if (open.has_initial_pose())
      if (absl::Status st = s->pipeline->SetPose(api::FromProto(open.initial_pose())); !st.ok())
        return Invalid(absl::StrCat("open: initial_pose: ", st.message()));
    s->stream = stream;
    const absl::Status st = sessions_.Insert(s);
    if (absl::IsAlreadyExists(st)) continue;  // opened by a racing stream: resume it
    if (!st.ok()) return FromAbsl(st);
    *out = s;
    *resumed = false;
    return grpc::Status::OK;
  }
  return grpc::Status(grpc::StatusCode::ABORTED,
                      absl::StrCat("session '", Echo(open.session_id()),
                                   "' is being opened and ended at once; try again"));
}

void PositioningService::Detach(const std::shared_ptr<Session>& s, uint64_t stream, bool end) {
  std::unique_lock<std::mutex> lock(s->mu);
  uint64_t mine = stream;
  if (!s->stream.compare_exchange_strong(mine, 0)) return;  // taken over: not ours to touch
  s->last_activity = std::chrono::steady_clock::now();
  const uint64_t acked = s->last_acked_seq;
  if (end) EndLocked(*s);
  lock.unlock();
  if (end) Forget(*s);
  Log(LogLevel::kInfo, end ? "session_closed" : "session_detached",
      {{"user", s->user}, {"session", s->id}, {"acked_seq", absl::StrCat(acked)}});
}

grpc::Status PositioningService::CallersSession(const grpc::CallbackServerContext* context,
                                                const std::string& id,
                                                std::shared_ptr<Session>* session) {
  std::string user;
  if (grpc::Status st = Authenticate(options_.tokens, *context, &user); !st.ok()) return st;
  if (grpc::Status st = CheckId(id, "session_id"); !st.ok()) return st;
  // Another user's session of the same id is simply not this caller's:
  // NOT_FOUND either way, so that ids do not leak between users.
  *session = sessions_.Find(user, id);
  if (!*session)
    return grpc::Status(grpc::StatusCode::NOT_FOUND, absl::StrCat("no session '", Echo(id), "'"));
  return grpc::Status::OK;
}

void PositioningService::Describe(const Session& s, v1::SessionInfo* info) const {
  info->set_session_id(s.id);
  info->set_map_id(s.pipeline->map_id());  // the level it is on now
  info->set_streaming(s.stream.load() != 0);
  info->set_last_acked_seq(s.last_acked_seq);
  const PipelineStats& stats = s.pipeline->stats();
  info->set_steps(static_cast<uint64_t>(stats.steps));
  if (std::optional<PositionEstimate> last = s.pipeline->last_estimate())
    api::ToProto(*last, info->mutable_last());
  api::ToProto(stats.online_mag, info->mutable_magnetometer());
  info->set_beacon_fixes(static_cast<uint64_t>(stats.beacon_fixes));
  info->set_scan_fixes(static_cast<uint64_t>(stats.scan_fixes));
  info->set_scans_unusable(static_cast<uint64_t>(stats.scans_unusable));
}

grpc::ServerBidiReactor<v1::TrackRequest, v1::TrackResponse>* PositioningService::Track(
    grpc::CallbackServerContext* context) {
  std::string user;
  if (grpc::Status st = Authenticate(options_.tokens, *context, &user); !st.ok()) {
    Log(LogLevel::kWarning, "stream_refused",
        {{"peer", context->peer()},
         {"code", absl::StrCat(st.error_code())},
         {"error", st.error_message()}});
    return new TrackReactor(this, st);
  }
  return new TrackReactor(this, context, user);
}

grpc::ServerUnaryReactor* PositioningService::ListSessions(grpc::CallbackServerContext* context,
                                                           const v1::ListSessionsRequest*,
                                                           v1::ListSessionsResponse* response) {
  std::string user;
  if (grpc::Status st = Authenticate(options_.tokens, *context, &user); !st.ok())
    return Reply(context, st);
  for (const std::shared_ptr<Session>& s : sessions_.OfUser(user)) {
    std::lock_guard<std::mutex> lock(s->mu);
    if (!s->ended) Describe(*s, response->add_sessions());
  }
  return Reply(context, grpc::Status::OK);
}

grpc::ServerUnaryReactor* PositioningService::GetSession(grpc::CallbackServerContext* context,
                                                         const v1::GetSessionRequest* request,
                                                         v1::SessionInfo* response) {
  std::shared_ptr<Session> s;
  grpc::Status st = CallersSession(context, request->session_id(), &s);
  if (st.ok()) {
    std::lock_guard<std::mutex> lock(s->mu);
    Describe(*s, response);
  }
  return Reply(context, st);
}

grpc::ServerUnaryReactor* PositioningService::EndSession(grpc::CallbackServerContext* context,
                                                         const v1::EndSessionRequest* request,
                                                         v1::SessionInfo* response) {
  std::shared_ptr<Session> s;
  grpc::Status st = CallersSession(context, request->session_id(), &s);
  if (!st.ok()) return Reply(context, st);
  std::unique_lock<std::mutex> lock(s->mu);
  if (s->ended)
    return Reply(context, grpc::Status(grpc::StatusCode::NOT_FOUND,
                                       absl::StrCat("no session '", Echo(s->id), "'")));
  // The owner may end a session a stream still holds (a phone that died
  // mid-walk): the stream is cut off.
  Describe(*s, response);
  const uint64_t stream = s->stream.exchange(0);
  EndLocked(*s);
  lock.unlock();
  if (stream != 0) streams_.Cancel(stream);
  Forget(*s);
  Log(LogLevel::kInfo, "session_ended", {{"user", s->user}, {"session", s->id}});
  return Reply(context, grpc::Status::OK);
}

grpc::ServerUnaryReactor* PositioningService::ListMaps(grpc::CallbackServerContext* context,
                                                       const v1::ListMapsRequest*,
                                                       v1::ListMapsResponse* response) {
  std::string user;
  if (grpc::Status st = Authenticate(options_.tokens, *context, &user); !st.ok())
    return Reply(context, st);
  for (const auto& [id, m] : maps_) api::ToProto(id, m->floor_map, response->add_maps());
  return Reply(context, grpc::Status::OK);
}

grpc::ServerUnaryReactor* PositioningService::GetMap(grpc::CallbackServerContext* context,
                                                     const v1::GetMapRequest* request,
                                                     v1::MapDescriptor* response) {
  std::string user;
  if (grpc::Status st = Authenticate(options_.tokens, *context, &user); !st.ok())
    return Reply(context, st);
  auto it = maps_.find(request->map_id());
  if (it == maps_.end())
    return Reply(context,
                 grpc::Status(grpc::StatusCode::NOT_FOUND,
                              absl::StrCat("unknown map '", Echo(request->map_id()), "'")));
  return Reply(context, FromAbsl(api::ToProto(it->first, it->second->floor_map,
                                              request->include_image(), response)));
}

grpc::ServerUnaryReactor* PositioningService::CalibrateMagnetometer(
    grpc::CallbackServerContext* context, const v1::CalibrateMagnetometerRequest* request,
    v1::CalibrateMagnetometerResponse* response) {
  std::string user;
  if (grpc::Status st = Authenticate(options_.tokens, *context, &user); !st.ok())
    return Reply(context, st);
  if (request->raw_mag_ut_size() > 200000)
    return Reply(context, Invalid("at most 200000 readings"));
  std::vector<Eigen::Vector3d> raw;
  raw.reserve(request->raw_mag_ut_size());
  for (const v1::Vector3& v : request->raw_mag_ut()) raw.emplace_back(v.x(), v.y(), v.z());
  calib::MagCalibrationOptions o;
  o.reference_field_ut = request->reference_field_ut();
  if (std::string err; !o.IsValid(&err)) return Reply(context, Invalid(err));
  // A few milliseconds of fitting: fine on the RPC thread.
  absl::StatusOr<calib::MagCalibrationReport> rep = calib::CalibrateMagnetometer(raw, o);
  if (!rep.ok()) return Reply(context, FromAbsl(rep.status()));
  api::ToProto(*rep, response);
  return Reply(context, grpc::Status::OK);
}

}  // namespace headway::server
