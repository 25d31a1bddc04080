// The headway.v1.Positioning service (gRPC callback API): the unary session
// and map RPCs and the session lifecycle. The Track stream's protocol is in
// track_reactor.h, sessions in session_registry.h, their persistence in
// session_store.h, tokens in auth.h, message conversion in api_convert.h.
// Transport only: the positioning itself is core's Pipeline, run on a
// worker pool.
#ifndef HEADWAY_SERVER_POSITIONING_SERVICE_H_
#define HEADWAY_SERVER_POSITIONING_SERVICE_H_

#include <atomic>
#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <thread>

#include "core/filter/filter.h"
#include "core/map/floor_map.h"
#include "core/pedestrian/carrying_mode_classifier.h"
#include "core/pipeline/pipeline.h"
#include "headway/v1/positioning.grpc.pb.h"
#include "server/auth.h"
#include "server/redis_store.h"
#include "server/service_stats.h"
#include "server/session_registry.h"
#include "server/session_store.h"
#include "server/stream_table.h"
#include "server/worker_pool.h"

namespace headway::server {

struct ServiceOptions {
  // Bearer token -> user. Empty: no authentication, every caller is the
  // user "anonymous" (only sensible with --insecure on loopback).
  TokenMap tokens;
  // Tokens whose callers see every session on the live map page.
  std::set<std::string> operator_tokens;
  int max_sessions = 10000;
  int max_sessions_per_user = 64;  // so that one user cannot take every slot
  int max_batch_samples = 20000;   // a batch longer than this is refused
  int worker_threads = 2;
  // Transport only (headwayd --pipeline=null): batches are checked and
  // acknowledged but not positioned; for measuring the transport's share.
  bool null_pipeline = false;
  PipelineOptions pipeline;  // per session (the seed is fixed: reproducible sessions)
  // Sessions are snapshotted here (one file per session) every
  // snapshot_interval_s (those that changed) and by SaveAll() at shutdown,
  // and restored at start. Empty: sessions do not outlive the process.
  std::string state_dir;
  // Or a store shared by several replicas (headwayd --store): sessions are
  // loaded when opened and held under a lease (redis_store.h).
  std::optional<RedisStoreOptions> redis;
  double snapshot_interval_s = 30;
  // Sessions without a stream for this long are ended (their learnt user
  // state kept); 0 = never.
  double idle_timeout_s = 3600;
  // Track streams that send nothing for this long are cut off (CANCELLED),
  // freeing their connection's slot; the session stays. Phones send a batch
  // every second or so. 0 = never.
  double stream_idle_timeout_s = 120;
  // A one-line key=value stats log every this many seconds; 0 = never.
  double stats_interval_s = 60;

  // Unhealthy (grpc.health.v1 NOT_SERVING) when the workers have not run a
  // heartbeat task for this long: a wedged pool, or one hopelessly behind.
  double wedge_timeout_s = 10;

  // False with the offending field named in `error` (headwayd's flag names).
  bool IsValid(std::string* error) const;
};

// A loaded map, shared by every session on it.
struct ServedMap {
  explicit ServedMap(map::FloorMap m) : floor_map(std::move(m)), context(floor_map) {}
  map::FloorMap floor_map;
  filter::MapContext context;
};

// Session and map ids: 1-128 bytes of UTF-8 without control characters;
// INVALID_ARGUMENT naming `field` otherwise.
grpc::Status CheckId(absl::string_view id, absl::string_view field);

class PositioningService final : public v1::Positioning::CallbackService {
 public:
  // `modes` may be null (no carrying-mode recognition); it must outlive the
  // service, as must nothing else: maps are owned.
  PositioningService(ServiceOptions options, std::map<std::string, std::unique_ptr<ServedMap>> maps,
                     const CarryingModeClassifier* modes);
  ~PositioningService() override;

