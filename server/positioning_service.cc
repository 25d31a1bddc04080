#include "server/positioning_service.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <utility>

#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/io/json.h"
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

// The store's own trouble (unreachable or failing), as opposed to one
// session's (a lost or busy lease, a missing or damaged record).
bool StoreDown(const absl::Status& st) { return absl::IsUnavailable(st) || absl::IsInternal(st); }

// What the store keeps of a session (s.mu held).
SessionRecord RecordOf(const Session& s) {
  SessionRecord r;
  r.id = s.id;
  r.user = s.user;
  r.map_id = s.map_id;
  r.last_acked_seq = s.last_acked_seq;
  r.samples = s.samples;
  r.pipeline = s.pipeline->Snapshot();
  r.recent.assign(s.recent.begin(), s.recent.end());
  r.lease = s.lease;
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
  if (redis && !state_dir.empty())
    return bad("store: --store and --state_dir are exclusive (one store per replica)");
  if (redis && !redis->IsValid(&why)) return bad(why);
  return true;
}

PositioningService::PositioningService(ServiceOptions options,
                                       std::map<std::string, std::unique_ptr<ServedMap>> maps,
                                       const CarryingModeClassifier* modes)
    : options_(std::move(options)),
      maps_(std::move(maps)),
      modes_(modes),
      sessions_(options_.max_sessions, options_.max_sessions_per_user),
      store_(options_.redis ? std::unique_ptr<SessionStore>(
                                  std::make_unique<RedisSessionStore>(*options_.redis))
             : options_.state_dir.empty() ? nullptr
                                          : std::make_unique<FileSessionStore>(options_.state_dir)),
      pool_(options_.worker_threads) {
  maintenance_ = std::thread([this] { MaintenanceLoop(); });
  if (store_ && store_->shared()) {
    store_pool_ = std::make_unique<WorkerPool>(4);
    leases_ = std::thread([this] { LeaseLoop(); });
  }
}

void PositioningService::LeaseLoop() {
  // Three renewals per TTL, one missed (a slow store) loses nothing; on a
  // thread of their own, so that a long snapshot round cannot delay them.
  const auto period = std::chrono::duration<double>(options_.redis->lease_ttl_s / 3);
  std::unique_lock<std::mutex> lock(stop_mu_);
  while (!stop_cv_.wait_for(lock, period, [this] { return stopping_ || leases_stopping_; })) {
    lock.unlock();
    RenewLeases();
    lock.lock();
  }
}

PositioningService::~PositioningService() {
  {
    std::lock_guard<std::mutex> lock(stop_mu_);
    stopping_ = true;
  }
  stop_cv_.notify_all();
  if (maintenance_.joinable()) maintenance_.join();
  if (leases_.joinable()) leases_.join();
}

bool PositioningService::Healthy() const {
  // Unhealthy only when a queued heartbeat has waited too long: a slow
  // snapshot in the maintenance thread (which queues it) is not a wedge.
  const int64_t queued = heartbeat_queued_ns_.load();
  const int64_t now = std::chrono::steady_clock::now().time_since_epoch().count();
  return queued == 0 || static_cast<double>(now - queued) * 1e-9 < options_.wedge_timeout_s;
}

absl::StatusOr<PositioningService::WebCaller> PositioningService::WebAuthenticate(
    const std::string& authorization) const {
  WebCaller c;
  std::string token;
  absl::StatusOr<std::string> user = UserForBearer(options_.tokens, authorization, &token);
  if (!user.ok()) return user.status();
  c.user = *user;
  // No tokens (testing only): everyone sees everything.
  c.all_sessions = options_.tokens.empty() || options_.operator_tokens.count(token) > 0;
  return c;
}

