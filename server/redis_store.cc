#include "server/redis_store.h"

#include <hiredis/hiredis.h>

#include <algorithm>
#include <cmath>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace headway::server {
namespace {

// The scripts. Every session has a lease (KEYS "lease", expiring after the
// lease TTL) and an owner record: the last lease granted, or "released" /
// "removed" once let go (it outlives the lease, so that a late write under
// an expired or released lease can be told from one whose holder simply
// could not reach the store in time). ARGV[3] is how long owner records and
// fencing counters are kept (ms; 0: for ever): past the session's own TTL
// there is nothing left to protect.
constexpr char kPrelude[] = R"lua(
local function keep(key, value)
  if ARGV[3] == '0' then redis.call('SET', key, value)
  else redis.call('SET', key, value, 'PX', ARGV[3]) end
end
-- KEYS[1] lease, KEYS[2] owner; ARGV[1] lease, ARGV[2] ttl ms. 1: held
-- (renewed, or taken back after it expired while its holder could not
-- reach the store, nobody having had it since); 3: taken back after the
-- store lost it (no owner record: the session's record may be gone too);
-- 0: another replica's, or let go.
local function hold()
  local cur = redis.call('GET', KEYS[1])
  if cur == ARGV[1] then
    redis.call('PEXPIRE', KEYS[1], ARGV[2])
    return 1
  end
  if cur then return 0 end
  local owner = redis.call('GET', KEYS[2])
  if owner and owner ~= ARGV[1] then return 0 end
  redis.call('SET', KEYS[1], ARGV[1], 'PX', ARGV[2])
  keep(KEYS[2], ARGV[1])
  if owner then return 1 end
  return 3
end
)lua";

// KEYS: lease, owner, want, fence. ARGV: replica, ttl ms, keep ms. {1,
// lease} when taken, {0, holder} when another replica holds it (which is
// then asked to hand it over). A lease of this same replica is a leftover
// (the service asks only for sessions it does not hold): taken afresh.
constexpr char kAcquireBody[] = R"lua(
local cur = redis.call('GET', KEYS[1])
if cur and string.sub(cur, 1, #ARGV[1] + 1) ~= ARGV[1] .. ' ' then
  redis.call('SET', KEYS[3], ARGV[1], 'PX', ARGV[2])
  return {0, cur}
end
local v = ARGV[1] .. ' ' .. redis.call('INCR', KEYS[4])
if ARGV[3] ~= '0' then redis.call('PEXPIRE', KEYS[4], ARGV[3]) end
redis.call('SET', KEYS[1], v, 'PX', ARGV[2])
keep(KEYS[2], v)
redis.call('DEL', KEYS[3])
return {1, v}
)lua";

// KEYS: lease, owner, want. ARGV: lease, ttl ms, keep ms. hold()'s answer,
// or 2: held, but another replica asks for it.
constexpr char kRenewBody[] = R"lua(
local h = hold()
if h ~= 0 and redis.call('EXISTS', KEYS[3]) == 1 then return 2 end
return h
)lua";

// KEYS: lease, owner, session. ARGV: lease, ttl ms, keep ms, bytes, session
// ttl ms (0: none). hold()'s answer; written unless 0.
constexpr char kSaveBody[] = R"lua(
local h = hold()
if h == 0 then return 0 end
if ARGV[5] == '0' then
  redis.call('SET', KEYS[3], ARGV[4])
else
  redis.call('SET', KEYS[3], ARGV[4], 'PX', ARGV[5])
end
return h
)lua";

// KEYS: lease, owner, session. ARGV: lease, ttl ms, keep ms. Deletes the
// session and lets go of its lease, if this lease is the last one granted
// (held, or expired untaken: the store was down when the session ended).
constexpr char kRemoveBody[] = R"lua(
local cur = redis.call('GET', KEYS[1])
local owner = redis.call('GET', KEYS[2])
if cur == ARGV[1] or (not cur and (not owner or owner == ARGV[1])) then
  redis.call('DEL', KEYS[3], KEYS[1])
  keep(KEYS[2], 'removed')
  return 1
end
return 0
)lua";

// KEYS: lease, owner. ARGV: lease, ttl ms, keep ms.
constexpr char kReleaseBody[] = R"lua(
if redis.call('GET', KEYS[1]) == ARGV[1] then
  redis.call('DEL', KEYS[1])
  keep(KEYS[2], 'released')
