#include "server/session_store.h"

#include <fcntl.h>
#include <openssl/evp.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <map>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "core/io/json.h"
#include "core/state_io.h"
#include "headway/v1/state.pb.h"
#include "server/api_convert.h"

namespace headway::server {
namespace {

constexpr uint32_t kSessionFileVersion = 3;  // 1, 2: the HWSESS1/2 byte layouts
constexpr uint32_t kUsersFileVersion = 2;    // 1: the HWUSER1 byte layout

std::string Errno(const std::string& what) {
  return absl::StrCat(what, ": ", std::strerror(errno));
}

// Writes `bytes` to `path` (not yet synced); removes it again on failure.
absl::Status WriteFile(const std::string& path, const std::string& bytes) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
  if (fd < 0) return absl::DataLossError(Errno(path));
  size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    done += static_cast<size_t>(n);
  }
  const std::string error = done == bytes.size() ? "" : Errno(absl::StrCat(path, ": write"));
  if (::close(fd) != 0 || !error.empty()) {
    ::unlink(path.c_str());
    return absl::DataLossError(error.empty() ? Errno(absl::StrCat(path, ": close")) : error);
  }
  return absl::OkStatus();
}

// Syncs the file system holding `dir` (every file written so far) or, with
// `dir_only`, the folder's entries (the renames).
absl::Status SyncDir(const std::string& dir, bool dir_only) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return absl::DataLossError(Errno(dir));
  const int rc = dir_only ? ::fsync(fd) : ::syncfs(fd);
  const std::string error =
      rc == 0 ? "" : Errno(absl::StrCat(dir, dir_only ? ": fsync" : ": syncfs"));
  ::close(fd);
  return error.empty() ? absl::OkStatus() : absl::DataLossError(error);
}

// Writes several files so that each is either its old or its new content
// after a crash: all temporaries, one sync, then the renames.
std::vector<absl::Status> ReplaceFiles(
    const std::string& dir, const std::vector<std::pair<std::string, std::string>>& files) {
  std::vector<absl::Status> out(files.size());
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) {
    for (absl::Status& st : out) st = absl::UnavailableError(absl::StrCat(dir, ": ", ec.message()));
    return out;
  }
  bool any = false;
  for (size_t i = 0; i < files.size(); ++i) {
    out[i] = WriteFile(files[i].first + ".tmp", files[i].second);
    any |= out[i].ok();
  }
  if (!any) return out;
  if (absl::Status st = SyncDir(dir, /*dir_only=*/false); !st.ok()) {
    for (size_t i = 0; i < files.size(); ++i) {
      if (!out[i].ok()) continue;
      out[i] = st;
      ::unlink((files[i].first + ".tmp").c_str());
    }
    return out;
  }
  for (size_t i = 0; i < files.size(); ++i) {
    if (!out[i].ok()) continue;
    const std::string tmp = files[i].first + ".tmp";
    if (::rename(tmp.c_str(), files[i].first.c_str()) != 0) {
      out[i] = absl::DataLossError(Errno(files[i].first));
      ::unlink(tmp.c_str());
    }
  }
  if (absl::Status st = SyncDir(dir, /*dir_only=*/true); !st.ok())
    for (absl::Status& s : out)
      if (s.ok()) s = st;
  return out;
}

// A recent batch's updates as files keep them: serialised TrackResponses.
// A batch with an update that does not parse is left out: the session and
// its state are what matter, and these only serve a resend after a lost ack.
template <typename Strings>
void AddRecent(uint64_t seq, const Strings& updates, SessionRecord* rec) {
  std::vector<PositionEstimate> out;
  out.reserve(updates.size());
  for (const std::string& bytes : updates) {
    v1::TrackResponse r;
    if (!r.ParseFromString(bytes) || !r.has_update()) return;
    out.push_back(api::FromProto(r.update()));
  }
  rec->recent.emplace_back(seq, std::move(out));
}

// The HWSESS1/HWSESS2 layout of the 2026-12 builds.
absl::Status ParseLegacySession(const std::string& bytes, SessionRecord* rec) {
  StateReader r(bytes);
  char magic[8];
  r.Raw(magic, 8);
  const bool v1_file = std::memcmp(magic, "HWSESS1", 8) == 0;
  if (!v1_file && std::memcmp(magic, "HWSESS2", 8) != 0)
    return absl::DataLossError("not a session snapshot");
  r.Get(&rec->id);
  r.Get(&rec->user);
  r.Get(&rec->map_id);
  r.Get(&rec->last_acked_seq);
  r.Get(&rec->samples);
  r.Get(&rec->pipeline);
  uint64_t batches = 0;
  if (!v1_file) r.Get(&batches);  // HWSESS1 kept no recent updates
  if (batches > 8) return absl::DataLossError("not a session snapshot, or truncated");
  for (uint64_t b = 0; b < batches && !r.failed(); ++b) {
    uint64_t seq = 0;
    std::vector<std::string> updates;
    r.Get(&seq);
    r.Get(&updates);
    AddRecent(seq, updates, rec);
  }
  if (r.failed() || !r.at_end()) return absl::DataLossError("not a session snapshot, or truncated");
  return absl::OkStatus();
}

}  // namespace

