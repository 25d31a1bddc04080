// The Redis store against a real redis-server on loopback: leases and their
// fencing, hand-over requests, expiry, a store that goes down and comes
// back (with or without its data), users, and damaged values.
#include "server/redis_store.h"

#include <thread>

#include "gtest/gtest.h"
#include "tests/server/redis_fixture.h"
#include "tests/test_util.h"

namespace headway::server {
namespace {

SessionRecord Record(const std::string& user, const std::string& id, uint64_t seq,
                     const std::string& lease) {
  SessionRecord r;
  r.user = user;
  r.id = id;
  r.map_id = "office";
  r.last_acked_seq = seq;
  r.samples = 100 * seq;
  r.pipeline = "pipeline bytes " + std::to_string(seq);
  PositionEstimate e;
  e.step = 4;
  e.x_m = 2.5;
  r.recent = {{seq, {e}}};
  r.lease = lease;
  return r;
}

RedisStoreOptions Options(int port, const std::string& replica, double ttl_s = 1) {
  RedisStoreOptions o;
  o.port = port;
  o.replica = replica;
  o.lease_ttl_s = ttl_s;
  o.timeout_s = 0.5;
  return o;
}

TEST(RedisUrlTest, ParsesHostPortAndDatabaseAndNamesWhatIsWrong) {
  RedisStoreOptions o;
  ASSERT_TRUE(ParseRedisUrl("redis://redis.internal:6380/3", &o).ok());
  EXPECT_EQ(o.host, "redis.internal");
  EXPECT_EQ(o.port, 6380);
  EXPECT_EQ(o.db, 3);
  ASSERT_TRUE(ParseRedisUrl("redis://127.0.0.1:6379", &o).ok());
  EXPECT_EQ(o.db, 0);
  for (const char* bad : {"http://h:1", "redis://h", "redis://:6379", "redis://h:0",
                          "redis://h:70000", "redis://h:1/x", "redis://h:1/-2"}) {
    const absl::Status st = ParseRedisUrl(bad, &o);
    EXPECT_TRUE(absl::IsInvalidArgument(st)) << bad;
    EXPECT_NE(st.message().find(bad), std::string::npos) << st;
  }
  o = Options(6379, "");
  std::string error;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("replica_id"), std::string::npos) << error;
  o.replica = "a";
  o.lease_ttl_s = 0.1;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("lease_ttl_s"), std::string::npos) << error;
}

class RedisStoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    redis_ = std::make_unique<testing::RedisServer>(testing::ScratchDir(), /*persistent=*/false);
    ASSERT_TRUE(redis_->Start());
  }
  std::unique_ptr<testing::RedisServer> redis_;
};

