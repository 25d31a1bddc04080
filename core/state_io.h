// Byte serialisation of in-memory state for snapshots (pipeline, filters,
// detectors). Little-endian host layout, no framing beyond what callers
// write: a snapshot is only read back by the same build family, and the
// pipeline prefixes it with a magic and a version.
//
// Each class declares its state once, for both directions:
//
//   template <typename Self, typename Archive>
//   static void Serialize(Self& self, Archive& a) {
//     a(self.q_, self.bias_, self.last_t_ns_);
//     if constexpr (Archive::kLoading) a.Require(self.q_.norm() > 0.5);
//   }
//
// With a StateWriter, Self is const and the fields are written; with a
// StateReader they are assigned in the same order. A field is a number, an
// enum, a fixed-size Eigen matrix, a string, an optional / vector / deque /
// std::array / C array of fields, a struct with such a static Serialize, or
// an object with SaveState(StateWriter*) and LoadState(StateReader*).
#ifndef HEADWAY_CORE_STATE_IO_H_
#define HEADWAY_CORE_STATE_IO_H_

#include <array>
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

class StateWriter;
class StateReader;

namespace state_internal {
template <typename T, typename = void>
struct HasSerialize : std::false_type {};
template <typename T>
struct HasSerialize<
    T, std::void_t<decltype(T::Serialize(std::declval<const T&>(), std::declval<StateWriter&>()))>>
    : std::true_type {};
template <typename T, typename = void>
struct HasSaveState : std::false_type {};
template <typename T>
struct HasSaveState<
    T, std::void_t<decltype(std::declval<const T&>().SaveState(std::declval<StateWriter*>()))>>
    : std::true_type {};
}  // namespace state_internal

class StateWriter {
 public:
  static constexpr bool kLoading = false;
  template <typename... T>
  void operator()(const T&... fields) {
    (Put(fields), ...);
  }
  // A field written as type T (e.g. an int as int32_t).
  template <typename T, typename U>
  void As(const U& v) {
    Put(static_cast<T>(v));
  }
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
  std::enable_if_t<state_internal::HasSerialize<T>::value> Put(const T& v) {
    T::Serialize(v, *this);
  }
  template <typename T>
  std::enable_if_t<state_internal::HasSaveState<T>::value> Put(const T& v) {
    v.SaveState(this);
  }
  template <typename T, size_t N>
  void Put(const std::array<T, N>& v) {
    for (const T& x : v) Put(x);
  }
  template <typename T, size_t N>
  void Put(const T (&v)[N]) {
    for (const T& x : v) Put(x);
  }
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

// True when the first n values are all within [lo, hi] (so not NaN).
template <typename T>
bool AllWithin(const T* v, size_t n, T lo, T hi) {
  for (size_t i = 0; i < n; ++i)
    if (!(v[i] >= lo && v[i] <= hi)) return false;
  return true;
}

// Reads what StateWriter wrote. Reads past the end, or absurd container
// sizes, set failed() and yield zeros, so a corrupt snapshot is detected
// by the caller rather than crashing.
class StateReader {
 public:
  static constexpr bool kLoading = true;
  explicit StateReader(const std::string& bytes) : p_(bytes.data()), end_(p_ + bytes.size()) {}
  template <typename... T>
  void operator()(T&... fields) {
    (Get(&fields), ...);
  }
  template <typename T, typename U>
  void As(U& v) {
    T x{};
    Get(&x);
    v = static_cast<U>(x);
  }
  template <typename T>
  std::enable_if_t<(std::is_arithmetic_v<T> && !std::is_same_v<T, bool>) || std::is_enum_v<T>> Get(
      T* v) {
    Raw(v, sizeof *v);
  }
  void Get(bool* v) {  // any byte but 0 is true: no invalid bool from damage
    uint8_t x = 0;
    Raw(&x, 1);
    *v = x != 0;
  }
  template <typename T>
  std::enable_if_t<state_internal::HasSerialize<T>::value> Get(T* v) {
    T::Serialize(*v, *this);
  }
  template <typename T>
  std::enable_if_t<state_internal::HasSaveState<T>::value> Get(T* v) {
    v->LoadState(this);
  }
  template <typename T, size_t N>
  void Get(std::array<T, N>* v) {
    for (T& x : *v) Get(&x);
  }
  template <typename T, size_t N>
  void Get(T (*v)[N]) {
    for (T& x : *v) Get(&x);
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
  // Elements are read one by one, so a damaged count cannot allocate more
  // than the bytes that follow hold.
  template <typename T>
  void Get(std::vector<T>* v) {
    GetElements(v);
  }
  template <typename T>
  void Get(std::deque<T>* v) {
    GetElements(v);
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
  template <typename C>
  void GetElements(C* v) {
    const uint64_t n = Count();
    v->clear();
    for (uint64_t i = 0; i < n && !failed_; ++i) {
      typename C::value_type x{};
      Get(&x);
      v->push_back(std::move(x));
    }
  }
  uint64_t Count();
  const char* p_;
  const char* end_;
  bool failed_ = false;
};

}  // namespace headway

#endif  // HEADWAY_CORE_STATE_IO_H_