// One session as the live map shows it, with the steps of the batches
// after `after_seq` (all that are kept when 0) as its tail. `s.mu` held.
static void AppendSessionJson(const Session& s, uint64_t after_seq, std::string* out) {
  absl::StrAppend(out, "{\"user\":", io::JsonQuote(s.user), ",\"id\":", io::JsonQuote(s.id),
                  ",\"map\":", io::JsonQuote(s.pipeline->map_id()),
                  ",\"streaming\":", s.stream.load() != 0 ? "true" : "false",
                  ",\"acked_seq\":", s.last_acked_seq, ",\"acked_unix_ms\":", s.last_ack_unix_ms);
  const PipelineStats& st = s.pipeline->stats();
  const calib::OnlineMagQuality& mag = st.online_mag;
  absl::StrAppend(out, ",\"steps\":", st.steps, ",\"recoveries\":", st.filter.recoveries,
                  ",\"fixes\":", st.beacon_fixes + st.scan_fixes,
                  ",\"mag\":{\"trusted\":", mag.trusted ? "true" : "false",
                  ",\"stale\":", mag.stale ? "true" : "false",
                  ",\"residual_ut\":", absl::StrFormat("%.2f", mag.residual_ut),
                  ",\"coverage\":", absl::StrFormat("%.3f", mag.coverage), "}");
  if (st.last_fix.t_ns != 0)
    absl::StrAppend(out,
                    ",\"last_fix\":{\"t_s\":", absl::StrFormat("%.3f", st.last_fix.t_ns * 1e-9),
                    ",\"x_m\":", absl::StrFormat("%.2f", st.last_fix.x_m),
                    ",\"y_m\":", absl::StrFormat("%.2f", st.last_fix.y_m),
                    ",\"accuracy_m\":", absl::StrFormat("%.2f", st.last_fix.accuracy_m), "}");
  if (std::optional<PositionEstimate> e = s.pipeline->last_estimate()) {
    absl::StrAppend(out, ",\"t_s\":", absl::StrFormat("%.3f", e->t_ns * 1e-9),
                    ",\"floor\":", e->floor, ",\"x_m\":", absl::StrFormat("%.3f", e->x_m),
                    ",\"y_m\":", absl::StrFormat("%.3f", e->y_m),
                    ",\"heading_rad\":", absl::StrFormat("%.4f", e->heading_rad),
                    ",\"radius67_m\":", absl::StrFormat("%.3f", e->radius67_m),
                    ",\"mode\":", io::JsonQuote(CarryingModeName(e->mode)));
  }
  // The tail: the steps of the last batches, as kept for a resend.
  absl::StrAppend(out, ",\"recent\":[");
  bool first_step = true;
  for (const auto& [seq, updates] : s.recent) {
    if (seq <= after_seq) continue;
    for (const PositionEstimate& e : updates) {
      absl::StrAppend(out, first_step ? "" : ",", absl::StrFormat("[%.2f,%.2f]", e.x_m, e.y_m));
      first_step = false;
    }
  }
  absl::StrAppend(out, "]}");
}

// One entry of an event's "gone" list: [user, id].
static void AppendGone(const std::string& user, const std::string& id, std::string* gone) {
  absl::StrAppend(gone, gone->empty() ? "" : ",", "[", io::JsonQuote(user), ",", io::JsonQuote(id),
                  "]");
}

std::string PositioningService::SessionsJson(const WebCaller& caller,
                                             const std::string& replica) const {
  std::string out = absl::StrCat("{\"replica\":", io::JsonQuote(replica), ",\"sessions\":[");
  bool first = true;
  for (const std::shared_ptr<Session>& s :
       caller.all_sessions ? sessions_.All() : sessions_.OfUser(caller.user)) {
    std::lock_guard<std::mutex> lock(s->mu);
    if (s->ended || s->moved.load()) continue;
    if (!first) out += ',';
    first = false;
    AppendSessionJson(*s, 0, &out);
  }
  absl::StrAppend(&out, "]}");
  return out;
}

