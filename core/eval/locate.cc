#include "core/eval/locate.h"

#include <cstdio>
#include <memory>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/geometry.h"

namespace headway::eval {

absl::Status FeedEvent(const SensorEvent& e, const FeedOptions& o, Pipeline* p,
                       std::vector<PositionEstimate>* out) {
  if (const auto* s = std::get_if<ImuSample>(&e)) return p->AddImu(*s, out);
  if (const auto* pr = std::get_if<PressureSample>(&e)) {
    // A log's odd reading (a glitch, a repeated time) is skipped, not fatal:
    // the pipeline counts it (PipelineStats::pressure_refused).
    if (o.use_pressure) p->AddPressure(*pr).IgnoreError();
    return absl::OkStatus();
  }
  if (const auto* scan = std::get_if<BeaconScan>(&e)) {
    if (!o.use_scans || scan->t_ns > o.beacons_until_ns) return absl::OkStatus();
    return p->AddBeaconScan(*scan);
  }
  if (const auto* fix = std::get_if<BeaconFix>(&e)) {
    if (!o.use_fixes || fix->t_ns > o.beacons_until_ns) return absl::OkStatus();
    return p->AddBeaconFix(*fix);
  }
  return absl::OkStatus();
}

absl::Status FeedStream(SensorSource& source, const FeedOptions& o, Pipeline* p,
                        std::vector<PositionEstimate>* out) {
  SensorEvent e;
  while (true) {
    absl::StatusOr<bool> got = source.Next(&e);
    if (!got.ok()) return got.status();
    if (!*got) return absl::OkStatus();
    absl::Status st = FeedEvent(e, o, p, out);
    if (!st.ok()) {
      return absl::Status(st.code(),
                          absl::StrCat("event at t=", EventTimeNs(e), " ns: ", st.message()));
    }
  }
}

absl::Status WriteTrackCsv(const std::string& path, const std::vector<PositionEstimate>& track) {
  std::unique_ptr<FILE, int (*)(FILE*)> f(std::fopen(path.c_str(), "w"), &std::fclose);
  if (!f) return absl::UnavailableError(absl::StrCat(path, ": cannot write"));
  std::fputs("t_s,x_m,y_m,floor,heading_deg,radius67_m,mode,n_particles\n", f.get());
  for (const PositionEstimate& e : track) {
    std::fputs(absl::StrFormat("%.3f,%.3f,%.3f,%d,%.2f,%.3f,%s,%d\n", NsToS(e.t_ns), e.x_m, e.y_m,
                               e.floor, e.heading_rad * kDegPerRad, e.radius67_m,
                               CarryingModeName(e.mode), e.particles)
                   .c_str(),
               f.get());
  }
  if (std::fflush(f.get()) != 0 || std::ferror(f.get()))
    return absl::DataLossError(absl::StrCat(path, ": write failed"));
  return absl::OkStatus();
}

}  // namespace headway::eval
