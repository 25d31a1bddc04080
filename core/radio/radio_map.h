// Radio fingerprints: positions from Wi-Fi (or BLE) scans by weighted
// k-nearest neighbours among survey scans of known position. A floor's
// radio map is the survey: scans taken while walking between surveyed
// points, each placed where the walker was when it was taken.
//
// Android answers a scan request with cached results for access points it
// did not hear again, marked with when they were last seen: those stale
// entries are dropped (max_age_s), in the survey and in the query alike;
// an entry without a time (t_ns 0) is taken as fresh.
#ifndef HEADWAY_CORE_RADIO_RADIO_MAP_H_
#define HEADWAY_CORE_RADIO_RADIO_MAP_H_

#include <cstdint>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "Eigen/Core"
#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/io/sensor_stream.h"
#include "core/types.h"

namespace headway::radio {

struct RadioMapSettings {
  // Entries last seen this long before their scan are stale, s.
  double max_age_s = 5;
  int k = 5;                    // neighbours averaged
  double missing_dbm = -100;    // an access point heard on one side only
  int min_common = 3;           // access points a neighbour must share with the scan
  double min_accuracy_m = 2.0;  // floor of the fix's stated 1-sigma radius
  // The fix estimator: "knn" (weighted k nearest survey scans) or
  // "pathloss" (a log-distance model per access point, fitted to the
  // survey: position, power at 1 m, exponent; the scan placed where the
  // models explain its readings best). Measured side by side in
  // docs/positioning.md.
  std::string estimator = "knn";
  bool IsValid(std::string* error) const;
};

class RadioMap {
 public:
  explicit RadioMap(RadioMapSettings settings = {}) : s_(settings) {}

  // One survey scan taken at xy_m on `floor` by survey walk `source` (-1:
  // unknown). Scans with no fresh entry are ignored.
  void Add(const BeaconScan& scan, const Eigen::Vector2d& xy_m, int floor, int source = -1);
  size_t size() const { return prints_.size(); }
  // Every survey scan on one floor (or none).
  bool single_floor() const { return single_floor_; }
  size_t access_points() const { return ids_.size(); }

  // Fits what the estimator needs from the survey: the path-loss models, or
  // for knn the accuracy scale (below) when the scans name two or more
  // survey walks. Call after the last Add; Load calls it.
  void Prepare();
  // What the knn fixes' stated accuracy (their neighbours' spread) is
  // multiplied by: the survey's own check of it. Each walk's scans are
  // located from the other walks' (a walk's own neighbours were scanned
  // seconds apart and vouch for each other), and the scale makes the median
  // error what a 2-D Gaussian of that sigma gives (1.177 sigma); at least 1.
  // It assumes the walks cover the same ground (as survey walks of a floor
  // do): walks of disjoint parts would check extrapolations and inflate it.
  // Kept in the map file; 1 for a map without it.
  double accuracy_scale() const { return accuracy_scale_; }

  // The fix for a scan. knn: the weighted mean of the k nearest survey scans
  // in signal space (weights 1 / distance), its accuracy the weighted spread
  // of those neighbours; nullopt when no survey scan shares min_common fresh
  // access points with it. pathloss (once prepared): the position that best
  // explains the readings of at least min_common modelled access points,
  // its accuracy from the fit. Accuracy at least min_accuracy_m.
  std::optional<BeaconFix> Locate(const BeaconScan& scan) const;
  // Access points with a path-loss model (after Prepare).
  size_t modelled_access_points() const;

  // The map file (headway.v1.RadioMapFile, proto/headway/v1/radio.proto).
  // Load refuses files over kMaxFileBytes and damaged ones (indices out of
  // range, values that are not RSSI or map coordinates), naming the file.
  // Sizes a floor's survey stays far below (ILC F1: 196 scans, 1,141
  // access points, 309 KB); they bound what a damaged file can cost.
  static constexpr size_t kMaxFileBytes = 32 << 20;
  static constexpr int kMaxPrints = 200'000, kMaxAccessPoints = 1'000'000;
  static constexpr int kMaxPrintEntries = 5'000;
  static constexpr double kMaxAccuracyScale = 100;
  absl::Status Save(const std::string& path, const std::string& map_id) const;
  static absl::StatusOr<RadioMap> Load(const std::string& path, RadioMapSettings settings = {});

 private:
  // Access point index -> RSSI, sorted by index.
  using Signature = std::vector<std::pair<uint32_t, float>>;
  struct Print {
    Eigen::Vector2d xy_m;
    int floor;
    Signature signature;
    int source = -1;  // the survey walk (-1: unknown; not kept in the file)
  };
  // The fresh entries of a scan. Access points the map does not know are
  // added to *add_to (the survey) or skipped (null: a query).
  Signature Fresh(const BeaconScan& scan, absl::flat_hash_map<std::string, uint32_t>* add_to) const;
  // RMS difference over the access points either side heard; -1 when they
  // share fewer than min_common.
  double Distance(const Signature& a, const Signature& b) const;

  // One access point's log-distance model: RSSI = p0_dbm - 10 n log10(d),
  // d the horizontal distance (at least 1 m) from xy_m, on `floor`.
  struct PathLoss {
    bool ok = false;
    Eigen::Vector2d xy_m = Eigen::Vector2d::Zero();
    double p0_dbm = -40, n = 2.5, sigma_db = 6;
    int floor = 0;
  };
  // Without the prints of survey walk exclude_source (-1: none excluded).
  std::optional<BeaconFix> LocateKnn(const Signature& q, int64_t t_ns,
                                     int exclude_source = -1) const;
  void CalibrateAccuracy();
  std::optional<BeaconFix> LocatePathLoss(const Signature& q, int64_t t_ns) const;

  RadioMapSettings s_;
  absl::flat_hash_map<std::string, uint32_t> ids_;
  std::vector<Print> prints_;
  bool single_floor_ = true;      // kept by Add and Load
  double accuracy_scale_ = 1;     // see accuracy_scale()
  std::vector<PathLoss> models_;  // by access point index (empty: not prepared)
  // The survey's extent per floor: where a path-loss fix may lie.
  absl::flat_hash_map<int, std::pair<Eigen::Vector2d, Eigen::Vector2d>> extent_;
};

// A survey walk: the surveyed points and when the walker was at each.
struct SurveyPoint {
  int64_t t_ns;
  Eigen::Vector2d xy_m;
  int floor = 0;
};
// Where the walker was at t_ns, walking straight and steadily between the
// surveyed points around it; nullopt before the first or after the last.
// `walk` is sorted by time.
std::optional<Eigen::Vector2d> PlaceAt(const std::vector<SurveyPoint>& walk, int64_t t_ns);
// The floor of the surveyed point nearest in time to t_ns (0 for an empty
// walk).
int FloorAt(const std::vector<SurveyPoint>& walk, int64_t t_ns);

}  // namespace headway::radio

#endif  // HEADWAY_CORE_RADIO_RADIO_MAP_H_
