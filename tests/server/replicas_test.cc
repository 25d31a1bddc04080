// Several replicas on one Redis store, each a real Positioning service on a
// real gRPC server on loopback, with the real replay client: a crashed
// replica's session resumes on another with the uninterrupted track, a
// replica hands a session over when another asks for it, and a store outage
// stops durability, not positioning.
#include <atomic>
#include <thread>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "server/http_listener.h"

#include "tests/server/redis_fixture.h"
#include "tests/server/service_fixture.h"
#include "tests/test_util.h"

// Last: its macros trip over Eigen's headers when before them.
#include <httplib.h>  // NOLINT(build/include_order)

namespace headway::server {
namespace {

// The value of an unlabelled sample `name` in a Prometheus text page; -1
// when absent.
double Sample(const std::string& page, const std::string& name) {
  for (absl::string_view line : absl::StrSplit(page, '\n')) {
    if (!absl::ConsumePrefix(&line, name) || !absl::ConsumePrefix(&line, " ")) continue;
    double v = 0;
    return absl::SimpleAtod(line, &v) ? v : -1;
  }
  return -1;
}

struct Replica {
  std::unique_ptr<PositioningService> service;
  std::unique_ptr<grpc::Server> server;
  int port = 0;

  std::shared_ptr<grpc::Channel> Channel() const {
    return grpc::CreateChannel(absl::StrCat("127.0.0.1:", port),
                               grpc::InsecureChannelCredentials());
  }
  // kill -9 as far as the store can tell: no last snapshot, no lease
  // released; the streams die.
  void Crash() {
    server->Shutdown(std::chrono::system_clock::now());
    server.reset();
    service.reset();
  }
};

class ReplicasTest : public PositioningServiceTest {
 protected:
  void SetUp() override {
    redis_ = std::make_unique<testing::RedisServer>(testing::ScratchDir(), /*persistent=*/true);
    ASSERT_TRUE(redis_->Start());
  }
  void TearDown() override {}

  RedisStoreOptions StoreOptions(const std::string& name) const {
    RedisStoreOptions r;
    r.port = redis_->port();
    r.replica = name;
    r.lease_ttl_s = 1;
    r.timeout_s = 0.5;
    return r;
  }
  std::unique_ptr<Replica> StartReplica(const std::string& name, double lease_ttl_s = 1,
                                        double store_timeout_s = 0.5) {
    ServiceOptions o;
    o.tokens = {{"tok-alice", "alice"}};
    o.pipeline = PipelineOptions::ForFilter(FilterKind::kMpf);
    o.redis = StoreOptions(name);
    o.redis->lease_ttl_s = lease_ttl_s;
    o.redis->timeout_s = store_timeout_s;
    o.worker_threads = 1;  // what a slow store must not take from the sessions
    o.snapshot_interval_s = 1;
    std::map<std::string, std::unique_ptr<ServedMap>> maps;
    maps["office"] = std::make_unique<ServedMap>(sim::OfficeFloorMap());
    auto r = std::make_unique<Replica>();
    r->service = std::make_unique<PositioningService>(o, std::move(maps), modes_);
    EXPECT_TRUE(r->service->LoadAll().ok());
    grpc::ServerBuilder b;
    b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &r->port);
    b.RegisterService(r->service.get());
    r->server = b.BuildAndStart();
    EXPECT_TRUE(r->server && r->port > 0);
    return r;
  }
  // What the store holds of alice's session `id`.
  absl::StatusOr<SessionRecord> Stored(const std::string& id) const {
    RedisSessionStore probe(StoreOptions("probe"));
    return probe.Load("alice", id);
  }

