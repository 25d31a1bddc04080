// The headway.v1.Positioning service (gRPC callback API): sessions, the
// Track stream and the unary session and map RPCs. Transport only: the
// positioning itself is core's Pipeline, run on a worker pool.
#ifndef HEADWAY_SERVER_POSITIONING_SERVICE_H_
#define HEADWAY_SERVER_POSITIONING_SERVICE_H_

#include <atomic>
#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "core/carrying_mode_classifier.h"
#include "core/filter/filter.h"
#include "core/map/floor_map.h"
#include "core/pipeline.h"
#include "headway/v1/positioning.grpc.pb.h"
#include "server/worker_pool.h"

namespace headway::server {

struct ServiceOptions {
  // Bearer token -> user. Empty: no authentication, every caller is the
  // user "anonymous" (only sensible with --insecure on loopback).
  std::map<std::string, std::string> tokens;
  int max_sessions = 10000;
  int max_batch_samples = 20000;  // a batch longer than this is refused
  int worker_threads = 2;
  // Transport only (headwayd --pipeline=null): batches are checked and
  // acknowledged but not positioned; for measuring the transport's share.
  bool null_pipeline = false;
  PipelineOptions pipeline;  // per session (the seed is fixed: reproducible sessions)
  // Sessions are snapshotted here (one file per session) every
  // snapshot_interval_s and by SaveAll() at shutdown, and restored at start.
  std::string state_dir;
  double snapshot_interval_s = 30;
  // Sessions without a stream for this long are ended (their learnt user
  // state kept); 0 = never.
  double idle_timeout_s = 3600;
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

// Reads "token user" lines (# comments, blank lines allowed); errors name
// the file and line.
absl::StatusOr<std::map<std::string, std::string>> ReadTokensFile(const std::string& path);

class PositioningService final : public v1::Positioning::CallbackService {
 public:
  // `modes` may be null (no carrying-mode recognition); it must outlive the
  // service, as must nothing else: maps are owned.
  PositioningService(ServiceOptions options, std::map<std::string, std::unique_ptr<ServedMap>> maps,
                     const CarryingModeClassifier* modes);
  ~PositioningService() override;

  // Restores the sessions snapshotted in state_dir; returns how many (files
  // that cannot be restored are reported and left in place).
  absl::StatusOr<int> LoadAll();
  // Snapshots every session into state_dir (atomically per file).
  absl::Status SaveAll();
  // False when the workers are wedged (see ServiceOptions::wedge_timeout_s).
  bool Healthy() const;
  WorkerPool& worker_pool_for_testing() { return pool_; }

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

  struct Session;
  class TrackReactor;

 private:
  // The caller's user, or UNAUTHENTICATED.
  grpc::Status Authenticate(const grpc::CallbackServerContext* context, std::string* user) const;
  // Opens or resumes a session for `user` and attaches it to a stream.
  grpc::Status Attach(const std::string& user, const v1::OpenSession& open,
                      std::shared_ptr<Session>* session, bool* resumed);
  void Detach(const std::shared_ptr<Session>& session, bool end);
  // A session the user may see, or NOT_FOUND / PERMISSION_DENIED.
  grpc::Status Find(const std::string& user, const std::string& id,
                    std::shared_ptr<Session>* session);
  // Authenticate + Find.
  grpc::Status CallersSession(const grpc::CallbackServerContext* context, const std::string& id,
                              std::shared_ptr<Session>* session);
  void Describe(const Session& s, v1::SessionInfo* info) const;

  std::string SessionPath(const std::string& id) const;
  absl::Status Save(Session& s);
  void MaintenanceLoop();  // snapshots, idle expiry, stats
  void ExpireIdle();
  void LogStats(double interval_s);
  // Ends a session: its learnt state is kept for the user's next one.
  void EndLocked(const std::shared_ptr<Session>& s);  // mu_ and s->mu held
  void RecordBatch(double seconds, size_t samples, size_t updates);

  ServiceOptions options_;
  std::map<std::string, std::unique_ptr<ServedMap>> maps_;
  const CarryingModeClassifier* modes_;
  std::mutex mu_;                                             // guards sessions_
  std::map<std::string, std::shared_ptr<Session>> sessions_;  // by session id
  std::map<std::string, UserState> users_;  // learnt per user, for the next session
  std::mutex stats_mu_;                     // guards the figures since the last stats line
  std::vector<float> batch_ms_;
  int64_t stat_batches_ = 0, stat_samples_ = 0, stat_updates_ = 0;
  WorkerPool pool_;
  std::mutex stop_mu_;
  std::condition_variable stop_cv_;
  bool stopping_ = false;
  // Steady-clock ns when the queued heartbeat task was posted; 0: none is
  // queued (the last one ran).
  std::atomic<int64_t> heartbeat_queued_ns_{0};
  std::mutex save_mu_;  // one SaveAll at a time
  std::thread snapshotter_;
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_POSITIONING_SERVICE_H_