end
return 1
)lua";

std::string Script(const char* body) { return absl::StrCat(kPrelude, body); }

std::string Key(const char* kind, const std::string& digest) {
  return absl::StrCat("headway:", kind, ":", digest);
}

int64_t Ms(double s) { return static_cast<int64_t>(std::llround(s * 1000)); }

timeval Timeval(double s) {
  timeval tv;
  tv.tv_sec = static_cast<time_t>(s);
  tv.tv_usec = static_cast<suseconds_t>((s - static_cast<double>(tv.tv_sec)) * 1e6);
  return tv;
}

absl::Status LostLease(const std::string& what) {
  return absl::FailedPreconditionError(
      absl::StrCat(what, ": the session's lease is no longer this replica's"));
}

}  // namespace

struct RedisSessionStore::Reply {
  int type = 0;  // REDIS_REPLY_*
  std::string str;
  long long integer = 0;
  std::vector<Reply> elements;

  static Reply From(const redisReply* r) {
    Reply out;
    out.type = r->type;
    if (r->str != nullptr) out.str.assign(r->str, r->len);
    out.integer = r->integer;
    for (size_t i = 0; i < r->elements; ++i) out.elements.push_back(From(r->element[i]));
    return out;
  }
  absl::Status AsError() const {
    if (type != REDIS_REPLY_ERROR) return absl::OkStatus();
    // A store that is starting (replaying its append-only file), busy, out
    // of memory or read-only for now: down for a while, not a bug.
    for (const char* transient : {"LOADING", "BUSY", "OOM", "READONLY", "MASTERDOWN", "TRYAGAIN"})
      if (absl::StartsWith(str, transient))
        return absl::UnavailableError(absl::StrCat("redis: ", str));
    return absl::InternalError(absl::StrCat("redis: ", str));
  }
};

class RedisSessionStore::Connection {
 public:
  explicit Connection(redisContext* c) : c_(c) {}
  ~Connection() { redisFree(c_); }
  redisContext* get() { return c_; }

 private:
  redisContext* c_;
};

bool RedisStoreOptions::IsValid(std::string* error) const {
  auto bad = [error](const std::string& m) {
    *error = m;
    return false;
  };
  if (host.empty()) return bad("store: no host");
  if (port < 1 || port > 65535) return bad(absl::StrCat("store: port ", port, " is not 1-65535"));
  if (db < 0 || db > 1000000) return bad(absl::StrCat("store: database ", db, " is not >= 0"));
  if (replica.empty() || replica.find(' ') != std::string::npos || replica.size() > 200)
    return bad("replica_id: must be 1-200 characters without spaces");
  if (!(lease_ttl_s >= 1 && lease_ttl_s <= 3600))
    return bad(absl::StrCat("lease_ttl_s: must be in [1, 3600] seconds, got ", lease_ttl_s));
  if (!(timeout_s > 0 && timeout_s <= 60))
    return bad(absl::StrCat("store_timeout_s: must be in (0, 60] seconds, got ", timeout_s));
  if (!(session_ttl_s >= 0 && std::isfinite(session_ttl_s)))
    return bad(absl::StrCat("session ttl: must be >= 0 seconds, got ", session_ttl_s));
  return true;
}

absl::Status ParseRedisUrl(const std::string& url, RedisStoreOptions* o) {
  const std::string kScheme = "redis://";
  auto bad = [&url](absl::string_view why) {
    return absl::InvalidArgumentError(
        absl::StrCat("store: '", url, "' ", why, " (expected redis://HOST:PORT[/DB])"));
  };
  if (url.rfind(kScheme, 0) != 0) return bad("is not a redis:// address");
  std::string rest = url.substr(kScheme.size());
  o->db = 0;
  if (const size_t slash = rest.find('/'); slash != std::string::npos) {
    if (!absl::SimpleAtoi(rest.substr(slash + 1), &o->db) || o->db < 0)
      return bad("has a database that is not a number >= 0");
    rest.resize(slash);
  }
  const size_t colon = rest.rfind(':');
  if (colon == std::string::npos || colon == 0) return bad("has no HOST:PORT");
  o->host = rest.substr(0, colon);
  if (!absl::SimpleAtoi(rest.substr(colon + 1), &o->port) || o->port < 1 || o->port > 65535)
    return bad("has a port that is not 1-65535");
  return absl::OkStatus();
}

