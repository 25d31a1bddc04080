#include "core/state_io.h"

namespace headway {

namespace {
template <typename Self, typename Archive>
void SerializeImuSample(Self& s, Archive& a) {
  a(s.t_ns, s.accel_mps2, s.gyro_radps, s.mag_ut);
  uint8_t present = s.has_accel | s.has_gyro << 1 | s.has_mag << 2;
  a(present);
  if constexpr (Archive::kLoading) {
    s.has_accel = present & 1;
    s.has_gyro = present & 2;
    s.has_mag = present & 4;
  }
}
}  // namespace

void StateWriter::Put(const ImuSample& s) { SerializeImuSample(s, *this); }
void StateReader::Get(ImuSample* s) { SerializeImuSample(*s, *this); }

void StateReader::Raw(void* p, size_t n) {
  if (failed_ || static_cast<size_t>(end_ - p_) < n) {
    failed_ = true;
    std::memset(p, 0, n);
    return;
  }
  std::memcpy(p, p_, n);
  p_ += n;
}

uint64_t StateReader::Count() {
  uint64_t n = 0;
  Get(&n);
  // Every element takes at least one byte.
  if (n > static_cast<uint64_t>(end_ - p_)) {
    failed_ = true;
    return 0;
  }
  return n;
}

void StateReader::Get(std::string* s) {
  const uint64_t n = Count();
  s->assign(n, '\0');
  Raw(s->data(), n);
}

}  // namespace headway
