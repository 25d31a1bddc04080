#include "core/io/proto_convert.h"

#include "absl/strings/str_cat.h"

namespace headway::io {
namespace {

void SetVec(const Eigen::Vector3d& v, v1::Vector3* out) {
  out->set_x(static_cast<float>(v.x()));
  out->set_y(static_cast<float>(v.y()));
  out->set_z(static_cast<float>(v.z()));
}
Eigen::Vector3d GetVec(const v1::Vector3& v) { return {v.x(), v.y(), v.z()}; }

}  // namespace

void ToProto(const ImuSample& in, v1::ImuSample* out) {
  out->set_t_ns(in.t_ns);
  if (in.has_accel) SetVec(in.accel_mps2, out->mutable_accel_mps2());
  if (in.has_gyro) SetVec(in.gyro_radps, out->mutable_gyro_radps());
  if (in.has_mag) SetVec(in.mag_ut, out->mutable_mag_ut());
}

ImuSample FromProto(const v1::ImuSample& in) {
  ImuSample s;
  s.t_ns = in.t_ns();
  if ((s.has_accel = in.has_accel_mps2())) s.accel_mps2 = GetVec(in.accel_mps2());
  if ((s.has_gyro = in.has_gyro_radps())) s.gyro_radps = GetVec(in.gyro_radps());
  if ((s.has_mag = in.has_mag_ut())) s.mag_ut = GetVec(in.mag_ut());
  return s;
}

void PressureFromProto(const v1::ImuBatch& in, std::vector<PressureSample>* out) {
  out->reserve(out->size() + in.pressure_size());
  for (const v1::PressureSample& p : in.pressure()) out->push_back({p.t_ns(), p.pressure_hpa()});
}

absl::Status SamplesFromProto(const v1::ImuBatch& in, std::vector<ImuSample>* out) {
  if (!in.has_packed()) {
    out->reserve(out->size() + in.samples_size());
    for (const v1::ImuSample& s : in.samples()) out->push_back(FromProto(s));
    return absl::OkStatus();
  }
  if (in.samples_size() > 0)
    return absl::InvalidArgumentError("batch has both samples and packed samples");
  const v1::PackedImu& p = in.packed();
  const std::string& sensors = p.sensors();
  const size_t n = sensors.size();
  size_t counts[3] = {0, 0, 0};
  for (const char c : sensors) {
    const auto bits = static_cast<uint8_t>(c);
    if (bits == 0 || bits > 7)
      return absl::InvalidArgumentError(
          absl::StrCat("packed: sensor byte ", int{bits}, " (must be 1-7: bits accel, gyro, mag)"));
    for (int k = 0; k < 3; ++k) counts[k] += (bits >> k) & 1;
  }
  const int sizes[3] = {p.accel_mps2_size(), p.gyro_radps_size(), p.mag_ut_size()};
  const char* names[3] = {"accel_mps2", "gyro_radps", "mag_ut"};
  if (static_cast<size_t>(p.t_delta_ns_size()) != n)
    return absl::InvalidArgumentError(
        absl::StrCat("packed: ", p.t_delta_ns_size(), " t_delta_ns for ", n, " samples"));
  for (int k = 0; k < 3; ++k) {
    if (static_cast<size_t>(sizes[k]) != 3 * counts[k])
      return absl::InvalidArgumentError(absl::StrCat("packed: ", sizes[k], " ", names[k],
                                                     " values for ", counts[k],
                                                     " samples with that sensor (3 each)"));
  }
  out->reserve(out->size() + n);
  int64_t t = 0;
  int idx[3] = {0, 0, 0};
  auto vec = [&](const google::protobuf::RepeatedField<float>& v, int k) {
    const int i = 3 * idx[k]++;
    return Eigen::Vector3d(v[i], v[i + 1], v[i + 2]);
  };
  for (size_t i = 0; i < n; ++i) {
    const auto bits = static_cast<uint8_t>(sensors[i]);
    ImuSample s;
    if (__builtin_add_overflow(t, p.t_delta_ns(static_cast<int>(i)), &t)) {
      out->resize(out->size() - i);  // as it was
      return absl::InvalidArgumentError(
          absl::StrCat("packed: t_delta_ns overflows int64 at sample ", i));
    }
    s.t_ns = t;
    if ((s.has_accel = bits & 1)) s.accel_mps2 = vec(p.accel_mps2(), 0);
    if ((s.has_gyro = bits & 2)) s.gyro_radps = vec(p.gyro_radps(), 1);
    if ((s.has_mag = bits & 4)) s.mag_ut = vec(p.mag_ut(), 2);
    out->push_back(s);
  }
  return absl::OkStatus();
}

void PackSamples(const std::vector<ImuSample>& in, v1::PackedImu* out) {
  out->Clear();
  std::string sensors(in.size(), '\0');
  out->mutable_t_delta_ns()->Reserve(static_cast<int>(in.size()));
  int64_t last = 0;
  auto put = [](const Eigen::Vector3d& v, google::protobuf::RepeatedField<float>* f) {
    for (int k = 0; k < 3; ++k) f->Add(static_cast<float>(v[k]));
  };
  for (size_t i = 0; i < in.size(); ++i) {
    const ImuSample& s = in[i];
    sensors[i] =
        static_cast<char>((s.has_accel ? 1 : 0) | (s.has_gyro ? 2 : 0) | (s.has_mag ? 4 : 0));
    out->add_t_delta_ns(s.t_ns - last);
    last = s.t_ns;
    if (s.has_accel) put(s.accel_mps2, out->mutable_accel_mps2());
    if (s.has_gyro) put(s.gyro_radps, out->mutable_gyro_radps());
    if (s.has_mag) put(s.mag_ut, out->mutable_mag_ut());
  }
  out->set_sensors(std::move(sensors));
}

void ToProto(const BeaconScan& in, v1::BeaconScan* out) {
  out->set_t_ns(in.t_ns);
  for (const BeaconObservation& o : in.observations) {
    v1::BeaconObservation* p = out->add_observations();
    p->set_id(o.id);
    p->set_kind(static_cast<v1::BeaconKind>(o.kind));
    p->set_rssi_dbm(static_cast<float>(o.rssi_dbm));
    p->set_t_ns(o.t_ns);
    p->set_tx_power_dbm(static_cast<float>(o.tx_power_dbm));
  }
}

BeaconScan FromProto(const v1::BeaconScan& in) {
  BeaconScan s;
  s.t_ns = in.t_ns();
  for (const v1::BeaconObservation& p : in.observations()) {
    BeaconObservation o;
    o.id = p.id();
    const int kind = p.kind();
    o.kind = kind >= 0 && kind <= 2 ? static_cast<BeaconKind>(kind) : BeaconKind::kUnspecified;
    o.rssi_dbm = p.rssi_dbm();
    o.t_ns = p.t_ns();
    o.tx_power_dbm = p.tx_power_dbm();
    s.observations.push_back(std::move(o));
  }
  return s;
}

void ToProto(const BeaconFix& in, v1::BeaconFix* out) {
  out->set_t_ns(in.t_ns);
  out->set_x_m(in.x_m);
  out->set_y_m(in.y_m);
  out->set_floor(in.floor);
  out->set_accuracy_m(static_cast<float>(in.accuracy_m));
}

BeaconFix FromProto(const v1::BeaconFix& in) {
  return {in.t_ns(), in.x_m(), in.y_m(), in.floor(), in.accuracy_m()};
}

v1::CarryingMode ToProto(CarryingMode mode) { return static_cast<v1::CarryingMode>(mode); }
CarryingMode FromProto(v1::CarryingMode mode) {
  const int m = mode;
  return m >= 0 && m < kNumCarryingModes ? static_cast<CarryingMode>(m) : CarryingMode::kUnknown;
}

void ToProto(const PoseTruth& in, v1::PoseTruth* out) {
  out->set_t_ns(in.t_ns);
  out->set_x_m(in.position_m.x());
  out->set_y_m(in.position_m.y());
  out->set_z_m(in.position_m.z());
  // No attitude is written as the zero quaternion (FromProto reads it back
  // as absent).
  if (in.has_attitude) {
    out->set_qw(in.device_to_map.w());
    out->set_qx(in.device_to_map.x());
    out->set_qy(in.device_to_map.y());
    out->set_qz(in.device_to_map.z());
  }
  if (in.has_walking_heading) out->set_walking_heading_rad(in.walking_heading_rad);
  out->set_mode(ToProto(in.mode));
  out->set_floor(in.floor);
}

PoseTruth FromProto(const v1::PoseTruth& in) {
  PoseTruth p;
  p.t_ns = in.t_ns();
  p.position_m = {in.x_m(), in.y_m(), in.z_m()};
  p.device_to_map = Eigen::Quaterniond(in.qw(), in.qx(), in.qy(), in.qz());
  p.has_attitude = p.device_to_map.norm() > 0.5;
  if (p.has_attitude) p.device_to_map.normalize();
  p.walking_heading_rad = in.walking_heading_rad();
  p.has_walking_heading = in.has_walking_heading_rad();
  p.mode = FromProto(in.mode());
  p.floor = in.floor();
  return p;
}

void ToProto(const StepTruth& in, v1::StepTruth* out) {
  out->set_t_ns(in.t_ns);
  out->set_length_m(in.length_m);
  out->set_frequency_hz(in.frequency_hz);
}

StepTruth FromProto(const v1::StepTruth& in) {
  return {in.t_ns(), in.length_m(), in.frequency_hz()};
}

}  // namespace headway::io
