#include "core/pipeline/step_heading.h"

#include <algorithm>
#include <cmath>

#include "core/geometry.h"

namespace headway {

bool HeadingOptions::IsValid(std::string* error) const {
  std::string e;
  if (!smoothing.IsValid(&e)) {
    *error = "smoothing: " + e;
  } else if (!(max_heading_std_rad > 0)) {
    *error = "max_heading_std_rad must be > 0";
  } else if (!(max_feedback_rad > 0)) {
    *error = "max_feedback_rad must be > 0";
  } else {
    return true;
  }
  return false;
}

void StepHeading::OnAttitude(const Eigen::Quaterniond& q) {
  // The yaw of the attitude's twist about the vertical: for a phone carried
  // in a fixed way it is the walking heading plus a constant, whatever the
  // tilt (eq. (14) learns the constant).
  // h = -2 atan2(z, w), whose sine and cosine are algebraic in (w, z): no
  // trigonometry per sample. A half turn about a horizontal axis (w = z = 0)
  // has no twist: h = 0, as atan2(0, 0) gave.
  const double w = q.w(), z = q.z(), r2 = w * w + z * z;
  if (r2 < 1e-300) {
    yaw_c_ += 1;
    return;
  }
  yaw_s_ += -2 * w * z / r2;
  yaw_c_ += (w * w - z * z) / r2;
}

StepHeading::Step StepHeading::OnStep(bool cycle, double map_from_magnetic_rad) {
  const double base = WrapPi(
      std::atan2(yaw_s_ + (cycle ? prev_yaw_s_ : 0.0), yaw_c_ + (cycle ? prev_yaw_c_ : 0.0)) +
      map_from_magnetic_rad);
  const double own = WrapPi(std::atan2(yaw_s_, yaw_c_) + map_from_magnetic_rad);
  prev_yaw_s_ = yaw_s_;
  prev_yaw_c_ = yaw_c_;
  yaw_s_ = yaw_c_ = 0;
  // Eq. (17): a turn (no feedback) when the yaw rotated or the heading moved.
  const bool turning =
      o_.smoothing.IsTurn(rotation_rad_, last_base_rad_ ? WrapPi(base - *last_base_rad_) : 0.0);
  rotation_rad_ = 0;
  last_base_rad_ = base;
  return {base, own, turning};
}

std::optional<double> StepHeading::Feedback(const filter::FilterEstimate& fe, bool turning) {
  if (!o_.feedback || turning || !(fe.heading_std_rad < o_.max_heading_std_rad))
    return std::nullopt;
  const double shift = std::clamp(correction_rad_ + (1 - o_.smoothing.alpha) * fe.heading_bias_rad,
                                  -o_.max_feedback_rad, o_.max_feedback_rad) -
                       correction_rad_;
  correction_rad_ += shift;
  return shift;
}

}  // namespace headway