RedisSessionStore::RedisSessionStore(RedisStoreOptions options) : options_(std::move(options)) {}

std::string RedisSessionStore::Keep() const {
  // A session's owner record and fence outlive its record by a lease.
  return options_.session_ttl_s > 0
             ? absl::StrCat(Ms(options_.session_ttl_s) + Ms(options_.lease_ttl_s))
             : std::string("0");
}
RedisSessionStore::~RedisSessionStore() = default;

std::unique_ptr<RedisSessionStore::Connection> RedisSessionStore::Borrow(absl::Status* error,
                                                                         bool* reused) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (!idle_.empty()) {
      std::unique_ptr<Connection> c = std::move(idle_.back());
      idle_.pop_back();
      *reused = true;
      return c;
    }
    if (std::chrono::steady_clock::now() < down_until_) {
      *error = down_error_;
      return nullptr;
    }
  }
  const timeval tv = Timeval(options_.timeout_s);
  redisContext* raw = redisConnectWithTimeout(options_.host.c_str(), options_.port, tv);
  std::unique_ptr<Connection> c;
  absl::Status st;
  if (raw == nullptr) {
    st = absl::UnavailableError("redis: cannot allocate a connection");
  } else {
    c = std::make_unique<Connection>(raw);
    if (raw->err != 0) {
      st = absl::UnavailableError(
          absl::StrCat("redis ", options_.host, ":", options_.port, ": ", raw->errstr));
    } else if (redisSetTimeout(raw, tv) != REDIS_OK) {
      st = absl::UnavailableError("redis: cannot set the timeout");
    } else if (options_.db != 0) {
      const std::string db = absl::StrCat(options_.db);
      const char* argv[] = {"SELECT", db.c_str()};
      const size_t len[] = {6, db.size()};
      auto* r = static_cast<redisReply*>(redisCommandArgv(raw, 2, argv, len));
      if (r == nullptr || r->type == REDIS_REPLY_ERROR)
        st = absl::UnavailableError(
            absl::StrCat("redis: SELECT ", db, ": ", r != nullptr ? r->str : raw->errstr));
      if (r != nullptr) freeReplyObject(r);
    }
  }
  if (!st.ok()) {
    MarkDown(st);
    *error = st;
    return nullptr;
  }
  return c;
}

void RedisSessionStore::Return(std::unique_ptr<Connection> c) {
  std::lock_guard<std::mutex> lock(mu_);
  idle_.push_back(std::move(c));
}

absl::StatusOr<std::vector<RedisSessionStore::Reply>> RedisSessionStore::Run(
    const std::vector<std::vector<std::string>>& commands) {
  const auto started = std::chrono::steady_clock::now();
  absl::Status error;
  std::vector<Reply> replies;
  // A pooled connection may have died with a restarted store: when it fails
  // before any reply, the commands go once more on a fresh one.
  for (int attempt = 0; attempt < 2; ++attempt) {
    error = absl::OkStatus();
    replies.clear();
    bool reused = false;
    std::unique_ptr<Connection> c = Borrow(&error, &reused);
    if (!c) break;
    std::vector<const char*> argv;
    std::vector<size_t> len;
    for (const std::vector<std::string>& cmd : commands) {
      argv.clear();
      len.clear();
      for (const std::string& a : cmd) {
        argv.push_back(a.data());
        len.push_back(a.size());
      }
      redisAppendCommandArgv(c->get(), static_cast<int>(argv.size()), argv.data(), len.data());
    }
    for (size_t i = 0; i < commands.size() && error.ok(); ++i) {
      void* raw = nullptr;
      if (redisGetReply(c->get(), &raw) != REDIS_OK || raw == nullptr) {
        error = absl::UnavailableError(absl::StrCat("redis: ", c->get()->errstr));
        break;
      }
      replies.push_back(Reply::From(static_cast<redisReply*>(raw)));
      freeReplyObject(raw);
    }
    if (error.ok()) {
      Return(std::move(c));
      break;
    }
    // A broken connection is dropped. One from the pool that failed before
    // any reply: the others are likely as stale; try a fresh one. Otherwise
    // (a timeout, a reset) the next calls fail at once for a while, as after
    // a refused connect.
    if (reused && replies.empty() && attempt == 0) {
      std::lock_guard<std::mutex> lock(mu_);
      idle_.clear();
      continue;
    }
    MarkDown(error);
    break;
  }
  ++counters_.calls;
  if (!error.ok()) ++counters_.errors;
  counters_.latency.Record(
      std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count());
  if (!error.ok()) return error;
  return replies;
}

