// A small, fast, seedable random generator whose whole state is four
// words, so snapshots can carry it and every platform draws the same
// numbers (std::normal_distribution is implementation-defined).
// xoshiro256++ (Blackman & Vigna), seeded through splitmix64.
#ifndef HEADWAY_CORE_FILTER_RNG_H_
#define HEADWAY_CORE_FILTER_RNG_H_

#include <cmath>
#include <cstdint>

#include "core/state_io.h"

namespace headway::filter {

class Rng {
 public:
  explicit Rng(uint64_t seed = 1) { Seed(seed); }
  void Seed(uint64_t seed) {
    for (uint64_t& w : s_) {
      seed += 0x9e3779b97f4a7c15ULL;
      uint64_t z = seed;
      z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
      z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
      w = z ^ (z >> 31);
    }
    has_spare_ = false;
  }
  uint64_t Next() {
    const uint64_t result = Rotl(s_[0] + s_[3], 23) + s_[0];
    const uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = Rotl(s_[3], 45);
    return result;
  }
  // Uniform in [0, 1).
  double Uniform() { return static_cast<double>(Next() >> 11) * 0x1.0p-53; }
  // Uniform integer in [0, n), n > 0.
  uint32_t Below(uint32_t n) {
    return static_cast<uint32_t>(((Next() >> 32) * static_cast<uint64_t>(n)) >> 32);
  }
  // Standard normal (Box-Muller; the second value of each pair is kept).
  float Gaussian() {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    const float u1 = static_cast<float>((Next() >> 40) + 1) * 0x1.0p-24f;  // (0, 1]
    const float u2 = static_cast<float>(Next() >> 40) * 0x1.0p-24f;
    const float r = std::sqrt(-2.0f * std::log(u1));
    const float a = 6.2831853f * u2;
    spare_ = r * std::sin(a);
    has_spare_ = true;
    return r * std::cos(a);
  }

  // Cheap approximately normal value (Irwin-Hall sum of four 16-bit
  // uniforms, unit variance, bounded at +-3.46): propagation noise in the
  // particle filters, where the tails do not matter and speed does.
  float FastGaussian() {
    const uint64_t r = Next();
    const float sum =
        static_cast<float>((r & 0xffff) + ((r >> 16) & 0xffff) + ((r >> 32) & 0xffff) + (r >> 48));
    return (sum * (1.0f / 65536.0f) - 2.0f) * 1.7320508f;
  }

  // Two such values from one draw, each the sum of four 8-bit uniforms
  // (unit variance, bounded at +-3.45, steps of 0.007): half the generator
  // calls where a filter needs several noises per particle.
  void FastGaussianPair(float* a, float* b) {
    const uint64_t r = Next();
    // Byte sums without unpacking: pairs of bytes into 16-bit lanes, then
    // pairs of those into the two 32-bit halves.
    uint64_t t = (r & 0x00ff00ff00ff00ffULL) + ((r >> 8) & 0x00ff00ff00ff00ffULL);
    t = (t & 0x0000ffff0000ffffULL) + ((t >> 16) & 0x0000ffff0000ffffULL);
    // Mean 4 x 127.5, variance 4 x (256^2 - 1) / 12 = 21845.
    constexpr float kInvSd = 0.0067658f;  // 1 / sqrt(21845)
    *a = (static_cast<float>(static_cast<uint32_t>(t)) - 510.0f) * kInvSd;
    *b = (static_cast<float>(static_cast<uint32_t>(t >> 32)) - 510.0f) * kInvSd;
  }

  void SaveState(StateWriter* w) const { Serialize(*this, *w); }
  void LoadState(StateReader* r) { Serialize(*this, *r); }

 private:
  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a) {
    a(self.s_, self.has_spare_, self.spare_);
  }
  static uint64_t Rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  uint64_t s_[4];
  bool has_spare_ = false;
  float spare_ = 0;
};

}  // namespace headway::filter

#endif  // HEADWAY_CORE_FILTER_RNG_H_
