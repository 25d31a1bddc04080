#include "core/rank_select.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "gtest/gtest.h"

namespace headway {
namespace {

// Against a full sort, on the shapes that stress the buckets: spread values,
// heavy duplicates, a wide log-normal range, zeros beside denormals, and a
// single value.
TEST(SelectTwoRanksTest, EqualsTheSortedValues) {
  std::mt19937 gen(3);
  for (int t = 0; t < 4000; ++t) {
    const int n = 1 + static_cast<int>(gen() % 700);
    std::vector<float> v(n);
    for (float& x : v) {
      switch (t % 4) {
        case 0:
          x = std::uniform_real_distribution<float>(0, 10)(gen);
          break;
        case 1:
          x = static_cast<float>(gen() % 5);
          break;
        case 2:
          x = std::exp(std::normal_distribution<float>(0, 5)(gen));
          break;
        default:
          x = gen() % 3 == 0 ? 0.0f : 1e-40f * static_cast<float>(gen() % 7);
      }
    }
    const int a = static_cast<int>(gen() % n);
    const int b = t % 8 == 0 ? a : a + static_cast<int>(gen() % (n - a));
    std::vector<float> sorted = v;
    std::sort(sorted.begin(), sorted.end());
    float va = -1, vb = -1;
    SelectTwoRanks(v.data(), n, a, b, &va, &vb);
    ASSERT_EQ(va, sorted[a]) << "case " << t << " n " << n << " a " << a;
    ASSERT_EQ(vb, sorted[b]) << "case " << t << " n " << n << " b " << b;
    std::sort(v.begin(), v.end());  // reordered, nothing lost
    ASSERT_EQ(v, sorted) << "case " << t;
  }
}

TEST(SelectTwoRanksTest, RanksOutsideTheSetAreNaN) {
  std::vector<float> v = {3, 1, 2};
  float a = 0, b = 0;
  SelectTwoRanks(v.data(), 3, 0, 3, &a, &b);
  EXPECT_TRUE(std::isnan(a) && std::isnan(b));
  SelectTwoRanks(v.data(), 3, -1, 1, &a, &b);
  EXPECT_TRUE(std::isnan(a) && std::isnan(b));
  SelectTwoRanks(v.data(), 0, 0, 0, &a, &b);
  EXPECT_TRUE(std::isnan(a) && std::isnan(b));
  SelectTwoRanks(v.data(), 3, 2, 0, &a, &b);  // either order
  EXPECT_EQ(a, 3);
  EXPECT_EQ(b, 1);
}

// Doubles of both signs: spread, heavy duplicates (zeros of both signs
// among them), a log-normal range either side of zero, a narrow band (a
// fit's residual norms), and the extremes.
TEST(SelectRankTest, EqualsTheSortedValues) {
  std::mt19937 gen(5);
  for (int t = 0; t < 5000; ++t) {
    const int n = 1 + static_cast<int>(gen() % 500);
    std::vector<double> v(n);
    for (double& x : v) {
      switch (t % 5) {
        case 0:
          x = std::uniform_real_distribution<double>(-10, 10)(gen);
          break;
        case 1:
          x = static_cast<double>(gen() % 5) - 2.0 + (gen() % 2 ? 0.0 : -0.0);
          break;
        case 2:
          x = (gen() % 2 ? 1 : -1) * std::exp(std::normal_distribution<double>(0, 20)(gen));
          break;
        case 3:
          x = 48 + std::normal_distribution<double>(0, 0.5)(gen);
          break;
        default:
          x = gen() % 2 ? std::numeric_limits<double>::max()
                        : std::numeric_limits<double>::lowest();
      }
    }
    const int k = static_cast<int>(gen() % n);
    std::vector<double> sorted = v;
    std::sort(sorted.begin(), sorted.end());
    ASSERT_EQ(SelectRank(v.data(), n, k), sorted[k]) << "case " << t << " n " << n << " k " << k;
    std::sort(v.begin(), v.end());  // reordered, nothing lost
    ASSERT_EQ(v, sorted) << "case " << t;
  }
  std::vector<double> v = {3, 1, 2};
  EXPECT_TRUE(std::isnan(SelectRank(v.data(), 3, 3)));
  EXPECT_TRUE(std::isnan(SelectRank(v.data(), 3, -1)));
  EXPECT_TRUE(std::isnan(SelectRank(v.data(), 0, 0)));
}

}  // namespace
}  // namespace headway