void RedisSessionStore::MarkDown(const absl::Status& error) {
  std::lock_guard<std::mutex> lock(mu_);
  down_until_ = std::chrono::steady_clock::now() + std::chrono::milliseconds(500);
  down_error_ = error;
}

absl::Status RedisSessionStore::Ping() {
  absl::StatusOr<std::vector<Reply>> r = Run({{"PING"}});
  return r.ok() ? (*r)[0].AsError() : r.status();
}

std::vector<absl::Status> RedisSessionStore::Save(const std::vector<SessionRecord>& records) {
  std::vector<absl::Status> out(records.size());
  const std::string ttl = absl::StrCat(Ms(options_.session_ttl_s));
  const std::string lease_ttl = absl::StrCat(Ms(options_.lease_ttl_s));
  // Pipelined a few at a time: a round of thousands of ~60 KiB snapshots
  // must not sit in one output buffer.
  constexpr size_t kChunk = 32;
  for (size_t begin = 0; begin < records.size(); begin += kChunk) {
    const size_t end = std::min(records.size(), begin + kChunk);
    std::vector<std::vector<std::string>> commands;
    for (size_t i = begin; i < end; ++i) {
      const SessionRecord& r = records[i];
      const std::string d = SessionDigest(r.user, r.id);
      commands.push_back({"EVAL", Script(kSaveBody), "3", Key("lease", d), Key("owner", d),
                          Key("session", d), r.lease, lease_ttl, Keep(), EncodeSession(r), ttl});
    }
    absl::StatusOr<std::vector<Reply>> replies = Run(commands);
    for (size_t i = begin; i < end; ++i) {
      if (!replies.ok()) {
        out[i] = replies.status();
      } else if (absl::Status st = (*replies)[i - begin].AsError(); !st.ok()) {
        out[i] = st;
      } else if ((*replies)[i - begin].integer == 0) {
        out[i] = LostLease(absl::StrCat("session '", records[i].id, "'"));
      }
    }
    // A store that is down fails every chunk the same way, each after its
    // timeout: the round stops at the first.
    if (!replies.ok()) {
      for (size_t i = end; i < records.size(); ++i) out[i] = replies.status();
      break;
    }
  }
  return out;
}

absl::Status RedisSessionStore::Remove(const std::string& user, const std::string& id,
                                       const std::string& lease) {
  const std::string d = SessionDigest(user, id);
  absl::StatusOr<std::vector<Reply>> r =
      Run({{"EVAL", Script(kRemoveBody), "3", Key("lease", d), Key("owner", d), Key("session", d),
            lease, absl::StrCat(Ms(options_.lease_ttl_s)), Keep()}});
  if (!r.ok()) return r.status();
  if (absl::Status st = (*r)[0].AsError(); !st.ok()) return st;
  return (*r)[0].integer == 1 ? absl::OkStatus()
                              : LostLease(absl::StrCat("removing session '", id, "'"));
}

absl::Status RedisSessionStore::SaveUsers(const std::map<std::string, UserState>& users) {
  if (users.empty()) return absl::OkStatus();
  std::vector<std::vector<std::string>> commands;
  for (const auto& [user, u] : users)
    commands.push_back({"SET", Key("user", user), EncodeUserState(u)});
  absl::StatusOr<std::vector<Reply>> r = Run(commands);
  if (!r.ok()) return r.status();
  for (const Reply& reply : *r)
    if (absl::Status st = reply.AsError(); !st.ok()) return st;
  return absl::OkStatus();
}