std::string PositioningService::SessionsEventJson(const WebCaller& caller,
                                                  const std::string& replica, WebView* view) const {
  std::string changed, gone;
  decltype(view->shown) now;  // what this event leaves shown
  for (const std::shared_ptr<Session>& s :
       caller.all_sessions ? sessions_.All() : sessions_.OfUser(caller.user)) {
    std::lock_guard<std::mutex> lock(s->mu);
    if (s->ended || s->moved.load()) continue;
    const WebView::Shown shown{s->serial, s->last_acked_seq, s->stream.load() != 0};
    auto it = view->shown.find({s->user, s->id});
    bool known = it != view->shown.end();
    now[{s->user, s->id}] = shown;
    if (known && it->second.serial != shown.serial) {
      // Ended and opened again under the same id: the old one is gone, and
      // this one comes whole.
      AppendGone(s->user, s->id, &gone);
      known = false;
    }
    if (known && it->second.acked_seq == shown.acked_seq && it->second.streaming == shown.streaming)
      continue;
    if (!changed.empty()) changed += ',';
    AppendSessionJson(*s, known ? it->second.acked_seq : 0, &changed);
  }
  for (const auto& [key, shown] : view->shown)
    if (!now.count(key)) AppendGone(key.first, key.second, &gone);
  const bool full = !view->started;
  view->shown = std::move(now);
  view->started = true;
  if (!full && changed.empty() && gone.empty()) return "";
  return absl::StrCat("{\"replica\":", io::JsonQuote(replica),
                      ",\"full\":", full ? "true" : "false", ",\"sessions\":[", changed,
                      "],\"gone\":[", gone, "]}");
}

absl::StatusOr<std::string> PositioningService::ParticlesJson(const WebCaller& caller,
                                                              const std::string& user,
                                                              const std::string& id,
                                                              WebView::Shown* shown) const {
  std::shared_ptr<Session> s =
      caller.all_sessions || caller.user == user ? sessions_.Find(user, id) : nullptr;
  std::vector<filter::Mpf::ParticleView> p;
  bool live = false;
  if (s) {
    std::lock_guard<std::mutex> lock(s->mu);
    live = !s->ended && !s->moved.load();
    if (live && shown) {
      if (shown->serial == s->serial && shown->acked_seq == s->last_acked_seq) return std::string();
      shown->serial = s->serial;
      shown->acked_seq = s->last_acked_seq;
    }
    if (live) p = s->pipeline->particles();
  }
  if (!live)
    return absl::NotFoundError(absl::StrCat("no session '", Echo(id), "' of '", Echo(user), "'"));
  float heaviest = 0;
  for (const auto& q : p) heaviest = std::max(heaviest, q.weight);
  std::string out = "{\"particles\":[";
  for (size_t i = 0; i < p.size(); ++i)
    absl::StrAppend(&out, i ? "," : "",
                    absl::StrFormat("[%.2f,%.2f,%.3f,%d]", p[i].x_m, p[i].y_m,
                                    heaviest > 0 ? p[i].weight / heaviest : 0.0f, p[i].label));
  absl::StrAppend(&out, "]}");
  return out;
}

std::string PositioningService::MapsJson() const {
  std::string out = "{\"maps\":[";
  bool first = true;
  for (const auto& [id, m] : maps_) {
    const map::FloorMap& f = m->floor_map;
    absl::StrAppend(&out, first ? "" : ",", "{\"id\":", io::JsonQuote(id), ",\"floor\":", f.floor,
                    ",\"venue\":", io::JsonQuote(f.venue), ",\"resolution_m\":", f.resolution_m,
                    ",\"origin_m\":[", f.origin_m.x(), ",", f.origin_m.y(), "]",
                    ",\"width_px\":", f.image.cols, ",\"height_px\":", f.image.rows, "}");
    first = false;
  }
  absl::StrAppend(&out, "]}");
  return out;
}

absl::StatusOr<std::string> PositioningService::MapPng(const std::string& id) const {
  auto it = maps_.find(id);
  if (it == maps_.end()) return absl::NotFoundError(absl::StrCat("unknown map '", Echo(id), "'"));
  v1::MapDescriptor d;
  if (absl::Status st = api::ToProto(it->first, it->second->floor_map, /*include_image=*/true, &d);
      !st.ok())
    return st;
  return d.image_png();
}

