// Exact order statistics of a particle cloud: the MPF reports its 67 % and
// 95 % radii at every step.
#ifndef HEADWAY_CORE_FILTER_RANK_SELECT_H_
#define HEADWAY_CORE_FILTER_RANK_SELECT_H_

namespace headway::filter {

// The a-th and b-th smallest (from 0; 0 <= a, b < n) of n non-negative
// floats, exactly, into *va and *vb; `v` is reordered. Several times cheaper
// than nth_element over all n at a few hundred values.
void SelectTwoRanks(float* v, int n, int a, int b, float* va, float* vb);

}  // namespace headway::filter

#endif  // HEADWAY_CORE_FILTER_RANK_SELECT_H_
