#include "client/replay.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <thread>

#include "absl/strings/str_cat.h"
#include "core/io/json.h"
#include "core/io/proto_convert.h"
#include "headway/v1/positioning.grpc.pb.h"
#include "server/api_convert.h"

namespace headway::client {

Messages BuildTrackMessages(const std::vector<SensorEvent>& events, double batch_s) {
  Messages m;
  std::vector<ImuSample> batch;          // sent packed (v1::PackedImu)
  std::vector<PressureSample> pressure;  // sent with the batch
  uint64_t seq = 0;
  auto flush = [&](int64_t t) {
    if (batch.empty()) return;
    v1::TrackRequest r;
    r.mutable_imu()->set_seq(++seq);
    io::PackSamples(batch, r.mutable_imu()->mutable_packed());
    for (const PressureSample& p : pressure) {
      v1::PressureSample* out = r.mutable_imu()->add_pressure();
      out->set_t_ns(p.t_ns);
      out->set_pressure_hpa(static_cast<float>(p.pressure_hpa));
    }
    pressure.clear();
    m.requests.push_back(std::move(r));
    m.seq_before.push_back(seq);
    m.t_ns.push_back(t);
    batch.clear();
  };
  for (const SensorEvent& e : events) {
    if (const auto* s = std::get_if<ImuSample>(&e)) {
      batch.push_back(*s);
      if (s->t_ns - batch.front().t_ns >= SToNs(batch_s)) flush(s->t_ns);
      continue;
    }
    if (const auto* p = std::get_if<PressureSample>(&e)) {
      pressure.push_back(*p);
      continue;
    }
    v1::TrackRequest r;
    int64_t t = 0;
    if (const auto* scan = std::get_if<BeaconScan>(&e)) {
      t = scan->t_ns;
      io::ToProto(*scan, r.mutable_beacon_scan());
    } else if (const auto* fix = std::get_if<BeaconFix>(&e)) {
      t = fix->t_ns;
      io::ToProto(*fix, r.mutable_beacon_fix());
    } else {
      continue;
    }
    flush(t);  // keep time order: the samples before the scan go first
    m.requests.push_back(std::move(r));
    m.seq_before.push_back(seq);
    m.t_ns.push_back(t);
  }
  // Readings after the last sample would reach no step: nothing to send.
  flush(events.empty() ? 0 : EventTimeNs(events.back()));
  return m;
}

absl::StatusOr<ReplayResult> Replay(const std::function<std::shared_ptr<grpc::Channel>()>& connect,
                                    const std::vector<SensorEvent>& events,
                                    const ReplayOptions& o) {
  if (o.session_id.empty()) return absl::InvalidArgumentError("replay: session_id is empty");
  const Messages msgs = BuildTrackMessages(events, o.batch_s);
  ReplayResult result;
  for (const v1::TrackRequest& r : msgs.requests) result.batches += r.has_imu();
  std::atomic<uint64_t> acked{0};
  int64_t next_step = 1;
  const auto wall0 = std::chrono::steady_clock::now();
  const int64_t t0 = msgs.t_ns.empty() ? 0 : msgs.t_ns.front();
  for (int attempt = 0;; ++attempt) {
    auto stub = v1::Positioning::NewStub(connect());
    grpc::ClientContext ctx;
    if (!o.token.empty()) ctx.AddMetadata("authorization", "Bearer " + o.token);
    ctx.AddMetadata("x-headway-session", SessionRouteKey(o.session_id));  // balancers hash on it
    std::unique_ptr<grpc::ClientReaderWriter<v1::TrackRequest, v1::TrackResponse>> stream =
        stub->Track(&ctx);
    v1::TrackRequest open;
    open.mutable_open()->set_session_id(o.session_id);
    open.mutable_open()->set_map_id(o.map_id);
    open.mutable_open()->set_updates_in_ack(o.updates_in_ack);
    // What this client has seen acknowledged: the server sends again what it
    // applied after that (a connection can die between the two).
    if (attempt > 0) open.mutable_open()->set_client_acked_seq(acked.load());
    // Always sent: a resumed session ignores it, and a session the server
    // lost entirely (a crash before its first snapshot) needs it again.
    if (o.initial_pose) api::ToProto(*o.initial_pose, open.mutable_open()->mutable_initial_pose());
    if (o.mag_calibration)
      api::ToProto(*o.mag_calibration, open.mutable_open()->mutable_mag_calibration());
    bool write_ok = stream->Write(open);
    v1::TrackResponse resp;
    if (write_ok && stream->Read(&resp) && resp.has_opened()) {
      attempt = 0;  // the limit counts consecutive failures
      const uint64_t server_acked = resp.opened().last_acked_seq();
      if (server_acked < acked.load())
        result.resent_batches += static_cast<int64_t>(acked.load() - server_acked);
      acked = server_acked;
      result.resumed_after_seq = server_acked;
      // Reader: updates and acks, on its own thread.
      std::thread reader([&] {
        v1::TrackResponse r;
        auto take = [&](const v1::PositionUpdate& u) {
          PositionEstimate e = api::FromProto(u);
          if (e.step < next_step) return;  // seen before a reconnect
          next_step = e.step + 1;
          if (o.on_update) o.on_update(e);
          result.track.push_back(e);
        };
        while (stream->Read(&r)) {
          if (r.has_ack()) {
            for (const v1::PositionUpdate& u : r.ack().updates()) take(u);
            acked = std::max<uint64_t>(acked.load(), r.ack().seq());
          } else if (r.has_update()) {
            take(r.update());
          }
        }
      });
      const uint64_t resume_after = server_acked;
      for (size_t i = 0; i < msgs.requests.size() && write_ok; ++i) {
        // Applied before a reconnect: batches up to the acknowledged one,
        // and beacon messages sent before it (those after it are resent).
        const bool is_batch = msgs.requests[i].has_imu();
        if (is_batch ? msgs.seq_before[i] <= resume_after : msgs.seq_before[i] < resume_after)
          continue;
        if (o.speed > 0) {
          const auto due = wall0 + std::chrono::nanoseconds(static_cast<int64_t>(
                                       static_cast<double>(msgs.t_ns[i] - t0) / o.speed));
          std::this_thread::sleep_until(due);
        }
        write_ok = stream->Write(msgs.requests[i]);
        if (is_batch && o.vanish_after_batches > 0 &&
            msgs.seq_before[i] == static_cast<uint64_t>(o.vanish_after_batches)) {
          // Wait for its acknowledgement, then disappear mid-stream.
          while (acked.load() < msgs.seq_before[i])
            std::this_thread::sleep_for(std::chrono::milliseconds(1));
          ctx.TryCancel();
          reader.join();
          stream->Finish();
          return result;
        }
      }
      if (write_ok) {
        v1::TrackRequest close;
        close.mutable_close();
        write_ok = stream->Write(close);
        stream->WritesDone();
      }
      reader.join();
    }
    const grpc::Status st = stream->Finish();
    if (st.ok() && write_ok) return result;
    // ABORTED: the server has not yet seen the old stream die, or the
    // session moved to another replica. INTERNAL: a stream reset by a proxy
    // (nginx resets its client's stream when the replica behind it dies);
    // headwayd itself never answers a request with it. All are safe to
    // retry: a resumed session skips what it already applied.
    const bool retry = st.error_code() == grpc::StatusCode::UNAVAILABLE ||
                       st.error_code() == grpc::StatusCode::CANCELLED ||
                       st.error_code() == grpc::StatusCode::ABORTED ||
                       st.error_code() == grpc::StatusCode::INTERNAL || (st.ok() && !write_ok);
    if (!retry || attempt >= o.max_reconnects)
      return absl::Status(static_cast<absl::StatusCode>(st.error_code()),
                          absl::StrCat("Track: ", st.error_message()));
    ++result.reconnects;
    std::this_thread::sleep_for(std::chrono::milliseconds(std::min(2000, 200 * (attempt + 1))));
  }
}

std::string SessionRouteKey(const std::string& session_id) {
  std::string out;
  for (const char ch : session_id) {
    const auto c = static_cast<unsigned char>(ch);
    if (c >= 0x20 && c < 0x7f && c != '%') {
      out += ch;
    } else {
      absl::StrAppend(&out, "%", absl::Hex(c, absl::kZeroPad2));
    }
  }
  return out;
}

absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> ClientCredentials(
    bool insecure, const std::string& tls_ca_path) {
  if (insecure) return grpc::InsecureChannelCredentials();
  grpc::SslCredentialsOptions ssl;
  if (!tls_ca_path.empty()) {
    absl::StatusOr<std::string> pem = io::ReadFileToString(tls_ca_path, 1 << 20);
    if (!pem.ok()) return pem.status();
    ssl.pem_root_certs = *std::move(pem);
  }
  return grpc::SslCredentials(ssl);
}

}  // namespace headway::client
