// Runtime design of elliptic (Cauer) IIR band-pass filters as second-order
// sections, and a streaming SOS filter. Paper Table 1 / Algorithm 1: pass
// band [f_step/2, f_step], stop bands below f_step/4 and above 5*f_step/4,
// ripple <= 3 dB, attenuation >= 80 dB, which needs a 12th-order filter.
//
// Design: analog elliptic low-pass prototype from ripple/attenuation
// (degree equation and zeros/poles through Landen transformations, after
// S. J. Orfanidis, "Lecture Notes on Elliptic Filter Design", 2006),
// low-pass -> band-pass transform, bilinear transform with pre-warped band
// edges, poles paired with their nearest zeros into sections.
//
// Orders here are the band-pass filter's order, twice the prototype's (so
// order 12 = scipy.signal.ellip(6, ..., btype='bandpass')).
#ifndef HEADWAY_CORE_DSP_ELLIPTIC_H_
#define HEADWAY_CORE_DSP_ELLIPTIC_H_

#include <complex>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/state_io.h"

namespace headway::dsp {

// y = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2) x.
struct Sos {
  double b0 = 1, b1 = 0, b2 = 0, a1 = 0, a2 = 0;
};

// A second-order resonator band-pass centred on f0_hz with quality factor q
// (bandwidth f0/q) and 0 dB gain at f0 (RBJ audio cookbook form).
Sos ResonatorBandpass(double f0_hz, double q, double fs_hz);

struct BandpassSpec {
  double pass_lo_hz = 0, pass_hi_hz = 0;  // pass band edges
  double stop_lo_hz = 0, stop_hi_hz = 0;  // stop band edges
  double ripple_db = 3;                   // max pass-band ripple
  double attenuation_db = 80;             // min stop-band attenuation
  double fs_hz = 100;                     // sample rate

  // The paper's specification for a step frequency f (Hz).
  static BandpassSpec ForStepFrequency(double step_hz, double fs_hz);
  bool IsValid(std::string* error) const;
};

// Smallest band-pass order (even) meeting the spec (scipy.signal.ellipord's
// prototype order times two). Requires a valid spec.
int EllipticBandpassOrder(const BandpassSpec& spec);

// Band-pass of even `order` with pass band [lo_hz, hi_hz].
absl::StatusOr<std::vector<Sos>> DesignEllipticBandpass(int order, double ripple_db,
                                                        double attenuation_db, double lo_hz,
                                                        double hi_hz, double fs_hz);

// Frequency response of a cascade at f_hz.
std::complex<double> SosResponse(const std::vector<Sos>& sos, double f_hz, double fs_hz);

// Streaming cascade in transposed direct form II (double precision).
class SosFilter {
 public:
  SosFilter() = default;
  explicit SosFilter(std::vector<Sos> sections);
  double Process(double x);
  void Reset();
  // Replaces the coefficients keeping the section states (for re-designs
  // when the step frequency moves; the transient is small for small moves).
  void SetSections(std::vector<Sos> sections);
  const std::vector<Sos>& sections() const { return sos_; }
  // Snapshot support: coefficients and section states.
  void SaveState(StateWriter* w) const;
  void LoadState(StateReader* r);

 private:
  std::vector<Sos> sos_;
  std::vector<double> s1_, s2_;
};

}  // namespace headway::dsp

#endif  // HEADWAY_CORE_DSP_ELLIPTIC_H_
