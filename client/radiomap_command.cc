// headway radiomap build | info: a floor's radio map (Wi-Fi and BLE fingerprints).
#include <algorithm>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <string>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/radio/radio_map.h"
#include "core/radio/survey.h"

ABSL_FLAG(std::string, radiomap_build_o, "",
          "radio map to write: <map id>.radio beside the map descriptor, for headwayd --maps_dir");
ABSL_FLAG(std::string, radiomap_build_map_id, "",
          "the map the survey is on (default: the folder's name)");
ABSL_FLAG(double, radiomap_build_ble_window_s, 0,
          "also BLE fingerprints: the traces' iBeacon readings gathered in windows of this\n"
          "many seconds, as headwayd gathers a phone's (0: Wi-Fi only; headwayd's window is 2 s)");

namespace headway::cli {
namespace {

namespace fs = std::filesystem;

int Fail(const char* verb, const absl::Status& s, int code) {
  std::fprintf(stderr, "headway radiomap %s: %s\n", verb, std::string(s.message()).c_str());
  return code;
}

int Build(int argc, char** argv) {
  const Subcommand cmd{
      "headway radiomap build",
      "radiomap_build_",
      "Builds a floor's radio map from survey walks: every Wi-Fi scan of the traces in an ILC\n"
      "floor folder (FLOOR_DIR/path_data_files/*.txt), placed along the surveyed waypoints.\n"
      "Entries Android reported from its cache (last seen over 5 s before the scan) are dropped.\n"
      "With --ble-window-s, the iBeacon readings too, gathered in windows of that length.",
      {"o"}};
  if (std::optional<int> code =
          NeedArgument(cmd, argc, argv, "headway radiomap build FLOOR_DIR -o OUT.radio"))
    return *code;
  const fs::path dir = fs::path(argv[3]).lexically_normal();
  if (std::optional<int> code = ParseFlagsOrExitCode(cmd, argc, argv, 4)) return *code;
  std::string map_id = absl::GetFlag(FLAGS_radiomap_build_map_id);
  if (map_id.empty()) map_id = (dir.has_filename() ? dir : dir.parent_path()).filename().string();
  std::error_code ec;
  std::vector<fs::path> traces;
  for (const auto& e : fs::directory_iterator(dir / "path_data_files", ec)) {
    if (e.path().extension() == ".txt") traces.push_back(e.path());
  }
  if (ec || traces.empty())
    return Fail(
        "build",
        absl::NotFoundError(absl::StrCat((dir / "path_data_files").string(), ": no traces (*.txt)",
                                         ec ? ": " + ec.message() : "")),
        kExitFailure);
  std::sort(traces.begin(), traces.end());
  const double ble_window_s = absl::GetFlag(FLAGS_radiomap_build_ble_window_s);
  if (!(ble_window_s >= 0 && ble_window_s <= 60))
    return Fail("build", absl::InvalidArgumentError("--ble-window-s: must be in [0, 60] s"),
                kExitUsage);
  radio::RadioMap map;
  size_t scans = 0, ble_windows = 0;
  for (size_t source = 0; source < traces.size(); ++source) {
    absl::StatusOr<radio::Survey> survey =
        radio::ReadIlcSurvey(traces[source].string(), ble_window_s);
    if (!survey.ok()) return Fail("build", survey.status(), kExitFailure);
    scans += survey->scans.size();
    ble_windows += static_cast<size_t>(
        std::count_if(survey->scans.begin(), survey->scans.end(), radio::IsBleScan));
    radio::AddSurvey(*survey, static_cast<int>(source), &map);
  }
  map.Prepare();  // the accuracy scale, checked trace against trace
  const std::string out = absl::GetFlag(FLAGS_radiomap_build_o);
  if (absl::Status s = map.Save(out, map_id); !s.ok()) return Fail("build", s, kExitFailure);
  std::printf(
      "wrote %s: %zu survey scans of %zu read (%zu traces%s), %zu access points, accuracy scale "
      "%.2f, %lld bytes\n",
      out.c_str(), map.size(), scans, traces.size(),
      ble_window_s > 0 ? absl::StrCat("; ", ble_windows, " of them BLE windows").c_str() : "",
      map.access_points(), map.accuracy_scale(), static_cast<long long>(fs::file_size(out, ec)));
  return kExitOk;
}

int Info(int argc, char** argv) {
  if (argc != 4 || argv[3][0] == '-') {
    std::fprintf(stderr, "usage: headway radiomap info FILE.radio\n");
    return argc >= 4 && !std::strcmp(argv[3], "--help") ? kExitOk : kExitUsage;
  }
  absl::StatusOr<radio::RadioMap> map = radio::RadioMap::Load(argv[3]);
  if (!map.ok()) return Fail("info", map.status(), kExitFailure);
  std::printf("%s: %zu survey scans, %zu access points, accuracy scale %.2f\n", argv[3],
              map->size(), map->access_points(), map->accuracy_scale());
  return kExitOk;
}

}  // namespace

int RunRadiomapCommand(int argc, char** argv) {
  if (argc >= 3 && !std::strcmp(argv[2], "build")) return Build(argc, argv);
  if (argc >= 3 && !std::strcmp(argv[2], "info")) return Info(argc, argv);
  const bool help = argc >= 3 && !std::strcmp(argv[2], "--help");
  std::fprintf(help ? stdout : stderr,
               "usage: headway radiomap build FLOOR_DIR -o OUT.radio | info FILE.radio\n");
  return help ? kExitOk : kExitUsage;
}

}  // namespace headway::cli
