// Radio surveys from recorded walks: the scans of a walk between surveyed
// points, each placed where the walker was (radio::PlaceAt). Today from ILC
// traces (TYPE_WAYPOINT + TYPE_WIFI lines).
#ifndef HEADWAY_CORE_RADIO_SURVEY_H_
#define HEADWAY_CORE_RADIO_SURVEY_H_

#include <cmath>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/radio/radio_map.h"

namespace headway::radio {

struct Survey {
  std::vector<SurveyPoint> walk;  // sorted by time
  std::vector<BeaconScan> scans;  // Wi-Fi scans and BLE windows, in time order
};

bool IsWifiScan(const BeaconScan& scan);
bool IsBleScan(const BeaconScan& scan);

// BLE readings arrive a beacon or two at a time (Android's ranging
// callbacks; ILC logs one line per beacon), and a fingerprint needs
// several. A window opens at a reading and, once window_s has passed,
// gives each beacon's latest reading of the last window_s as one scan,
// then starts empty again (each reading in one window only).
class BleWindow {
 public:
  explicit BleWindow(double window_s = 2.0) : window_ns_(static_cast<int64_t>(window_s * 1e9)) {}
  // A BLE scan's readings; the window as one scan (at this scan's time)
  // when window_s has passed since it opened. Scans out of time order
  // start it again.
  std::optional<BeaconScan> Add(const BeaconScan& scan);

  // Beacons held at most (a hostile client names thousands): the oldest
  // reading goes first.
  static constexpr size_t kMaxReadings = 256;

  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a) {
    a(self.opened_ns_, self.latest_ns_, self.readings_);
    if constexpr (Archive::kLoading) {
      a.Require(self.readings_.size() <= kMaxReadings);
      for (const Reading& r : self.readings_)
        a.Require(std::isfinite(r.rssi_dbm) && std::isfinite(r.tx_power_dbm));
    }
  }

 private:
  struct Reading {
    std::string id;
    double rssi_dbm = 0, tx_power_dbm = 0;
    int64_t t_ns = 0;  // when seen (the scan's time when the reading has none)
    template <typename Self, typename Archive>
    static void Serialize(Self& self, Archive& a) {
      a(self.id, self.rssi_dbm, self.tx_power_dbm, self.t_ns);
    }
  };
  int64_t window_ns_;
  int64_t opened_ns_ = INT64_MIN, latest_ns_ = INT64_MIN;
  std::vector<Reading> readings_;  // one per beacon, the latest
};

// Calls fn on every beacon scan `source` gives, in order (other events
// skipped); the source's error, if any.
absl::Status ForEachScan(SensorSource* source, const std::function<void(BeaconScan*)>& fn);

// One ILC trace as a survey: its Wi-Fi scans (when `wifi`), and its BLE
// readings as windows of ble_window_s (0: no BLE).
absl::StatusOr<Survey> ReadIlcSurvey(const std::string& trace_path, double ble_window_s = 0,
                                     bool wifi = true);

// Adds every scan of `survey` that lies within its walk to `map`, on the
// floor of the surveyed point nearer in time, as survey walk `source`
// (distinct per walk: the map checks its accuracy walk against walk).
void AddSurvey(const Survey& survey, int source, RadioMap* map);

}  // namespace headway::radio

#endif  // HEADWAY_CORE_RADIO_SURVEY_H_
