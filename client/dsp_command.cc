// headway dsp ellip | ellipord: the elliptic band-pass designer from the
// command line, so it can be checked against scipy.signal.
#include <cstdio>
#include <cstring>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/dsp/elliptic.h"

namespace headway::cli {
namespace {

int Ellip(int argc, char** argv) {
  int64_t order = 12;
  double rp = 3, rs = 80, lo = 1, hi = 2, fs = 100;
  bool json = false;
  Flags flags("headway dsp ellip",
              "Designs an elliptic band-pass filter and prints its second-order sections\n"
              "(b0 b1 b2 a0 a1 a2 per row, as scipy's sos). --order is the band-pass order\n"
              "(even; scipy.signal.ellip(order/2, rp, rs, band, 'bandpass', output='sos')).");
  flags.Int("order", &order, "band-pass filter order (even)");
  flags.Double("rp", &rp, "maximum pass-band ripple, dB");
  flags.Double("rs", &rs, "minimum stop-band attenuation, dB");
  flags.DoublePair("band", &lo, &hi, "pass band edges, Hz");
  flags.Double("fs", &fs, "sample rate, Hz");
  flags.Bool("json", &json, "print JSON {\"sos\": [[b0,b1,b2,a0,a1,a2], ...]}");
  if (std::optional<int> code = flags.ParseOrExitCode(argc, argv, 3)) return *code;
  absl::StatusOr<std::vector<dsp::Sos>> sos =
      dsp::DesignEllipticBandpass(static_cast<int>(order), rp, rs, lo, hi, fs);
  if (!sos.ok()) {
    std::fprintf(stderr, "headway dsp ellip: %s\n", std::string(sos.status().message()).c_str());
    return kExitUsage;
  }
  std::string out = json ? "{\"sos\": [" : "";
  for (size_t i = 0; i < sos->size(); ++i) {
    const dsp::Sos& s = (*sos)[i];
    if (json) {
      absl::StrAppend(
          &out, i ? ", " : "",
          absl::StrFormat("[%.17g, %.17g, %.17g, 1, %.17g, %.17g]", s.b0, s.b1, s.b2, s.a1, s.a2));
    } else {
      absl::StrAppend(
          &out, absl::StrFormat("%.12g %.12g %.12g 1 %.12g %.12g\n", s.b0, s.b1, s.b2, s.a1, s.a2));
    }
  }
  if (json) absl::StrAppend(&out, "]}\n");
  std::fputs(out.c_str(), stdout);
  return kExitOk;
}

int Ellipord(int argc, char** argv) {
  dsp::BandpassSpec spec = dsp::BandpassSpec::ForStepFrequency(2.0, 100);
  Flags flags("headway dsp ellipord",
              "Prints the smallest elliptic band-pass order (even, twice scipy's ellipord N)\n"
              "meeting a specification. Defaults: the paper's spec for a 2 Hz step frequency.");
  flags.DoublePair("pass", &spec.pass_lo_hz, &spec.pass_hi_hz, "pass band edges, Hz");
  flags.DoublePair("stop", &spec.stop_lo_hz, &spec.stop_hi_hz, "stop band edges, Hz");
  flags.Double("rp", &spec.ripple_db, "maximum pass-band ripple, dB");
  flags.Double("rs", &spec.attenuation_db, "minimum stop-band attenuation, dB");
  flags.Double("fs", &spec.fs_hz, "sample rate, Hz");
  if (std::optional<int> code = flags.ParseOrExitCode(argc, argv, 3)) return *code;
  std::string error;
  if (!spec.IsValid(&error)) {
    std::fprintf(stderr, "headway dsp ellipord: %s\n", error.c_str());
    return kExitUsage;
  }
  std::printf("%d\n", dsp::EllipticBandpassOrder(spec));
  return kExitOk;
}

}  // namespace

int RunDspCommand(int argc, char** argv) {
  if (argc >= 3 && !std::strcmp(argv[2], "ellip")) return Ellip(argc, argv);
  if (argc >= 3 && !std::strcmp(argv[2], "ellipord")) return Ellipord(argc, argv);
  std::fprintf(argc >= 3 && !std::strcmp(argv[2], "--help") ? stdout : stderr,
               "usage: headway dsp ellip|ellipord [flags]   ('headway dsp ellip --help')\n");
  return argc >= 3 && !std::strcmp(argv[2], "--help") ? kExitOk : kExitUsage;
}

}  // namespace headway::cli
