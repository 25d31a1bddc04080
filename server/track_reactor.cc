#include "server/track_reactor.h"

#include <algorithm>
#include <chrono>

#include "absl/strings/str_cat.h"
#include "core/io/proto_convert.h"
#include "server/api_convert.h"
#include "server/log.h"
#include "server/positioning_service.h"
#include "server/status.h"

namespace headway::server {
namespace {

// What a held beacon or pose message costs in memory, roughly.
size_t HeldBytes(const v1::TrackRequest& req) {
  size_t n = 64;
  if (req.has_beacon_scan())
    for (const v1::BeaconObservation& o : req.beacon_scan().observations()) n += 48 + o.id().size();
  return n;
}

}  // namespace

TrackReactor::TrackReactor(PositioningService* service, grpc::CallbackServerContext* context,
                           std::string user)
    : service_(service), user_(std::move(user)), stream_(service->streams_.Add(context)) {
  StartRead(&request_);
}

TrackReactor::TrackReactor(PositioningService* service, const grpc::Status& refused)
    : service_(service) {
  Finish(refused);
}

void TrackReactor::OnReadDone(bool ok) {
  if (!ok) {
    // The client half-closed, vanished or sent bytes that are not a
    // TrackRequest (gRPC reports all three alike): keep the session.
    Release(/*end_session=*/false);
    FinishWith(
        got_close_
            ? grpc::Status::OK
            : Invalid("the stream ended without 'close', or with a message that is not "
                      "a TrackRequest (string fields must be UTF-8); a session is kept (resume it "
                      "with 'open')"));
    return;
  }
  service_->streams_.Touch(stream_);
  read_at_ = std::chrono::steady_clock::now();  // one read at a time: no race
  service_->PoolFor(request_).Post([this] {
    const grpc::Status st = Handle(request_);
    if (!st.ok()) {
      Log(LogLevel::kWarning, "stream_refused",
          {{"user", user_},
           {"session", session_ ? session_->id : request_.open().session_id()},
           {"code", absl::StrCat(st.error_code())},
           {"error", st.error_message()}});
    }
    // Parsing into the kept message would keep the last batch's arrays
    // allocated between batches, for every idle stream (~3 KB each).
    request_ = v1::TrackRequest();
    if (!st.ok() || closing_) {
      // The session is free (or gone) before the client sees the status,
      // so an immediate reconnect can resume it.
      Release(/*end_session=*/closing_ && st.ok());
      FinishWith(st);
      return;
    }
    std::lock_guard<std::mutex> lock(mu_);
    ReadNextLocked();
  });
}

void TrackReactor::ReadNextLocked() {
  if (finish_pending_ || finished_) return;
  if (writes_.size() > kMaxQueuedReplies) {
    read_paused_ = true;  // OnWriteDone resumes once the client reads again
    return;
  }
  StartRead(&request_);
}

void TrackReactor::OnWriteDone(bool ok) {
  std::unique_lock<std::mutex> lock(mu_);
  writes_.pop_front();
  if (!ok) writes_.clear();  // the stream is gone
  if (read_paused_ && writes_.size() <= kMaxQueuedReplies / 2) {
    read_paused_ = false;
    StartRead(&request_);  // on a dead stream it fails at once: cleanup follows
  }
  if (!writes_.empty()) {
    StartWrite(&writes_.front());
    return;
  }
  writing_ = false;
  if (!finish_pending_) return;
  finish_pending_ = false;
  finished_ = true;
  const grpc::Status st = finish_status_;
  lock.unlock();  // Finish may run OnDone, which deletes this
  Finish(st);
}

void TrackReactor::OnDone() {
  Release(/*end_session=*/false);  // a cancelled stream
  if (stream_ != 0) service_->streams_.Remove(stream_);
  delete this;
}

grpc::Status TrackReactor::Handle(const v1::TrackRequest& req) {
  if (!session_) {
    if (!req.has_open()) return Invalid("the first message of a Track stream must be 'open'");
    return Open(req.open());
  }
  // Checked again under the session's lock by what changes the session.
  if (session_->stream.load() != stream_) return TakenOver();
  switch (req.msg_case()) {
    case v1::TrackRequest::kOpen:
      return Invalid("'open' may only be the first message");
    case v1::TrackRequest::kImu:
      return ApplyBatch(req.imu());
    case v1::TrackRequest::kBeaconFix:
    case v1::TrackRequest::kBeaconScan:
    case v1::TrackRequest::kPose:
      return Hold(req);
    case v1::TrackRequest::kClose: {
      std::lock_guard<std::mutex> lock(session_->mu);
      if (session_->stream.load() != stream_)  // taken over while this waited for the lock
        return TakenOver();
      Pipeline& p = *session_->pipeline;
      ApplyPending(p);
      v1::TrackResponse r;
      r.mutable_closed()->set_steps(static_cast<uint64_t>(p.stats().steps));
      r.mutable_closed()->set_samples(session_->samples);
      Write(std::move(r));
      closing_ = got_close_ = true;
      return grpc::Status::OK;
    }
    case v1::TrackRequest::MSG_NOT_SET:
      break;
  }
  return Invalid("empty TrackRequest");
}

grpc::Status TrackReactor::TakenOver() const {
  if (session_->moved.load())
    return grpc::Status(grpc::StatusCode::ABORTED,
                        absl::StrCat("session '", Echo(session_->id),
                                     "' moved to another replica; reconnect to resume it"));
  return grpc::Status(
      grpc::StatusCode::ABORTED,
      absl::StrCat("session '", Echo(session_->id), "' was taken over by a newer stream"));
}

grpc::Status TrackReactor::Open(const v1::OpenSession& open) {
  bool resumed = false;
  if (grpc::Status st = service_->Attach(user_, stream_, open, &session_, &resumed); !st.ok())
    return st;
  Log(LogLevel::kInfo, resumed ? "session_resumed" : "session_opened",
      {{"user", user_}, {"session", session_->id}, {"map", session_->map_id}});
  v1::TrackResponse r;
  v1::SessionOpened* o = r.mutable_opened();
  o->set_session_id(session_->id);
  o->set_resumed(resumed);
  std::lock_guard<std::mutex> lock(session_->mu);
  o->set_last_acked_seq(session_->last_acked_seq);
  Write(std::move(r));
  updates_in_ack_ = open.updates_in_ack();
  if (resumed && open.has_client_acked_seq()) ResendRecent(open.client_acked_seq());
  return grpc::Status::OK;
}

grpc::Status TrackReactor::ApplyBatch(const v1::ImuBatch& b) {
  std::lock_guard<std::mutex> lock(session_->mu);
  Session& s = *session_;
  if (s.stream.load() != stream_) return TakenOver();  // while this waited for the lock
  Pipeline& p = *s.pipeline;
  if (b.seq() <= s.last_acked_seq) {  // a resent batch: already applied
    pending_.clear();                 // so were the messages sent before it
    pending_bytes_ = 0;
    Ack(b.seq(), {});
    return grpc::Status::OK;
  }
  if (b.seq() != s.last_acked_seq + 1)
    return Invalid(absl::StrCat("batch seq ", b.seq(), " after ", s.last_acked_seq,
                                ": batches must follow each other without gaps"));
  const int64_t n =
      b.has_packed() ? static_cast<int64_t>(b.packed().sensors().size()) : b.samples_size();
  if (n == 0) return Invalid(absl::StrCat("batch ", b.seq(), " is empty"));
  if (n > service_->options_.max_batch_samples)
    return Invalid(absl::StrCat("batch ", b.seq(), " has ", n, " samples; at most ",
                                service_->options_.max_batch_samples));
  const auto started = std::chrono::steady_clock::now();
  // Per worker thread, kept between batches (at most max_batch_samples):
  // a batch's samples live only while it is applied.
  thread_local std::vector<ImuSample> samples;
  samples.clear();
  if (absl::Status st = io::SamplesFromProto(b, &samples); !st.ok())
    return Invalid(absl::StrCat("batch ", b.seq(), ": ", st.message()));
  if (b.pressure_size() > service_->options_.max_batch_samples)
    return Invalid(absl::StrCat("batch ", b.seq(), " has ", b.pressure_size(),
                                " pressure readings; at most ",
                                service_->options_.max_batch_samples));
  std::vector<PressureSample> pressure;
  io::PressureFromProto(b, &pressure);
  // All or nothing: a bad sample refuses the batch before any is applied.
  if (absl::Status st = p.CheckImu(samples); !st.ok())
    return Invalid(absl::StrCat("batch ", b.seq(), ": ", st.message()));
  if (absl::Status st = p.CheckPressure(pressure, samples.front().t_ns); !st.ok())
    return Invalid(absl::StrCat("batch ", b.seq(), ": ", st.message()));
  ApplyPending(p);
  std::vector<PositionEstimate> out;
  const int64_t recoveries = p.stats().filter.recoveries;
  // In time order: a reading applies to the steps after it.
  size_t k = 0;
  for (size_t i = 0; i < samples.size() && !service_->options_.null_pipeline; ++i) {
    for (; k < pressure.size() && pressure[k].t_ns <= samples[i].t_ns; ++k)
      if (absl::Status st = p.AddPressure(pressure[k]); !st.ok()) return FromAbsl(st);
    if (absl::Status st = p.AddImu(samples[i], &out); !st.ok()) return FromAbsl(st);
  }
  for (; k < pressure.size() && !service_->options_.null_pipeline; ++k)
    if (absl::Status st = p.AddPressure(pressure[k]); !st.ok()) return FromAbsl(st);
  s.samples += samples.size();
  s.last_acked_seq = b.seq();
  s.last_ack_unix_ms = std::chrono::duration_cast<std::chrono::milliseconds>(
                           std::chrono::system_clock::now().time_since_epoch())
                           .count();
  s.last_activity = std::chrono::steady_clock::now();
  service_->stats_.RecordBatch(std::chrono::duration<double>(s.last_activity - started).count(),
                               std::chrono::duration<double>(s.last_activity - read_at_).count(),
                               samples.size(), out.size());
  service_->stats_.RecordRecoveries(p.stats().filter.recoveries - recoveries);
  Ack(b.seq(), out);
  s.recent.emplace_back(b.seq(), std::move(out));
  if (s.recent.size() > Session::kRecentBatches) s.recent.pop_front();
  service_->sessions_.changes().Bump();
  return grpc::Status::OK;
}

// Checked now, applied with the next batch (its ack covers them): a
// resuming client resends what it sent after the last acked batch, and
// nothing is applied twice.
grpc::Status TrackReactor::Hold(const v1::TrackRequest& req) {
  PendingInput in;
  absl::Status st;
  const Pipeline& p = *session_->pipeline;  // its map and checks; state untouched
  if (req.has_beacon_fix()) {
    in = io::FromProto(req.beacon_fix());
    st = p.CheckBeaconFix(std::get<BeaconFix>(in), pending_floor_);
  } else if (req.has_beacon_scan()) {
    in = io::FromProto(req.beacon_scan());
    st = Pipeline::CheckBeaconScan(std::get<BeaconScan>(in));
  } else {
    in = api::FromProto(req.pose());
    st = p.CheckPose(std::get<filter::PoseInput>(in), pending_floor_);
  }
  if (!st.ok()) return FromAbsl(st);
  const size_t bytes = HeldBytes(req);
  if (pending_.size() >= kMaxPending || pending_bytes_ + bytes > kMaxPendingBytes)
    return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                        absl::StrCat("more than ", kMaxPending, " beacon and pose messages or ",
                                     kMaxPendingBytes >> 20, " MiB of them without an IMU batch"));
  if (const auto* pose = std::get_if<filter::PoseInput>(&in); pose && pose->floor)
    pending_floor_ = pose->floor;
  pending_.push_back(std::move(in));
  pending_bytes_ += bytes;
  return grpc::Status::OK;
}