absl::Status DecodeSession(const std::string& bytes, SessionRecord* rec) {
  if (absl::StartsWith(bytes, "HWSESS")) return ParseLegacySession(bytes, rec);
  v1::SessionFile f;
  if (!f.ParseFromString(bytes)) return absl::DataLossError("not a session file, or truncated");
  if (f.format_version() != kSessionFileVersion)
    return absl::DataLossError(absl::StrCat("session file format_version ", f.format_version(),
                                            " is not one this build reads (", kSessionFileVersion,
                                            ")"));
  if (f.session_id().empty() || f.recent_size() > 8)
    return absl::DataLossError("not a session file: no id, or too many recent batches");
  rec->id = f.session_id();
  rec->user = f.user();
  rec->map_id = f.map_id();
  rec->last_acked_seq = f.last_acked_seq();
  rec->samples = f.samples();
  rec->pipeline = f.pipeline();
  for (const v1::RecentBatch& b : f.recent()) AddRecent(b.seq(), b.updates(), rec);
  return absl::OkStatus();
}

std::string EncodeSession(const SessionRecord& rec) {
  v1::SessionFile f;
  f.set_format_version(kSessionFileVersion);
  f.set_session_id(rec.id);
  f.set_user(rec.user);
  f.set_map_id(rec.map_id);
  f.set_last_acked_seq(rec.last_acked_seq);
  f.set_samples(rec.samples);
  f.set_pipeline(rec.pipeline);
  for (const auto& [seq, updates] : rec.recent) {
    v1::RecentBatch* b = f.add_recent();
    b->set_seq(seq);
    for (const PositionEstimate& e : updates) {
      v1::TrackResponse r;
      api::ToProto(e, r.mutable_update());
      b->add_updates(r.SerializeAsString());
    }
  }
  return f.SerializeAsString();
}

std::string EncodeUserState(const UserState& u) {
  StateWriter w;
  w.Put(u);
  return w.bytes();
}

absl::Status DecodeUserState(const std::string& bytes, UserState* u) {
  StateReader r(bytes);
  r.Get(u);
  if (r.failed() || !r.at_end()) return absl::DataLossError("user state: corrupt or truncated");
  return absl::OkStatus();
}

std::string SessionDigest(const std::string& user, const std::string& id) {
  const std::string key = absl::StrCat(user, std::string(1, '\0'), id);
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int n = 0;
  EVP_Digest(key.data(), key.size(), digest, &n, EVP_sha256(), nullptr);
  std::string name;
  for (unsigned int i = 0; i < n; ++i)
    absl::StrAppend(&name, absl::Hex(digest[i], absl::kZeroPad2));
  return name;
}

absl::StatusOr<std::string> SessionStore::Acquire(const std::string&, const std::string&) {
  return absl::UnimplementedError("not a shared store");
}
std::vector<absl::Status> SessionStore::Renew(const std::vector<LeaseKey>& leases) {
  return std::vector<absl::Status>(leases.size(), absl::UnimplementedError("not a shared store"));
}
absl::Status SessionStore::Release(const std::string&, const std::string&, const std::string&) {
  return absl::UnimplementedError("not a shared store");
}
absl::StatusOr<SessionRecord> SessionStore::Load(const std::string&, const std::string&) {
  return absl::UnimplementedError("not a shared store");
}
absl::StatusOr<UserState> SessionStore::LoadUser(const std::string&) {
  return absl::UnimplementedError("not a shared store");
}

std::string FileSessionStore::PathFor(const std::string& user, const std::string& id) const {
  return (std::filesystem::path(dir_) / (SessionDigest(user, id) + ".session")).string();
}

std::vector<absl::Status> FileSessionStore::Save(const std::vector<SessionRecord>& records) {
  std::vector<std::pair<std::string, std::string>> files;
  files.reserve(records.size());
  for (const SessionRecord& rec : records)
    files.emplace_back(PathFor(rec.user, rec.id), EncodeSession(rec));
  return ReplaceFiles(dir_, files);
}

absl::Status FileSessionStore::Remove(const std::string& user, const std::string& id,
                                      const std::string&) {
  const std::string path = PathFor(user, id);
  if (::unlink(path.c_str()) != 0 && errno != ENOENT) return absl::DataLossError(Errno(path));
  return absl::OkStatus();
}

