#include "core/filter/rng.h"

#include <algorithm>
#include <cmath>

#include "gtest/gtest.h"

namespace headway::filter {
namespace {

TEST(RngTest, SameSeedSameNumbersOtherSeedOthers) {
  Rng a(7), b(7), c(8);
  for (int i = 0; i < 100; ++i) {
    const uint64_t x = a.Next();
    EXPECT_EQ(x, b.Next());
    EXPECT_NE(x, c.Next());
  }
}

TEST(RngTest, DistributionsHaveTheirMoments) {
  Rng r(1);
  const int n = 200000;
  double su = 0, sg = 0, sg2 = 0, sf = 0, sf2 = 0;
  uint32_t below_max = 0;
  for (int i = 0; i < n; ++i) {
    const double u = r.Uniform();
    ASSERT_GE(u, 0.0);
    ASSERT_LT(u, 1.0);
    su += u;
    const double g = r.Gaussian(), f = r.FastGaussian();
    sg += g;
    sg2 += g * g;
    sf += f;
    sf2 += f * f;
    below_max = std::max(below_max, r.Below(10));
  }
  EXPECT_NEAR(su / n, 0.5, 0.005);
  EXPECT_NEAR(sg / n, 0.0, 0.01);
  EXPECT_NEAR(sg2 / n, 1.0, 0.02);
  EXPECT_NEAR(sf / n, 0.0, 0.01);
  EXPECT_NEAR(sf2 / n, 1.0, 0.02);
  EXPECT_EQ(below_max, 9u);
}

TEST(RngTest, FastGaussianPairsAreUnitAndUncorrelated) {
  Rng r(2);
  const int n = 200000;
  double s[2] = {0, 0}, s2[2] = {0, 0}, sab = 0, s4 = 0;
  float lo = 0, hi = 0;
  for (int i = 0; i < n; ++i) {
    float v[2];
    r.FastGaussianPair(&v[0], &v[1]);
    for (int k = 0; k < 2; ++k) {
      s[k] += v[k];
      s2[k] += v[k] * v[k];
      lo = std::min(lo, v[k]);
      hi = std::max(hi, v[k]);
    }
    sab += v[0] * v[1];
    s4 += std::pow(v[0], 4);
  }
  for (int k = 0; k < 2; ++k) {
    EXPECT_NEAR(s[k] / n, 0.0, 0.01);
    EXPECT_NEAR(s2[k] / n, 1.0, 0.02);
  }
  EXPECT_NEAR(sab / n, 0.0, 0.01);
  // Irwin-Hall of four: kurtosis 3 - 1.2 / 4 = 2.7 (a normal's is 3).
  EXPECT_NEAR(s4 / n, 2.7, 0.05);
  EXPECT_GE(lo, -3.46f);
  EXPECT_LE(hi, 3.46f);
  EXPECT_LT(lo, -3.0f);  // the tails are reached
  EXPECT_GT(hi, 3.0f);
}

TEST(RngTest, RestoredStateContinuesTheSequence) {
  Rng a(3);
  a.Gaussian();  // leaves a spare value in the state
  StateWriter w;
  a.SaveState(&w);
  Rng b(99);
  StateReader r(w.bytes());
  b.LoadState(&r);
  ASSERT_FALSE(r.failed());
  for (int i = 0; i < 10; ++i) EXPECT_EQ(a.Gaussian(), b.Gaussian());
}

}  // namespace
}  // namespace headway::filter
