// The one place where headway.v1 API messages (positioning.proto) become
// core types and back; the server and the clients both use it. The sensor
// and log messages are converted in core/io/proto_convert.h.
#ifndef HEADWAY_SERVER_API_CONVERT_H_
#define HEADWAY_SERVER_API_CONVERT_H_

#include <string>

#include "absl/status/statusor.h"
#include "core/calib/mag_calibration.h"
#include "core/calib/online_mag_calibration.h"
#include "core/filter/filter.h"
#include "core/map/floor_map.h"
#include "core/pipeline/pipeline.h"
#include "headway/v1/positioning.pb.h"

namespace headway::api {

void ToProto(const PositionEstimate& in, v1::PositionUpdate* out);
PositionEstimate FromProto(const v1::PositionUpdate& in);

void ToProto(const calib::MagCalibration& in, v1::MagCalibration* out);
// INVALID_ARGUMENT unless the calibration is physically plausible: soft iron
// 3x3, finite, invertible and within [1e-3, 1e3] per entry scale; hard iron
// within +-2000 uT per axis (phones saturate near 5000 uT with their own
// offsets removed well before); field 0 (unknown) or 1-1000 uT.
absl::StatusOr<calib::MagCalibration> FromProto(const v1::MagCalibration& in);

filter::PoseInput FromProto(const v1::PoseCorrection& in);
void ToProto(const filter::PoseInput& in, v1::PoseCorrection* out);

void ToProto(const Eigen::Vector3d& in, v1::Vector3* out);
void ToProto(const calib::OnlineMagQuality& in, v1::MagnetometerQuality* out);
void ToProto(const calib::MagCalibrationReport& in, v1::CalibrateMagnetometerResponse* out);

void ToProto(const std::string& map_id, const map::FloorMap& in, v1::MapInfo* out);
// The descriptor; with `include_image` also the occupancy image as PNG
// (INTERNAL when it cannot be encoded).
absl::Status ToProto(const std::string& map_id, const map::FloorMap& in, bool include_image,
                     v1::MapDescriptor* out);

}  // namespace headway::api

#endif  // HEADWAY_SERVER_API_CONVERT_H_