TEST_F(RedisStoreTest, OneReplicaHoldsASessionAndHandsItOverWhenAsked) {
  RedisSessionStore a(Options(redis_->port(), "a")), b(Options(redis_->port(), "b"));
  absl::StatusOr<std::string> la = a.Acquire("alice", "s1");
  ASSERT_TRUE(la.ok()) << la.status();
  ASSERT_TRUE(a.Save({Record("alice", "s1", 7, *la)})[0].ok());
  // b is refused, and its request reaches a at the next renewal.
  absl::StatusOr<std::string> refused = b.Acquire("alice", "s1");
  EXPECT_TRUE(absl::IsAborted(refused.status())) << refused.status();
  EXPECT_NE(refused.status().message().find("replica a"), std::string::npos) << refused.status();
  EXPECT_TRUE(absl::IsAborted(a.Renew({{"alice", "s1", *la}})[0]));
  // Another user's session of the same id is another lease.
  EXPECT_TRUE(b.Acquire("bob", "s1").ok());
  // a lets go; b takes it and reads what a wrote.
  ASSERT_TRUE(a.Release("alice", "s1", *la).ok());
  absl::StatusOr<std::string> lb = b.Acquire("alice", "s1");
  ASSERT_TRUE(lb.ok()) << lb.status();
  EXPECT_NE(*lb, *la);
  absl::StatusOr<SessionRecord> r = b.Load("alice", "s1");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->last_acked_seq, 7u);
  EXPECT_EQ(r->pipeline, "pipeline bytes 7");
  ASSERT_EQ(r->recent.size(), 1u);
  EXPECT_EQ(r->recent[0].second[0].x_m, 2.5);
  // a's old lease writes nothing any more: the fencing check.
  EXPECT_TRUE(absl::IsFailedPrecondition(a.Save({Record("alice", "s1", 9, *la)})[0]));
  EXPECT_TRUE(absl::IsFailedPrecondition(a.Remove("alice", "s1", *la)));
  EXPECT_TRUE(absl::IsFailedPrecondition(a.Renew({{"alice", "s1", *la}})[0]));
  EXPECT_EQ(b.Load("alice", "s1")->last_acked_seq, 7u);
  EXPECT_TRUE(b.Renew({{"alice", "s1", *lb}})[0].ok());
  ASSERT_TRUE(b.Remove("alice", "s1", *lb).ok());
  EXPECT_TRUE(absl::IsNotFound(b.Load("alice", "s1").status()));
}

TEST_F(RedisStoreTest, AnExpiredLeaseGoesToTheNextReplicaAndFencesTheOldHolder) {
  RedisSessionStore a(Options(redis_->port(), "a")), b(Options(redis_->port(), "b"));
  absl::StatusOr<std::string> la = a.Acquire("alice", "s1");
  ASSERT_TRUE(la.ok());
  EXPECT_FALSE(b.Acquire("alice", "s1").ok());
  // a stops renewing (paused, killed): after the TTL, b may take it.
  std::this_thread::sleep_for(std::chrono::milliseconds(1300));
  absl::StatusOr<std::string> lb = b.Acquire("alice", "s1");
  ASSERT_TRUE(lb.ok()) << lb.status();
  EXPECT_TRUE(absl::IsFailedPrecondition(a.Renew({{"alice", "s1", *la}})[0]));
  EXPECT_TRUE(absl::IsFailedPrecondition(a.Save({Record("alice", "s1", 3, *la)})[0]));
  EXPECT_TRUE(b.Save({Record("alice", "s1", 4, *lb)})[0].ok());
}

TEST_F(RedisStoreTest, ALeaseThatExpiredUntakenIsRenewedByItsHolder) {
  RedisSessionStore a(Options(redis_->port(), "a")), b(Options(redis_->port(), "b"));
  absl::StatusOr<std::string> la = a.Acquire("alice", "s1");
  ASSERT_TRUE(la.ok());
  std::this_thread::sleep_for(std::chrono::milliseconds(1300));  // a store outage, say
  EXPECT_TRUE(a.Renew({{"alice", "s1", *la}})[0].ok());
  EXPECT_FALSE(b.Acquire("alice", "s1").ok());  // a holds it again
  EXPECT_TRUE(a.Save({Record("alice", "s1", 3, *la)})[0].ok());
}