// The beacon and pose messages received since the last batch, in order.
// Each passed its check when it came; one that no longer applies (a pose
// before it moved the session to a level it is far off) is dropped, logged
// and counted, not an error: the client sent nothing wrong, and ending the
// stream here would leave the messages before it applied and the batch not,
// a state a resume cannot get past.
void TrackReactor::ApplyPending(Pipeline& p) {
  std::vector<PendingInput> pending = std::move(pending_);
  pending_.clear();
  pending_bytes_ = 0;
  pending_floor_.reset();
  if (service_->options_.null_pipeline) return;
  for (const PendingInput& in : pending) {
    absl::Status st;
    if (const auto* fix = std::get_if<BeaconFix>(&in)) {
      st = p.AddBeaconFix(*fix);
    } else if (const auto* scan = std::get_if<BeaconScan>(&in)) {
      st = p.AddBeaconScan(*scan);
    } else {
      st = p.SetPose(std::get<filter::PoseInput>(in));
    }
    if (!st.ok()) {
      ++service_->stats_.held_inputs_dropped_total;
      Log(LogLevel::kWarning, "held_input_dropped",
          {{"user", user_}, {"session", session_->id}, {"error", std::string(st.message())}});
    }
  }
}

// After a resume: the updates and acks of the batches applied after the
// client's last ack (session mu held).
void TrackReactor::ResendRecent(uint64_t client_acked) {
  if (client_acked >= session_->last_acked_seq) return;
  if (session_->recent.empty() || session_->recent.front().first > client_acked + 1)
    Log(LogLevel::kWarning, "updates_lost",
        {{"user", user_},
         {"session", session_->id},
         {"client_acked_seq", absl::StrCat(client_acked)},
         {"error", "the client missed more batches than the server keeps"}});
  for (const auto& [seq, updates] : session_->recent) {
    if (seq > client_acked) Ack(seq, updates);
  }
}

