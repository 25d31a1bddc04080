#include "core/io/sensor_stream.h"

#include <algorithm>

#include "absl/strings/str_cat.h"

namespace headway {

int64_t EventTimeNs(const SensorEvent& event) {
  return std::visit([](const auto& e) { return e.t_ns; }, event);
}

bool ImuMergerOptions::IsValid(std::string* error) const {
  if (lookahead_ns <= 0) {
    *error = "lookahead_ns must be positive";
  } else if (max_interp_gap_ns <= 0) {
    *error = "max_interp_gap_ns must be positive";
  } else if (max_hold_ns < 0) {
    *error = "max_hold_ns must be >= 0";
  } else {
    return true;
  }
  return false;
}

ImuMerger::ImuMerger(std::unique_ptr<SensorSource> source, ImuMergerOptions options)
    : source_(std::move(source)), options_(options) {}

void ImuMerger::Ingest(const SensorEvent& event) {
  const int64_t t = EventTimeNs(event);
  if (const auto* imu = std::get_if<ImuSample>(&event)) {
    auto push = [&](std::deque<Reading>& stream, const Eigen::Vector3d& v, int64_t* count) {
      ++*count;
      if (!stream.empty() && t <= stream.back().t_ns) {
        ++stats_.out_of_order_dropped;
        return;
      }
      stream.push_back({t, v});
    };
    if (imu->has_gyro) push(gyro_, imu->gyro_radps, &stats_.gyro_in);
    if (imu->has_mag) push(mag_, imu->mag_ut, &stats_.mag_in);
    if (imu->has_accel) {
      ++stats_.accel_in;
      const int64_t last = accel_.empty() ? last_emitted_ns_ : accel_.back().t_ns;
      if (t <= last) {
        ++stats_.out_of_order_dropped;
      } else {
        ImuSample s;
        s.t_ns = t;
        s.accel_mps2 = imu->accel_mps2;
        s.has_accel = true;
        accel_.push_back(s);
      }
    }
  } else {
    if (t < last_emitted_ns_) {
      ++stats_.late_events_dropped;
    } else {
      // Insert keeping time order (stable for equal times).
      auto it =
          std::upper_bound(others_.begin(), others_.end(), t,
                           [](int64_t tt, const SensorEvent& e) { return tt < EventTimeNs(e); });
      others_.insert(it, event);
    }
  }
  watermark_ns_ = std::max(watermark_ns_, t);
}

bool ImuMerger::HeadReady(int64_t head_t_ns) const {
  return source_done_ || watermark_ns_ - head_t_ns >= options_.lookahead_ns;
}

bool ImuMerger::Interpolate(const std::deque<Reading>& stream, int64_t t_ns,
                            Eigen::Vector3d* out) const {
  // First reading at or after t.
  auto hi = std::lower_bound(stream.begin(), stream.end(), t_ns,
                             [](const Reading& r, int64_t tt) { return r.t_ns < tt; });
  const Reading* after = hi != stream.end() ? &*hi : nullptr;
  const Reading* before = hi != stream.begin() ? &*(hi - 1) : nullptr;
  if (after && after->t_ns == t_ns) {
    *out = after->v;
    return true;
  }
  if (before && after && after->t_ns - before->t_ns <= options_.max_interp_gap_ns) {
    const double w =
        static_cast<double>(t_ns - before->t_ns) / static_cast<double>(after->t_ns - before->t_ns);
    *out = (1.0 - w) * before->v + w * after->v;
    return true;
  }
  const Reading* nearest = nullptr;
  if (before && t_ns - before->t_ns <= options_.max_hold_ns) nearest = before;
  if (after && after->t_ns - t_ns <= options_.max_hold_ns &&
      (!nearest || after->t_ns - t_ns < t_ns - nearest->t_ns)) {
    nearest = after;
  }
  if (!nearest) return false;
  *out = nearest->v;
  return true;
}

void ImuMerger::TrimHistory(int64_t t_ns) {
  // Keep one reading at or before t so the next sample can interpolate.
  for (auto* stream : {&gyro_, &mag_}) {
    while (stream->size() >= 2 && (*stream)[1].t_ns <= t_ns) stream->pop_front();
  }
}

absl::StatusOr<bool> ImuMerger::Next(SensorEvent* event) {
  while (true) {
    const bool have_accel = !accel_.empty();
    const bool have_other = !others_.empty();
    if (have_accel || have_other) {
      // The earlier of the two heads goes first; ties favour the IMU.
      const bool take_accel =
          have_accel && (!have_other || accel_.front().t_ns <= EventTimeNs(others_.front()));
      const int64_t head_t = take_accel ? accel_.front().t_ns : EventTimeNs(others_.front());
      if (HeadReady(head_t)) {
        last_emitted_ns_ = head_t;
        if (take_accel) {
          ImuSample s = accel_.front();
          accel_.pop_front();
          s.has_gyro = Interpolate(gyro_, s.t_ns, &s.gyro_radps);
          s.has_mag = Interpolate(mag_, s.t_ns, &s.mag_ut);
          stats_.gyro_missing += s.has_gyro ? 0 : 1;
          stats_.mag_missing += s.has_mag ? 0 : 1;
          ++stats_.imu_out;
          TrimHistory(s.t_ns);
          *event = s;
        } else {
          *event = std::move(others_.front());
          others_.pop_front();
          ++stats_.other_out;
        }
        return true;
      }
    } else if (source_done_) {
      return false;
    }
    SensorEvent in;
    absl::StatusOr<bool> got = source_->Next(&in);
    if (!got.ok()) return got.status();
    if (!*got) {
      source_done_ = true;
      continue;
    }
    Ingest(in);
  }
}

absl::StatusOr<std::vector<SensorEvent>> ReadAll(SensorSource& source) {
  std::vector<SensorEvent> events;
  SensorEvent e;
  while (true) {
    absl::StatusOr<bool> got = source.Next(&e);
    if (!got.ok()) return got.status();
    if (!*got) return events;
    events.push_back(std::move(e));
  }
}

}  // namespace headway
