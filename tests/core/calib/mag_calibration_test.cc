#include "core/calib/mag_calibration.h"

#include <filesystem>
#include <random>

#include "core/io/inria_reader.h"
#include "core/sim/simulator.h"
#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway::calib {
namespace {

std::vector<Eigen::Vector3d> MagOf(const sim::MagCapture& cap) {
  std::vector<Eigen::Vector3d> m;
  for (const ImuSample& s : cap.samples) m.push_back(s.mag_ut);
  return m;
}

TEST(MagCalibrationTest, TwoAxisCaptureRecoversSoftAndHardIron) {
  for (uint64_t seed = 1; seed <= 10; ++seed) {
    sim::MagCaptureOptions o;
    o.seed = seed;
    o.cross_axis_soft_iron = false;  // observable from two circles; see below
    const sim::MagCapture cap = sim::SimulateMagCapture(o);
    MagCalibrationOptions co;
    co.reference_field_ut = cap.field_ut;
    auto rep = CalibrateMagnetometer(MagOf(cap), co);
    ASSERT_TRUE(rep.ok()) << rep.status();
    EXPECT_LT((rep->calibration.hard_iron_ut - cap.hard_iron_ut).norm(), 1.0) << "seed " << seed;
    // A^-1 undoes the soft iron: A^-1 * S = I.
    const Eigen::Matrix3d residual =
        rep->calibration.soft_iron_inv * cap.soft_iron - Eigen::Matrix3d::Identity();
    EXPECT_LT(residual.norm(), 0.03) << "seed " << seed;
    EXPECT_GT(rep->variance_reduction_pct, 90.0);
    EXPECT_LT(rep->residual_rms_ut, 1.0);
  }
}

// Rotations about x and z leave the x-z cross soft iron unobservable (the
// two circles' planes x = c1, z = c2 add a free (x - c1)(z - c2) term), and it
// couples into the x and z hard iron. The fit assumes it zero; the error is
// bounded by about |S_xz| * B.
TEST(MagCalibrationTest, TwoAxisCaptureWithCrossAxisSoftIronIsBounded) {
  for (uint64_t seed = 1; seed <= 10; ++seed) {
    sim::MagCaptureOptions o;
    o.seed = seed;
    const sim::MagCapture cap = sim::SimulateMagCapture(o);
    auto rep = CalibrateMagnetometer(MagOf(cap));
    ASSERT_TRUE(rep.ok()) << rep.status();
    const double bound = 1.0 + 1.5 * std::abs(cap.soft_iron(0, 2)) * cap.field_ut;
    EXPECT_LT((rep->calibration.hard_iron_ut - cap.hard_iron_ut).norm(), bound) << "seed " << seed;
    EXPECT_GT(rep->variance_reduction_pct, 90.0);
  }
}

// With readings in all directions the constrained (Li & Griffiths) fit
// recovers the cross-axis soft iron as well.
TEST(MagCalibrationTest, FullCoverageRecoversCrossAxisSoftIron) {
  std::mt19937_64 rng(8);
  std::normal_distribution<double> g(0, 1);
  Eigen::Matrix3d soft;
  soft << 1.04, 0.05, -0.04, 0.05, 0.97, 0.03, -0.04, 0.03, 1.02;
  const Eigen::Vector3d hard(30, -50, 120);
  std::vector<Eigen::Vector3d> m;
  for (int i = 0; i < 800; ++i) {
    const Eigen::Vector3d dir = Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
    m.push_back(soft * (45.0 * dir) + hard + 0.3 * Eigen::Vector3d(g(rng), g(rng), g(rng)));
  }
  MagCalibrationOptions o;
  o.reference_field_ut = 45;
  auto rep = CalibrateMagnetometer(m, o);
  ASSERT_TRUE(rep.ok()) << rep.status();
  EXPECT_EQ(rep->model_used, EllipsoidModel::kFull);
  EXPECT_LT((rep->calibration.hard_iron_ut - hard).norm(), 0.3);
  EXPECT_LT((rep->calibration.soft_iron_inv * soft - Eigen::Matrix3d::Identity()).norm(), 0.01);
  EXPECT_GT(rep->variance_reduction_pct, 99.0);
}

TEST(MagCalibrationTest, OutliersAreRejected) {
  sim::MagCaptureOptions o;
  const sim::MagCapture cap = sim::SimulateMagCapture(o);
  std::vector<Eigen::Vector3d> m = MagOf(cap);
  std::mt19937_64 rng(3);
  for (size_t i = 0; i < m.size(); i += 20)
    m[i] += Eigen::Vector3d(60, -40, 80) * (rng() % 2 ? 1 : -1);
  auto rep = CalibrateMagnetometer(m);
  ASSERT_TRUE(rep.ok()) << rep.status();
  EXPECT_GE(rep->outliers_rejected, 15);
  EXPECT_LT((rep->calibration.hard_iron_ut - cap.hard_iron_ut).norm(), 1.5);
}

TEST(MagCalibrationTest, SingleAxisRotationSaysWhatIsMissing) {
  sim::MagCaptureOptions o;
  o.first_axis = o.second_axis = 2;  // spin flat on a table twice
  auto rep = CalibrateMagnetometer(MagOf(sim::SimulateMagCapture(o)));
  ASSERT_FALSE(rep.ok()) << rep->summary;
  EXPECT_EQ(rep.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(rep.status().message().find("perpendicular axis"), std::string::npos) << rep.status();
}

TEST(MagCalibrationTest, StaticHeadingSpreadOnlyCountsStillWindows) {
  sim::MagCaptureOptions o;
  const sim::MagCapture cap = sim::SimulateMagCapture(o);
  MagCalibration cal;
  cal.hard_iron_ut = cap.hard_iron_ut;
  // The capture rotates all the time: no still window.
  EXPECT_EQ(MeasureStaticHeadingSpread(cap.samples, cal).windows, 0);
  // The first sample held for 3 s with sensor noise: still.
  std::vector<ImuSample> still;
  std::mt19937_64 rng(4);
  std::normal_distribution<double> g(0, 1);
  for (int i = 0; i < 300; ++i) {
    ImuSample s = cap.samples[0];
    s.t_ns = i * 10'000'000LL;
    s.gyro_radps.setZero();
    s.mag_ut += 0.4 * Eigen::Vector3d(g(rng), g(rng), g(rng));
    still.push_back(s);
  }
  const StaticHeadingSpread sp = MeasureStaticHeadingSpread(still, cal);
  EXPECT_EQ(sp.windows, 2);
  EXPECT_GT(sp.calibrated_std_deg, 0.1);  // noise shows
  EXPECT_LT(sp.calibrated_std_deg, 3.0);
}

TEST(MagCalibrationTest, BadInputIsExplained) {
  EXPECT_EQ(CalibrateMagnetometer({}).status().code(), absl::StatusCode::kInvalidArgument);
  std::vector<Eigen::Vector3d> nan(100, Eigen::Vector3d(std::nan(""), 0, 0));
  EXPECT_NE(CalibrateMagnetometer(nan).status().message().find("NaN"), std::string::npos);
  std::vector<Eigen::Vector3d> same(100, Eigen::Vector3d(1, 2, 3));
  EXPECT_FALSE(CalibrateMagnetometer(same).ok());
  MagCalibrationOptions bad;
  bad.outlier_sigmas = 0.5;
  EXPECT_NE(CalibrateMagnetometer(same, bad).status().message().find("outlier_sigmas"),
            std::string::npos);
}

TEST(MagCalibrationTest, InriaCalibrationRunsMatchAndroidsHardIron) {
  HEADWAY_REQUIRE_DATA("inria-attitude", root);
  for (const char* set : {"calib_mag_Nexus5_d1", "calib_mag_Nexus5_d2"}) {
    const std::string dir = root + "/" + set;
    auto r = io::InriaReader::Open(dir);
    ASSERT_TRUE(r.ok());
    auto events = ReadAll(**r);
    ASSERT_TRUE(events.ok());
    std::vector<Eigen::Vector3d> m;
    for (const auto& e : *events) {
      if (const auto* s = std::get_if<ImuSample>(&e); s && s->has_mag) m.push_back(s->mag_ut);
    }
    auto rep = CalibrateMagnetometer(m);
    ASSERT_TRUE(rep.ok()) << rep.status();
    auto android = io::ReadInriaAndroidHardIron(dir);
    ASSERT_TRUE(android.ok());
    const double dist = (rep->calibration.hard_iron_ut - *android).norm();
    std::printf("%s: %s; |b - b_android| = %.2f uT\n", set, rep->summary.c_str(), dist);
    EXPECT_LT(dist, 5.0);
    EXPECT_GT(rep->variance_reduction_pct, 90.0);
  }
}

}  // namespace
}  // namespace headway::calib
