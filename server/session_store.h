// Where sessions outlive the process: the store interface, and the
// single-machine store in a folder (--state_dir). The shared store of
// several replicas is in redis_store.h.
#ifndef HEADWAY_SERVER_SESSION_STORE_H_
#define HEADWAY_SERVER_SESSION_STORE_H_

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/pipeline/pipeline.h"
#include "server/service_stats.h"

namespace headway::server {

// A session as stored.
struct SessionRecord {
  std::string id, user, map_id;
  uint64_t last_acked_seq = 0, samples = 0;
  std::string pipeline;  // Pipeline::Snapshot()
  // The last batches' step updates (files keep each as a serialised
  // TrackResponse, as the 2026-12 builds wrote them).
  std::vector<std::pair<uint64_t, std::vector<PositionEstimate>>> recent;
  // The lease it is written under (shared stores refuse a write whose lease
  // is no longer held: the fencing check). Empty for the folder store.
  std::string lease;
};

// A session record in the state.proto layout files and Redis keep, and
// back (older byte layouts still parse).
std::string EncodeSession(const SessionRecord& r);
absl::Status DecodeSession(const std::string& bytes, SessionRecord* r);
std::string EncodeUserState(const UserState& u);
absl::Status DecodeUserState(const std::string& bytes, UserState* u);
// The hex SHA-256 of (user, NUL, id): a short, safe name for every session
// the server accepts, never shared by two users' ids.
std::string SessionDigest(const std::string& user, const std::string& id);

// A shared store's calls, errors and latency since start, for metrics.
struct StoreCounters {
  std::atomic<uint64_t> calls{0}, errors{0}, leases_acquired{0};
  LatencyHistogram latency;  // one round trip (a pipelined batch of commands)
};

class SessionStore {
 public:
  virtual ~SessionStore() = default;
  // Writes the records, durably when it returns; one status per record.
  virtual std::vector<absl::Status> Save(const std::vector<SessionRecord>& records) = 0;
  // `lease`: as in SessionRecord.
  virtual absl::Status Remove(const std::string& user, const std::string& id,
                              const std::string& lease) = 0;
  // Every stored session. Ones that cannot be read are left in place and
  // reported in `errors` as (where, why).
  virtual std::vector<SessionRecord> LoadAll(
      std::vector<std::pair<std::string, std::string>>* errors) = 0;
  // Stores these users' states (others stay as they are).
  virtual absl::Status SaveUsers(const std::map<std::string, UserState>& users) = 0;
  // Every stored user's state; NOT_FOUND when nothing is stored.
  virtual absl::StatusOr<std::map<std::string, UserState>> LoadUsers() = 0;

  // A shared store serves several replicas: a session is loaded when a
  // stream opens it (not at start), and one replica at a time holds it,
  // under a lease. The calls below are for shared stores only.
  virtual bool shared() const { return false; }
  // OK when the store answers (a shared store; health checks).
  virtual absl::Status Ping() { return absl::OkStatus(); }
  // Null: not counted.
  virtual const StoreCounters* counters() const { return nullptr; }
  // Takes the session's lease: its value, which every write then carries.
  // ABORTED when another replica holds it (that replica is asked to hand
  // the session over, so a retry soon succeeds); UNAVAILABLE when the store
  // is down.
  virtual absl::StatusOr<std::string> Acquire(const std::string& user, const std::string& id);
  // Renews leases (user, id, lease); one status each: OK, ABORTED (renewed,
  // but another replica asks for the session), FAILED_PRECONDITION (lost:
  // expired and taken), UNAVAILABLE (the store is down; retry).
  struct LeaseKey {
    std::string user, id, lease;
  };
  virtual std::vector<absl::Status> Renew(const std::vector<LeaseKey>& leases);
  virtual absl::Status Release(const std::string& user, const std::string& id,
                               const std::string& lease);
  // The stored session (NOT_FOUND: none).
  virtual absl::StatusOr<SessionRecord> Load(const std::string& user, const std::string& id);
  // One user's state (NOT_FOUND: none).
  virtual absl::StatusOr<UserState> LoadUser(const std::string& user);
};

// One file per session, <dir>/<SessionDigest>.session, and
// <dir>/users.state, each a headway.v1 state.proto message (older byte
// layouts still load). A save round writes every file, syncs the file
// system once and then renames them into place: a crash leaves the old
// file or the new one, never a torn one.
class FileSessionStore final : public SessionStore {
 public:
  explicit FileSessionStore(std::string dir) : dir_(std::move(dir)) {}

  std::vector<absl::Status> Save(const std::vector<SessionRecord>& records) override;
  absl::Status Remove(const std::string& user, const std::string& id,
                      const std::string& lease) override;
  std::vector<SessionRecord> LoadAll(
      std::vector<std::pair<std::string, std::string>>* errors) override;
  absl::Status SaveUsers(const std::map<std::string, UserState>& users) override;
  absl::StatusOr<std::map<std::string, UserState>> LoadUsers() override;

  std::string PathFor(const std::string& user, const std::string& id) const;

  // The largest file a session can produce (a 500-particle snapshot is
  // ~60 KiB; 8 kept batches of updates at the batch size limit stay below
  // 2 MiB); larger files are refused unread.
  static constexpr size_t kMaxSessionFileBytes = size_t{16} << 20;
  static constexpr size_t kMaxUsersFileBytes = size_t{64} << 20;

 private:
  absl::StatusOr<std::map<std::string, UserState>> ReadUsers() const;

  std::string dir_;
  // users.state as last read or written (once read): SaveUsers adds to it.
  std::optional<std::map<std::string, UserState>> users_;
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_SESSION_STORE_H_
