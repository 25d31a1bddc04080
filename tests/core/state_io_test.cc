#include "core/state_io.h"

#include <deque>
#include <optional>
#include <string>
#include <vector>

#include "gtest/gtest.h"

namespace headway {
namespace {

TEST(StateIoTest, RoundTripsEveryKind) {
  StateWriter w;
  w.Put<int64_t>(-42);
  w.Put(3.25);
  w.Put(CarryingMode::kPocket);
  w.Put(Eigen::Vector3d(1, 2, 3));
  w.Put(Eigen::Quaterniond(0.5, 0.5, 0.5, 0.5));
  w.Put(std::string("hello"));
  w.Put(std::optional<double>(7.5));
  w.Put(std::optional<double>());
  w.Put(std::vector<double>{1, 2, 3});
  w.Put(std::deque<int32_t>{4, 5});
  ImuSample s;
  s.t_ns = 99;
  s.accel_mps2 = Eigen::Vector3d(0, 0, 9.81);
  s.has_accel = s.has_mag = true;
  w.Put(s);

  StateReader r(w.bytes());
  int64_t i = 0;
  double d = 0;
  CarryingMode m{};
  Eigen::Vector3d v;
  Eigen::Quaterniond q;
  std::string str;
  std::optional<double> o1, o2 = 1.0;
  std::vector<double> vec;
  std::deque<int32_t> dq;
  ImuSample s2;
  r.Get(&i);
  r.Get(&d);
  r.Get(&m);
  r.Get(&v);
  r.Get(&q);
  r.Get(&str);
  r.Get(&o1);
  r.Get(&o2);
  r.Get(&vec);
  r.Get(&dq);
  r.Get(&s2);
  ASSERT_FALSE(r.failed());
  EXPECT_TRUE(r.at_end());
  EXPECT_EQ(i, -42);
  EXPECT_EQ(d, 3.25);
  EXPECT_EQ(m, CarryingMode::kPocket);
  EXPECT_EQ(v, Eigen::Vector3d(1, 2, 3));
  EXPECT_EQ(q.coeffs(), Eigen::Quaterniond(0.5, 0.5, 0.5, 0.5).coeffs());
  EXPECT_EQ(str, "hello");
  EXPECT_EQ(o1, 7.5);
  EXPECT_FALSE(o2.has_value());
  EXPECT_EQ(vec, (std::vector<double>{1, 2, 3}));
  EXPECT_EQ(dq, (std::deque<int32_t>{4, 5}));
  EXPECT_EQ(s2.t_ns, 99);
  EXPECT_TRUE(s2.has_accel && s2.has_mag && !s2.has_gyro);
  EXPECT_EQ(s2.accel_mps2.z(), 9.81);
}

TEST(StateIoTest, TruncatedOrAbsurdInputFailsInsteadOfCrashing) {
  StateWriter w;
  w.Put(std::vector<double>{1, 2, 3});
  const std::string bytes = w.bytes();
  StateReader truncated(bytes.substr(0, bytes.size() - 4));
  std::vector<double> v;
  truncated.Get(&v);
  EXPECT_TRUE(truncated.failed());

  StateWriter huge;
  huge.Put<uint64_t>(uint64_t{1} << 60);  // a count no snapshot can hold
  StateReader r(huge.bytes());
  r.Get(&v);
  EXPECT_TRUE(r.failed());
  EXPECT_TRUE(v.empty());
}

}  // namespace
}  // namespace headway
