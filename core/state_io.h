// Byte serialisation of in-memory state for snapshots (pipeline, filters,
// detectors). Little-endian host layout, no framing beyond what callers
// write: a snapshot is only read back by the same build family, and the
// pipeline prefixes it with a magic and a version.
#ifndef HEADWAY_CORE_STATE_IO_H_
#define HEADWAY_CORE_STATE_IO_H_

#include <cstdint>
#include <cstring>
#include <deque>
#include <optional>
#include <string>
#include <type_traits>
#include <vector>

#include "Eigen/Core"
#include "Eigen/Geometry"
#include "core/types.h"

namespace headway {

class StateWriter {
 public:
  template <typename T>
  std::enable_if_t<std::is_arithmetic_v<T> || std::is_enum_v<T>> Put(T v) {
    Raw(&v, sizeof v);
  }
  template <typename T, int R, int C>
  void Put(const Eigen::Matrix<T, R, C>& m) {
    static_assert(R > 0 && C > 0, "fixed-size only");
    Raw(m.data(), sizeof(T) * R * C);
  }
  void Put(const Eigen::Quaterniond& q) { Put(q.coeffs()); }
  void Put(const std::string& s) {
    Put<uint64_t>(s.size());
    Raw(s.data(), s.size());
  }
  void Put(const ImuSample& s);
  template <typename T>
  void Put(const std::optional<T>& v) {
    Put<uint8_t>(v.has_value());
    if (v) Put(*v);
  }
  template <typename T>
  void Put(const std::vector<T>& v) {
    Put<uint64_t>(v.size());
    for (const T& x : v) Put(x);
  }
  template <typename T>
  void Put(const std::deque<T>& v) {
    Put<uint64_t>(v.size());
    for (const T& x : v) Put(x);
  }
  void Raw(const void* p, size_t n) { bytes_.append(static_cast<const char*>(p), n); }
  const std::string& bytes() const { return bytes_; }
  std::string Take() { return std::move(bytes_); }

 private:
  std::string bytes_;
};

// Reads what StateWriter wrote. Reads past the end, or absurd container
// sizes, set failed() and yield zeros, so a corrupt snapshot is detected
// by the caller rather than crashing.
// True when the first n values are all within [lo, hi] (so not NaN).
template <typename T>
bool AllWithin(const T* v, size_t n, T lo, T hi) {
  for (size_t i = 0; i < n; ++i)
    if (!(v[i] >= lo && v[i] <= hi)) return false;
  return true;
}

class StateReader {
 public:
  explicit StateReader(const std::string& bytes) : p_(bytes.data()), end_(p_ + bytes.size()) {}
  template <typename T>
  std::enable_if_t<std::is_arithmetic_v<T> || std::is_enum_v<T>> Get(T* v) {
    Raw(v, sizeof *v);
  }
  template <typename T, int R, int C>
  void Get(Eigen::Matrix<T, R, C>* m) {
    Raw(m->data(), sizeof(T) * R * C);
  }
  void Get(Eigen::Quaterniond* q) { Get(&q->coeffs()); }
  void Get(std::string* s);
  void Get(ImuSample* s);
  template <typename T>
  void Get(std::optional<T>* v) {
    uint8_t has = 0;
    Get(&has);
    if (!has) {
      v->reset();
      return;
    }
    T x{};
    Get(&x);
    *v = x;
  }
  template <typename T>
  void Get(std::vector<T>* v) {
    const uint64_t n = Count();
    v->assign(n, T{});
    for (T& x : *v) Get(&x);
  }
  template <typename T>
  void Get(std::deque<T>* v) {
    const uint64_t n = Count();
    v->assign(n, T{});
    for (T& x : *v) Get(&x);
  }
  void Raw(void* p, size_t n);
  bool failed() const { return failed_; }
  bool at_end() const { return p_ == end_; }
  void Fail() { failed_ = true; }
  // Fails unless `ok`: for values that parse but cannot be (a heading of
  // 1e32 rad, a weight of -3), so damaged state is refused, not run.
  void Require(bool ok) {
    if (!ok) failed_ = true;
  }

 private:
  uint64_t Count();
  const char* p_;
  const char* end_;
  bool failed_ = false;
};

}  // namespace headway

#endif  // HEADWAY_CORE_STATE_IO_H_