  // Restores the sessions in the store; returns how many (records that
  // cannot be restored are reported and left in place).
  absl::StatusOr<int> LoadAll();
  // Snapshots every session that changed since its last snapshot, and what
  // users learnt. Positioning goes on meanwhile: a session is locked only
  // while its state is serialized, not while it is written.
  absl::Status SaveAll();
  // False when the workers are wedged (see ServiceOptions::wedge_timeout_s).
  bool Healthy() const;
  // Everything since start in the Prometheus text format (GET /metrics);
  // `replica` labels headway_info.
  std::string MetricsText(const std::string& replica) const;
  // The live map's callers: the user behind "Authorization: Bearer TOKEN"
  // (with the same tokens as the gRPC API), and whether an operator token
  // (every session) or a user's (their own). UNAUTHENTICATED otherwise.
  struct WebCaller {
    std::string user;
    bool all_sessions = false;
  };
  absl::StatusOr<WebCaller> WebAuthenticate(const std::string& authorization) const;
  // {"replica":..., "sessions":[{user, id, map, streaming, acked_seq,
  // acked_unix_ms, steps, recoveries, fixes, mag:{trusted, stale,
  // residual_ut, coverage}, last_fix:{t_s, x_m, y_m, accuracy_m} (once
  // there is one), t_s, floor, x_m, y_m, heading_rad, radius67_m, mode
  // (once positioned), recent:[[x,y],...]}, ...]}
  std::string SessionsJson(const WebCaller& caller, const std::string& replica) const;
  // What one event stream has shown: each session at its last acked batch.
  struct WebView {
    struct Shown {
      uint64_t serial = 0;  // Session::serial (0: none)
      uint64_t acked_seq = 0;
      bool streaming = false;
    };
    std::map<std::pair<std::string, std::string>, Shown> shown;  // (user, id)
    bool started = false;
  };
  // The next event of a stream that has shown `view` (which it updates):
  // {"replica", "full" (true the first time: every session), "sessions":
  // those that changed since, each with only its new steps in "recent",
  // "gone":[[user, id], ...]}; "" when nothing changed.
  std::string SessionsEventJson(const WebCaller& caller, const std::string& replica,
                                WebView* view) const;
  // Bumped at every change a live map shows.
  ChangeFeed& changes() const { return sessions_.changes(); }
  // {"particles":[[x_m, y_m, weight (0-1, the heaviest 1), label], ...]} of
  // one session the caller may see; NOT_FOUND otherwise.
  // `shown`, if given: in, the session and batch whose cloud the caller
  // has (then "" while they are still current); out, the current ones.
  absl::StatusOr<std::string> ParticlesJson(const WebCaller& caller, const std::string& user,
                                            const std::string& id,
                                            WebView::Shown* shown = nullptr) const;
  // {"maps":[{id, floor, venue, resolution_m, origin_m, width_px, height_px}, ...]}
  std::string MapsJson() const;
  // The occupancy image of a served map as PNG; NOT_FOUND for another id.
  absl::StatusOr<std::string> MapPng(const std::string& id) const;
  // False while the store fails (positioning goes on; durable_seq stops).
  bool StoreHealthy() const { return store_ok_.load(); }
  // A shared store: gives up every lease (at shutdown, after SaveAll), so
  // that other replicas take the sessions over at once.
  void ReleaseLeases();
  WorkerPool& worker_pool_for_testing() { return pool_; }
  size_t live_streams_for_testing() { return streams_.size(); }

  grpc::ServerBidiReactor<v1::TrackRequest, v1::TrackResponse>* Track(
      grpc::CallbackServerContext* context) override;
  grpc::ServerUnaryReactor* ListSessions(grpc::CallbackServerContext* context,
                                         const v1::ListSessionsRequest* request,
                                         v1::ListSessionsResponse* response) override;
  grpc::ServerUnaryReactor* GetSession(grpc::CallbackServerContext* context,
                                       const v1::GetSessionRequest* request,
                                       v1::SessionInfo* response) override;
  grpc::ServerUnaryReactor* EndSession(grpc::CallbackServerContext* context,
                                       const v1::EndSessionRequest* request,
                                       v1::SessionInfo* response) override;
  grpc::ServerUnaryReactor* ListMaps(grpc::CallbackServerContext* context,
                                     const v1::ListMapsRequest* request,
                                     v1::ListMapsResponse* response) override;
  grpc::ServerUnaryReactor* GetMap(grpc::CallbackServerContext* context,
                                   const v1::GetMapRequest* request,
                                   v1::MapDescriptor* response) override;
  grpc::ServerUnaryReactor* CalibrateMagnetometer(
      grpc::CallbackServerContext* context, const v1::CalibrateMagnetometerRequest* request,
      v1::CalibrateMagnetometerResponse* response) override;