std::string PositioningService::MetricsText(const std::string& replica) const {
  std::string out;
  size_t sessions = 0, streaming = 0;
  for (const std::shared_ptr<Session>& s : sessions_.All()) {
    ++sessions;
    streaming += s->stream.load() != 0;
  }
  absl::StrAppend(&out, "# HELP headway_info This replica.\n# TYPE headway_info gauge\n",
                  "headway_info{replica=\"", absl::CEscape(replica), "\"} 1\n");
  AppendMetric("headway_sessions", "gauge", "Sessions this replica holds.",
               static_cast<double>(sessions), &out);
  AppendMetric("headway_streams", "gauge", "Sessions with a Track stream attached.",
               static_cast<double>(streaming), &out);
  AppendMetric("headway_worker_queue_depth", "gauge", "Tasks waiting for a worker.",
               static_cast<double>(pool_.pending()), &out);
  const std::pair<const char*, const std::atomic<uint64_t>*> counters[] = {
      {"headway_batches_total", &stats_.batches_total},
      {"headway_samples_total", &stats_.samples_total},
      {"headway_steps_total", &stats_.steps_total},
      {"headway_filter_recoveries_total", &stats_.recoveries_total},
      {"headway_sessions_resumed_from_store_total", &stats_.resumed_from_store_total},
      {"headway_sessions_handed_over_total", &stats_.handed_over_total},
      {"headway_leases_lost_total", &stats_.leases_lost_total},
      {"headway_held_inputs_dropped_total", &stats_.held_inputs_dropped_total}};
  const char* helps[] = {"IMU batches applied.",
                         "IMU samples applied.",
                         "Steps positioned (one update each).",
                         "Filters re-seeded after every particle died.",
                         "Sessions this replica took from the shared store.",
                         "Sessions handed over to another replica that asked.",
                         "Sessions dropped because another replica took their lease.",
                         "Beacon and pose messages that no longer applied when their batch came."};
  for (size_t i = 0; i < std::size(counters); ++i)
    AppendMetric(counters[i].first, "counter", helps[i],
                 static_cast<double>(counters[i].second->load()), &out);
  stats_.batch_ack.AppendTo("headway_batch_ack_seconds",
                            "From a batch's arrival to its ack (worker queue included).", &out);
  if (store_) {
    AppendMetric("headway_store_up", "gauge", "1 while the session store answers.",
                 store_ok_.load() ? 1 : 0, &out);
    if (const StoreCounters* c = store_->counters()) {
      AppendMetric("headway_store_requests_total", "counter",
                   "Round trips to the store (pipelined commands count once).",
                   static_cast<double>(c->calls.load()), &out);
      AppendMetric("headway_store_errors_total", "counter", "Round trips that failed.",
                   static_cast<double>(c->errors.load()), &out);
      AppendMetric("headway_store_leases_acquired_total", "counter",
                   "Session leases this replica took.",
                   static_cast<double>(c->leases_acquired.load()), &out);
      c->latency.AppendTo("headway_store_request_seconds", "Store round-trip latency.", &out);
    }
  }
  return out;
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
  sessions_.changes().Bump();
}

void PositioningService::Forget(const Session& s) {
  // The file goes first: until the registry lets go of the id no new
  // session of the same id can be opened (and saved under the same name).
  RemoveStored(s);
  sessions_.Erase(s);
}

void PositioningService::RemoveStored(const Session& s) {
  if (!store_) return;
  RemoveStoredCopy({s.user, s.id, s.lease});
}

void PositioningService::RemoveStoredCopy(const SessionStore::LeaseKey& k) {
  // A shared store's removal lets go of the lease too.
  const absl::Status st = store_->Remove(k.user, k.id, k.lease);
  NoteStore(st);
  if (st.ok()) return;
  Log(LogLevel::kError, "snapshot_not_removed",
      {{"user", k.user}, {"session", k.id}, {"error", std::string(st.message())}});
  if (StoreDown(st)) {
    std::lock_guard<std::mutex> lock(removals_mu_);
    removals_.push_back(k);
  }
}

bool PositioningService::RetryRemoval(const std::string& user, const std::string& id) {
  std::vector<SessionStore::LeaseKey> mine;
  {
    std::lock_guard<std::mutex> lock(removals_mu_);
    auto it = std::stable_partition(removals_.begin(), removals_.end(),
                                    [&](const auto& k) { return k.user != user || k.id != id; });
    mine.assign(it, removals_.end());
    removals_.erase(it, removals_.end());
  }
  for (const SessionStore::LeaseKey& k : mine) RemoveStoredCopy(k);  // requeued if it fails
  std::lock_guard<std::mutex> lock(removals_mu_);
  return std::none_of(removals_.begin(), removals_.end(),
                      [&](const auto& k) { return k.user == user && k.id == id; });
}

