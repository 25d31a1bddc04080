// The Positioning service on a real gRPC server on loopback, driven by the
// real replay client and by hand-made streams for the error cases.
#include "server/positioning_service.h"

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <condition_variable>
#include <filesystem>
#include <mutex>
#include <thread>

#include "client/replay.h"
#include "core/eval/positioning.h"
#include "core/io/sensor_stream.h"
#include "core/sim/simulator.h"
#include "gmock/gmock.h"
#include "grpcpp/grpcpp.h"
#include "gtest/gtest.h"
#include "opencv2/imgcodecs.hpp"
#include "server/api_convert.h"
#include "tests/server/service_fixture.h"
#include "tests/sim_truth.h"

namespace headway::server {
namespace {

TEST_F(PositioningServiceTest, ReplayGivesTheOfflineTrack) {
  auto r = client::Replay([&] { return Channel(); }, walk_->events, Options("walk-1"));
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->reconnects, 0);
  ExpectSameTracks(r->track, Reference());
}

TEST_F(PositioningServiceTest, BarometerReadingsInBatchesGiveTheFloor) {
  // Down a storey a minute in: the replay client sends the readings with
  // the batches; the updates carry the floor the offline pipeline gives.
  const std::vector<SensorEvent> events = ::headway::testing::WithStairsDown(walk_->events, 60);
  auto r = client::Replay([&] { return Channel(); }, events, Options("walk-baro"));
  ASSERT_TRUE(r.ok()) << r.status();
  filter::MapContext map(sim::OfficeFloorMap());
  Pipeline offline(&map, modes_, PipelineOptions::ForFilter(FilterKind::kMpf));
  std::vector<PositionEstimate> reference;
  for (const SensorEvent& e : events)
    ASSERT_TRUE(eval::FeedEvent(e, eval::FeedOptions(), &offline, &reference).ok());
  ExpectSameTracks(r->track, reference);
  EXPECT_EQ(offline.stats().floor_changes, 1);
  for (size_t i = 0; i < r->track.size(); ++i) ASSERT_EQ(r->track[i].floor, reference[i].floor);
  EXPECT_EQ(r->track.front().floor, 0);
  EXPECT_EQ(r->track.back().floor, -1);
}

// Two maps of one venue: the session moves to the lower level's map when
// the barometer takes it down, as the offline pipeline given both levels.
TEST_F(PositioningServiceTest, AVenuesLevelsAreServedTogether) {
  auto level = [](const std::string& id, int floor) {
    map::FloorMap m = sim::OfficeFloorMap();
    m.id = id;
    m.floor = floor;
    m.venue = "office-venue";
    m.transitions = {{Eigen::Vector2d(10, 10), "stairs", "S1"}};
    return m;
  };
  Stop();
  maps_tweak_ = [&](std::map<std::string, std::unique_ptr<ServedMap>>* maps) {
    (*maps)["office"] = std::make_unique<ServedMap>(level("office", 0));
    (*maps)["office_b1"] = std::make_unique<ServedMap>(level("office_b1", -1));
  };
  Start("");
  const std::vector<SensorEvent> events = ::headway::testing::WithStairsDown(walk_->events, 60);
  auto r = client::Replay([&] { return Channel(); }, events, Options("walk-venue"));
  ASSERT_TRUE(r.ok()) << r.status();
  const filter::MapContext ground(level("office", 0)), lower(level("office_b1", -1));
  Pipeline offline(&ground, modes_, PipelineOptions::ForFilter(FilterKind::kMpf));
  offline.SetLevels({&ground, &lower});
  std::vector<PositionEstimate> reference;
  for (const SensorEvent& e : events)
    ASSERT_TRUE(eval::FeedEvent(e, eval::FeedOptions(), &offline, &reference).ok());
  EXPECT_EQ(offline.map_id(), "office_b1");
  EXPECT_EQ(offline.stats().level_changes, 1);
  ExpectSameTracks(r->track, reference);
  EXPECT_EQ(r->track.back().floor, -1);
}

// Wi-Fi scans sent as beacon_scan over gRPC are located against the map's
// radio map (fingerprints), as the offline pipeline does with the same map:
// the same track, and GetSession counts the located scans. A scan repeated
// with its old entries (Android's cached results) gives no fix.
TEST_F(PositioningServiceTest, WifiScansAreLocatedAgainstTheServedRadioMap) {
  // Eight access points; RSSI by a log-distance model. The survey covers
  // the office on a 2 m grid; the walk's scans come every 4 s from the
  // true position.
  const auto& scan_at = ::headway::testing::OfficeWifiScan;
  auto radio = std::make_shared<radio::RadioMap>();
  for (double x = 1; x < 60; x += 2)
    for (double y = 1; y < 40; y += 2) radio->Add(scan_at({x, y}, 0), {x, y}, 0);
  std::vector<SensorEvent> events;
  for (const SensorEvent& e : walk_->events) {
    if (!std::holds_alternative<BeaconScan>(e) && !std::holds_alternative<BeaconFix>(e))
      events.push_back(e);
  }
  const size_t imu_events = events.size();
  int64_t next_ns = walk_->truth.front().t_ns + 2'000'000'000;
  BeaconScan last;
  for (const eval::TrackPoint& p : walk_->truth) {
    if (p.t_ns < next_ns) continue;
    last = scan_at({p.x_m, p.y_m}, p.t_ns);
    events.push_back(last);
    next_ns += 4'000'000'000;
  }
  const size_t scans = events.size() - imu_events;
  ASSERT_GT(scans, 30u);
  // A scan 60 s in, again 10 s later with its entries' old times.
  BeaconScan cached = scan_at({0, 0}, 0);
  for (size_t i = imu_events; i < events.size(); ++i) {
    const auto& scan = std::get<BeaconScan>(events[i]);
    if (scan.t_ns - walk_->truth.front().t_ns >= 60'000'000'000) {
      cached = scan;
      break;
    }
  }
  cached.t_ns += 10'000'000'000;
  events.push_back(cached);
  // And six copies of a fresh scan 1 ms apart (faster than any phone
  // scans): the budget had four, the fresh scan took one.
  for (int k = 1; k <= 6; ++k) {
    BeaconScan again = std::get<BeaconScan>(events[imu_events + 3]);
    again.t_ns += k * 1'000'000;
    events.push_back(again);
  }
  std::stable_sort(events.begin(), events.end(), [](const SensorEvent& a, const SensorEvent& b) {
    return EventTimeNs(a) < EventTimeNs(b);
  });

  Stop();
  maps_tweak_ = [radio](std::map<std::string, std::unique_ptr<ServedMap>>* maps) {
    (*maps)["office"]->context.radio = radio;
  };
  Start("");
  auto r = client::Replay([&] { return Channel(); }, events, Options("walk-wifi"));
  ASSERT_TRUE(r.ok()) << r.status();
  // Again, leaving the session open after its last batch, for GetSession.
  client::ReplayOptions open = Options("walk-wifi-open");
  open.vanish_after_batches = r->batches;
  ASSERT_TRUE(client::Replay([&] { return Channel(); }, events, open).ok());

  filter::MapContext map(sim::OfficeFloorMap());
  map.radio = radio;
  Pipeline offline(&map, modes_, PipelineOptions::ForFilter(FilterKind::kMpf));
  std::vector<PositionEstimate> reference;
  for (const SensorEvent& e : events)
    ASSERT_TRUE(eval::FeedEvent(e, eval::FeedOptions(), &offline, &reference).ok());
  ExpectSameTracks(r->track, reference);
  // Every fresh scan became a fix, and three of the copies; the cached one
  // did not.
  EXPECT_EQ(offline.stats().scan_fixes, static_cast<int64_t>(scans) + 3);
  EXPECT_EQ(offline.stats().scans_unusable, 1);
  EXPECT_EQ(offline.stats().scans_throttled, 3);

  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-alice");
  v1::GetSessionRequest get;
  get.set_session_id("walk-wifi-open");
  v1::SessionInfo info;
  ASSERT_TRUE(v1::Positioning::NewStub(Channel())->GetSession(&ctx, get, &info).ok());
  // (A scan after the last batch is not sent before the client vanishes.)
  EXPECT_GE(info.scan_fixes(), scans + 3 - 1);
  EXPECT_LE(info.scan_fixes(), scans + 3);
  EXPECT_EQ(info.scans_unusable(), 1u);
  EXPECT_EQ(info.scans_throttled(), 3u);
  EXPECT_EQ(info.beacon_fixes(), 0u);

  // The fixes are all that places the walker (the walk's own beacon fixes
  // were taken out): without the radio map the same events give no track.
  filter::MapContext plain(sim::OfficeFloorMap());
  Pipeline without(&plain, modes_, PipelineOptions::ForFilter(FilterKind::kMpf));
  std::vector<PositionEstimate> unplaced;
  for (const SensorEvent& e : events)
    ASSERT_TRUE(eval::FeedEvent(e, eval::FeedOptions(), &without, &unplaced).ok());
  EXPECT_EQ(without.stats().scan_fixes, 0);
  EXPECT_TRUE(unplaced.empty());
  ASSERT_FALSE(reference.empty());
  const eval::TrackPoint& end = walk_->truth.back();
  auto miss = [&](const std::vector<PositionEstimate>& t) {
    return std::hypot(t.back().x_m - end.x_m, t.back().y_m - end.y_m);
  };
  std::printf("end error with Wi-Fi fixes: %.2f m\n", miss(reference));
  EXPECT_LT(miss(reference), 5.0);
}

TEST_F(PositioningServiceTest, ConcurrentUsersGetTheirOwnTracks) {
  std::vector<PositionEstimate> tracks[3];
  std::vector<std::thread> users;
  for (int k = 0; k < 3; ++k) {
    users.emplace_back([&, k] {
      auto r = client::Replay([&] { return Channel(); }, walk_->events,
                              Options(absl::StrCat("user-", k), k == 1 ? "tok-bob" : "tok-alice"));
      ASSERT_TRUE(r.ok()) << r.status();
      tracks[k] = r->track;
    });
  }
  for (std::thread& t : users) t.join();
  const auto ref = Reference();
  for (const auto& t : tracks) ExpectSameTracks(t, ref);
}

TEST_F(PositioningServiceTest, DroppedStreamResumesWithoutLoss) {
  // The phone vanishes after 60 batches (no close); the session stays.
  client::ReplayOptions o = Options("walk-2");
  o.vanish_after_batches = 60;
  auto first = client::Replay([&] { return Channel(); }, walk_->events, o);
  ASSERT_TRUE(first.ok()) << first.status();
  ASSERT_GT(first->track.size(), 20u);
  // Reconnecting with the same id resumes after the last acknowledged
  // batch; the resent ones are ignored; nothing is lost or doubled.
  auto rest = client::Replay([&] { return Channel(); }, walk_->events, Options("walk-2"));
  ASSERT_TRUE(rest.ok()) << rest.status();
  std::vector<PositionEstimate> all = first->track;
  for (const PositionEstimate& e : rest->track) {
    if (e.step > all.back().step) all.push_back(e);
  }
  EXPECT_EQ(rest->track.front().step, first->track.back().step + 1);
  ExpectSameTracks(all, Reference());
}

// The connection dies after the server applied a batch, and received the
// beacon messages after it, but before the client saw the batch's ack: on
// resume the server sends that batch's updates and ack again, the client
// resends the beacon messages, and the track is still whole (nothing lost,
// nothing applied twice).
// With updates_in_ack a batch gets one response, its ack, holding the
// batch's updates; without, an update message per step before the ack.
// Both give the offline track.
TEST_F(PositioningServiceTest, UpdatesComeInsideAcksWhenAskedFor) {
  for (bool in_ack : {true, false}) {
    SCOPED_TRACE(in_ack);
    // Users of their own: a user's next session starts from what the last learnt.
    client::ReplayOptions o = Options("walk", in_ack ? "tok-alice" : "tok-bob");
    o.updates_in_ack = in_ack;
    auto r = client::Replay([&] { return Channel(); }, walk_->events, o);
    ASSERT_TRUE(r.ok()) << r.status();
    ExpectSameTracks(r->track, Reference());
  }
  const client::Messages msgs = client::BuildTrackMessages(walk_->events, 1.0);
  grpc::ClientContext ctx;
  auto stream = Open(&ctx, "tok-carol");
  v1::TrackRequest open = OpenMsg("walk-raw");
  open.mutable_open()->set_updates_in_ack(true);
  ASSERT_TRUE(stream->Write(open));
  for (const v1::TrackRequest& m : msgs.requests) ASSERT_TRUE(stream->Write(m));
  v1::TrackRequest close;
  close.mutable_close();
  ASSERT_TRUE(stream->Write(close));
  stream->WritesDone();
  v1::TrackResponse r;
  int acks = 0, standalone = 0;
  std::vector<PositionEstimate> track;
  while (stream->Read(&r)) {
    standalone += r.has_update();
    if (!r.has_ack()) continue;
    EXPECT_EQ(r.ack().seq(), static_cast<uint64_t>(++acks));
    for (const v1::PositionUpdate& u : r.ack().updates()) track.push_back(api::FromProto(u));
  }
  ASSERT_TRUE(stream->Finish().ok());
  EXPECT_EQ(standalone, 0);
  EXPECT_EQ(static_cast<uint64_t>(acks), msgs.seq_before.back());
  ExpectSameTracks(track, Reference());
}

// Every combination of the first stream's and the resuming stream's
// update mode: the resend follows the resuming stream's.
TEST_F(PositioningServiceTest, ResumeResendsWhatTheClientMissed) {
  const char* tokens[] = {"tok-alice", "tok-bob", "tok-carol", "tok-dave"};  // a user each
  int k = 0;
  for (bool first_in_ack : {false, true}) {
    for (bool resume_in_ack : {false, true}) {
      SCOPED_TRACE(absl::StrCat(first_in_ack, " ", resume_in_ack));
      ResumeAfterMissedAnswers(first_in_ack, resume_in_ack, tokens[k++]);
    }
  }
}

}  // namespace

