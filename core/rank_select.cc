#include "core/rank_select.h"

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>
#include <utility>

namespace headway {
namespace {

// A value's bit pattern turned to order as the values do: the sign bit set
// for positives, every bit flipped for negatives.
template <typename T>
auto OrderedBits(T x) {
  using U = std::conditional_t<sizeof(T) == 4, uint32_t, uint64_t>;
  constexpr U kSign = U{1} << (8 * sizeof(U) - 1);
  U u;
  std::memcpy(&u, &x, sizeof u);
  return (u & kSign) ? ~u : u | kSign;
}

// Over the patterns' range, 256 equal buckets are about log-spaced in value:
// a particle cloud's squared distances, or a fit's residuals, spread over
// many, a few values each. One pass finds the range, one counts the
// buckets, and the bucket holding each rank is moved to the front by swaps
// and ordered alone.
template <typename T>
void SelectRanks(T* v, int n, const int* ranks, T* const* out, int count) {
  using U = decltype(OrderedBits(T{}));
  U lo = ~U{0}, hi = 0;
  for (int i = 0; i < n; ++i) {
    lo = std::min(lo, OrderedBits(v[i]));
    hi = std::max(hi, OrderedBits(v[i]));
  }
  int shift = 0;
  while (((hi - lo) >> shift) >= 256) ++shift;
  const auto bucket_of = [&](int i) { return static_cast<int>((OrderedBits(v[i]) - lo) >> shift); };
  int counts[256] = {};
  for (int i = 0; i < n; ++i) ++counts[bucket_of(i)];
  int front = 0;  // v[front, end): the bucket looked at, moved there by swaps
  int last_bucket = -1;
  for (int j = 0; j < count; ++j) {
    // The rank's bucket and its rank within it.
    int bucket = 0, k = ranks[j];
    while (k >= counts[bucket]) k -= counts[bucket++];
    if (bucket == last_bucket) {
      front -= counts[bucket];  // the same bucket again
    } else {
      int moved = front;
      for (int i = front; i < n; ++i) {
        if (bucket_of(i) == bucket) std::swap(v[i], v[moved++]);
      }
    }
    const int end = front + counts[bucket];
    std::nth_element(v + front, v + front + k, v + end);
    *out[j] = v[front + k];
    front = end;
    last_bucket = bucket;
  }
}

}  // namespace

void SelectTwoRanks(float* v, int n, int a, int b, float* va, float* vb) {
  if (n <= 0 || a < 0 || a >= n || b < 0 || b >= n) {
    *va = *vb = std::numeric_limits<float>::quiet_NaN();
    return;
  }
  const int ranks[2] = {a, b};
  float* const out[2] = {va, vb};
  SelectRanks(v, n, ranks, out, 2);
}

double SelectRank(double* v, int n, int k) {
  if (n <= 0 || k < 0 || k >= n) return std::numeric_limits<double>::quiet_NaN();
  double value = 0;
  double* const out[1] = {&value};
  SelectRanks(v, n, &k, out, 1);
  return value;
}

}  // namespace headway
