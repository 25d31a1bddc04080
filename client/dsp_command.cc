// headway dsp ellip | ellipord: the elliptic band-pass designer from the
// command line, so it can be checked against scipy.signal.
#include <cstdio>
#include <cstring>
#include <string>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/dsp/elliptic.h"

ABSL_FLAG(int64_t, dsp_ellip_order, 12, "band-pass filter order (even)");
ABSL_FLAG(double, dsp_ellip_rp, 3, "maximum pass-band ripple, dB");
ABSL_FLAG(double, dsp_ellip_rs, 80, "minimum stop-band attenuation, dB");
ABSL_FLAG(headway::cli::Range, dsp_ellip_band, (headway::cli::Range{1, 2}), "pass band edges, Hz");
ABSL_FLAG(double, dsp_ellip_fs, 100, "sample rate, Hz");
ABSL_FLAG(bool, dsp_ellip_json, false, "print JSON {\"sos\": [[b0,b1,b2,a0,a1,a2], ...]}");
ABSL_FLAG(headway::cli::Range, dsp_ellipord_pass,
          (headway::cli::Range{headway::dsp::BandpassSpec::ForStepFrequency(2.0, 100).pass_lo_hz,
                               headway::dsp::BandpassSpec::ForStepFrequency(2.0, 100).pass_hi_hz}),
          "pass band edges, Hz");
ABSL_FLAG(headway::cli::Range, dsp_ellipord_stop,
          (headway::cli::Range{headway::dsp::BandpassSpec::ForStepFrequency(2.0, 100).stop_lo_hz,
                               headway::dsp::BandpassSpec::ForStepFrequency(2.0, 100).stop_hi_hz}),
          "stop band edges, Hz");
ABSL_FLAG(double, dsp_ellipord_rp, headway::dsp::BandpassSpec::ForStepFrequency(2.0, 100).ripple_db,
          "maximum pass-band ripple, dB");
ABSL_FLAG(double, dsp_ellipord_rs,
          headway::dsp::BandpassSpec::ForStepFrequency(2.0, 100).attenuation_db,
          "minimum stop-band attenuation, dB");
ABSL_FLAG(double, dsp_ellipord_fs, headway::dsp::BandpassSpec::ForStepFrequency(2.0, 100).fs_hz,
          "sample rate, Hz");

namespace headway::cli {
namespace {

int Ellip(int argc, char** argv) {
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway dsp ellip",
           "dsp_ellip_",
           "Designs an elliptic band-pass filter and prints its second-order sections\n"
           "(b0 b1 b2 a0 a1 a2 per row, as scipy's sos). --order is the band-pass order\n"
           "(even; scipy.signal.ellip(order/2, rp, rs, band, 'bandpass', output='sos')).",
           {}},
          argc, argv, 3))
    return *code;
  int64_t order = absl::GetFlag(FLAGS_dsp_ellip_order);
  double rp = absl::GetFlag(FLAGS_dsp_ellip_rp);
  double rs = absl::GetFlag(FLAGS_dsp_ellip_rs);
  double lo = absl::GetFlag(FLAGS_dsp_ellip_band).lo;
  double hi = absl::GetFlag(FLAGS_dsp_ellip_band).hi;
  double fs = absl::GetFlag(FLAGS_dsp_ellip_fs);
  bool json = absl::GetFlag(FLAGS_dsp_ellip_json);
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
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway dsp ellipord",
           "dsp_ellipord_",
           "Prints the smallest elliptic band-pass order (even, twice scipy's ellipord N)\n"
           "meeting a specification. Defaults: the paper's spec for a 2 Hz step frequency.",
           {}},
          argc, argv, 3))
    return *code;
  spec.pass_lo_hz = absl::GetFlag(FLAGS_dsp_ellipord_pass).lo;
  spec.pass_hi_hz = absl::GetFlag(FLAGS_dsp_ellipord_pass).hi;
  spec.stop_lo_hz = absl::GetFlag(FLAGS_dsp_ellipord_stop).lo;
  spec.stop_hi_hz = absl::GetFlag(FLAGS_dsp_ellipord_stop).hi;
  spec.ripple_db = absl::GetFlag(FLAGS_dsp_ellipord_rp);
  spec.attenuation_db = absl::GetFlag(FLAGS_dsp_ellipord_rs);
  spec.fs_hz = absl::GetFlag(FLAGS_dsp_ellipord_fs);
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
