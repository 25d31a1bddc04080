// Opens any supported log by format name (or detects it) as a SensorSource,
// and reads its ground truth in the common types.
#ifndef HEADWAY_CORE_IO_LOG_SOURCE_H_
#define HEADWAY_CORE_IO_LOG_SOURCE_H_

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/io/hwlog.h"
#include "core/io/sensor_stream.h"

namespace headway::io {

// "ilc", "ipin", "inria", "oxford", "hwlog".
const std::vector<std::string>& LogFormats();

// Guesses the format from the path (folder, extension) and first bytes.
absl::StatusOr<std::string> DetectLogFormat(const std::string& path);

struct LogOptions {
  // ILC logs carry both Android's calibrated magnetometer (the default: what
  // a phone app streams) and the raw one, which a calibration fit needs.
  // With raw_magnetometer, a log without the raw stream is an error, not
  // read from the calibrated one.
  bool raw_magnetometer = false;
};

// The raw (unmerged) event stream of a log; wrap it in ImuMerger. An empty
// *format is detected (DetectLogFormat) and written back.
absl::StatusOr<std::unique_ptr<SensorSource>> OpenLog(std::string* format, const std::string& path,
                                                      const LogOptions& options = {});

// Ground truth a log carries: ILC waypoints and IPIN-free formats as poses
// without attitude, Inria motion capture as full poses, Oxford and hwlog
// steps as StepTruth. IPIN landmarks are lat/lon and need a map: not here.
absl::StatusOr<HwlogTruth> ReadLogTruth(const std::string& format, const std::string& path);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_LOG_SOURCE_H_
