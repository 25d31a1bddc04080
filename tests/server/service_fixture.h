// A real Positioning service on a real gRPC server on loopback, with a
// simulated walk through four carrying modes, for the service tests.
#ifndef HEADWAY_TESTS_SERVER_SERVICE_FIXTURE_H_
#define HEADWAY_TESTS_SERVER_SERVICE_FIXTURE_H_

#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "client/replay.h"
#include "core/eval/positioning.h"
#include "core/sim/simulator.h"
#include "grpcpp/grpcpp.h"
#include "gtest/gtest.h"
#include "server/api_convert.h"
#include "server/positioning_service.h"
#include "server/transport.h"

namespace headway::server {

using Stream = grpc::ClientReaderWriter<v1::TrackRequest, v1::TrackResponse>;

class PositioningServiceTest : public ::testing::Test {
 protected:
  // ResumeResendsWhatTheClientMissed, with or without updates in acks on
  // the first stream and on the resuming one, as `token`'s user.
  void ResumeAfterMissedAnswers(bool first_in_ack, bool resume_in_ack, const std::string& token);
  static void SetUpTestSuite() {
    auto c = CarryingModeClassifier::Load(DefaultModeModelPath());
    ASSERT_TRUE(c.ok());
    modes_ = new CarryingModeClassifier(*std::move(c));
    eval::SimWalkOptions o;
    o.seed = 4;
    o.duration_s = 150;  // four carrying modes
    walk_ = new eval::SimWalk(*eval::SimulatePositioningWalk(o));
    // What the phone sends: floats, as the proto carries them.
    for (SensorEvent& e : walk_->events) {
      if (auto* s = std::get_if<ImuSample>(&e)) {
        s->accel_mps2 = s->accel_mps2.cast<float>().cast<double>();
        s->gyro_radps = s->gyro_radps.cast<float>().cast<double>();
        s->mag_ut = s->mag_ut.cast<float>().cast<double>();
      } else if (auto* scan = std::get_if<BeaconScan>(&e)) {
        for (auto& ob : scan->observations) {
          ob.rssi_dbm = static_cast<float>(ob.rssi_dbm);
          ob.tx_power_dbm = static_cast<float>(ob.tx_power_dbm);
        }
      } else if (auto* fix = std::get_if<BeaconFix>(&e)) {
        fix->accuracy_m = static_cast<float>(fix->accuracy_m);
      }
    }
  }
  void SetUp() override { Start(""); }
  void Start(const std::string& state_dir, double idle_timeout_s = 3600,
             const std::function<void(ServiceOptions*)>& tweak = {},
             const TransportOptions& transport = {}) {
    ServiceOptions o;
    o.state_dir = state_dir;
    o.idle_timeout_s = idle_timeout_s;
    o.tokens = {
        {"tok-alice", "alice"}, {"tok-bob", "bob"}, {"tok-carol", "carol"}, {"tok-dave", "dave"}};
    o.pipeline = PipelineOptions::ForFilter(FilterKind::kMpf);
    if (tweak) tweak(&o);
    std::map<std::string, std::unique_ptr<ServedMap>> maps;
    maps["office"] = std::make_unique<ServedMap>(sim::OfficeFloorMap());
    if (maps_tweak_) maps_tweak_(&maps);
    service_ = std::make_unique<PositioningService>(o, std::move(maps), modes_);
    ASSERT_TRUE(service_->LoadAll().ok());
    grpc::ServerBuilder b;
    b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
    ConfigureTransport(transport, &b);
    b.RegisterService(service_.get());
    server_ = b.BuildAndStart();
    ASSERT_TRUE(server_ && port_ > 0);
  }
  void TearDown() override { Stop(); }
  // Changes the served maps (office only by default) before Start.
  std::function<void(std::map<std::string, std::unique_ptr<ServedMap>>*)> maps_tweak_;
  void Stop() {
    if (!server_) return;
    server_->Shutdown();
    server_.reset();
    ASSERT_TRUE(service_->SaveAll().ok());
    service_.reset();
  }
  std::shared_ptr<grpc::Channel> Channel() const {
    return grpc::CreateChannel(absl::StrCat("127.0.0.1:", port_),
                               grpc::InsecureChannelCredentials());
  }
  // The track an offline pipeline gives for the same events.
  static std::vector<PositionEstimate> Reference() {
    filter::MapContext map(sim::OfficeFloorMap());
    Pipeline p(&map, modes_, PipelineOptions::ForFilter(FilterKind::kMpf));
    std::vector<PositionEstimate> out;
    eval::FeedOptions feed;
    for (const SensorEvent& e : walk_->events) EXPECT_TRUE(eval::FeedEvent(e, feed, &p, &out).ok());
    return out;
  }
  client::ReplayOptions Options(const std::string& id, const std::string& token = "tok-alice") {
    client::ReplayOptions o;
    o.session_id = id;
    o.token = token;
    return o;
  }
  std::unique_ptr<Stream> Open(grpc::ClientContext* ctx, const std::string& token) {
    if (!token.empty()) ctx->AddMetadata("authorization", "Bearer " + token);
    stub_ = v1::Positioning::NewStub(Channel());
    return stub_->Track(ctx);
  }
  static v1::TrackRequest OpenMsg(const std::string& id, const std::string& map = "office") {
    v1::TrackRequest r;
    r.mutable_open()->set_session_id(id);
    r.mutable_open()->set_map_id(map);
    return r;
  }
  static v1::TrackRequest Batch(uint64_t seq, int64_t t_ns, double ax) {
    v1::TrackRequest r;
    r.mutable_imu()->set_seq(seq);
    v1::ImuSample* s = r.mutable_imu()->add_samples();
    s->set_t_ns(t_ns);
    s->mutable_accel_mps2()->set_x(static_cast<float>(ax));
    s->mutable_accel_mps2()->set_z(9.81f);
    return r;
  }

  inline static CarryingModeClassifier* modes_ = nullptr;
  inline static eval::SimWalk* walk_ = nullptr;
  std::unique_ptr<PositioningService> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<v1::Positioning::Stub> stub_;
  int port_ = 0;
};

// EndSession for `id` as the user of `token`, on `channel`.
inline grpc::Status EndSessionRpc(const std::shared_ptr<grpc::Channel>& channel,
                                  const std::string& id, const std::string& token) {
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer " + token);
  v1::EndSessionRequest req;
  req.set_session_id(id);
  v1::SessionInfo info;
  return v1::Positioning::NewStub(channel)->EndSession(&ctx, req, &info);
}

inline void ExpectSameTracks(const std::vector<PositionEstimate>& a,
                             const std::vector<PositionEstimate>& b) {
  ASSERT_EQ(a.size(), b.size());
  ASSERT_GT(a.size(), 100u);
  for (size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a[i].t_ns, b[i].t_ns) << i;
    ASSERT_EQ(a[i].x_m, b[i].x_m) << i;
    ASSERT_EQ(a[i].y_m, b[i].y_m) << i;
    ASSERT_EQ(static_cast<float>(a[i].radius67_m), static_cast<float>(b[i].radius67_m)) << i;
  }
}

}  // namespace headway::server

#endif  // HEADWAY_TESTS_SERVER_SERVICE_FIXTURE_H_
