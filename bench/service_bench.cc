// One IMU batch end to end through the real service, in-process: the
// client writes a 1 s batch (100 Hz, packed as `headway replay` sends it)
// (and the beacon messages before it) and reads until its ack (updates
// inside). Arg 0: gRPC's in-process
// channel; arg 1: TCP on loopback. Times include the client's share.
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "benchmark/benchmark.h"
#include "client/replay.h"
#include "core/eval/positioning.h"
#include "core/sim/office.h"
#include "grpcpp/grpcpp.h"
#include "server/positioning_service.h"

namespace headway::server {
namespace {

const client::Messages& Batches() {
  static const auto* msgs = [] {
    eval::SimWalkOptions o;
    o.seed = 1;
    o.duration_s = 600;
    auto walk = eval::SimulatePositioningWalk(o);
    auto* m = new client::Messages(client::BuildTrackMessages(walk->events, 1.0));
    return m;
  }();
  return *msgs;
}

void BM_BatchThroughService(benchmark::State& state) {
  static const auto* modes =
      new CarryingModeClassifier(*CarryingModeClassifier::Load(DefaultModeModelPath()));
  ServiceOptions o;
  o.tokens = {{"tok", "bench"}};
  o.pipeline = PipelineOptions::ForFilter(FilterKind::kMpf);
  std::map<std::string, std::unique_ptr<ServedMap>> maps;
  maps["office"] = std::make_unique<ServedMap>(sim::OfficeFloorMap());
  PositioningService service(o, std::move(maps), modes);
  grpc::ServerBuilder b;
  int port = 0;
  const bool tcp = state.range(0) == 1;
  if (tcp) b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
  b.RegisterService(&service);
  std::unique_ptr<grpc::Server> server = b.BuildAndStart();
  std::shared_ptr<grpc::Channel> channel =
      tcp ? grpc::CreateChannel(absl::StrCat("127.0.0.1:", port),
                                grpc::InsecureChannelCredentials())
          : server->InProcessChannel(grpc::ChannelArguments());
  auto stub = v1::Positioning::NewStub(channel);
  const client::Messages& msgs = Batches();
  int session = 0;
  size_t next = 0;
  int64_t updates = 0;
  std::unique_ptr<grpc::ClientContext> ctx;
  std::unique_ptr<grpc::ClientReaderWriter<v1::TrackRequest, v1::TrackResponse>> stream;
  v1::TrackResponse r;
  auto open = [&] {
    ctx = std::make_unique<grpc::ClientContext>();
    ctx->AddMetadata("authorization", "Bearer tok");
    stream = stub->Track(ctx.get());
    v1::TrackRequest req;
    req.mutable_open()->set_session_id(absl::StrCat("s", ++session));
    req.mutable_open()->set_map_id("office");
    req.mutable_open()->set_updates_in_ack(true);
    stream->Write(req);
    stream->Read(&r);
    next = 0;
  };
  auto close = [&] {
    v1::TrackRequest req;
    req.mutable_close();
    stream->Write(req);
    stream->WritesDone();
    while (stream->Read(&r)) {
    }
    stream->Finish();
  };
  open();
  for (auto _ : state) {
    // Beacon messages go with the batch after them (the walk starts at the
    // first fix).
    while (next < msgs.requests.size() && !msgs.requests[next].has_imu())
      stream->Write(msgs.requests[next++]);
    if (next == msgs.requests.size()) {  // the walk is over: a new session
      state.PauseTiming();
      close();
      open();
      state.ResumeTiming();
      continue;
    }
    stream->Write(msgs.requests[next++]);
    while (stream->Read(&r) && !r.has_ack()) {
    }
    updates += r.ack().updates_size();
  }
  close();
  state.counters["steps_per_batch"] =
      benchmark::Counter(static_cast<double>(updates) / static_cast<double>(state.iterations()));
  server->Shutdown();
}
BENCHMARK(BM_BatchThroughService)->Arg(0)->Arg(1)->ArgName("tcp")->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace headway::server
