// Conversions between core types and the headway.v1 messages (used by the
// *.hwlog format here and by the server at its edge).
#ifndef HEADWAY_CORE_IO_PROTO_CONVERT_H_
#define HEADWAY_CORE_IO_PROTO_CONVERT_H_

#include <vector>

#include "absl/status/status.h"
#include "core/io/sensor_stream.h"
#include "core/types.h"
#include "headway/v1/hwlog.pb.h"
#include "headway/v1/sensors.pb.h"

namespace headway::io {

void ToProto(const ImuSample& in, v1::ImuSample* out);
ImuSample FromProto(const v1::ImuSample& in);
// Appends a batch's samples, in either encoding. A malformed packed form
// (lengths that do not match its sensor bytes) is INVALID_ARGUMENT with
// what is wrong, and `out` is left as it was.
absl::Status SamplesFromProto(const v1::ImuBatch& in, std::vector<ImuSample>* out);
// The batch's barometer readings (appended to `out`).
void PressureFromProto(const v1::ImuBatch& in, std::vector<PressureSample>* out);
// The samples in the packed encoding (replacing what `out` held).
void PackSamples(const std::vector<ImuSample>& in, v1::PackedImu* out);
void ToProto(const BeaconScan& in, v1::BeaconScan* out);
BeaconScan FromProto(const v1::BeaconScan& in);
void ToProto(const BeaconFix& in, v1::BeaconFix* out);
BeaconFix FromProto(const v1::BeaconFix& in);
void ToProto(const PoseTruth& in, v1::PoseTruth* out);
PoseTruth FromProto(const v1::PoseTruth& in);
void ToProto(const StepTruth& in, v1::StepTruth* out);
StepTruth FromProto(const v1::StepTruth& in);
v1::CarryingMode ToProto(CarryingMode mode);
CarryingMode FromProto(v1::CarryingMode mode);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_PROTO_CONVERT_H_