std::vector<SessionRecord> FileSessionStore::LoadAll(
    std::vector<std::pair<std::string, std::string>>* errors) {
  std::error_code ec;
  if (!std::filesystem::is_directory(dir_, ec)) return {};
  std::vector<std::string> paths, stale;
  std::filesystem::directory_iterator it(dir_, ec), end;
  for (; !ec && it != end; it.increment(ec)) {
    // A .tmp is a save that did not finish (a crash, a full disk): the file
    // it was to replace is intact.
    if (it->path().extension() == ".tmp") stale.push_back(it->path().string());
    if (it->path().extension() == ".session") paths.push_back(it->path().string());
  }
  if (ec) errors->emplace_back(dir_, ec.message());
  for (const std::string& p : stale) ::unlink(p.c_str());
  // Read everything first, rename after: a file of an older build (named
  // after the id alone) and a newer one of the same session keep the newer.
  std::map<std::string, std::pair<SessionRecord, std::string>> by_name;  // canonical -> (rec, path)
  for (const std::string& path : paths) {
    absl::StatusOr<std::string> bytes = io::ReadFileToString(path, kMaxSessionFileBytes);
    SessionRecord rec;
    const absl::Status st = bytes.ok() ? DecodeSession(*bytes, &rec) : bytes.status();
    if (!st.ok()) {
      errors->emplace_back(path, std::string(st.message()));
      continue;
    }
    const std::string canonical = PathFor(rec.user, rec.id);
    auto [slot, fresh] = by_name.try_emplace(canonical, rec, path);
    if (fresh) continue;
    const bool newer = rec.last_acked_seq > slot->second.first.last_acked_seq;
    ::unlink((newer ? slot->second.second : path).c_str());  // the older copy
    if (newer) slot->second = {std::move(rec), path};
  }
  std::vector<SessionRecord> out;
  for (auto& [canonical, entry] : by_name) {
    if (entry.second != canonical) {
      std::error_code rename_ec;
      std::filesystem::rename(entry.second, canonical, rename_ec);
      if (rename_ec) {
        errors->emplace_back(
            entry.second, absl::StrCat("cannot rename to ", canonical, ": ", rename_ec.message()));
        continue;  // not restored: a later removal would miss the file
      }
    }
    out.push_back(std::move(entry.first));
  }
  return out;
}

absl::Status FileSessionStore::SaveUsers(const std::map<std::string, UserState>& users) {
  if (!users_) {  // the file's users stay
    absl::StatusOr<std::map<std::string, UserState>> stored = ReadUsers();
    if (!stored.ok() && !absl::IsNotFound(stored.status())) return stored.status();
    users_ = stored.ok() ? *std::move(stored) : std::map<std::string, UserState>{};
  }
  std::map<std::string, UserState> all = *users_;
  for (const auto& [user, u] : users) all[user] = u;
  v1::UsersFile f;
  f.set_format_version(kUsersFileVersion);
  for (const auto& [user, u] : all) {
    v1::UserEntry* e = f.add_users();
    e->set_user(user);
    e->set_state(EncodeUserState(u));
  }
  const std::string path = (std::filesystem::path(dir_) / "users.state").string();
  absl::Status st = ReplaceFiles(dir_, {{path, f.SerializeAsString()}})[0];
  if (st.ok()) users_ = std::move(all);
  return st;
}

absl::StatusOr<std::map<std::string, UserState>> FileSessionStore::LoadUsers() {
  absl::StatusOr<std::map<std::string, UserState>> users = ReadUsers();
  if (users.ok()) users_ = *users;
  return users;
}

absl::StatusOr<std::map<std::string, UserState>> FileSessionStore::ReadUsers() const {
  const std::string path = (std::filesystem::path(dir_) / "users.state").string();
  absl::StatusOr<std::string> bytes = io::ReadFileToString(path, kMaxUsersFileBytes);
  if (!bytes.ok()) return bytes.status();
  std::map<std::string, UserState> users;
  auto corrupt = [&path](const std::string& why) {
    return absl::DataLossError(absl::StrCat(path, ": ", why));
  };
  if (absl::StartsWith(*bytes, "HWUSER1")) {  // the byte layout of the 2026-12 builds
    StateReader r(*bytes);
    char magic[8];
    r.Raw(magic, 8);
    uint64_t n = 0;
    r.Get(&n);
    for (uint64_t i = 0; i < n && !r.failed(); ++i) {
      std::string user;
      UserState u;
      r.Get(&user);
      r.Get(&u);
      users[user] = u;
    }
    if (r.failed() || !r.at_end()) return corrupt("corrupt or truncated");
    return users;
  }
  v1::UsersFile f;
  if (!f.ParseFromString(*bytes)) return corrupt("not a users file, or truncated");
  if (f.format_version() != kUsersFileVersion)
    return corrupt(absl::StrCat("format_version ", f.format_version(),
                                " is not one this build reads (", kUsersFileVersion, ")"));
  for (const v1::UserEntry& e : f.users()) {
    UserState u;
    if (!DecodeUserState(e.state(), &u).ok())
      return corrupt(absl::StrCat("user '", e.user(), "': corrupt"));
    users[e.user()] = u;
  }
  return users;
}

}  // namespace headway::server