void PositioningService::NoteStore(const absl::Status& st) {
  const bool ok = !StoreDown(st);
  if (store_ok_.exchange(ok) != ok)
    Log(ok ? LogLevel::kInfo : LogLevel::kError, ok ? "store_recovered" : "store_unavailable",
        {{"error", std::string(st.message())}});
}

void PositioningService::RenewLeases() {
  std::vector<std::shared_ptr<Session>> held;
  std::vector<SessionStore::LeaseKey> keys;
  for (const std::shared_ptr<Session>& s : sessions_.All()) {
    if (s->lease.empty() || s->moved.load()) continue;
    held.push_back(s);
    keys.push_back({s->user, s->id, s->lease});
  }
  if (held.empty()) {
    NoteStore(store_->Ping());  // so that health sees the store come back
    return;
  }
  const std::vector<absl::Status> renewed = store_->Renew(keys);
  absl::Status round;  // one verdict on the store per round, not per lease
  for (size_t i = 0; i < held.size(); ++i) {
    if (StoreDown(renewed[i])) round = renewed[i];
    if (absl::IsAborted(renewed[i])) {
      LetGo(held[i], /*hand_over=*/true);
    } else if (absl::IsFailedPrecondition(renewed[i])) {
      LetGo(held[i], /*hand_over=*/false);
    } else if (absl::IsDataLoss(renewed[i])) {
      // The store came back empty: this session's record must be written
      // again, even if it has not changed since.
      std::lock_guard<std::mutex> lock(held[i]->mu);
      held[i]->saved = false;
    }
  }
  NoteStore(round);
}

void PositioningService::LetGo(const std::shared_ptr<Session>& s, bool hand_over) {
  std::unique_lock<std::mutex> lock(s->mu);
  if (s->ended || s->moved.exchange(true)) return;
  // Fenced: the stream's next message is refused ("moved to another
  // replica"), and no batch is applied after the snapshot below. A stream
  // whose lease was lost is also cut at once: the phone must reconnect to
  // the new holder, whenever it next sends.
  const uint64_t stream = s->stream.exchange(0);
  SessionRecord r;
  if (hand_over) r = RecordOf(*s);
  const uint64_t acked = s->last_acked_seq, durable = s->durable_seq;
  lock.unlock();
  absl::Status st;
  if (hand_over) {
    // After any snapshot round in flight, which holds older state of this
    // session. Should the write fail, the new holder starts from the last
    // snapshot (durable_seq) and the phone resends what came after it.
    std::lock_guard<std::mutex> save_lock(save_mu_);
    st = store_->Save({r})[0];
    NoteStore(st);
    if (absl::Status rel = store_->Release(s->user, s->id, s->lease); st.ok()) st = rel;
  }
  sessions_.Erase(*s);
  if (!hand_over && stream != 0) streams_.Cancel(stream);
  ++(hand_over ? stats_.handed_over_total : stats_.leases_lost_total);
  Log(hand_over ? LogLevel::kInfo : LogLevel::kWarning,
      hand_over ? "session_handed_over" : "lease_lost",
      {{"user", s->user},
       {"session", s->id},
       {"acked_seq", absl::StrCat(acked)},
       {"durable_seq", absl::StrCat(hand_over && st.ok() ? acked : durable)},
       {"error", std::string(st.message())}});
}

void PositioningService::ReleaseLeases() {
  if (!store_ || !store_->shared()) return;
  // No renewal may run after (or race with) the release below.
  {
    std::lock_guard<std::mutex> lock(stop_mu_);
    leases_stopping_ = true;
  }
  stop_cv_.notify_all();
  if (leases_.joinable()) leases_.join();
  for (const std::shared_ptr<Session>& s : sessions_.All()) {
    if (s->lease.empty() || s->moved.exchange(true)) continue;
    s->stream.store(0);
    NoteStore(store_->Release(s->user, s->id, s->lease));
  }
}

