// The Track stream: open or resume a session, then IMU batches (seq, ack,
// resend after a reconnect), beacon and pose messages applied with the next
// batch, and close.
#ifndef HEADWAY_SERVER_TRACK_REACTOR_H_
#define HEADWAY_SERVER_TRACK_REACTOR_H_

#include <chrono>
#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include "core/pipeline/pipeline.h"
#include "grpcpp/grpcpp.h"
#include "headway/v1/positioning.grpc.pb.h"
#include "server/session_registry.h"

namespace headway::server {

class PositioningService;

// Reads one message at a time: the next read starts only when a worker has
// applied the previous message, and not while more than kMaxQueuedReplies
// replies wait to be written, so that neither a client sending faster than
// it is served nor one that never reads costs unbounded memory.
class TrackReactor final : public grpc::ServerBidiReactor<v1::TrackRequest, v1::TrackResponse> {
 public:
  static constexpr size_t kMaxQueuedReplies = 1000;
  // Beacon and pose messages held for the next batch, by count and by size.
  static constexpr size_t kMaxPending = 10000;
  static constexpr size_t kMaxPendingBytes = size_t{4} << 20;

  TrackReactor(PositioningService* service, grpc::CallbackServerContext* context, std::string user);
  // A stream refused before it starts.
  TrackReactor(PositioningService* service, const grpc::Status& refused);

  void OnReadDone(bool ok) override;
  void OnWriteDone(bool ok) override;
  void OnDone() override;

 private:
  using PendingInput = std::variant<BeaconFix, BeaconScan, filter::PoseInput>;

  grpc::Status Handle(const v1::TrackRequest& req);
  grpc::Status Open(const v1::OpenSession& open);
  // ABORTED: a newer stream of this user took the session over (the phone
  // reconnected while this connection looked alive).
  grpc::Status TakenOver() const;
  grpc::Status ApplyBatch(const v1::ImuBatch& b);
  grpc::Status Hold(const v1::TrackRequest& req);
  void ApplyPending(Pipeline& p);
  void ResendRecent(uint64_t client_acked);
  // The ack of batch seq: after its updates, or with them inside
  // (updates_in_ack_).
  void Ack(uint64_t seq, const std::vector<PositionEstimate>& updates);
  void Write(v1::TrackResponse r);
  // Starts the next read unless too many replies wait (mu_ held).
  void ReadNextLocked();
  void Release(bool end_session);
  void FinishWith(const grpc::Status& st);

  PositioningService* service_;
  std::string user_;
  uint64_t stream_ = 0;  // in the service's StreamTable; 0: refused
  v1::TrackRequest request_;
  std::chrono::steady_clock::time_point read_at_;  // when request_ arrived
  std::shared_ptr<Session> session_;
  bool closing_ = false, got_close_ = false;
  bool updates_in_ack_ = false;  // OpenSession.updates_in_ack
  std::vector<PendingInput> pending_;
  size_t pending_bytes_ = 0;
  // The floor the last held pose names: later held messages are checked on
  // its level, where they will be applied.
  std::optional<int> pending_floor_;
  std::mutex mu_;  // guards the write queue, the paused read and the finish state
  std::deque<v1::TrackResponse> writes_;
  bool writing_ = false, read_paused_ = false, finish_pending_ = false, finished_ = false;
  bool released_ = false;
  grpc::Status finish_status_;
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_TRACK_REACTOR_H_