void PositioningServiceTest::ResumeAfterMissedAnswers(bool first_in_ack, bool resume_in_ack,
                                                      const std::string& token) {
  const std::string id = "walk-missed";
  const client::Messages msgs = client::BuildTrackMessages(walk_->events, 1.0);
  // Acks the client received: up to the batch before one followed by beacons.
  uint64_t kSeen = 0;
  for (size_t k = 0; k < msgs.requests.size() && kSeen == 0; ++k)
    if (!msgs.requests[k].has_imu() && msgs.seq_before[k] >= 5) kSeen = msgs.seq_before[k] - 1;
  ASSERT_GT(kSeen, 0u) << "the walk has no beacon messages";
  std::vector<PositionEstimate> track;
  auto read_until_ack = [&](Stream* stream, uint64_t seq) {
    v1::TrackResponse r;
    while (stream->Read(&r)) {
      if (r.has_update()) track.push_back(api::FromProto(r.update()));
      if (!r.has_ack()) continue;
      for (const v1::PositionUpdate& u : r.ack().updates()) track.push_back(api::FromProto(u));
      if (r.ack().seq() == seq) return true;
    }
    return false;
  };
  size_t i = 0;
  {
    grpc::ClientContext ctx;
    auto stream = Open(&ctx, token);
    v1::TrackRequest first = OpenMsg(id);
    first.mutable_open()->set_updates_in_ack(first_in_ack);
    ASSERT_TRUE(stream->Write(first));
    v1::TrackResponse r;
    ASSERT_TRUE(stream->Read(&r) && r.has_opened());
    for (; msgs.seq_before[i] <= kSeen || !msgs.requests[i].has_imu(); ++i) {
      ASSERT_TRUE(stream->Write(msgs.requests[i]));
      if (msgs.requests[i].has_imu()) {
        ASSERT_TRUE(read_until_ack(stream.get(), msgs.seq_before[i]));
      }
    }
    // Batch kSeen + 1 and the beacon messages after it go out; the
    // connection dies before any answer is read.
    ASSERT_EQ(msgs.seq_before[i], kSeen + 1);
    ASSERT_TRUE(stream->Write(msgs.requests[i++]));
    const size_t resume_from = i;
    for (; !msgs.requests[i].has_imu(); ++i) ASSERT_TRUE(stream->Write(msgs.requests[i]));
    ASSERT_GT(i, resume_from);
    i = resume_from;
    for (int k = 0; k < 200; ++k) {
      grpc::ClientContext c;
      c.AddMetadata("authorization", "Bearer " + token);
      v1::GetSessionRequest g;
      g.set_session_id(id);
      v1::SessionInfo info;
      if (stub_->GetSession(&c, g, &info).ok() && info.last_acked_seq() == kSeen + 1 &&
          !info.streaming())
        break;
      if (k == 100) ctx.TryCancel();
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    ctx.TryCancel();
    stream->Finish();
  }
  const size_t before_resume = track.size();
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto stream = Open(&ctx, token);
  v1::TrackRequest open = OpenMsg(id);
  open.mutable_open()->set_client_acked_seq(kSeen);
  open.mutable_open()->set_updates_in_ack(resume_in_ack);
  ASSERT_TRUE(stream->Write(open));
  v1::TrackResponse r;
  ASSERT_TRUE(stream->Read(&r) && r.has_opened());
  EXPECT_EQ(r.opened().last_acked_seq(), kSeen + 1);
  ASSERT_TRUE(read_until_ack(stream.get(), kSeen + 1)) << "the missed batch is acked again";
  for (; i < msgs.requests.size(); ++i) ASSERT_TRUE(stream->Write(msgs.requests[i]));
  v1::TrackRequest close;
  close.mutable_close();
  ASSERT_TRUE(stream->Write(close));
  stream->WritesDone();
  while (stream->Read(&r)) {
    if (r.has_update()) track.push_back(api::FromProto(r.update()));
    if (r.has_ack())
      for (const v1::PositionUpdate& u : r.ack().updates()) track.push_back(api::FromProto(u));
  }
  ASSERT_TRUE(stream->Finish().ok());
  EXPECT_GT(track.size(), before_resume);
  ExpectSameTracks(track, Reference());
}

namespace {

// Acks say which batches are on disk (durable_seq): 0 before a snapshot,
// the snapshotted batch after one, never ahead of the batch acknowledged.
TEST_F(PositioningServiceTest, AcksTellWhatIsDurable) {
  Stop();
  const std::string dir = ::testing::TempDir() + "/headway_durable_" + std::to_string(getpid());
  std::filesystem::remove_all(dir);
  Start(dir);
  grpc::ClientContext ctx;
  auto stream = Open(&ctx, "tok-alice");
  ASSERT_TRUE(stream->Write(OpenMsg("durable")));
  v1::TrackResponse r;
  ASSERT_TRUE(stream->Read(&r) && r.has_opened());
  const int64_t t = 1'000'000'000;
  auto send = [&](uint64_t seq) {
    EXPECT_TRUE(stream->Write(Batch(seq, t + static_cast<int64_t>(seq) * 10'000'000, 0)));
    while (stream->Read(&r) && !r.has_ack()) {
    }
    EXPECT_EQ(r.ack().seq(), seq);
    return r.ack().durable_seq();
  };
  EXPECT_EQ(send(1), 0u);
  EXPECT_EQ(send(2), 0u);
  ASSERT_TRUE(service_->SaveAll().ok());
  EXPECT_EQ(send(3), 2u);
  EXPECT_EQ(send(4), 2u);
  ASSERT_TRUE(service_->SaveAll().ok());
  EXPECT_EQ(send(5), 4u);
  stream->WritesDone();
  while (stream->Read(&r)) {
  }
  stream->Finish();
  Stop();
  std::filesystem::remove_all(dir);
}

TEST_F(PositioningServiceTest, GracefulRestartResumesSessionsWithIdenticalTracks) {
  const std::string dir = ::testing::TempDir() + "/headway_state_" + std::to_string(getpid());
  std::filesystem::remove_all(dir);
  Stop();
  Start(dir);
  client::ReplayOptions o = Options("walk-3");
  o.vanish_after_batches = 70;
  auto first = client::Replay([&] { return Channel(); }, walk_->events, o);
  ASSERT_TRUE(first.ok()) << first.status();
  // SIGTERM's path: shut down, snapshot every session, start again on the
  // same state folder.
  Stop();
  Start(dir);
  auto rest = client::Replay([&] { return Channel(); }, walk_->events, Options("walk-3"));
  ASSERT_TRUE(rest.ok()) << rest.status();
  std::vector<PositionEstimate> all = first->track;
  for (const PositionEstimate& e : rest->track) {
    if (e.step > all.back().step) all.push_back(e);
  }
  ExpectSameTracks(all, Reference());
  // The closed session's snapshot is gone; what alice's session learnt is
  // kept for her next one, across another restart.
  Stop();
  for (const auto& e : std::filesystem::directory_iterator(dir))
    EXPECT_NE(e.path().extension(), ".session") << e.path();
  EXPECT_TRUE(std::filesystem::exists(dir + "/users.state"));
  Start(dir);
  auto next = client::Replay([&] { return Channel(); }, walk_->events, Options("walk-4"));
  ASSERT_TRUE(next.ok());
  const auto ref = Reference();
  ASSERT_EQ(next->track.size(), ref.size());
  bool differs = false;
  for (size_t i = 0; i < ref.size(); ++i)
    differs |= next->track[i].step_length_m != ref[i].step_length_m;
  EXPECT_TRUE(differs);
  Stop();
  std::filesystem::remove_all(dir);
}

TEST_F(PositioningServiceTest, IdleSessionsExpire) {
  Stop();
  Start("", /*idle_timeout_s=*/1.0);
  client::ReplayOptions o = Options("idle");
  o.vanish_after_batches = 5;
  ASSERT_TRUE(client::Replay([&] { return Channel(); }, walk_->events, o).ok());
  auto stub = v1::Positioning::NewStub(Channel());
  v1::GetSessionRequest get;
  get.set_session_id("idle");
  v1::SessionInfo info;
  {
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer tok-alice");
    ASSERT_TRUE(stub->GetSession(&ctx, get, &info).ok());
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(3500));
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-alice");
  EXPECT_EQ(stub->GetSession(&ctx, get, &info).error_code(), grpc::StatusCode::NOT_FOUND);
}

TEST_F(PositioningServiceTest, SessionInfoShowsTheOnlineMagnetometerCalibration) {
  client::ReplayOptions o = Options("mag");
  o.vanish_after_batches = 90;  // leaves the session open for GetSession
  ASSERT_TRUE(client::Replay([&] { return Channel(); }, walk_->events, o).ok());
  auto stub = v1::Positioning::NewStub(Channel());
  v1::GetSessionRequest get;
  get.set_session_id("mag");
  v1::SessionInfo info;
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-alice");
  ASSERT_TRUE(stub->GetSession(&ctx, get, &info).ok());
  const v1::MagnetometerQuality& m = info.magnetometer();
  EXPECT_GT(m.accepted_fits(), 0u);
  EXPECT_TRUE(m.trusted());
  EXPECT_NEAR(m.field_ut(), 42, 4);  // the simulator's site (the office map says 42 uT)
  EXPECT_LT(m.residual_ut(), 5);
}

TEST_F(PositioningServiceTest, AUsersNextSessionStartsFromWhatTheLastOneLearnt) {
  auto first = client::Replay([&] { return Channel(); }, walk_->events, Options("a-1"));
  ASSERT_TRUE(first.ok());
  // Alice's second session starts with her learnt step model and p_record;
  // Bob's first one from the defaults, like the offline reference.
  auto again = client::Replay([&] { return Channel(); }, walk_->events, Options("a-2"));
  auto bob = client::Replay([&] { return Channel(); }, walk_->events, Options("b-1", "tok-bob"));
  ASSERT_TRUE(again.ok() && bob.ok());
  ExpectSameTracks(bob->track, Reference());
  ASSERT_EQ(again->track.size(), bob->track.size());
  bool differs = false;
  for (size_t i = 0; i < bob->track.size(); ++i)
    differs |= again->track[i].step_length_m != bob->track[i].step_length_m;
  EXPECT_TRUE(differs);
}

TEST_F(PositioningServiceTest, BadRequestsGetClearStatusesAndSessionsStayUnharmed) {
  auto expect_finish = [&](const std::string& token, std::vector<v1::TrackRequest> msgs,
                           grpc::StatusCode code, const std::string& needle) {
    grpc::ClientContext ctx;
    auto stream = Open(&ctx, token);
    for (const auto& m : msgs) stream->Write(m);
    stream->WritesDone();
    v1::TrackResponse resp;
    while (stream->Read(&resp)) {
    }
    const grpc::Status st = stream->Finish();
    EXPECT_EQ(st.error_code(), code) << st.error_message();
    EXPECT_NE(st.error_message().find(needle), std::string::npos) << st.error_message();
  };
  expect_finish("", {OpenMsg("x")}, grpc::StatusCode::UNAUTHENTICATED, "authorization");
  expect_finish("tok-mallory", {OpenMsg("x")}, grpc::StatusCode::UNAUTHENTICATED, "unknown");
  expect_finish("tok-alice", {Batch(1, 1, 0)}, grpc::StatusCode::INVALID_ARGUMENT, "first message");
  expect_finish("tok-alice", {OpenMsg("x", "mars")}, grpc::StatusCode::NOT_FOUND, "mars");
  // A session with two good batches, then bad ones.
  const int64_t t = 1'000'000'000;
  expect_finish("tok-alice", {OpenMsg("s"), Batch(1, t, 0), Batch(3, t + 20'000'000, 0)},
                grpc::StatusCode::INVALID_ARGUMENT, "without gaps");
  expect_finish("tok-alice", {OpenMsg("s"), Batch(2, t - 5, 0)}, grpc::StatusCode::INVALID_ARGUMENT,
                "before");
  expect_finish("tok-alice", {OpenMsg("s"), Batch(2, t + 10'000'000, NAN)},
                grpc::StatusCode::INVALID_ARGUMENT, "finite");
  expect_finish("tok-alice", {OpenMsg("s"), Batch(2, t + 3'600'000'000'000, 0)},
                grpc::StatusCode::INVALID_ARGUMENT, "3600 s after the previous one");
  v1::TrackRequest empty;
  empty.mutable_imu()->set_seq(2);
  expect_finish("tok-alice", {OpenMsg("s"), empty}, grpc::StatusCode::INVALID_ARGUMENT, "empty");
  v1::TrackRequest bad_packed;
  bad_packed.mutable_imu()->set_seq(2);
  bad_packed.mutable_imu()->mutable_packed()->set_sensors(std::string(2, '\1'));
  bad_packed.mutable_imu()->mutable_packed()->add_t_delta_ns(t + 10'000'000);
  bad_packed.mutable_imu()->mutable_packed()->add_t_delta_ns(10'000'000);
  for (int k = 0; k < 3; ++k) bad_packed.mutable_imu()->mutable_packed()->add_accel_mps2(1);
  expect_finish("tok-alice", {OpenMsg("s"), bad_packed}, grpc::StatusCode::INVALID_ARGUMENT,
                "3 accel_mps2 values for 2 samples");
  v1::TrackRequest bad_pressure = Batch(2, t + 10'000'000, 0);
  bad_pressure.mutable_imu()->add_pressure()->set_t_ns(t + 5'000'000);
  bad_pressure.mutable_imu()->mutable_pressure(0)->set_pressure_hpa(1e6);
  expect_finish("tok-alice", {OpenMsg("s"), bad_pressure}, grpc::StatusCode::INVALID_ARGUMENT,
                "batch 2: pressure 1e+06 hPa: outside 300-1100 hPa");
  // A first batch whose reading is on another clock (wall time against the
  // IMU's boot time) is refused whole, not half applied.
  v1::TrackRequest other_clock = Batch(1, t, 0);
  other_clock.mutable_imu()->add_pressure()->set_t_ns(t + 1'000'000'000'000'000'000);
  other_clock.mutable_imu()->mutable_pressure(0)->set_pressure_hpa(1000);
  expect_finish("tok-alice", {OpenMsg("p"), other_clock}, grpc::StatusCode::INVALID_ARGUMENT,
                "another clock");
  v1::TrackRequest bad_fix;
  bad_fix.mutable_beacon_fix()->set_x_m(NAN);
  expect_finish("tok-alice", {OpenMsg("s"), bad_fix}, grpc::StatusCode::INVALID_ARGUMENT,
                "beacon fix");
  expect_finish("tok-alice", {OpenMsg("s"), OpenMsg("s")}, grpc::StatusCode::INVALID_ARGUMENT,
                "only be the first");
  // Bob's "s" is his own (ids are unique per user): opened, then left
  // without 'close'.
  expect_finish("tok-bob", {OpenMsg("s")}, grpc::StatusCode::INVALID_ARGUMENT, "without 'close'");
  // The session kept exactly its one applied batch.
  v1::GetSessionRequest get;
  get.set_session_id("s");
  v1::SessionInfo info;
  {
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer tok-alice");
    auto stub = v1::Positioning::NewStub(Channel());
    ASSERT_TRUE(stub->GetSession(&ctx, get, &info).ok());
    EXPECT_EQ(info.last_acked_seq(), 1u);
    EXPECT_FALSE(info.streaming());
  }
  {
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer tok-bob");
    auto stub = v1::Positioning::NewStub(Channel());
    ASSERT_TRUE(stub->GetSession(&ctx, get, &info).ok());
    EXPECT_EQ(info.last_acked_seq(), 0u);  // Bob's own, untouched by Alice's batches
  }
  // A resent batch 1 is acknowledged and ignored; batch 2 then applies.
  {
    grpc::ClientContext ctx;
    auto stream = Open(&ctx, "tok-alice");
    stream->Write(OpenMsg("s"));
    stream->Write(Batch(1, t, 0));
    stream->Write(Batch(2, t + 10'000'000, 0));
    v1::TrackRequest close;
    close.mutable_close();
    stream->Write(close);
    stream->WritesDone();
    std::vector<uint64_t> acks;
    v1::TrackResponse resp;
    bool resumed = false;
    while (stream->Read(&resp)) {
      if (resp.has_opened()) resumed = resp.opened().resumed();
      if (resp.has_ack()) acks.push_back(resp.ack().seq());
    }
    EXPECT_TRUE(stream->Finish().ok());
    EXPECT_TRUE(resumed);
    EXPECT_EQ(acks, (std::vector<uint64_t>{1, 2}));
  }
}

TEST_F(PositioningServiceTest, ANewStreamTakesTheSessionOverFromAConnectionThatDiedSilently) {
  // A phone's connection dies without a FIN (network switch, frozen app):
  // its old stream looks alive, and the phone's new stream must win.
  grpc::ClientContext ctx1;
  auto first = Open(&ctx1, "tok-alice");
  ASSERT_TRUE(first->Write(OpenMsg("live")));
  ASSERT_TRUE(first->Write(Batch(1, 1'000'000'000, 0)));
  v1::TrackResponse resp;
  ASSERT_TRUE(first->Read(&resp));
  ASSERT_TRUE(resp.has_opened());
  ASSERT_TRUE(first->Read(&resp));
  ASSERT_TRUE(resp.has_ack());
  grpc::ClientContext ctx2;
  auto stub2 = v1::Positioning::NewStub(Channel());
  ctx2.AddMetadata("authorization", "Bearer tok-alice");
  auto second = stub2->Track(&ctx2);
  ASSERT_TRUE(second->Write(OpenMsg("live")));
  ASSERT_TRUE(second->Read(&resp));
  ASSERT_TRUE(resp.has_opened());
  EXPECT_TRUE(resp.opened().resumed());
  EXPECT_EQ(resp.opened().last_acked_seq(), 1u);
  // The old stream is cut off; what it still sends is not applied.
  first->Write(Batch(2, 1'010'000'000, 0));
  while (first->Read(&resp)) EXPECT_FALSE(resp.has_ack());
  EXPECT_FALSE(first->Finish().ok());
  ASSERT_TRUE(second->Write(Batch(2, 1'010'000'000, 0)));
  ASSERT_TRUE(second->Read(&resp));
  ASSERT_TRUE(resp.has_ack());
  EXPECT_EQ(resp.ack().seq(), 2u);
  // The owner may end it while a stream holds it; that stream is cut off.
  {
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer tok-alice");
    v1::EndSessionRequest end;
    end.set_session_id("live");
    v1::SessionInfo info;
    ASSERT_TRUE(v1::Positioning::NewStub(Channel())->EndSession(&ctx, end, &info).ok());
    EXPECT_EQ(info.last_acked_seq(), 2u);
  }
  while (second->Read(&resp)) {
  }
  EXPECT_FALSE(second->Finish().ok());
}

// The session id rides in metadata for balancers (x-headway-session):
// percent-encoded, since metadata is ASCII, so any id the API accepts works.
TEST_F(PositioningServiceTest, SessionIdsOutsideAsciiStillRouteAndStream) {
  EXPECT_EQ(client::SessionRouteKey("walk-1"), "walk-1");
  EXPECT_EQ(client::SessionRouteKey("a%\xc3\xa9 b"), "a%25%c3%a9 b");
  client::ReplayOptions o = Options("marche-\xc3\xa9t\xc3\xa9");
  o.vanish_after_batches = 5;
  absl::StatusOr<client::ReplayResult> r =
      client::Replay([&] { return Channel(); }, walk_->events, o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->resumed_after_seq, 0u);
  EXPECT_FALSE(r->track.empty());
}

TEST_F(PositioningServiceTest, SessionIdsAreUniquePerUser) {
  for (const char* token : {"tok-alice", "tok-bob"}) {
    grpc::ClientContext ctx;
    auto stream = Open(&ctx, token);
    ASSERT_TRUE(stream->Write(OpenMsg("s1")));
    v1::TrackResponse resp;
    ASSERT_TRUE(stream->Read(&resp));
    ASSERT_TRUE(resp.has_opened()) << token;
    EXPECT_FALSE(resp.opened().resumed()) << token;
    stream->WritesDone();
    while (stream->Read(&resp)) {
    }
    stream->Finish();
  }
  // Another user's id is not this user's: NOT_FOUND, as for any unknown id.
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-bob");
  v1::GetSessionRequest get;
  get.set_session_id("alice-only");
  v1::SessionInfo info;
  EXPECT_EQ(v1::Positioning::NewStub(Channel())->GetSession(&ctx, get, &info).error_code(),
            grpc::StatusCode::NOT_FOUND);
}

TEST_F(PositioningServiceTest, CalibratesAMagnetometerCapture) {
  sim::MagCaptureOptions mo;
  mo.seed = 3;
  const sim::MagCapture cap = sim::SimulateMagCapture(mo);
  v1::CalibrateMagnetometerRequest req;
  for (const ImuSample& s : cap.samples) {
    v1::Vector3* v = req.add_raw_mag_ut();
    v->set_x(static_cast<float>(s.mag_ut.x()));
    v->set_y(static_cast<float>(s.mag_ut.y()));
    v->set_z(static_cast<float>(s.mag_ut.z()));
  }
  auto stub = v1::Positioning::NewStub(Channel());
  v1::CalibrateMagnetometerResponse resp;
  {
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer tok-alice");
    ASSERT_TRUE(stub->CalibrateMagnetometer(&ctx, req, &resp).ok());
  }
  EXPECT_EQ(resp.calibration().soft_iron_inv_size(), 9);
  EXPECT_NEAR(resp.calibration().hard_iron_ut().x(), cap.hard_iron_ut.x(), 2.0);
  EXPECT_GT(resp.variance_reduction_pct(), 80);
  // Too little data is refused with a reason.
  req.mutable_raw_mag_ut()->DeleteSubrange(10, req.raw_mag_ut_size() - 10);
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-alice");
  const grpc::Status st = stub->CalibrateMagnetometer(&ctx, req, &resp);
  EXPECT_FALSE(st.ok());
  EXPECT_FALSE(st.error_message().empty());
}

TEST_F(PositioningServiceTest, ListsMapsAndOwnSessions) {
  auto stub = v1::Positioning::NewStub(Channel());
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-bob");
  v1::ListMapsResponse maps;
  ASSERT_TRUE(stub->ListMaps(&ctx, v1::ListMapsRequest(), &maps).ok());
  ASSERT_EQ(maps.maps_size(), 1);
  EXPECT_EQ(maps.maps(0).map_id(), "office");
  EXPECT_EQ(maps.maps(0).walls(), 96);
}

TEST_F(PositioningServiceTest, GetMapDescribesTheMapAndItsImage) {
  auto stub = v1::Positioning::NewStub(Channel());
  const map::FloorMap office = sim::OfficeFloorMap();
  v1::GetMapRequest req;
  req.set_map_id("office");
  req.set_include_image(true);
  v1::MapDescriptor d;
  {
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer tok-bob");
    ASSERT_TRUE(stub->GetMap(&ctx, req, &d).ok());
  }
  EXPECT_EQ(d.info().map_id(), "office");
  EXPECT_DOUBLE_EQ(d.resolution_m(), office.resolution_m);
  ASSERT_EQ(d.walls_size(), static_cast<int>(office.walls.size()));
  EXPECT_DOUBLE_EQ(d.walls(3).b().y_m(), office.walls[3].b.y());
  ASSERT_EQ(d.paths_size(), static_cast<int>(office.paths.size()));
  ASSERT_EQ(d.beacons_size(), static_cast<int>(office.beacons.size()));
  EXPECT_EQ(d.beacons(0).beacon_id(), office.beacons[0].id);
  EXPECT_EQ(d.initial_poses_size(), static_cast<int>(office.initial_poses.size()));
  // The PNG decodes to the map's own image.
  const std::vector<uchar> png(d.image_png().begin(), d.image_png().end());
  const cv::Mat image = cv::imdecode(png, cv::IMREAD_GRAYSCALE);
  ASSERT_EQ(image.size(), office.image.size());
  EXPECT_EQ(cv::countNonZero(image != office.image), 0);

  // Without include_image no image; unknown maps and callers are refused.
  req.set_include_image(false);
  {
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer tok-bob");
    ASSERT_TRUE(stub->GetMap(&ctx, req, &d).ok());
    EXPECT_TRUE(d.image_png().empty());
  }
  req.set_map_id("attic");
  {
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer tok-bob");
    const grpc::Status st = stub->GetMap(&ctx, req, &d);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::NOT_FOUND);
    EXPECT_THAT(st.error_message(), ::testing::HasSubstr("attic"));
  }
  {
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer wrong");
    EXPECT_EQ(stub->GetMap(&ctx, req, &d).error_code(), grpc::StatusCode::UNAUTHENTICATED);
  }
}

// Health: a wedged worker pool turns the service unhealthy, and it
// recovers once the workers run again.
TEST(ServiceHealthTest, WedgedWorkersAreUnhealthy) {
  ServiceOptions o;
  o.worker_threads = 1;
  o.wedge_timeout_s = 1.5;
  std::map<std::string, std::unique_ptr<ServedMap>> maps;
  PositioningService service(o, std::move(maps), nullptr);
  EXPECT_TRUE(service.Healthy());
  std::mutex mu;
  std::condition_variable cv;
  bool release = false;
  service.worker_pool_for_testing().Post([&] {
    std::unique_lock<std::mutex> lock(mu);
    cv.wait(lock, [&] { return release; });
  });
  auto wait_for = [&](bool healthy, double seconds) {
    const auto until =
        std::chrono::steady_clock::now() + std::chrono::milliseconds(int(seconds * 1000));
    while (service.Healthy() != healthy && std::chrono::steady_clock::now() < until)
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    return service.Healthy() == healthy;
  };
  EXPECT_TRUE(wait_for(false, 5)) << "a wedged pool stays healthy";
  {
    std::lock_guard<std::mutex> lock(mu);
    release = true;
  }
  cv.notify_all();
  EXPECT_TRUE(wait_for(true, 3)) << "the service does not recover";
}

TEST(ServiceOptionsTest, IsValidNamesTheBadField) {
  std::string error;
  EXPECT_TRUE(ServiceOptions().IsValid(&error)) << error;
  ServiceOptions o;
  o.max_sessions = 0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_EQ(error, "max_sessions: must be >= 1, got 0");
  o = ServiceOptions();
  o.worker_threads = 300;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_THAT(error, ::testing::StartsWith("workers: "));
  o = ServiceOptions();
  o.idle_timeout_s = std::nan("");
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_THAT(error, ::testing::StartsWith("idle_timeout_s: "));
  o = ServiceOptions();
  o.pipeline.mpf.max_particles = 0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_THAT(error, ::testing::StartsWith("pipeline: "));
}

}  // namespace
}  // namespace headway::server
