#include "core/state_io.h"

namespace headway {

void StateWriter::Put(const ImuSample& s) {
  Put(s.t_ns);
  Put(s.accel_mps2);
  Put(s.gyro_radps);
  Put(s.mag_ut);
  Put<uint8_t>(s.has_accel | s.has_gyro << 1 | s.has_mag << 2);
}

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

void StateReader::Get(ImuSample* s) {
  Get(&s->t_ns);
  Get(&s->accel_mps2);
  Get(&s->gyro_radps);
  Get(&s->mag_ut);
  uint8_t f = 0;
  Get(&f);
  s->has_accel = f & 1;
  s->has_gyro = f & 2;
  s->has_mag = f & 4;
}

}  // namespace headway
