// The sessions a server holds, keyed by (user, session id): ids are unique
// per user, so two users may both have an "s1".
#ifndef HEADWAY_SERVER_SESSION_REGISTRY_H_
#define HEADWAY_SERVER_SESSION_REGISTRY_H_

#include <atomic>
#include <chrono>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "core/pipeline/pipeline.h"
#include "server/change_feed.h"

namespace headway::server {

// One user's positioning session. `mu` guards everything below it.
struct Session {
  // Unique per Session object: another session under the same (user, id)
  // later is not this one (the live map's deltas).
  inline static std::atomic<uint64_t> next_serial{1};
  const uint64_t serial = next_serial.fetch_add(1);
  std::string id, user, map_id;
  std::mutex mu;
  std::unique_ptr<Pipeline> pipeline;
  uint64_t last_acked_seq = 0;
  uint64_t durable_seq = 0;  // the last batch in a snapshot the store holds
  bool saved = false;        // the store holds a snapshot at durable_seq
  uint64_t samples = 0;
  // The updates of the last kRecentBatches batches applied, serialized, for
  // a client that resumes without having received them.
  static constexpr size_t kRecentBatches = 8;
  std::deque<std::pair<uint64_t, std::vector<PositionEstimate>>> recent;
  // The stream attached (0: none). A newer stream of the same user takes
  // the session over; the older one is fenced: its next message is refused.
  // Atomic so that stats can count streaming sessions without taking `mu`.
  std::atomic<uint64_t> stream{0};
  // Ended: never saved again, and removed from the registry once its
  // stored snapshot is gone.
  bool ended = false;
  // The lease this replica holds it under in a shared store ("" in a
  // single-machine one); set before the session is in the registry and
  // never changed after.
  std::string lease;
  // Handed over or lost to another replica: its stream is refused, and it
  // is no longer saved here. Atomic so a stream can read it without `mu`.
  std::atomic<bool> moved{false};
  std::chrono::steady_clock::time_point last_activity = std::chrono::steady_clock::now();
  int64_t last_ack_unix_ms = 0;  // wall clock of the last batch's ack (the live map's latency)
};

class SessionRegistry {
 public:
  SessionRegistry(int max_sessions, int max_sessions_per_user)
      : max_sessions_(max_sessions), max_per_user_(max_sessions_per_user) {}

  // The user's session `id`, or null.
  std::shared_ptr<Session> Find(const std::string& user, const std::string& id) const;
  // Adds a session: ALREADY_EXISTS when (user, id) is taken, RESOURCE_EXHAUSTED
  // when the server or this user is at its limit.
  absl::Status Insert(std::shared_ptr<Session> s);
  // Removes this session (no-op when another or none holds its id).
  void Erase(const Session& s);
  std::vector<std::shared_ptr<Session>> All() const;
  std::vector<std::shared_ptr<Session>> OfUser(const std::string& user) const;
  size_t size() const;
  // Bumped when a session is added or removed, and by whoever changes one
  // (an ack, an end, a stream gone): what the live map waits on.
  ChangeFeed& changes() const { return changes_; }

  // What each user's ended sessions learnt, for their next session.
  UserState LearntBy(const std::string& user) const;
  void SetLearnt(const std::string& user, const UserState& u);
  std::map<std::string, UserState> AllLearnt() const;
  void SetAllLearnt(std::map<std::string, UserState> users);
  // What users learnt since the last call (for the store), and a way to put
  // it back when the store did not take it.
  std::map<std::string, UserState> TakeChangedLearnt();
  void MarkLearntChanged(const std::map<std::string, UserState>& users);

 private:
  mutable ChangeFeed changes_;
  const int max_sessions_, max_per_user_;
  // Never held while a session's `mu` is taken: a session busy with a
  // batch must not stall every other call.
  mutable std::mutex mu_;
  std::map<std::pair<std::string, std::string>, std::shared_ptr<Session>> sessions_;
  std::map<std::string, int> per_user_;
  std::map<std::string, UserState> learnt_;
  std::set<std::string> learnt_changed_;
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_SESSION_REGISTRY_H_
