#include "core/dsp/elliptic.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"

namespace headway::dsp {
namespace {

using cd = std::complex<double>;
constexpr double kPi = 3.14159265358979323846;
const cd kJ(0, 1);

// Descending Landen sequence of moduli k_n = (k_{n-1} / (1 + k'_{n-1}))^2,
// until negligible.
std::vector<double> Landen(double k) {
  std::vector<double> v;
  while (k > 1e-15 && v.size() < 20) {
    const double kp = std::sqrt(1 - k * k);
    k = std::pow(k / (1 + kp), 2);
    v.push_back(k);
  }
  return v;
}

// Complete elliptic integral K(k), k the modulus.
double EllipK(double k) {
  if (k >= 1) return INFINITY;
  double prod = kPi / 2;
  for (double v : Landen(k)) prod *= 1 + v;
  return prod;
}

// Jacobi cd(u K, k) and sn(u K, k) for complex u (normalised argument).
cd Cde(cd u, double k) {
  const std::vector<double> v = Landen(k);
  cd w = std::cos(u * kPi / 2.0);
  for (int n = static_cast<int>(v.size()) - 1; n >= 0; --n)
    w = (1 + v[n]) * w / (1.0 + v[n] * w * w);
  return w;
}
cd Sne(cd u, double k) {
  const std::vector<double> v = Landen(k);
  cd w = std::sin(u * kPi / 2.0);
  for (int n = static_cast<int>(v.size()) - 1; n >= 0; --n)
    w = (1 + v[n]) * w / (1.0 + v[n] * w * w);
  return w;
}

double SymRem(double x, double y) { return x - y * std::round(x / y); }

// Inverse of cd (normalised): w = cd(u K, k).
cd Acde(cd w, double k) {
  const std::vector<double> v = Landen(k);
  for (size_t n = 0; n < v.size(); ++n) {
    const double v1 = n == 0 ? k : v[n - 1];
    w = w / (1.0 + std::sqrt(1.0 - w * w * v1 * v1)) * 2.0 / (1 + v[n]);
  }
  cd u = 2.0 / kPi * std::acos(w);
  const double r = EllipK(std::sqrt(1 - k * k)) / EllipK(k);
  return {SymRem(u.real(), 4), SymRem(u.imag(), 2 * r)};
}
cd Asne(cd w, double k) { return 1.0 - Acde(w, k); }

// Exact solution of the degree equation: the selectivity modulus k of an
// order-n elliptic filter with discrimination modulus k1.
double EllipDeg(int n, double k1) {
  const int l = n / 2;
  const double k1p = std::sqrt(1 - k1 * k1);
  double prod = 1;
  for (int i = 1; i <= l; ++i) prod *= Sne((2.0 * i - 1) / n, k1p).real();
  const double kp = std::pow(k1p, n) * std::pow(prod, 4);
  return std::sqrt(1 - kp * kp);
}

struct Zpk {
  std::vector<cd> z, p;
  double k = 1;
};

// Analog low-pass prototype, pass-band edge 1 rad/s.
Zpk EllipticPrototype(int n, double rp_db, double rs_db) {
  const double ep = std::sqrt(std::pow(10, rp_db / 10) - 1);
  const double es = std::sqrt(std::pow(10, rs_db / 10) - 1);
  const double k1 = ep / es;
  const double k = EllipDeg(n, k1);
  const cd v0 = -kJ * Asne(kJ / ep, k1) / static_cast<double>(n);
  Zpk out;
  for (int i = 1; i <= n / 2; ++i) {
    const double ui = (2.0 * i - 1) / n;
    const cd zeta = Cde(ui, k);
    const cd z = kJ / (k * zeta);
    const cd p = kJ * Cde(ui - kJ * v0, k);
    out.z.push_back(z);
    out.z.push_back(std::conj(z));
    out.p.push_back({-std::abs(p.real()), p.imag()});
    out.p.push_back({-std::abs(p.real()), -p.imag()});
  }
  if (n % 2 == 1) {
    const cd p0 = kJ * Sne(kJ * v0, k);
    out.p.push_back({-std::abs(p0.real()), 0});
  }
  // Gain: |H(0)| = 1 for odd orders, the ripple floor for even ones.
  cd num = 1, den = 1;
  for (const cd& z : out.z) num *= -z;
  for (const cd& p : out.p) den *= -p;
  const double h0 = n % 2 == 1 ? 1.0 : std::pow(10, -rp_db / 20);
  out.k = h0 * std::abs(den / num);
  return out;
}

// Low-pass (edge 1) -> band-pass with centre w0 and width bw (rad/s).
Zpk LowpassToBandpass(const Zpk& lp, double w0, double bw) {
  Zpk bp;
  auto split = [&](const cd& r, std::vector<cd>* out) {
    // s^2 - r bw s + w0^2 = 0.
    const cd half = r * bw / 2.0;
    const cd disc = std::sqrt(half * half - w0 * w0);
    out->push_back(half + disc);
    out->push_back(half - disc);
  };
  for (const cd& z : lp.z) split(z, &bp.z);
  for (const cd& p : lp.p) split(p, &bp.p);
  const int excess = static_cast<int>(lp.p.size() - lp.z.size());
  for (int i = 0; i < excess; ++i) bp.z.push_back(0);
  bp.k = lp.k * std::pow(bw, excess);
  return bp;
}

Zpk Bilinear(const Zpk& a, double fs) {
  const double fs2 = 2 * fs;
  Zpk d;
  cd num = 1, den = 1;
  for (const cd& z : a.z) {
    d.z.push_back((fs2 + z) / (fs2 - z));
    num *= fs2 - z;
  }
  for (const cd& p : a.p) {
    d.p.push_back((fs2 + p) / (fs2 - p));
    den *= fs2 - p;
  }
  while (d.z.size() < d.p.size()) d.z.push_back(-1);  // zeros at infinity
  d.k = a.k * (num / den).real();
  return d;
}

// Takes one root and its conjugate partner (or the closest real root) out of
// `roots`, returning the quadratic's coefficients c1, c2 in 1 + c1 x + c2 x^2.
void TakePair(std::vector<cd>* roots, size_t first, double* c1, double* c2) {
  const cd r = (*roots)[first];
  roots->erase(roots->begin() + first);
  size_t best = 0;
  double best_d = INFINITY;
  for (size_t i = 0; i < roots->size(); ++i) {
    const double dd = std::abs((*roots)[i] - std::conj(r));
    if (dd < best_d) {
      best_d = dd;
      best = i;
    }
  }
  const cd s = (*roots)[best];
  roots->erase(roots->begin() + best);
  *c1 = -(r + s).real();
  *c2 = (r * s).real();
}

std::vector<Sos> ZpkToSos(Zpk d) {
  std::vector<Sos> sos;
  while (!d.p.empty()) {
    // Poles closest to the unit circle first, each with its nearest zeros.
    size_t pi = 0;
    for (size_t i = 1; i < d.p.size(); ++i) {
      if (std::abs(d.p[i]) > std::abs(d.p[pi])) pi = i;
    }
    const cd p = d.p[pi];
    size_t zi = 0;
    for (size_t i = 1; i < d.z.size(); ++i) {
      if (std::abs(d.z[i] - p) < std::abs(d.z[zi] - p)) zi = i;
    }
    Sos s;
    TakePair(&d.p, pi, &s.a1, &s.a2);
    TakePair(&d.z, zi, &s.b1, &s.b2);
    s.b0 = 1;
    sos.push_back(s);
  }
  // Put the gain where the signal is largest: the last section's input.
  std::reverse(sos.begin(), sos.end());
  sos.front().b0 *= d.k;
  sos.front().b1 *= d.k;
  sos.front().b2 *= d.k;
  return sos;
}

}  // namespace

BandpassSpec BandpassSpec::ForStepFrequency(double step_hz, double fs_hz) {
  BandpassSpec s;
  s.pass_lo_hz = step_hz / 2;
  s.pass_hi_hz = step_hz;
  s.stop_lo_hz = step_hz / 4;
  s.stop_hi_hz = 1.25 * step_hz;
  s.ripple_db = 3;
  s.attenuation_db = 80;
  s.fs_hz = fs_hz;
  return s;
}

bool BandpassSpec::IsValid(std::string* error) const {
  if (!(fs_hz > 0)) {
    *error = "fs_hz must be > 0";
  } else if (!(0 < stop_lo_hz && stop_lo_hz < pass_lo_hz && pass_lo_hz < pass_hi_hz &&
               pass_hi_hz < stop_hi_hz && stop_hi_hz < fs_hz / 2)) {
    *error = "need 0 < stop_lo < pass_lo < pass_hi < stop_hi < fs/2";
  } else if (!(ripple_db > 0 && attenuation_db > ripple_db)) {
    *error = "need 0 < ripple_db < attenuation_db";
  } else {
    return true;
  }
  return false;
}

int EllipticBandpassOrder(const BandpassSpec& s) {
  // Pre-warped analog edges, then the band-pass -> low-pass selectivity.
  auto warp = [&](double f) { return std::tan(kPi * f / s.fs_hz); };
  const double p1 = warp(s.pass_lo_hz), p2 = warp(s.pass_hi_hz);
  const double w0sq = p1 * p2, bw = p2 - p1;
  double nat = INFINITY;
  for (double f : {s.stop_lo_hz, s.stop_hi_hz}) {
    const double w = warp(f);
    nat = std::min(nat, std::abs((w * w - w0sq) / (w * bw)));
  }
  const double k = 1 / nat;  // selectivity
  const double k1 = std::sqrt((std::pow(10, s.ripple_db / 10) - 1) /
                              (std::pow(10, s.attenuation_db / 10) - 1));  // discrimination
  const double n =
      EllipK(k) * EllipK(std::sqrt(1 - k1 * k1)) / (EllipK(std::sqrt(1 - k * k)) * EllipK(k1));
  return 2 * static_cast<int>(std::ceil(n - 1e-9));
}

absl::StatusOr<std::vector<Sos>> DesignEllipticBandpass(int order, double ripple_db,
                                                        double attenuation_db, double lo_hz,
                                                        double hi_hz, double fs_hz) {
  if (order < 2 || order > 40 || order % 2 != 0) {
    return absl::InvalidArgumentError(absl::StrCat("order must be even, in [2, 40], got ", order));
  }
  if (!(ripple_db > 0 && attenuation_db > ripple_db)) {
    return absl::InvalidArgumentError("need 0 < ripple_db < attenuation_db");
  }
  if (!(fs_hz > 0 && 0 < lo_hz && lo_hz < hi_hz && hi_hz < fs_hz / 2)) {
    return absl::InvalidArgumentError(
        absl::StrCat("need 0 < lo < hi < fs/2, got lo=", lo_hz, " hi=", hi_hz, " fs=", fs_hz));
  }
  const Zpk lp = EllipticPrototype(order / 2, ripple_db, attenuation_db);
  const double w1 = 2 * fs_hz * std::tan(kPi * lo_hz / fs_hz);
  const double w2 = 2 * fs_hz * std::tan(kPi * hi_hz / fs_hz);
  return ZpkToSos(Bilinear(LowpassToBandpass(lp, std::sqrt(w1 * w2), w2 - w1), fs_hz));
}

std::complex<double> SosResponse(const std::vector<Sos>& sos, double f_hz, double fs_hz) {
  const cd z1 = std::exp(-kJ * (2 * kPi * f_hz / fs_hz));  // z^-1
  cd h = 1;
  for (const Sos& s : sos)
    h *= (s.b0 + s.b1 * z1 + s.b2 * z1 * z1) / (1.0 + s.a1 * z1 + s.a2 * z1 * z1);
  return h;
}

Sos ResonatorBandpass(double f0_hz, double q, double fs_hz) {
  const double w0 = 2 * kPi * f0_hz / fs_hz;
  const double alpha = std::sin(w0) / (2 * q);
  const double a0 = 1 + alpha;
  Sos s;
  s.b0 = alpha / a0;
  s.b1 = 0;
  s.b2 = -alpha / a0;
  s.a1 = -2 * std::cos(w0) / a0;
  s.a2 = (1 - alpha) / a0;
  return s;
}

SosFilter::SosFilter(std::vector<Sos> sections) { SetSections(std::move(sections)); }

void SosFilter::SetSections(std::vector<Sos> sections) {
  sos_ = std::move(sections);
  s1_.resize(sos_.size(), 0.0);
  s2_.resize(sos_.size(), 0.0);
}

void SosFilter::SaveState(StateWriter* w) const {
  (*w)(static_cast<uint64_t>(sos_.size()));
  for (size_t i = 0; i < sos_.size(); ++i) {
    const Sos& c = sos_[i];
    (*w)(c.b0, c.b1, c.b2, c.a1, c.a2, s1_[i], s2_[i]);
  }
}

void SosFilter::LoadState(StateReader* r) {
  uint64_t n = 0;
  (*r)(n);
  r->Require(n <= 64);  // the 12th-order band-pass has 6
  if (r->failed()) return;
  std::vector<Sos> sos(n);
  std::vector<double> s1(n), s2(n);
  for (uint64_t i = 0; i < n; ++i) {
    Sos& c = sos[i];
    (*r)(c.b0, c.b1, c.b2, c.a1, c.a2, s1[i], s2[i]);
    // Finite, and a stable section (poles inside the unit circle: the
    // stability triangle of 1 + a1 z^-1 + a2 z^-2).
    r->Require(std::isfinite(c.b0) && std::isfinite(c.b1) && std::isfinite(c.b2) &&
               std::isfinite(s1[i]) && std::isfinite(s2[i]) && std::abs(c.a2) < 1 &&
               std::abs(c.a1) < 1 + c.a2);
  }
  if (r->failed()) return;
  sos_ = std::move(sos);
  s1_ = std::move(s1);
  s2_ = std::move(s2);
}

void SosFilter::Reset() {
  std::fill(s1_.begin(), s1_.end(), 0.0);
  std::fill(s2_.begin(), s2_.end(), 0.0);
}

double SosFilter::Process(double x) {
  for (size_t i = 0; i < sos_.size(); ++i) {
    const Sos& s = sos_[i];
    const double y = s.b0 * x + s1_[i];
    s1_[i] = s.b1 * x - s.a1 * y + s2_[i];
    s2_[i] = s.b2 * x - s.a2 * y;
    x = y;
  }
  return x;
}

}  // namespace headway::dsp
