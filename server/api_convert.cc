#include "server/api_convert.h"

#include <cmath>
#include <vector>

#include "Eigen/SVD"

#include "absl/strings/str_cat.h"
#include "core/geometry.h"
#include "opencv2/imgcodecs.hpp"

namespace headway::api {
namespace {

void ToProto(const Eigen::Vector2d& p, v1::Point2* out) {
  out->set_x_m(p.x());
  out->set_y_m(p.y());
}
void ToProto(const map::Segment& s, v1::Segment2* out) {
  ToProto(s.a, out->mutable_a());
  ToProto(s.b, out->mutable_b());
}

}  // namespace

void ToProto(const PositionEstimate& e, v1::PositionUpdate* u) {
  u->set_t_ns(e.t_ns);
  u->set_step(static_cast<uint64_t>(e.step));
  u->set_x_m(e.x_m);
  u->set_y_m(e.y_m);
  u->set_floor(e.floor);
  u->set_heading_rad(e.heading_rad);
  u->set_heading_std_rad(static_cast<float>(e.heading_std_rad));
  u->set_radius67_m(static_cast<float>(e.radius67_m));
  u->set_radius95_m(static_cast<float>(e.radius95_m));
  u->set_mode(static_cast<v1::CarryingMode>(e.mode));
  u->set_particles(e.particles);
  u->set_step_length_m(static_cast<float>(e.step_length_m));
}

PositionEstimate FromProto(const v1::PositionUpdate& u) {
  PositionEstimate e;
  e.t_ns = u.t_ns();
  e.step = static_cast<int64_t>(u.step());
  e.x_m = u.x_m();
  e.y_m = u.y_m();
  e.floor = u.floor();
  e.heading_rad = u.heading_rad();
  e.heading_std_rad = u.heading_std_rad();
  e.radius67_m = u.radius67_m();
  e.radius95_m = u.radius95_m();
  e.mode = static_cast<CarryingMode>(u.mode());
  e.particles = u.particles();
  e.step_length_m = u.step_length_m();
  return e;
}

void ToProto(const Eigen::Vector3d& v, v1::Vector3* p) {
  p->set_x(static_cast<float>(v.x()));
  p->set_y(static_cast<float>(v.y()));
  p->set_z(static_cast<float>(v.z()));
}

void ToProto(const calib::MagCalibration& in, v1::MagCalibration* out) {
  out->clear_soft_iron_inv();
  for (int i = 0; i < 9; ++i) out->add_soft_iron_inv(in.soft_iron_inv(i / 3, i % 3));
  ToProto(in.hard_iron_ut, out->mutable_hard_iron_ut());
  out->set_field_ut(in.field_ut);
}

absl::StatusOr<calib::MagCalibration> FromProto(const v1::MagCalibration& c) {
  if (c.soft_iron_inv_size() != 9)
    return absl::InvalidArgumentError(
        absl::StrCat("mag_calibration.soft_iron_inv must have 9 values (row-major 3x3), got ",
                     c.soft_iron_inv_size()));
  calib::MagCalibration cal;
  for (int i = 0; i < 9; ++i) cal.soft_iron_inv(i / 3, i % 3) = c.soft_iron_inv(i);
  cal.hard_iron_ut =
      Eigen::Vector3d(c.hard_iron_ut().x(), c.hard_iron_ut().y(), c.hard_iron_ut().z());
  cal.field_ut = c.field_ut();
  // Bounds first: the determinant of a matrix of 1e300s is not finite.
  constexpr double kMaxSoftIron = 1e3, kMaxHardIronUt = 2000, kMaxFieldUt = 1000;
  if (!cal.soft_iron_inv.allFinite() || cal.soft_iron_inv.cwiseAbs().maxCoeff() > kMaxSoftIron)
    return absl::InvalidArgumentError(absl::StrCat(
        "mag_calibration.soft_iron_inv must be finite with entries within +-", kMaxSoftIron));
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(cal.soft_iron_inv);
  const Eigen::Vector3d sv = svd.singularValues();
  if (!(sv.minCoeff() >= 1e-3))
    return absl::InvalidArgumentError(
        "mag_calibration.soft_iron_inv must be invertible (singular values >= 1e-3)");
  if (!cal.hard_iron_ut.allFinite() || cal.hard_iron_ut.cwiseAbs().maxCoeff() > kMaxHardIronUt)
    return absl::InvalidArgumentError(absl::StrCat(
        "mag_calibration.hard_iron_ut must be finite and within +-", kMaxHardIronUt, " uT"));
  if (!(cal.field_ut == 0 || (cal.field_ut >= 1 && cal.field_ut <= kMaxFieldUt)))
    return absl::InvalidArgumentError(
        absl::StrCat("mag_calibration.field_ut must be 0 (unknown) or 1-", kMaxFieldUt, " uT, got ",
                     cal.field_ut));
  return cal;
}

filter::PoseInput FromProto(const v1::PoseCorrection& p) {
  return {Eigen::Vector2d(p.x_m(), p.y_m()), p.sigma_m(),
          p.has_floor() ? std::optional<int>(p.floor()) : std::nullopt};
}

void ToProto(const filter::PoseInput& in, v1::PoseCorrection* out) {
  out->set_x_m(in.xy_m.x());
  out->set_y_m(in.xy_m.y());
  out->set_sigma_m(static_cast<float>(in.sigma_m));
  if (in.floor) out->set_floor(*in.floor);
}

void ToProto(const calib::OnlineMagQuality& q, v1::MagnetometerQuality* m) {
  ToProto(q.offset_ut, m->mutable_offset_ut());
  m->set_field_ut(q.field_ut);
  m->set_residual_ut(q.residual_ut);
  m->set_coverage(q.coverage);
  m->set_accepted_fits(static_cast<uint64_t>(q.accepted));
  m->set_stale(q.stale);
  m->set_trusted(q.trusted);
  m->clear_soft_iron();
  for (int i = 0; i < 9; ++i) m->add_soft_iron(q.soft_iron(i / 3, i % 3));
  m->set_soft_iron_accepted_fits(static_cast<uint64_t>(q.soft_accepted));
}

void ToProto(const calib::MagCalibrationReport& rep, v1::CalibrateMagnetometerResponse* out) {
  ToProto(rep.calibration, out->mutable_calibration());
  out->set_samples_used(rep.samples_used);
  out->set_outliers_rejected(rep.outliers_rejected);
  out->set_raw_magnitude_std_ut(rep.raw_magnitude_std_ut);
  out->set_calibrated_magnitude_std_ut(rep.calibrated_magnitude_std_ut);
  out->set_variance_reduction_pct(rep.variance_reduction_pct);
  out->set_summary(rep.summary);
}

void ToProto(const std::string& id, const map::FloorMap& m, v1::MapInfo* info) {
  info->set_map_id(id);
  info->set_floor(m.floor);
  info->set_width_m(m.width_m());
  info->set_height_m(m.height_m());
  info->set_walls(static_cast<int32_t>(m.walls.size()));
  info->set_beacons(static_cast<int32_t>(m.beacons.size()));
}

absl::Status ToProto(const std::string& id, const map::FloorMap& m, bool include_image,
                     v1::MapDescriptor* out) {
  ToProto(id, m, out->mutable_info());
  constexpr double kRadPerDeg = kPi / 180;
  out->set_resolution_m(m.resolution_m);
  ToProto(m.origin_m, out->mutable_origin());
  out->set_north_rotation_rad(m.north_rotation_deg * kRadPerDeg);
  out->set_declination_rad(m.declination_deg * kRadPerDeg);
  for (const map::Segment& w : m.walls) ToProto(w, out->add_walls());
  for (const map::Segment& p : m.paths) ToProto(p, out->add_paths());
  for (const map::MapBeacon& b : m.beacons) {
    v1::MapBeacon* mb = out->add_beacons();
    mb->set_beacon_id(b.id);
    ToProto(b.xy_m, mb->mutable_position());
    mb->set_floor(b.floor);
    mb->set_tx_power_dbm(b.tx_power_dbm);
    mb->set_path_loss_exponent(b.path_loss_exponent);
  }
  for (const map::InitialPoseHint& h : m.initial_poses) {
    v1::InitialPoseHint* ih = out->add_initial_poses();
    ToProto(h.xy_m, ih->mutable_position());
    ih->set_radius_m(h.radius_m);
    ih->set_has_heading(h.has_heading);
    if (h.has_heading) ih->set_heading_rad(h.heading_deg * kRadPerDeg);
  }
  if (include_image) {
    std::vector<uchar> png;
    if (m.image.empty() || !cv::imencode(".png", m.image, png))
      return absl::InternalError(absl::StrCat("map '", id, "': cannot encode its image"));
    out->set_image_png(png.data(), png.size());
  }
  return absl::OkStatus();
}

}  // namespace headway::api
