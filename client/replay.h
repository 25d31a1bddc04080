// The client side of headway.v1.Positioning/Track: streams a recorded log
// as a phone would (IMU batches of batch_s seconds, beacon messages in time
// order), collects the updates, and resumes after a dropped connection by
// reopening the session and resending what was not acknowledged.
#ifndef HEADWAY_CLIENT_REPLAY_H_
#define HEADWAY_CLIENT_REPLAY_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/calib/mag_calibration.h"
#include "core/io/sensor_stream.h"
#include "core/pipeline/pipeline.h"
#include "grpcpp/grpcpp.h"
#include "headway/v1/positioning.grpc.pb.h"

namespace headway::client {

struct ReplayOptions {
  std::string session_id;
  std::string map_id = "office";
  std::string token;  // sent as 'authorization: Bearer TOKEN' when set
  double batch_s = 1.0;
  double speed = 0;  // 0: as fast as possible; 1: real time; 10: ten times
  std::optional<filter::PoseInput> initial_pose;
  std::optional<calib::MagCalibration> mag_calibration;
  // Reconnect attempts after a failure (UNAVAILABLE, ABORTED, a dropped
  // stream), counted since the last successful open, with a backoff growing
  // by 0.2 s up to 2 s: the default rides out about 30 s of server downtime
  // (a restart included), each time it happens.
  int max_reconnects = 20;
  // Testing: vanish (cancel the stream, no close) after sending this many
  // batches, leaving the session on the server to be resumed.
  int64_t vanish_after_batches = 0;
  // Ask for a batch's step updates inside its ack (one response per batch);
  // false: each step's update as its own message.
  bool updates_in_ack = true;
  // Called for every update as it arrives (progress, printing).
  std::function<void(const PositionEstimate&)> on_update;
};

struct ReplayResult {
  std::vector<PositionEstimate> track;  // one per step, in order, no duplicates
  int64_t batches = 0;
  int reconnects = 0;
  // Batches sent again because the server had lost them: acknowledged
  // before a crash but not in its last snapshot.
  int64_t resent_batches = 0;
  // The last open's opened.last_acked_seq: where the server resumed the
  // session (0: from its start).
  uint64_t resumed_after_seq = 0;
};

// The x-headway-session metadata value for a session id: the id, with
// bytes outside printable ASCII (and '%') percent-encoded, as gRPC metadata
// must be ASCII.
std::string SessionRouteKey(const std::string& session_id);

// Credentials for the CLI's --insecure / --tls-ca flags: plaintext, or TLS
// trusting `tls_ca_path` (PEM; empty: the system's roots).
absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> ClientCredentials(
    bool insecure, const std::string& tls_ca_path);

// A log as Track messages (IMU batches numbered from 1, beacon messages in
// time order); seq_before[i] is the seq of the last batch at or before
// message i (what a resume skips).
struct Messages {
  std::vector<v1::TrackRequest> requests;
  std::vector<uint64_t> seq_before;
  std::vector<int64_t> t_ns;  // device time of each message, for pacing
};
// An update as the estimate it carries.

Messages BuildTrackMessages(const std::vector<SensorEvent>& events, double batch_s);

absl::StatusOr<ReplayResult> Replay(const std::function<std::shared_ptr<grpc::Channel>()>& connect,
                                    const std::vector<SensorEvent>& events,
                                    const ReplayOptions& options);

}  // namespace headway::client

#endif  // HEADWAY_CLIENT_REPLAY_H_
