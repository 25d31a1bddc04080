#include "core/dsp/elliptic.h"

#include <cmath>

#include "gtest/gtest.h"

namespace headway::dsp {
namespace {

double Db(const std::vector<Sos>& sos, double f, double fs) {
  return 20 * std::log10(std::abs(SosResponse(sos, f, fs)));
}

TEST(EllipticTest, PaperSpecNeedsOrderTwelveAtEveryCadenceAndRate) {
  for (double step : {1.5, 1.8, 2.0, 2.2}) {
    for (double fs : {50.0, 100.0, 200.0}) {
      EXPECT_EQ(EllipticBandpassOrder(BandpassSpec::ForStepFrequency(step, fs)), 12)
          << step << " Hz at " << fs << " Hz";
    }
  }
}

TEST(EllipticTest, DesignMeetsTheSpecification) {
  for (double step : {1.5, 2.2}) {
    const BandpassSpec spec = BandpassSpec::ForStepFrequency(step, 100);
    auto sos = DesignEllipticBandpass(12, 3, 80, spec.pass_lo_hz, spec.pass_hi_hz, 100);
    ASSERT_TRUE(sos.ok()) << sos.status();
    EXPECT_EQ(sos->size(), 6u);
    for (double f = spec.pass_lo_hz; f <= spec.pass_hi_hz; f += 0.01) {
      EXPECT_GT(Db(*sos, f, 100), -3.0 - 1e-6) << f;
      EXPECT_LT(Db(*sos, f, 100), 1e-6) << f;
    }
    for (double f = 0.01; f <= spec.stop_lo_hz; f += 0.01)
      EXPECT_LT(Db(*sos, f, 100), -80 + 1e-6) << f;
    for (double f = spec.stop_hi_hz; f < 50; f += 0.05)
      EXPECT_LT(Db(*sos, f, 100), -80 + 1e-6) << f;
    // Stable: every pole inside the unit circle.
    for (const Sos& s : *sos) EXPECT_LT(std::abs(s.a2), 1.0);
  }
}

TEST(EllipticTest, StreamingFilterMatchesTheResponse) {
  auto sos = DesignEllipticBandpass(4, 1, 40, 0.9, 1.8, 100);
  ASSERT_TRUE(sos.ok());
  for (double f : {0.3, 1.3, 4.0}) {
    SosFilter filter(*sos);
    double peak = 0;
    for (int i = 0; i < 6000; ++i) {
      const double y = filter.Process(std::sin(2 * M_PI * f * i / 100.0));
      if (i > 4000) peak = std::max(peak, std::abs(y));
    }
    EXPECT_NEAR(peak, std::abs(SosResponse(*sos, f, 100)), 0.01) << f;
  }
}

TEST(EllipticTest, BadArgumentsAreRefused) {
  EXPECT_FALSE(DesignEllipticBandpass(7, 3, 80, 1, 2, 100).ok());
  EXPECT_FALSE(DesignEllipticBandpass(12, 3, 80, 2, 1, 100).ok());
  EXPECT_FALSE(DesignEllipticBandpass(12, 3, 80, 1, 60, 100).ok());
  EXPECT_FALSE(DesignEllipticBandpass(12, 90, 80, 1, 2, 100).ok());
  BandpassSpec spec = BandpassSpec::ForStepFrequency(2, 100);
  spec.stop_lo_hz = 1.5;
  std::string error;
  EXPECT_FALSE(spec.IsValid(&error));
  EXPECT_NE(error.find("stop_lo"), std::string::npos);
}

}  // namespace
}  // namespace headway::dsp
