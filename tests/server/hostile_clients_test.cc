// What an adversarial probe of headwayd found (issue 13), each as a test on a
// real server on loopback: quotas, absurd values, ids, state files, clients
// that never read, flood the held messages, or go silent.
#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <fstream>
#include <iostream>
#include <thread>

#include "gmock/gmock.h"
#include "grpcpp/generic/generic_stub.h"
#include "tests/server/service_fixture.h"

namespace headway::server {
namespace {

using ::testing::HasSubstr;

class HostileClientsTest : public PositioningServiceTest {
 protected:
  // Sends `msgs` on a new stream, then 'close' (which ends the session)
  // unless `close` is false; the final status.
  grpc::Status Run(const std::string& token, const std::vector<v1::TrackRequest>& msgs,
                   bool close = true) {
    grpc::ClientContext ctx;
    auto stream = Open(&ctx, token);
    for (const auto& m : msgs) stream->Write(m);
    v1::TrackRequest close_msg;
    close_msg.mutable_close();
    if (close) stream->Write(close_msg);
    stream->WritesDone();
    v1::TrackResponse resp;
    while (stream->Read(&resp)) {
    }
    return stream->Finish();
  }
  v1::SessionInfo Info(const std::string& id, const std::string& token = "tok-alice") {
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer " + token);
    v1::GetSessionRequest get;
    get.set_session_id(id);
    v1::SessionInfo info;
    EXPECT_TRUE(v1::Positioning::NewStub(Channel())->GetSession(&ctx, get, &info).ok()) << id;
    return info;
  }
  // A stream that opened `id` and is left open.
  struct OpenStream {
    grpc::ClientContext ctx;
    std::unique_ptr<Stream> stream;
  };
  std::unique_ptr<OpenStream> KeepOpen(const std::string& id, grpc::Status* st) {
    auto o = std::make_unique<OpenStream>();
    o->stream = Open(&o->ctx, "tok-alice");
    o->stream->Write(OpenMsg(id));
    v1::TrackResponse resp;
    if (o->stream->Read(&resp) && resp.has_opened()) {
      *st = grpc::Status::OK;
    } else {
      o->stream->WritesDone();
      *st = o->stream->Finish();
    }
    return o;
  }
};

TEST_F(HostileClientsTest, OneUserCannotTakeEverySessionSlot) {
  Stop();
  Start("", 3600, [](ServiceOptions* o) { o->max_sessions_per_user = 2; });
  grpc::Status st;
  auto a = KeepOpen("a", &st);
  ASSERT_TRUE(st.ok());
  auto b = KeepOpen("b", &st);
  ASSERT_TRUE(st.ok());
  auto c = KeepOpen("c", &st);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_THAT(st.error_message(), HasSubstr("this user holds its maximum of 2"));
  // Another user still gets in.
  EXPECT_TRUE(Run("tok-bob", {OpenMsg("a")}).ok());
  for (auto* o : {a.get(), b.get()}) {
    o->stream->WritesDone();
    v1::TrackResponse resp;
    while (o->stream->Read(&resp)) {
    }
    o->stream->Finish();
  }
}

TEST_F(HostileClientsTest, FiniteButAbsurdValuesAreRefusedAndTheSessionStaysUnharmed) {
  const int64_t t = 1'000'000'000;
  // Kept open (no 'close'): the stream ends with an error, the session stays.
  Run("tok-alice", {OpenMsg("s"), Batch(1, t, 0)}, /*close=*/false);
  auto fix = [](double x, double y) {
    v1::TrackRequest r;
    r.mutable_beacon_fix()->set_x_m(x);
    r.mutable_beacon_fix()->set_y_m(y);
    r.mutable_beacon_fix()->set_accuracy_m(2);
    return r;
  };
  auto pose = [](double x, double y, float sigma) {
    v1::TrackRequest r;
    r.mutable_pose()->set_x_m(x);
    r.mutable_pose()->set_y_m(y);
    r.mutable_pose()->set_sigma_m(sigma);
    return r;
  };
  for (const v1::TrackRequest& bad :
       {fix(1e300, 5), fix(-1e15, 5), fix(10, 1e9), pose(1e300, 5, 1), pose(10, 10, 1e30f)}) {
    const grpc::Status st = Run("tok-alice", {OpenMsg("s"), bad}, /*close=*/false);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << bad.DebugString();
    EXPECT_THAT(st.error_message(), testing::AnyOf(HasSubstr("of the map"), HasSubstr("sigma_m")));
  }
  // A fix just outside the drawn area is fine.
  EXPECT_THAT(Run("tok-alice", {OpenMsg("s"), fix(-20, 5), Batch(2, t + 10'000'000, 0)}, false)
                  .error_message(),
              HasSubstr("without 'close'"));
  // Calibrations that no magnetometer has.
  auto open_with = [](double field, double hard_x, double soft) {
    v1::TrackRequest r = OpenMsg("cal");
    v1::MagCalibration* c = r.mutable_open()->mutable_mag_calibration();
    for (int i = 0; i < 9; ++i) c->add_soft_iron_inv(i % 4 == 0 ? soft : 0);
    c->mutable_hard_iron_ut()->set_x(static_cast<float>(hard_x));
    c->set_field_ut(field);
    return r;
  };
  for (const v1::TrackRequest& bad :
       {open_with(NAN, 0, 1), open_with(50, 3e38, 1), open_with(50, 0, 1e300),
        open_with(50, 0, 1e-9), open_with(1e9, 0, 1)}) {
    const grpc::Status st = Run("tok-alice", {bad});
    EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT)
        << bad.open().mag_calibration().DebugString();
    EXPECT_THAT(st.error_message(), HasSubstr("mag_calibration"));
  }
  EXPECT_TRUE(Run("tok-alice", {open_with(48, 12.5, 1.05)}).ok());
  const v1::SessionInfo info = Info("s");
  EXPECT_EQ(info.last_acked_seq(), 2u);
  EXPECT_TRUE(std::isfinite(info.last().x_m()) || !info.has_last());
}

TEST_F(HostileClientsTest, EveryAcceptedIdIsSavedAndOthersAreRefusedClearly) {
  const std::string dir = ::testing::TempDir() + "/headway_ids_" + std::to_string(getpid());
  std::filesystem::remove_all(dir);
  Stop();
  Start(dir);
  const std::string longest(128, 'x');  // 122-128 bytes made file names too long
  const std::string utf8 = "caf\xc3\xa9-\xe2\x9c\x93";
  for (const std::string& id : {longest, utf8}) {
    grpc::Status st;
    auto o = KeepOpen(id, &st);
    ASSERT_TRUE(st.ok()) << st.error_message();
    ASSERT_TRUE(o->stream->Write(Batch(1, 1'000'000'000, 0)));
    v1::TrackResponse resp;
    ASSERT_TRUE(o->stream->Read(&resp));
    o->ctx.TryCancel();  // leave it open in the server
    o->stream->Finish();
  }
  ASSERT_TRUE(service_->SaveAll().ok());
  Stop();
  Start(dir);
  EXPECT_EQ(Info(longest).last_acked_seq(), 1u);
  EXPECT_EQ(Info(utf8).last_acked_seq(), 1u);
  // Not UTF-8: protobuf refuses to parse the message at all.
  EXPECT_EQ(Run("tok-alice", {OpenMsg("a\xff\xfe")}).error_code(),
            grpc::StatusCode::INVALID_ARGUMENT);
  for (const std::string& bad : {std::string(129, 'x'), std::string("a\nb"), std::string()}) {
    const grpc::Status st = Run("tok-alice", {OpenMsg(bad)});
    EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_THAT(st.error_message(), HasSubstr("open.session_id: must be 1-128 bytes of UTF-8"));
  }
  // A 1 MB map id is neither echoed whole nor answered RESOURCE_EXHAUSTED.
  const grpc::Status st = Run("tok-alice", {OpenMsg("m", std::string(1 << 20, 'm'))});
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_LT(st.error_message().size(), 300u);
  EXPECT_THAT(st.error_message(), HasSubstr("(1048576 bytes)"));
  Stop();
  std::filesystem::remove_all(dir);
}

TEST_F(HostileClientsTest, HugeOrHalfWrittenStateFilesAreNotRead) {
  const std::string dir = ::testing::TempDir() + "/headway_huge_" + std::to_string(getpid());
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  {  // 1.5 GB, sparse: it took the server to 1.1 GB RSS and 17 s to start
    const int fd = ::open((dir + "/big.session").c_str(), O_WRONLY | O_CREAT, 0600);
    ASSERT_GE(fd, 0);
    ASSERT_EQ(::ftruncate(fd, off_t{1500} << 20), 0);
    ::close(fd);
  }
  std::ofstream(dir + "/abc.session.tmp") << "half";
  std::ofstream(dir + "/garbage.session") << "not a session at all";
  Stop();
  const auto t0 = std::chrono::steady_clock::now();
  Start(dir);  // asserts LoadAll is ok
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 5.0);
  EXPECT_TRUE(std::filesystem::exists(dir + "/big.session"));  // left for the operator
  EXPECT_TRUE(std::filesystem::exists(dir + "/garbage.session"));
  EXPECT_FALSE(std::filesystem::exists(dir + "/abc.session.tmp"));
  EXPECT_TRUE(Run("tok-alice", {OpenMsg("fresh")}).ok());
  Stop();
  std::filesystem::remove_all(dir);
}

// Held messages are checked when they come, on the level they will be
// applied on: a pose that names its floor against that floor's level (here a
// basement 400 m along), and the messages held after it on that level too.
// A fix on the basement after such a pose used to be refused against the
// ground floor, ending the stream with the pose lost (and refused again on
// every resume). A message that still no longer applies when its batch
// comes (a level change the held scans' radio votes make) is dropped and
// counted (headway_held_inputs_dropped_total), not fatal.
TEST_F(HostileClientsTest, HeldMessagesAreCheckedOnTheLevelTheyWillBeAppliedOn) {
  auto level = [](const std::string& id, int floor, double shift_m) {
    map::FloorMap m = sim::OfficeFloorMap();
    m.id = id;
    m.floor = floor;
    m.venue = "office-venue";
    m.origin_m.x() += shift_m;  // a basement under another part of the venue
    for (map::Segment& w : m.walls) {
      w.a.x() += shift_m;
      w.b.x() += shift_m;
    }
    m.paths.clear();
    m.beacons.clear();
    return m;
  };
  Stop();
  maps_tweak_ = [&](std::map<std::string, std::unique_ptr<ServedMap>>* maps) {
    (*maps)["office"] = std::make_unique<ServedMap>(level("office", 0, 0));
    (*maps)["office_b1"] = std::make_unique<ServedMap>(level("office_b1", -1, 400));
  };
  Start("");
  const int64_t t = 1'000'000'000;
  v1::TrackRequest pose, fix;
  pose.mutable_pose()->set_x_m(430);  // on the basement, checked against its level
  pose.mutable_pose()->set_y_m(20);
  pose.mutable_pose()->set_sigma_m(1);
  pose.mutable_pose()->set_floor(-1);
  fix.mutable_beacon_fix()->set_x_m(432);  // on the basement too
  fix.mutable_beacon_fix()->set_y_m(20);
  fix.mutable_beacon_fix()->set_accuracy_m(2);
  const grpc::Status st =
      Run("tok-alice", {OpenMsg("lv"), Batch(1, t, 0), pose, fix, Batch(2, t + 10'000'000, 0)},
          /*close=*/false);
  EXPECT_THAT(st.error_message(), HasSubstr("without 'close'")) << st.error_message();
  const v1::SessionInfo info = Info("lv");
  EXPECT_EQ(info.last_acked_seq(), 2u);
  EXPECT_EQ(info.map_id(), "office_b1");
  // A fix on the ground floor after that pose lies 370 m off the level it
  // would be applied on: refused when it comes, saying which level.
  v1::TrackRequest ground_fix = fix;
  ground_fix.mutable_beacon_fix()->set_x_m(30);
  const grpc::Status bad = Run("tok-alice", {OpenMsg("lv2"), Batch(1, t, 0), pose, ground_fix},
                               /*close=*/false);
  EXPECT_EQ(bad.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(bad.error_message(), HasSubstr("not within 100 m of the map (x 400..460"));
  EXPECT_THAT(service_->MetricsText("r"), HasSubstr("headway_held_inputs_dropped_total 0\n"));
}

TEST_F(HostileClientsTest, HeldBeaconMessagesAreCappedByBytes) {
  // 20 near-4 MiB scans took +824 MB RSS. A scan is at most 1024
  // observations with 128-byte ids (~140 KB); 40 of them pass that check
  // one by one and are over 4 MiB together.
  v1::TrackRequest scan;
  for (int i = 0; i < 1000; ++i) {
    v1::BeaconObservation* o = scan.mutable_beacon_scan()->add_observations();
    o->set_id(std::string(128, 'b'));
    o->set_rssi_dbm(-70);
  }
  ASSERT_GT(scan.ByteSizeLong() * 40, size_t{5} << 20);
  std::vector<v1::TrackRequest> msgs = {OpenMsg("flood")};
  msgs.insert(msgs.end(), 40, scan);
  const grpc::Status st = Run("tok-alice", msgs);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_THAT(st.error_message(), HasSubstr("MiB of them without an IMU batch"));
}

TEST_F(HostileClientsTest, AStreamThatSendsNothingIsCutOff) {
  Stop();
  Start("", 3600, [](ServiceOptions* o) { o->stream_idle_timeout_s = 1; });
  grpc::ClientContext never_opened;
  auto silent = Open(&never_opened, "tok-alice");
  grpc::Status st;
  auto opened = KeepOpen("quiet", &st);
  ASSERT_TRUE(st.ok());
  v1::TrackResponse resp;
  EXPECT_FALSE(silent->Read(&resp));  // returns once the server cuts it (~1-2 s)
  EXPECT_EQ(silent->Finish().error_code(), grpc::StatusCode::CANCELLED);
  EXPECT_FALSE(opened->stream->Read(&resp));
  opened->stream->Finish();
  for (int i = 0; i < 100 && service_->live_streams_for_testing() > 0; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  EXPECT_EQ(service_->live_streams_for_testing(), 0u);
  EXPECT_FALSE(Info("quiet").streaming());  // the session stays, free to resume
}

TEST_F(HostileClientsTest, AClientThatNeverReadsIsNoLongerRead) {
  // 1.5 million unread replies grew the server by 83 MB. The client's own
  // receive window is kept small (no BDP probing) so that what is in flight
  // is bounded on its side too.
  grpc::ChannelArguments args;
  args.SetInt(GRPC_ARG_HTTP2_BDP_PROBE, 0);
  args.SetInt(GRPC_ARG_HTTP2_STREAM_LOOKAHEAD_BYTES, 64 * 1024);
  auto channel = grpc::CreateCustomChannel(absl::StrCat("127.0.0.1:", port_),
                                           grpc::InsecureChannelCredentials(), args);
  auto stub = v1::Positioning::NewStub(channel);
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-alice");
  auto stream = stub->Track(&ctx);
  ASSERT_TRUE(stream->Write(OpenMsg("deaf")));
  constexpr int kBatches = 250000;
  std::atomic<int> written{0};
  std::thread writer([&] {
    for (int i = 1; i <= kBatches; ++i) {
      if (!stream->Write(Batch(i, 1'000'000'000 + int64_t{i} * 10'000'000, 0))) return;
      written = i;
    }
  });
  // The server stops reading: the acknowledged count stops growing well
  // short of what the client tried to send.
  uint64_t acked = 0, before = 1;
  for (int i = 0; i < 100 && acked != before; ++i) {
    before = acked;
    std::this_thread::sleep_for(std::chrono::milliseconds(500));
    acked = Info("deaf").last_acked_seq();
  }
  EXPECT_EQ(acked, before) << "still growing";
  std::cout << "acked " << acked << " of " << written.load() << " written\n";
  EXPECT_LT(acked, static_cast<uint64_t>(kBatches / 2));
  EXPECT_LT(written.load(), kBatches);
  ctx.TryCancel();
  writer.join();
  stream->Finish();
}

TEST_F(HostileClientsTest, AMessageThatIsNotATrackRequestEndsTheStreamWithAnError) {
  grpc::GenericStub generic(Channel());
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-alice");
  grpc::CompletionQueue cq;
  auto call = generic.PrepareCall(&ctx, "/headway.v1.Positioning/Track", &cq);
  void* tag;
  bool ok;
  call->StartCall(reinterpret_cast<void*>(1));
  ASSERT_TRUE(cq.Next(&tag, &ok) && ok);
  auto send = [&](const std::string& bytes) {
    grpc::Slice slice(bytes);
    grpc::ByteBuffer buf(&slice, 1);
    call->Write(buf, reinterpret_cast<void*>(2));
    return cq.Next(&tag, &ok) && ok;
  };
  ASSERT_TRUE(send(OpenMsg("garbled").SerializeAsString()));
  ASSERT_TRUE(send(std::string("\x12\xff\xff\xff\xff\x0f", 6)));  // a length past the end
  call->WritesDone(reinterpret_cast<void*>(3));
  cq.Next(&tag, &ok);
  grpc::ByteBuffer in;
  do {
    call->Read(&in, reinterpret_cast<void*>(4));
  } while (cq.Next(&tag, &ok) && ok);
  grpc::Status st;
  call->Finish(&st, reinterpret_cast<void*>(5));
  ASSERT_TRUE(cq.Next(&tag, &ok));
  EXPECT_FALSE(st.ok());
  EXPECT_FALSE(st.error_message().empty());
  cq.Shutdown();
  while (cq.Next(&tag, &ok)) {
  }
}

// A TCP relay on loopback that can freeze: it keeps both sockets open and
// stops moving bytes, like a phone that vanished without a FIN.
class FreezableRelay {
 public:
  explicit FreezableRelay(int to_port) {
    listen_fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ::bind(listen_fd_, reinterpret_cast<sockaddr*>(&a), sizeof a);
    ::listen(listen_fd_, 1);
    socklen_t len = sizeof a;
    ::getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&a), &len);
    port_ = ntohs(a.sin_port);
    thread_ = std::thread([this, to_port] { Run(to_port); });
  }
  ~FreezableRelay() {
    stop_ = true;
    thread_.join();
    for (int fd : {listen_fd_, client_fd_, server_fd_})
      if (fd >= 0) ::close(fd);
  }
  int port() const { return port_; }
  void Freeze() { frozen_ = true; }

 private:
  void Run(int to_port) {
    pollfd l{listen_fd_, POLLIN, 0};
    while (!stop_ && ::poll(&l, 1, 50) == 0) {
    }
    if (stop_) return;
    client_fd_ = ::accept(listen_fd_, nullptr, nullptr);
    server_fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = htons(static_cast<uint16_t>(to_port));
    if (::connect(server_fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) return;
    char buf[16384];
    while (!stop_) {
      if (frozen_) {
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
        continue;
      }
      pollfd p[2] = {{client_fd_, POLLIN, 0}, {server_fd_, POLLIN, 0}};
      if (::poll(p, 2, 50) <= 0) continue;
      for (int k = 0; k < 2; ++k) {
        if (!(p[k].revents & (POLLIN | POLLHUP))) continue;
        const ssize_t n = ::read(p[k].fd, buf, sizeof buf);
        if (n <= 0) return;
        if (::write(k == 0 ? server_fd_ : client_fd_, buf, static_cast<size_t>(n)) != n) return;
      }
    }
  }
  int listen_fd_ = -1, client_fd_ = -1, server_fd_ = -1, port_ = 0;
  std::atomic<bool> stop_{false}, frozen_{false};
  std::thread thread_;
};

TEST_F(HostileClientsTest, APhoneThatVanishedWithoutClosingIsFoundByKeepalive) {
  // Its session was locked for 160 s or more.
  Stop();
  TransportOptions t;
  t.keepalive_time_s = 1;
  t.keepalive_timeout_s = 1;
  Start("", 3600, {}, t);
  FreezableRelay relay(port_);
  auto channel = grpc::CreateChannel(absl::StrCat("127.0.0.1:", relay.port()),
                                     grpc::InsecureChannelCredentials());
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-alice");
  auto stream = v1::Positioning::NewStub(channel)->Track(&ctx);
  ASSERT_TRUE(stream->Write(OpenMsg("vanishing")));
  v1::TrackResponse resp;
  ASSERT_TRUE(stream->Read(&resp));
  ASSERT_TRUE(Info("vanishing").streaming());
  relay.Freeze();
  const auto t0 = std::chrono::steady_clock::now();
  while (Info("vanishing").streaming() &&
         std::chrono::steady_clock::now() - t0 < std::chrono::seconds(20))
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  const double found_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_FALSE(Info("vanishing").streaming());
  EXPECT_LT(found_s, 10.0);  // keepalive 1 s + 1 s, with the scheduling of a busy machine
  std::cout << "dead connection found after " << found_s << " s\n";
  ctx.TryCancel();
}

TEST_F(HostileClientsTest, SocketsThatNeverSpeakAreClosed) {
  // 300 of them used to hold 300 descriptors for good.
  Stop();
  TransportOptions t;
  t.handshake_timeout_s = 0.5;
  Start("", 3600, {}, t);
  std::vector<int> fds;
  for (int i = 0; i < 50; ++i) {
    const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = htons(static_cast<uint16_t>(port_));
    ASSERT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
    fds.push_back(fd);
  }
  int closed = 0;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  for (int fd : fds) {
    // The server speaks first (its HTTP/2 settings), then hangs up.
    char buf[256];
    while (std::chrono::steady_clock::now() < deadline) {
      pollfd p{fd, POLLIN, 0};
      if (::poll(&p, 1, 100) != 1) continue;
      if (::read(fd, buf, sizeof buf) <= 0) {
        ++closed;
        break;
      }
    }
    ::close(fd);
  }
  EXPECT_EQ(closed, 50);
  // The server still takes new clients.
  EXPECT_TRUE(Run("tok-alice", {OpenMsg("after")}).ok());
}

}  // namespace
}  // namespace headway::server
