// Where sessions outlive the process: the store interface, and the
// single-machine store in a folder (--state_dir).
#ifndef HEADWAY_SERVER_SESSION_STORE_H_
#define HEADWAY_SERVER_SESSION_STORE_H_

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/pipeline/pipeline.h"

namespace headway::server {

// A session as stored.
struct SessionRecord {
  std::string id, user, map_id;
  uint64_t last_acked_seq = 0, samples = 0;
  std::string pipeline;  // Pipeline::Snapshot()
  // The last batches' step updates (files keep each as a serialised
  // TrackResponse, as the 2026-12 builds wrote them).
  std::vector<std::pair<uint64_t, std::vector<PositionEstimate>>> recent;
};

class SessionStore {
 public:
  virtual ~SessionStore() = default;
  // Writes the records, durably when it returns; one status per record.
  virtual std::vector<absl::Status> Save(const std::vector<SessionRecord>& records) = 0;
  virtual absl::Status Remove(const std::string& user, const std::string& id) = 0;
  // Every stored session. Ones that cannot be read are left in place and
  // reported in `errors` as (where, why).
  virtual std::vector<SessionRecord> LoadAll(
      std::vector<std::pair<std::string, std::string>>* errors) = 0;
  virtual absl::Status SaveUsers(const std::map<std::string, UserState>& users) = 0;
  // NOT_FOUND when nothing is stored.
  virtual absl::StatusOr<std::map<std::string, UserState>> LoadUsers() = 0;
};

// One file per session, <dir>/<sha256(user NUL id)>.session, and
// <dir>/users.state, each a headway.v1 state.proto message (older byte
// layouts still load). A save round writes every file, syncs the file
// system once and then renames them into place: a crash leaves the old
// file or the new one, never a torn one.
class FileSessionStore final : public SessionStore {
 public:
  explicit FileSessionStore(std::string dir) : dir_(std::move(dir)) {}

  std::vector<absl::Status> Save(const std::vector<SessionRecord>& records) override;
  absl::Status Remove(const std::string& user, const std::string& id) override;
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
  std::string dir_;
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_SESSION_STORE_H_