TEST_F(RedisStoreTest, ADownStoreFailsEveryCallAndItsLeasesComeBackWithIt) {
  RedisSessionStore a(Options(redis_->port(), "a", /*ttl_s=*/10));
  absl::StatusOr<std::string> la = a.Acquire("alice", "s1");
  ASSERT_TRUE(la.ok());
  ASSERT_TRUE(a.Save({Record("alice", "s1", 1, *la)})[0].ok());
  redis_->Stop();
  EXPECT_TRUE(absl::IsUnavailable(a.Save({Record("alice", "s1", 2, *la)})[0]));
  EXPECT_TRUE(absl::IsUnavailable(a.Renew({{"alice", "s1", *la}})[0]));
  EXPECT_TRUE(absl::IsUnavailable(a.Acquire("bob", "s1").status()));
  EXPECT_TRUE(absl::IsUnavailable(a.Load("alice", "s1").status()));
  EXPECT_TRUE(absl::IsUnavailable(a.Ping()));
  // Back without its data (no persistence here): the holder's leases are
  // re-established at the next renewal and its writes go through again.
  ASSERT_TRUE(redis_->Start());
  std::this_thread::sleep_for(std::chrono::milliseconds(600));  // past the fail-fast window
  EXPECT_TRUE(a.Ping().ok());
  // Taken back, and told that the record may be gone with the rest.
  EXPECT_TRUE(absl::IsDataLoss(a.Renew({{"alice", "s1", *la}})[0]));
  EXPECT_TRUE(a.Renew({{"alice", "s1", *la}})[0].ok());
  EXPECT_TRUE(a.Save({Record("alice", "s1", 3, *la)})[0].ok());
  EXPECT_EQ(a.Load("alice", "s1")->last_acked_seq, 3u);
  EXPECT_GT(a.counters()->errors.load(), 0u);
  EXPECT_GT(a.counters()->calls.load(), a.counters()->errors.load());
  EXPECT_EQ(a.counters()->latency.count(), a.counters()->calls.load());
}

// A round larger than one pipelined chunk, with one record whose lease is
// another replica's in the middle: every other record is written.
TEST_F(RedisStoreTest, ALargeRoundIsWrittenWholeAndRefusesOnlyTheFencedRecord) {
  RedisSessionStore a(Options(redis_->port(), "a")), b(Options(redis_->port(), "b"));
  std::vector<SessionRecord> round;
  for (int i = 0; i < 70; ++i) {
    const std::string id = "s" + std::to_string(i);
    absl::StatusOr<std::string> lease = a.Acquire("alice", id);
    ASSERT_TRUE(lease.ok());
    round.push_back(Record("alice", id, static_cast<uint64_t>(i + 1), *lease));
  }
  ASSERT_TRUE(a.Release("alice", "s40", round[40].lease).ok());
  ASSERT_TRUE(b.Acquire("alice", "s40").ok());
  const std::vector<absl::Status> saved = a.Save(round);
  ASSERT_EQ(saved.size(), 70u);
  for (int i = 0; i < 70; ++i) {
    const std::string id = "s" + std::to_string(i);
    if (i == 40) {
      EXPECT_TRUE(absl::IsFailedPrecondition(saved[i])) << saved[i];
      EXPECT_TRUE(absl::IsNotFound(a.Load("alice", id).status()));
    } else {
      ASSERT_TRUE(saved[i].ok()) << i << ": " << saved[i];
      EXPECT_EQ(a.Load("alice", id)->last_acked_seq, static_cast<uint64_t>(i + 1));
    }
  }
}

// A renewal or a save still in flight when its lease was released (a
// drain, a session's end) must not take the lease back.
TEST_F(RedisStoreTest, AReleasedLeaseIsNotTakenBackByALateWrite) {
  RedisSessionStore a(Options(redis_->port(), "a")), b(Options(redis_->port(), "b"));
  absl::StatusOr<std::string> la = a.Acquire("alice", "s1");
  ASSERT_TRUE(la.ok());
  ASSERT_TRUE(a.Save({Record("alice", "s1", 5, *la)})[0].ok());
  ASSERT_TRUE(a.Release("alice", "s1", *la).ok());
  EXPECT_TRUE(absl::IsFailedPrecondition(a.Renew({{"alice", "s1", *la}})[0]));
  EXPECT_TRUE(absl::IsFailedPrecondition(a.Save({Record("alice", "s1", 6, *la)})[0]));
  EXPECT_TRUE(b.Acquire("alice", "s1").ok());  // free at once
  EXPECT_EQ(b.Load("alice", "s1")->last_acked_seq, 5u);
}

