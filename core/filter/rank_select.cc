#include "core/filter/rank_select.h"

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <utility>

namespace headway::filter {

// Bit patterns of non-negative floats order as the values do, and over the
// patterns' range 256 equal buckets are about log-spaced in value: a
// particle cloud's squared distances spread over many, a few values each.
// One pass finds the range, one counts the buckets, and the bucket holding
// each rank is moved to the front by swaps and ordered alone.
void SelectTwoRanks(float* v, int n, int a, int b, float* va, float* vb) {
  const auto bits = [v](int i) {
    uint32_t u;
    std::memcpy(&u, v + i, sizeof u);
    return u;
  };
  uint32_t lo = UINT32_MAX, hi = 0;
  for (int i = 0; i < n; ++i) {
    lo = std::min(lo, bits(i));
    hi = std::max(hi, bits(i));
  }
  int shift = 0;
  while (((hi - lo) >> shift) >= 256) ++shift;
  int count[256] = {};
  for (int i = 0; i < n; ++i) ++count[(bits(i) - lo) >> shift];
  // Each rank's bucket and its rank within it.
  uint32_t bucket[2] = {0, 0};
  int k[2] = {a, b};
  for (int j = 0; j < 2; ++j) {
    while (k[j] >= count[bucket[j]]) k[j] -= count[bucket[j]++];
  }
  float* out[2] = {va, vb};
  int front = 0;  // v[front, end): the bucket looked at, moved there by swaps
  for (int j = 0; j < 2; ++j) {
    if (j == 1 && bucket[1] == bucket[0]) {
      front -= count[bucket[0]];  // the same bucket again
    } else {
      int moved = front;
      for (int i = front; i < n; ++i) {
        if (((bits(i) - lo) >> shift) == bucket[j]) std::swap(v[i], v[moved++]);
      }
    }
    const int end = front + count[bucket[j]];
    std::nth_element(v + front, v + front + k[j], v + end);
    *out[j] = v[front + k[j]];
    front = end;
  }
}

}  // namespace headway::filter