void PositioningService::ExpireIdle() {
  const auto now = std::chrono::steady_clock::now();
  for (const std::shared_ptr<Session>& s : sessions_.All()) {
    // A session busy with a batch is not idle: never wait for it here.
    std::unique_lock<std::mutex> lock(s->mu, std::try_to_lock);
    if (!lock.owns_lock() || s->ended || s->moved.load() || s->stream.load() != 0 ||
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
  std::vector<SessionStore::LeaseKey> removals;
  {
    std::lock_guard<std::mutex> lock(removals_mu_);
    removals.swap(removals_);
  }
  for (const SessionStore::LeaseKey& k : removals) RemoveStoredCopy(k);
  // Only what changed since its last snapshot. Each session is locked
  // while its state is serialized, not while the store writes it.
  std::vector<std::shared_ptr<Session>> changed;
  std::vector<SessionRecord> records;
  for (const std::shared_ptr<Session>& s : sessions_.All()) {
    std::lock_guard<std::mutex> lock(s->mu);
    if (s->ended || s->moved.load() || (s->saved && s->durable_seq == s->last_acked_seq)) continue;
    records.push_back(RecordOf(*s));
    changed.push_back(s);
  }
  const std::vector<absl::Status> saved = store_->Save(records);
  absl::Status first;
  absl::Status round;
  for (size_t i = 0; i < changed.size(); ++i) {
    if (StoreDown(saved[i])) round = saved[i];
    if (!saved[i].ok()) {
      if (first.ok()) first = saved[i];
      // Another replica holds it now: this copy must stop.
      if (absl::IsFailedPrecondition(saved[i]) && store_->shared())
        LetGo(changed[i], /*hand_over=*/false);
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
  if (!changed.empty()) NoteStore(round);
  const std::map<std::string, UserState> users = sessions_.TakeChangedLearnt();
  if (absl::Status st = store_->SaveUsers(users); !st.ok()) {
    NoteStore(st);
    sessions_.MarkLearntChanged(users);  // tried again next round
    if (first.ok()) first = st;
  }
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
    absl::StatusOr<std::shared_ptr<Session>> s = Restore(r);
    const absl::Status st = s.ok() ? sessions_.Insert(*s) : s.status();
    if (!st.ok()) {
      Log(LogLevel::kError, "session_not_restored",
          {{"user", r.user}, {"session", r.id}, {"error", std::string(st.message())}});
      continue;
    }
    ++restored;
  }
  return restored;
}

absl::StatusOr<std::shared_ptr<Session>> PositioningService::Restore(SessionRecord& r) {
  auto s = std::make_shared<Session>();
  s->id = r.id;
  s->user = r.user;
  s->map_id = r.map_id;
  s->last_acked_seq = s->durable_seq = r.last_acked_seq;  // it was read from the store
  s->saved = true;
  s->samples = r.samples;
  s->recent.assign(r.recent.begin(), r.recent.end());
  auto m = maps_.find(s->map_id);
  if (m == maps_.end())
    return absl::NotFoundError(absl::StrCat("map '", Echo(s->map_id), "' is not served"));
  absl::StatusOr<std::unique_ptr<Pipeline>> p =
      Pipeline::Restore(r.pipeline, &m->second->context, modes_, options_.pipeline);
  if (!p.ok()) return p.status();
  s->pipeline = *std::move(p);
  s->pipeline->SetLevels(LevelsOf(m->second->context));
  return s;
}

grpc::Status PositioningService::NewSession(const std::string& user, const v1::OpenSession& open,
                                            UserState user_state, std::shared_ptr<Session>* out) {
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
  *out = std::move(s);
  return grpc::Status::OK;
}

grpc::Status PositioningService::OpenShared(const std::string& user, uint64_t stream,
                                            const v1::OpenSession& open,
                                            std::shared_ptr<Session>* out, bool* resumed) {
  const std::string& id = open.session_id();
  const auto key = std::make_pair(user, id);
  {
    std::lock_guard<std::mutex> lock(opening_mu_);
    if (!opening_.insert(key).second)
      return grpc::Status(grpc::StatusCode::UNAVAILABLE,
                          absl::StrCat("session '", Echo(id), "' is being opened; retry"));
  }
  struct Done {
    PositioningService* service;
    std::pair<std::string, std::string> key;
    ~Done() {
      std::lock_guard<std::mutex> lock(service->opening_mu_);
      service->opening_.erase(key);
    }
  } done{this, key};
  // Opened by another stream of this replica since the caller looked: a
  // second lease would fence the first.
  if (sessions_.Find(user, id)) return grpc::Status(grpc::StatusCode::ALREADY_EXISTS, "");
  // An ended session whose stored copy is still to be removed (the store
  // was down) must not be resumed.
  if (!RetryRemoval(user, id))
    return grpc::Status(grpc::StatusCode::UNAVAILABLE,
                        absl::StrCat("session '", Echo(id), "' is ending; retry"));
  absl::StatusOr<std::string> lease = store_->Acquire(user, id);
  NoteStore(lease.status());
  // Both are for a retry: the holder hands over, or the store comes back.
  if (!lease.ok())
    return grpc::Status(grpc::StatusCode::UNAVAILABLE, std::string(lease.status().message()));
  auto give_back = [&](grpc::Status st) {
    NoteStore(store_->Release(user, id, *lease));
    return st;
  };
  std::shared_ptr<Session> s;
  absl::StatusOr<SessionRecord> rec = store_->Load(user, id);
  NoteStore(rec.status());
  if (rec.ok()) {
    absl::StatusOr<std::shared_ptr<Session>> restored = Restore(*rec);
    if (!restored.ok())
      return give_back(
          grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                       absl::StrCat("stored session '", Echo(id),
                                    "' cannot be restored here: ", restored.status().message())));
    s = *std::move(restored);
    if (!open.map_id().empty() && open.map_id() != s->map_id &&
        open.map_id() != s->pipeline->map_id())
      return give_back(
          Invalid(absl::StrCat("session '", Echo(id), "' is on map '", Echo(s->map_id), "'")));
  } else if (absl::IsNotFound(rec.status())) {
    // The user's learnt state as the store has it (another replica may
    // have ended their last session), else what this one knows.
    absl::StatusOr<UserState> learnt = store_->LoadUser(user);
    NoteStore(learnt.status());
    if (grpc::Status st =
            NewSession(user, open, learnt.ok() ? *learnt : sessions_.LearntBy(user), &s);
        !st.ok())
      return give_back(st);
  } else if (absl::IsUnavailable(rec.status())) {
    return give_back(grpc::Status(grpc::StatusCode::UNAVAILABLE,
                                  absl::StrCat("session store: ", rec.status().message())));
  } else {
    // Not a retry's matter: the record is damaged. It expires with the
    // session TTL; another id works meanwhile.
    return give_back(grpc::Status(
        grpc::StatusCode::DATA_LOSS,
        absl::StrCat("stored session '", Echo(id), "' cannot be read: ", rec.status().message())));
  }
  s->lease = *lease;
  s->stream = stream;
  if (const absl::Status st = sessions_.Insert(s); !st.ok()) return give_back(FromAbsl(st));
  *out = s;
  *resumed = rec.ok();
  if (rec.ok()) ++stats_.resumed_from_store_total;
  return grpc::Status::OK;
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
      if (s->ended || s->moved.load()) continue;  // ended or moved meanwhile: open it anew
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
      sessions_.changes().Bump();  // streaming again
      if (old != 0) {
        streams_.Cancel(old);
        Log(LogLevel::kInfo, "session_taken_over", {{"user", user}, {"session", s->id}});
      }
      *out = s;
      *resumed = true;
      return grpc::Status::OK;
    }
    if (store_ && store_->shared()) {
      const grpc::Status st = OpenShared(user, stream, open, out, resumed);
      if (st.error_code() == grpc::StatusCode::ALREADY_EXISTS) continue;  // resume it
      return st;
    }
    std::shared_ptr<Session> s;
    if (grpc::Status st = NewSession(user, open, sessions_.LearntBy(user), &s); !st.ok()) return st;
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
  sessions_.changes().Bump();  // no longer streaming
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
  info->set_scans_throttled(static_cast<uint64_t>(stats.scans_throttled));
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
  if (s->ended || s->moved.load())  // moved: another replica's to end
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
