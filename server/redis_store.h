// The shared session store of several headwayd replicas: Redis
// (headwayd --store redis://HOST:PORT[/DB]).
//
// Keys, each under the SessionDigest of (user, id):
//   headway:session:<d>  the session record (EncodeSession), expiring after
//                        the idle timeout when nobody writes it again
//   headway:lease:<d>    "<replica> <fence>", expiring after the lease TTL
//   headway:owner:<d>    the last lease granted, or "released"/"removed":
//                        outlives the lease, so that a late write under a
//                        released or taken lease is refused
//   headway:fence:<d>    the session's counter (one per acquisition)
//   headway:want:<d>     the replica asking the holder to hand it over
//   headway:user:<user>  one user's learnt state (EncodeUserState)
// Every write of a session runs as a Lua script that first checks the lease
// is still the writer's, so a replica that lost its lease (paused, cut off)
// can never overwrite the new holder's snapshots.
#ifndef HEADWAY_SERVER_REDIS_STORE_H_
#define HEADWAY_SERVER_REDIS_STORE_H_

#include <atomic>
#include <chrono>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "server/session_store.h"

struct redisContext;

namespace headway::server {

struct RedisStoreOptions {
  std::string host = "127.0.0.1";
  int port = 6379;
  int db = 0;
  std::string replica;       // this replica's name in leases; unique per process
  double lease_ttl_s = 10;   // a dead replica's sessions move after this long
  double timeout_s = 1;      // connect and per-command timeout
  double session_ttl_s = 0;  // stored sessions expire after this long unwritten; 0 = never
  bool IsValid(std::string* error) const;
};

// "redis://HOST:PORT[/DB]" into `o` (host, port, db); INVALID_ARGUMENT
// naming what is wrong.
absl::Status ParseRedisUrl(const std::string& url, RedisStoreOptions* o);

class RedisSessionStore final : public SessionStore {
 public:
  explicit RedisSessionStore(RedisStoreOptions options);
  ~RedisSessionStore() override;

  bool shared() const override { return true; }
  std::vector<absl::Status> Save(const std::vector<SessionRecord>& records) override;
  absl::Status Remove(const std::string& user, const std::string& id,
                      const std::string& lease) override;
  // Sessions are loaded when opened: nothing at start.
  std::vector<SessionRecord> LoadAll(std::vector<std::pair<std::string, std::string>>*) override {
    return {};
  }
  absl::Status SaveUsers(const std::map<std::string, UserState>& users) override;
  absl::StatusOr<std::map<std::string, UserState>> LoadUsers() override {
    return absl::NotFoundError("users are loaded one at a time from a shared store");
  }
  absl::StatusOr<std::string> Acquire(const std::string& user, const std::string& id) override;
  std::vector<absl::Status> Renew(const std::vector<LeaseKey>& leases) override;
  absl::Status Release(const std::string& user, const std::string& id,
                       const std::string& lease) override;
  absl::StatusOr<SessionRecord> Load(const std::string& user, const std::string& id) override;
  absl::StatusOr<UserState> LoadUser(const std::string& user) override;

  absl::Status Ping() override;
  const StoreCounters* counters() const override { return &counters_; }
  const RedisStoreOptions& options() const { return options_; }

  // Larger values are refused unread (as the folder store's files).
  static constexpr size_t kMaxValueBytes = FileSessionStore::kMaxSessionFileBytes;

 private:
  struct Reply;
  // ARGV "keep ms" of the scripts (owner records and fences).
  std::string Keep() const;
  class Connection;
  // Runs the commands (argument vectors) pipelined on one connection; one
  // reply each, or the connection's error for all.
  absl::StatusOr<std::vector<Reply>> Run(const std::vector<std::vector<std::string>>& commands);
  std::unique_ptr<Connection> Borrow(absl::Status* error, bool* reused);
  void MarkDown(const absl::Status& error);
  void Return(std::unique_ptr<Connection> c);

  RedisStoreOptions options_;
  StoreCounters counters_;
  std::mutex mu_;  // guards idle_ and down_until_
  std::vector<std::unique_ptr<Connection>> idle_;
  // After a failed connect, calls fail at once until then (a down store
  // must not make every call wait for its timeout).
  std::chrono::steady_clock::time_point down_until_{};
  absl::Status down_error_;
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_REDIS_STORE_H_
