// libFuzzer targets for every reader of untrusted files: the log formats
// (ILC, IPIN, Oxford, hwlog, Inria), the YAML map descriptor, the map
// image loader, IMDF venues (the unit file of a one-level venue) and IPIN's
// beacon list. One binary per target, chosen at build time by
// HEADWAY_FUZZ_TARGET; built only with clang (-DHEADWAY_FUZZ=ON):
//   cmake -B build-fuzz -DCMAKE_CXX_COMPILER=clang++ -DHEADWAY_FUZZ=ON
//   build-fuzz/tests/fuzz/fuzz_yaml -max_total_time=60
// The input is written to a file because the readers read files.
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>

#include "core/io/hwlog.h"
#include "core/io/imdf.h"
#include "core/io/log_source.h"
#include "core/io/sensor_stream.h"
#include "core/io/yaml.h"
#include "core/map/floor_map.h"
#include "core/map/geo.h"
#include "core/radio/beacon_model.h"

namespace {

std::string Scratch() {
  static const std::string dir = [] {
    const std::string d = "/tmp/headway_fuzz_" + std::to_string(getpid());
    std::filesystem::create_directories(d);
    return d;
  }();
  return dir;
}

void WriteFile(const std::string& path, const uint8_t* data, size_t size) {
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(data), size);
}

void DrainLog(std::string format, const std::string& path) {
  absl::StatusOr<std::unique_ptr<headway::SensorSource>> src = headway::io::OpenLog(&format, path);
  if (!src.ok()) return;
  headway::ImuMerger merger(*std::move(src));
  (void)headway::ReadAll(merger);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string dir = Scratch();
  const std::string target = HEADWAY_FUZZ_TARGET;
  if (target == "yaml") {
    (void)headway::io::ParseYaml(std::string(reinterpret_cast<const char*>(data), size), "f.yaml");
  } else if (target == "map_image") {
    WriteFile(dir + "/m.png", data, size);
    std::ofstream(dir + "/m.yaml") << "image: m.png\nresolution: 0.05\n";
    (void)headway::map::LoadFloorMap(dir + "/m.yaml");
  } else if (target == "imdf") {
    std::filesystem::create_directories(dir + "/venue");
    std::ofstream(dir + "/venue/level.geojson")
        << R"({"type":"FeatureCollection","features":[{"id":"L0","type":"Feature",)"
           R"("properties":{"ordinal":0},"geometry":{"type":"Polygon","coordinates":)"
           R"([[[11.11,49.46],[11.1102,49.46],[11.1102,49.4601],[11.11,49.4601],[11.11,49.46]]]}}]})";
    WriteFile(dir + "/venue/unit.geojson", data, size);
    (void)headway::io::ImportImdf(dir + "/venue", 0.1, /*with_paths=*/false);
  } else if (target == "beacon_sites") {
    WriteFile(dir + "/ble.csv", data, size);
    (void)headway::radio::ReadIpinBeaconSites(dir + "/ble.csv",
                                              headway::map::LocalTangentPlane(49.46, 11.11));
  } else if (target == "inria") {
    std::filesystem::create_directories(dir + "/seq");
    WriteFile(dir + "/seq/gyroscope.txt", data, size);
    for (const char* f : {"accelerometer.txt", "magnetometer.txt"})
      std::ofstream(dir + "/seq/" + f) << "0.1 1 2 3 4 5 6\n";
    DrainLog("inria", dir + "/seq");
  } else {  // ilc, ipin, oxford, hwlog
    WriteFile(dir + "/log", data, size);
    DrainLog(target, dir + "/log");
  }
  return 0;
}