// A removal retried after the store came back, under a lease that expired
// meanwhile, spares the record of a replica that took the session since.
TEST_F(RedisStoreTest, ARemovalUnderAnExpiredLeaseSparesTheNextHoldersRecord) {
  RedisSessionStore a(Options(redis_->port(), "a")), b(Options(redis_->port(), "b"));
  absl::StatusOr<std::string> la = a.Acquire("alice", "s1");
  ASSERT_TRUE(la.ok());
  std::this_thread::sleep_for(std::chrono::milliseconds(1300));
  absl::StatusOr<std::string> lb = b.Acquire("alice", "s1");
  ASSERT_TRUE(lb.ok());
  ASSERT_TRUE(b.Save({Record("alice", "s1", 8, *lb)})[0].ok());
  ASSERT_TRUE(b.Release("alice", "s1", *lb).ok());  // b drained: the record stays for the next
  EXPECT_TRUE(absl::IsFailedPrecondition(a.Remove("alice", "s1", *la)));
  EXPECT_EQ(a.Load("alice", "s1")->last_acked_seq, 8u);
  // Its own expired lease, untaken, a removal may use.
  absl::StatusOr<std::string> la2 = a.Acquire("alice", "s2");
  ASSERT_TRUE(a.Save({Record("alice", "s2", 1, *la2)})[0].ok());
  std::this_thread::sleep_for(std::chrono::milliseconds(1300));
  EXPECT_TRUE(a.Remove("alice", "s2", *la2).ok());
  EXPECT_TRUE(absl::IsNotFound(a.Load("alice", "s2").status()));
  EXPECT_TRUE(b.Acquire("alice", "s2").ok());  // and the lease is free
}

TEST_F(RedisStoreTest, UsersAreStoredOneByOne) {
  RedisSessionStore a(Options(redis_->port(), "a")), b(Options(redis_->port(), "b"));
  UserState alice, bob;
  alice.step_model.gamma_m = 0.11;
  bob.step_model.gamma_m = 0.22;
  ASSERT_TRUE(a.SaveUsers({{"alice", alice}}).ok());
  ASSERT_TRUE(b.SaveUsers({{"bob", bob}}).ok());  // does not touch alice
  EXPECT_EQ(b.LoadUser("alice")->step_model.gamma_m, 0.11);
  EXPECT_EQ(a.LoadUser("bob")->step_model.gamma_m, 0.22);
  EXPECT_TRUE(absl::IsNotFound(a.LoadUser("carol").status()));
}

TEST_F(RedisStoreTest, DamagedValuesAreRefusedByKey) {
  RedisSessionStore a(Options(redis_->port(), "a"));
  const std::string d = SessionDigest("alice", "s1");
  ASSERT_EQ(redis_->Command({"SET", "headway:session:" + d, "not a session"}), "OK");
  absl::StatusOr<SessionRecord> r = a.Load("alice", "s1");
  EXPECT_TRUE(absl::IsDataLoss(r.status())) << r.status();
  EXPECT_NE(r.status().message().find("headway:session:" + d), std::string::npos) << r.status();
  // Another session's record under this key (a digest collision or a
  // hand-made copy) is not taken for this one.
  absl::StatusOr<std::string> la = a.Acquire("bob", "s2");
  ASSERT_TRUE(a.Save({Record("bob", "s2", 5, *la)})[0].ok());
  const std::string bobs =
      redis_->Command({"GET", "headway:session:" + SessionDigest("bob", "s2")});
  ASSERT_EQ(redis_->Command({"SET", "headway:session:" + d, bobs}), "OK");
  EXPECT_TRUE(absl::IsDataLoss(a.Load("alice", "s1").status()));
  ASSERT_EQ(redis_->Command({"SET", "headway:user:carol", "\x01garbage"}), "OK");
  EXPECT_TRUE(absl::IsDataLoss(a.LoadUser("carol").status()));
}

}  // namespace
}  // namespace headway::server