void TrackReactor::Ack(uint64_t seq, const std::vector<PositionEstimate>& updates) {
  v1::TrackResponse r;
  v1::Ack* ack = r.mutable_ack();
  if (updates_in_ack_) {
    ack->mutable_updates()->Reserve(static_cast<int>(updates.size()));
    for (const PositionEstimate& e : updates) api::ToProto(e, ack->add_updates());
  } else {
    for (const PositionEstimate& e : updates) {
      v1::TrackResponse u;
      api::ToProto(e, u.mutable_update());
      Write(std::move(u));
    }
  }
  ack->set_seq(seq);
  ack->set_durable_seq(std::min(seq, session_->durable_seq));
  Write(std::move(r));
}

void TrackReactor::Write(v1::TrackResponse r) {
  std::lock_guard<std::mutex> lock(mu_);
  if (finish_pending_ || finished_) return;
  writes_.push_back(std::move(r));
  if (!writing_) {
    writing_ = true;
    StartWrite(&writes_.front());
  }
}

// Detaches from the session (once), ending it when asked.
void TrackReactor::Release(bool end_session) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (released_) return;
    released_ = true;
  }
  if (session_) service_->Detach(session_, stream_, end_session);
}

// Finishes once the queued writes are out.
void TrackReactor::FinishWith(const grpc::Status& st) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (finish_pending_ || finished_) return;
    if (writing_) {
      finish_pending_ = true;
      finish_status_ = st;
      return;
    }
    finished_ = true;
  }
  // Outside the lock: once Finish is called OnDone may delete this on
  // another thread.
  Finish(st);
}

}  // namespace headway::server
