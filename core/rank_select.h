// Exact order statistics of a few hundred values, several times cheaper than
// nth_element over all of them: the MPF reports its 67 % and 95 % radii at
// every step, and the online magnetometer fit takes eight medians.
#ifndef HEADWAY_CORE_RANK_SELECT_H_
#define HEADWAY_CORE_RANK_SELECT_H_

namespace headway {

// The a-th and b-th smallest (from 0) of n floats (no NaN), exactly, into
// *va and *vb; `v` is reordered. Both NaN when a or b is not in [0, n).
void SelectTwoRanks(float* v, int n, int a, int b, float* va, float* vb);

// The k-th smallest (from 0) of n doubles of any sign (no NaN), exactly;
// `v` is reordered. NaN when k is not in [0, n).
double SelectRank(double* v, int n, int k);

}  // namespace headway

#endif  // HEADWAY_CORE_RANK_SELECT_H_