  std::unique_ptr<testing::RedisServer> redis_;
};

TEST_F(ReplicasTest, ACrashedReplicasSessionResumesOnAnotherWithTheUninterruptedTrack) {
  std::unique_ptr<Replica> a = StartReplica("a"), b = StartReplica("b");
  std::atomic<bool> a_down{false}, crash_started{false};
  std::thread crash;
  client::ReplayOptions o = Options("walk-f");
  o.speed = 25;  // 6 s of walk: snapshots every second, the crash in between
  o.on_update = [&](const PositionEstimate& e) {
    if (e.step >= 80 && !crash_started.exchange(true))
      crash = std::thread([&] {
        // A snapshot now (as the 1 s rounds would, on a less busy machine),
        // then more batches acknowledged before the kill.
        EXPECT_TRUE(a->service->SaveAll().ok());
        std::this_thread::sleep_for(std::chrono::milliseconds(300));
        a->Crash();
        a_down = true;
      });
  };
  // The balancer's part: a's clients go to b once a is gone.
  absl::StatusOr<client::ReplayResult> r =
      client::Replay([&] { return a_down ? b->Channel() : a->Channel(); }, walk_->events, o);
  if (crash.joinable()) crash.join();
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_TRUE(crash_started);
  EXPECT_GE(r->reconnects, 1);
  // b resumed from a's last snapshot (taken every second); the client
  // resent what came after it.
  EXPECT_GT(r->resumed_after_seq, 0u);
  std::printf("resent after the crash: %lld batches of %lld\n",
              static_cast<long long>(r->resent_batches), static_cast<long long>(r->batches));
  ExpectSameTracks(r->track, Reference());
}

TEST_F(ReplicasTest, AReplicaHandsASessionOverWhenAnotherAsksAndItsStreamIsToldWhy) {
  std::unique_ptr<Replica> a = StartReplica("a"), b = StartReplica("b");
  const client::Messages msgs = client::BuildTrackMessages(walk_->events, 1.0);
  // A phone on a: open and ten batches, every update read.
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-alice");
  auto stub = v1::Positioning::NewStub(a->Channel());
  std::unique_ptr<Stream> stream = stub->Track(&ctx);
  ASSERT_TRUE(stream->Write(OpenMsg("walk-h")));
  v1::TrackResponse resp;
  ASSERT_TRUE(stream->Read(&resp) && resp.has_opened());
  std::vector<PositionEstimate> seen;
  size_t i = 0;
  for (; i < msgs.requests.size() && msgs.seq_before[i] <= 10; ++i) {
    ASSERT_TRUE(stream->Write(msgs.requests[i]));
    if (!msgs.requests[i].has_imu()) continue;
    do {
      ASSERT_TRUE(stream->Read(&resp));
      if (resp.has_update()) seen.push_back(api::FromProto(resp.update()));
    } while (!resp.has_ack());
  }
  // The same session opened through b (the phone's new connection landed
  // there): b is refused until a has handed it over, then resumes it.
  absl::StatusOr<client::ReplayResult> r =
      client::Replay([&] { return b->Channel(); }, walk_->events, Options("walk-h"));
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_GE(r->reconnects, 1);
  EXPECT_EQ(r->resumed_after_seq, 10u);  // from a's hand-over snapshot, not anew
  for (const PositionEstimate& e : r->track)
    if (e.step > seen.back().step) seen.push_back(e);
  ExpectSameTracks(seen, Reference());
  EXPECT_EQ(Sample(a->service->MetricsText("a"), "headway_sessions_handed_over_total"), 1);
  EXPECT_EQ(Sample(b->service->MetricsText("b"), "headway_sessions_resumed_from_store_total"), 1);
  // a's stream refuses what it still sends, and says why.
  ASSERT_TRUE(stream->Write(msgs.requests[i]));
  while (stream->Read(&resp)) {
  }
  const grpc::Status st = stream->Finish();
  EXPECT_EQ(st.error_code(), grpc::StatusCode::ABORTED) << st.error_message();
  EXPECT_NE(st.error_message().find("moved to another replica"), std::string::npos)
      << st.error_message();
}

TEST_F(ReplicasTest, AGracefulDrainHandsSessionsOverWithoutALeaseWait) {
  std::unique_ptr<Replica> a = StartReplica("a"), b = StartReplica("b");
  client::ReplayOptions o = Options("walk-d");
  o.vanish_after_batches = 60;
  absl::StatusOr<client::ReplayResult> first =
      client::Replay([&] { return a->Channel(); }, walk_->events, o);
  ASSERT_TRUE(first.ok()) << first.status();
  // SIGTERM: stop serving, snapshot, release the leases.
  a->server->Shutdown();
  ASSERT_TRUE(a->service->SaveAll().ok());
  a->service->ReleaseLeases();
  client::ReplayOptions rest_o = Options("walk-d");
  rest_o.max_reconnects = 0;  // no retry: the lease must be free at once
  absl::StatusOr<client::ReplayResult> rest =
      client::Replay([&] { return b->Channel(); }, walk_->events, rest_o);
  ASSERT_TRUE(rest.ok()) << rest.status();
  EXPECT_EQ(rest->resent_batches, 0);
  EXPECT_EQ(rest->resumed_after_seq, 60u);
  std::vector<PositionEstimate> all = first->track;
  for (const PositionEstimate& e : rest->track)
    if (e.step > all.back().step) all.push_back(e);
  ExpectSameTracks(all, Reference());
  // Closed on b: nothing of it is left in the store.
  EXPECT_TRUE(absl::IsNotFound(Stored("walk-d").status()));
}

TEST_F(ReplicasTest, AStoreOutageStopsDurabilityNotPositioning) {
  std::unique_ptr<Replica> a = StartReplica("a");
  client::ReplayOptions o = Options("walk-o");
  o.vanish_after_batches = 50;
  absl::StatusOr<client::ReplayResult> first =
      client::Replay([&] { return a->Channel(); }, walk_->events, o);
  ASSERT_TRUE(first.ok()) << first.status();
  client::ReplayOptions short_o = Options("walk-e");
  short_o.vanish_after_batches = 10;
  ASSERT_TRUE(client::Replay([&] { return a->Channel(); }, walk_->events, short_o).ok());
  ASSERT_TRUE(a->service->SaveAll().ok());
  ASSERT_EQ(Stored("walk-o")->last_acked_seq, 50u);
  EXPECT_TRUE(a->service->StoreHealthy());

  redis_->Stop();
  // The session goes on from memory.
  client::ReplayOptions mid_o = Options("walk-o");
  mid_o.vanish_after_batches = 120;
  absl::StatusOr<client::ReplayResult> mid =
      client::Replay([&] { return a->Channel(); }, walk_->events, mid_o);
  ASSERT_TRUE(mid.ok()) << mid.status();
  EXPECT_EQ(mid->track.front().step, first->track.back().step + 1);
  EXPECT_FALSE(a->service->SaveAll().ok());
  EXPECT_FALSE(a->service->StoreHealthy());
  // A session this replica does not hold cannot be fenced: refused, clearly.
  client::ReplayOptions new_o = Options("walk-new");
  new_o.max_reconnects = 0;
  absl::StatusOr<client::ReplayResult> refused =
      client::Replay([&] { return a->Channel(); }, walk_->events, new_o);
  EXPECT_TRUE(absl::IsUnavailable(refused.status())) << refused.status();
  EXPECT_NE(refused.status().message().find("redis"), std::string::npos) << refused.status();
  // Ending a session while the store is down: its stored copy goes later.
  ASSERT_TRUE(EndSessionRpc(a->Channel(), "walk-e", "tok-alice").ok());

  ASSERT_TRUE(redis_->Start());
  for (int k = 0; k < 100 && !a->service->StoreHealthy(); ++k)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_TRUE(a->service->StoreHealthy());
  ASSERT_TRUE(a->service->SaveAll().ok());
  EXPECT_EQ(Stored("walk-o")->last_acked_seq, 120u);  // durability caught up
  EXPECT_TRUE(absl::IsNotFound(Stored("walk-e").status()));
  absl::StatusOr<client::ReplayResult> rest =
      client::Replay([&] { return a->Channel(); }, walk_->events, Options("walk-o"));
  ASSERT_TRUE(rest.ok()) << rest.status();
  std::vector<PositionEstimate> all = first->track;
  for (const auto* part : {&mid->track, &rest->track})
    for (const PositionEstimate& e : *part)
      if (e.step > all.back().step) all.push_back(e);
  ExpectSameTracks(all, Reference());
}

// Another replica took the lease behind this one's back (this one was
// paused past its TTL, say): it stops writing the session and cuts its
// stream at once.
TEST_F(ReplicasTest, AReplicaThatLostItsLeaseStopsWritingAndEndsItsStream) {
  // A long TTL: the snapshot round, not a renewal, meets the loss first.
  std::unique_ptr<Replica> a = StartReplica("a", /*lease_ttl_s=*/60);
  const client::Messages msgs = client::BuildTrackMessages(walk_->events, 1.0);
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-alice");
  auto stub = v1::Positioning::NewStub(a->Channel());
  std::unique_ptr<Stream> stream = stub->Track(&ctx);
  ASSERT_TRUE(stream->Write(OpenMsg("walk-l")));
  v1::TrackResponse resp;
  ASSERT_TRUE(stream->Read(&resp) && resp.has_opened());
  for (size_t i = 0; i < msgs.requests.size() && msgs.seq_before[i] <= 3; ++i) {
    ASSERT_TRUE(stream->Write(msgs.requests[i]));
    if (msgs.requests[i].has_imu()) do {
        ASSERT_TRUE(stream->Read(&resp));
      } while (!resp.has_ack());
  }
  ASSERT_TRUE(a->service->SaveAll().ok());
  const std::string d = SessionDigest("alice", "walk-l");
  ASSERT_EQ(redis_->Command({"SET", "headway:lease:" + d, "z 999"}), "OK");
  ASSERT_EQ(redis_->Command({"SET", "headway:owner:" + d, "z 999"}), "OK");
  ASSERT_EQ(redis_->Command({"SET", "headway:session:" + d, "z's"}), "OK");
  // One more batch, so that the next round has something to write.
  size_t i = 0;
  while (msgs.seq_before[i] <= 3 || !msgs.requests[i].has_imu()) ++i;
  ASSERT_TRUE(stream->Write(msgs.requests[i]));
  do {
    ASSERT_TRUE(stream->Read(&resp));
  } while (!resp.has_ack());
  const absl::Status saved = a->service->SaveAll();
  EXPECT_FALSE(saved.ok());
  EXPECT_NE(saved.message().find("no longer this replica's"), std::string::npos) << saved;
  EXPECT_EQ(redis_->Command({"GET", "headway:session:" + d}), "z's");  // not overwritten
  EXPECT_EQ(Sample(a->service->MetricsText("a"), "headway_leases_lost_total"), 1);
  EXPECT_EQ(Sample(a->service->MetricsText("a"), "headway_sessions"), 0);
  while (stream->Read(&resp)) {
  }
  EXPECT_EQ(stream->Finish().error_code(), grpc::StatusCode::CANCELLED);
}

// The store comes back empty (no persistence, a new instance): sessions
// that have not changed since their last snapshot are written again too.
TEST_F(ReplicasTest, AStoreThatLostItsDataGetsEveryHeldSessionAgain) {
  std::unique_ptr<Replica> a = StartReplica("a");
  client::ReplayOptions o = Options("walk-i");
  o.vanish_after_batches = 20;  // then idle: nothing changes any more
  ASSERT_TRUE(client::Replay([&] { return a->Channel(); }, walk_->events, o).ok());
  ASSERT_TRUE(a->service->SaveAll().ok());
  ASSERT_EQ(Stored("walk-i")->last_acked_seq, 20u);
  ASSERT_EQ(redis_->Command({"FLUSHALL"}), "OK");
  std::this_thread::sleep_for(std::chrono::milliseconds(800));  // a renewal or two
  ASSERT_TRUE(a->service->SaveAll().ok());
  absl::StatusOr<SessionRecord> again = Stored("walk-i");
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(again->last_acked_seq, 20u);
}

// A store that hangs holds the streams waiting to open, not the sessions
// already running: their batches are acknowledged meanwhile.
TEST_F(ReplicasTest, AHangingStoreDoesNotHoldTheSessionsBatches) {
  std::unique_ptr<Replica> a = StartReplica("a", /*lease_ttl_s=*/60, /*store_timeout_s=*/5);
  const client::Messages msgs = client::BuildTrackMessages(walk_->events, 1.0);
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-alice");
  auto stub = v1::Positioning::NewStub(a->Channel());
  std::unique_ptr<Stream> x = stub->Track(&ctx);
  ASSERT_TRUE(x->Write(OpenMsg("walk-x")));
  v1::TrackResponse resp;
  ASSERT_TRUE(x->Read(&resp) && resp.has_opened());
  redis_->Freeze();
  std::atomic<bool> y_answered{false};
  std::thread y([&] {
    grpc::ClientContext yctx;
    yctx.AddMetadata("authorization", "Bearer tok-alice");
    auto ystub = v1::Positioning::NewStub(a->Channel());
    std::unique_ptr<Stream> ys = ystub->Track(&yctx);
    ys->Write(OpenMsg("walk-y"));
    v1::TrackResponse r;
    ys->Read(&r);  // waits on the frozen store
    y_answered = true;
    yctx.TryCancel();
    ys->Finish();
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(200));  // y is waiting on the store
  for (size_t i = 0; i < msgs.requests.size() && msgs.seq_before[i] <= 3; ++i) {
    ASSERT_TRUE(x->Write(msgs.requests[i]));
    if (msgs.requests[i].has_imu()) do {
        ASSERT_TRUE(x->Read(&resp));
      } while (!resp.has_ack());
  }
  EXPECT_FALSE(y_answered) << "the open was answered before x's batches were acknowledged: they "
                              "waited for it (or it never waited on the frozen store)";
  redis_->Thaw();
  y.join();
  x->WritesDone();
  while (x->Read(&resp)) {
  }
  x->Finish();
}

// GET /metrics on the replica's HTTP listener counts what it did.
TEST_F(ReplicasTest, MetricsCountWhatTheReplicaDid) {
  std::unique_ptr<Replica> a = StartReplica("a");
  HttpListener http;
  http.Get("/metrics", [&](const HttpListener::Request&) {
    return HttpListener::Response{200, "text/plain", a->service->MetricsText("a")};
  });
  absl::StatusOr<int> port = http.Start("127.0.0.1:0");
  ASSERT_TRUE(port.ok()) << port.status();
  absl::StatusOr<client::ReplayResult> r =
      client::Replay([&] { return a->Channel(); }, walk_->events, Options("walk-m"));
  ASSERT_TRUE(r.ok()) << r.status();
  httplib::Client c("127.0.0.1", *port);
  httplib::Result res = c.Get("/metrics");
  ASSERT_TRUE(res) << httplib::to_string(res.error());
  EXPECT_EQ(res->status, 200);
  const std::string& page = res->body;
  EXPECT_NE(page.find("headway_info{replica=\"a\"} 1"), std::string::npos) << page;
  EXPECT_EQ(Sample(page, "headway_batches_total"), static_cast<double>(r->batches));
  EXPECT_EQ(Sample(page, "headway_steps_total"), static_cast<double>(r->track.size()));
  EXPECT_EQ(Sample(page, "headway_batch_ack_seconds_count"), static_cast<double>(r->batches));
  EXPECT_EQ(Sample(page, "headway_sessions"), 0);  // closed
  EXPECT_EQ(Sample(page, "headway_store_up"), 1);
  EXPECT_EQ(Sample(page, "headway_store_leases_acquired_total"), 1);
  EXPECT_GT(Sample(page, "headway_store_requests_total"), 0);
  EXPECT_EQ(Sample(page, "headway_store_errors_total"), 0);
  // Read a moment apart while the lease thread pings: within a call or two.
  EXPECT_NEAR(Sample(page, "headway_store_request_seconds_count"),
              Sample(page, "headway_store_requests_total"), 2);
  EXPECT_NE(page.find("headway_batch_ack_seconds_bucket{le=\"+Inf\"}"), std::string::npos);
  EXPECT_EQ(c.Get("/nothing-here")->status, 404);
  http.Stop();
  EXPECT_FALSE(c.Get("/metrics"));  // stopped: refused
}

}  // namespace
}  // namespace headway::server
