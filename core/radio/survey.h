// Radio surveys from recorded walks: the scans of a walk between surveyed
// points, each placed where the walker was (radio::PlaceAt). Today from ILC
// traces (TYPE_WAYPOINT + TYPE_WIFI lines).
#ifndef HEADWAY_CORE_RADIO_SURVEY_H_
#define HEADWAY_CORE_RADIO_SURVEY_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/radio/radio_map.h"

namespace headway::radio {

struct Survey {
  std::vector<SurveyPoint> walk;  // sorted by time
  std::vector<BeaconScan> scans;  // Wi-Fi scans, in time order
};

bool IsWifiScan(const BeaconScan& scan);

// One ILC trace as a survey.
absl::StatusOr<Survey> ReadIlcSurvey(const std::string& trace_path);

// Adds every scan of `survey` that lies within its walk to `map`, on the
// floor of the surveyed point nearer in time.
void AddSurvey(const Survey& survey, RadioMap* map);

}  // namespace headway::radio

#endif  // HEADWAY_CORE_RADIO_SURVEY_H_