 private:
  friend class TrackReactor;

  // Opens or resumes `user`'s session for the stream `stream`; a stream
  // still attached to it is fenced off (the phone's new connection wins).
  grpc::Status Attach(const std::string& user, uint64_t stream, const v1::OpenSession& open,
                      std::shared_ptr<Session>* session, bool* resumed);
  // A session this replica does not hold, from a shared store: its lease,
  // then its stored state or a new session. ALREADY_EXISTS: another stream
  // opened it here meanwhile (resume that).
  grpc::Status OpenShared(const std::string& user, uint64_t stream, const v1::OpenSession& open,
                          std::shared_ptr<Session>* session, bool* resumed);
  grpc::Status NewSession(const std::string& user, const v1::OpenSession& open,
                          UserState user_state, std::shared_ptr<Session>* session);
  absl::StatusOr<std::shared_ptr<Session>> Restore(SessionRecord& r);
  // Another replica holds the session now (lost) or asks for it (handed
  // over, with a last snapshot): its stream is fenced, the lease released
  // and the session dropped here. A hand-over takes save_mu_: not from
  // SaveAll.
  void LetGo(const std::shared_ptr<Session>& s, bool hand_over);
  void RenewLeases();
  void NoteStore(const absl::Status& st);
  // The stream lets go of the session (when it still holds it), ending it
  // when asked.
  void Detach(const std::shared_ptr<Session>& session, uint64_t stream, bool end);
  // Ends a session (s->mu held): its learnt state is kept for the user's
  // next one. Forget (without s->mu) then removes its snapshot and its id.
  void EndLocked(Session& s);
  void Forget(const Session& s);
  void RemoveStored(const Session& s);
  void RemoveStoredCopy(const SessionStore::LeaseKey& k);
  // Retries the pending removals of (user, id); false while one still fails.
  bool RetryRemoval(const std::string& user, const std::string& id);
  // Authenticate + the caller's session `id`, or NOT_FOUND.
  grpc::Status CallersSession(const grpc::CallbackServerContext* context, const std::string& id,
                              std::shared_ptr<Session>* session);
  void Describe(const Session& s, v1::SessionInfo* info) const;
  void MaintenanceLoop();  // snapshots, idle expiry, silent streams, stats
  void LeaseLoop();        // a shared store's lease renewals
  void ExpireIdle();

  ServiceOptions options_;
  std::map<std::string, std::unique_ptr<ServedMap>> maps_;
  // The served maps of `map`'s venue, `map` among them (none without one).
  std::vector<const filter::MapContext*> LevelsOf(const filter::MapContext& map) const;
  const CarryingModeClassifier* modes_;
  SessionRegistry sessions_;
  std::unique_ptr<SessionStore> store_;  // null without a state_dir
  ServiceStats stats_;
  StreamTable streams_;
  WorkerPool pool_;
  // With a shared store, streams' opens and closes (store round trips) run
  // here, so that a slow store does not hold the positioning workers.
  std::unique_ptr<WorkerPool> store_pool_;
  WorkerPool& PoolFor(const v1::TrackRequest& r) {
    return store_pool_ && (r.has_open() || r.has_close()) ? *store_pool_ : pool_;
  }
  std::mutex stop_mu_;
  std::condition_variable stop_cv_;
  bool stopping_ = false, leases_stopping_ = false;
  // Steady-clock ns when the queued heartbeat task was posted; 0: none is
  // queued (the last one ran).
  std::atomic<int64_t> heartbeat_queued_ns_{0};
  std::mutex save_mu_;  // one SaveAll at a time
  std::atomic<bool> store_ok_{true};
  // Ended sessions whose stored copy could not be removed (the store was
  // down): tried again before every snapshot round, so that reopening the
  // id later does not resume an ended session.
  std::mutex removals_mu_;
  std::vector<SessionStore::LeaseKey> removals_;
  std::mutex opening_mu_;
  std::set<std::pair<std::string, std::string>> opening_;  // (user, id) being opened from the store
  std::thread maintenance_, leases_;
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_POSITIONING_SERVICE_H_