absl::StatusOr<std::string> RedisSessionStore::Acquire(const std::string& user,
                                                       const std::string& id) {
  const std::string d = SessionDigest(user, id);
  absl::StatusOr<std::vector<Reply>> r =
      Run({{"EVAL", Script(kAcquireBody), "4", Key("lease", d), Key("owner", d), Key("want", d),
            Key("fence", d), options_.replica, absl::StrCat(Ms(options_.lease_ttl_s)), Keep()}});
  if (!r.ok()) return r.status();
  const Reply& reply = (*r)[0];
  if (absl::Status st = reply.AsError(); !st.ok()) return st;
  if (reply.elements.size() != 2) return absl::InternalError("redis: unexpected acquire reply");
  if (reply.elements[0].integer != 1) {
    const std::string& holder = reply.elements[1].str;
    return absl::AbortedError(absl::StrCat("session '", id, "' is held by replica ",
                                           holder.substr(0, holder.rfind(' ')),
                                           ", which was asked to hand it over; retry in a moment"));
  }
  ++counters_.leases_acquired;
  return reply.elements[1].str;
}

std::vector<absl::Status> RedisSessionStore::Renew(const std::vector<LeaseKey>& leases) {
  std::vector<absl::Status> out(leases.size());
  if (leases.empty()) return out;
  std::vector<std::vector<std::string>> commands;
  commands.reserve(leases.size());
  const std::string ttl = absl::StrCat(Ms(options_.lease_ttl_s));
  for (const LeaseKey& l : leases) {
    const std::string d = SessionDigest(l.user, l.id);
    commands.push_back({"EVAL", Script(kRenewBody), "3", Key("lease", d), Key("owner", d),
                        Key("want", d), l.lease, ttl, Keep()});
  }
  absl::StatusOr<std::vector<Reply>> replies = Run(commands);
  for (size_t i = 0; i < leases.size(); ++i) {
    if (!replies.ok()) {
      out[i] = replies.status();
    } else if (absl::Status st = (*replies)[i].AsError(); !st.ok()) {
      out[i] = st;
    } else if ((*replies)[i].integer == 0) {
      out[i] = LostLease(absl::StrCat("session '", leases[i].id, "'"));
    } else if ((*replies)[i].integer == 2) {
      out[i] = absl::AbortedError(
          absl::StrCat("session '", leases[i].id, "' is wanted by another replica"));
    } else if ((*replies)[i].integer == 3) {
      out[i] = absl::DataLossError(absl::StrCat(
          "session '", leases[i].id, "': the store had lost its lease (and maybe its record)"));
    }
  }
  return out;
}

absl::Status RedisSessionStore::Release(const std::string& user, const std::string& id,
                                        const std::string& lease) {
  const std::string d = SessionDigest(user, id);
  absl::StatusOr<std::vector<Reply>> r =
      Run({{"EVAL", Script(kReleaseBody), "2", Key("lease", d), Key("owner", d), lease,
            absl::StrCat(Ms(options_.lease_ttl_s)), Keep()}});
  if (!r.ok()) return r.status();
  return (*r)[0].AsError();
}

absl::StatusOr<SessionRecord> RedisSessionStore::Load(const std::string& user,
                                                      const std::string& id) {
  const std::string key = Key("session", SessionDigest(user, id));
  absl::StatusOr<std::vector<Reply>> r = Run({{"GET", key}});
  if (!r.ok()) return r.status();
  const Reply& reply = (*r)[0];
  if (absl::Status st = reply.AsError(); !st.ok()) return st;
  if (reply.type == REDIS_REPLY_NIL) return absl::NotFoundError(absl::StrCat("no ", key));
  if (reply.str.size() > kMaxValueBytes)
    return absl::DataLossError(
        absl::StrCat(key, ": ", reply.str.size(), " bytes, more than any session writes"));
  SessionRecord rec;
  if (absl::Status st = DecodeSession(reply.str, &rec); !st.ok())
    return absl::DataLossError(absl::StrCat(key, ": ", st.message()));
  if (rec.user != user || rec.id != id)
    return absl::DataLossError(absl::StrCat(key, ": holds another session"));
  return rec;
}

absl::StatusOr<UserState> RedisSessionStore::LoadUser(const std::string& user) {
  const std::string key = Key("user", user);
  absl::StatusOr<std::vector<Reply>> r = Run({{"GET", key}});
  if (!r.ok()) return r.status();
  const Reply& reply = (*r)[0];
  if (absl::Status st = reply.AsError(); !st.ok()) return st;
  if (reply.type == REDIS_REPLY_NIL) return absl::NotFoundError(absl::StrCat("no ", key));
  UserState u;
  if (absl::Status st = DecodeUserState(reply.str, &u); !st.ok())
    return absl::DataLossError(absl::StrCat(key, ": ", st.message()));
  return u;
}

}  // namespace headway::server
