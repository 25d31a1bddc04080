#include "absl/strings/ascii.h"
#include "core/eval/suite_util.h"
#include "core/filter/beacon_fix.h"
#include "core/map/geo.h"
#include "core/pedestrian/barometric_floor.h"
#include "core/radio/beacon_model.h"
#include "core/radio/ipin_survey.h"

namespace headway::eval::suite {
namespace {

// Museum Industriekultur, Nuremberg (49.46 N, 11.11 E), June 2023:
// WMM2020's declination, rounded (+-0.5 deg). No site field is stated: WMM
// gives 48.9 uT outdoors, but in this steel-framed factory hall the
// recordings' median |B| is 29-37 uT, and a prior that far off pulls the
// online hard-iron fit away (docs/positioning.md).
constexpr double kIpinDeclinationDeg = 3.9;
// The competition's penalty per floor of error, m.
constexpr double kFloorPenaltyM = 15;

// One logfile: its landmarks in the local frame and its merged events.
struct Trial {
  std::string name;
  std::vector<io::IpinLandmark> marks;
  std::vector<TrackPoint> truth;  // the landmarks, local frame
  std::vector<SensorEvent> events;
  io::IpinStats lines;
  MergerStats merger;
};

// `marks`: the file's landmarks, already read.
absl::StatusOr<Trial> ReadTrial(const fs::path& file, const std::string& name,
                                std::vector<io::IpinLandmark> marks,
                                const map::LocalTangentPlane& frame) {
  Trial t;
  t.name = name;
  t.marks = std::move(marks);
  for (const radio::SurveyPoint& p : radio::IpinWalk(t.marks, frame))
    t.truth.push_back({p.t_ns, p.xy_m.x(), p.xy_m.y(), 0});
  absl::StatusOr<std::unique_ptr<io::IpinReader>> reader = io::IpinReader::Open(file.string());
  if (!reader.ok()) return reader.status();
  io::IpinReader* raw = reader->get();
  ImuMerger merger(*std::move(reader));
  SensorEvent e;
  while (true) {
    absl::StatusOr<bool> got = merger.Next(&e);
    if (!got.ok()) return got.status();
    if (!*got) break;
    t.events.push_back(std::move(e));
  }
  t.lines = raw->stats();
  t.merger = merger.stats();
  return t;
}

// The floor the barometer gives at each landmark after the first, the
// walker known to be on the first landmark's floor there.
std::vector<int> BarometerFloors(const Trial& t) {
  BarometricFloorTracker tracker;
  std::vector<int> out;
  size_t next = 1;
  bool started = false;
  for (const SensorEvent& e : t.events) {
    const int64_t now = EventTimeNs(e);
    if (!started && now >= t.marks.front().t_ns) {
      tracker.Reset(t.marks.front().floor);
      started = true;
    }
    while (started && next < t.marks.size() && t.marks[next].t_ns <= now) {
      out.push_back(tracker.floor().value_or(t.marks.front().floor));
      ++next;
    }
    if (const auto* p = std::get_if<PressureSample>(&e)) {
      tracker.Update(*p).IgnoreError();  // a refused reading leaves the floor as it was
    }
  }
  for (; next < t.marks.size(); ++next) {
    out.push_back(tracker.floor().value_or(t.marks.front().floor));
  }
  return out;
}

// Scores of one run at the landmarks after the first: horizontal error plus
// the floor penalty for the floors `at` them.
struct Scored {
  std::vector<double> horizontal_m, score_m;
};
// The run's own floor at each landmark after the first: its last estimate's
// at or before the landmark (the first landmark's before any estimate).
std::vector<int> OwnFloors(const Trial& t, const std::vector<PositionEstimate>& track) {
  std::vector<int> out;
  size_t e = 0;
  for (size_t i = 1; i < t.marks.size(); ++i) {
    while (e < track.size() && track[e].t_ns <= t.truth[i].t_ns) ++e;
    out.push_back(e == 0 ? t.marks.front().floor : track[e - 1].floor);
  }
  return out;
}

Scored ScoreRun(const Trial& t, const std::vector<PositionEstimate>& track,
                const std::vector<int>& at) {
  Scored s;
  for (size_t i = 1; i < t.marks.size(); ++i) {
    const std::optional<Eigen::Vector2d> p = EstimateAt(track, t.truth[i].t_ns);
    if (!p) continue;
    const double h = std::hypot(p->x() - t.truth[i].x_m, p->y() - t.truth[i].y_m);
    s.horizontal_m.push_back(h);
    s.score_m.push_back(h + kFloorPenaltyM * std::abs(at[i - 1] - t.marks[i].floor));
  }
  return s;
}

// Landmarks and tracks of one trial, shifted so that everything lies in
// the canvas (the local frame's origin is a landmark, so half is negative).
absl::Status PlotTrial(
    const std::string& path, const Trial& t,
    const std::vector<std::pair<std::string, std::vector<PositionEstimate>>>& tracks) {
  Eigen::Vector2d lo(t.truth[0].x_m, t.truth[0].y_m), hi = lo;
  auto grow = [&](double x, double y) {
    lo = lo.cwiseMin(Eigen::Vector2d(x, y));
    hi = hi.cwiseMax(Eigen::Vector2d(x, y));
  };
  for (const TrackPoint& p : t.truth) grow(p.x_m, p.y_m);
  for (const auto& [name, track] : tracks)
    for (const PositionEstimate& p : track) grow(p.x_m, p.y_m);
  lo -= Eigen::Vector2d(5, 5);
  hi += Eigen::Vector2d(5, 5);
  // At most ~1600 px across whatever the track's size.
  const double px_per_m = std::clamp(1600 / (hi - lo).maxCoeff(), 0.5, 20.0);
  FloorCanvas canvas(cv::Mat(), hi.x() - lo.x(), hi.y() - lo.y(), px_per_m);
  int color = 0;
  PlotSeries marks{"landmarks", PlotColor(color++), {}, true};
  for (const TrackPoint& p : t.truth) marks.points.emplace_back(p.x_m - lo.x(), p.y_m - lo.y());
  canvas.DrawSeries(marks);
  for (const auto& [name, track] : tracks) {
    PlotSeries s{name, PlotColor(color++), {}, false};
    for (const PositionEstimate& p : track) s.points.emplace_back(p.x_m - lo.x(), p.y_m - lo.y());
    canvas.DrawSeries(s);
  }
  return canvas.Write(path, absl::StrCat("IPIN ", t.name, " (east-north, m)"));
}

// Headings on the straight legs between landmarks (>= 2 m, >= 1 s): the
// circular mean of our AHRS's device +y azimuth (the phone is held in
// front) and of the phone's own rotation vector (AHRS lines, when the log
// has them) over each leg against the leg's direction, rad.
struct LegHeadings {
  std::vector<double> android, ours;
};
LegHeadings HeadingsOnLegs(const Trial& t, const AccuracyOptions& o,
                           const filter::MapContext& map) {
  const calib::OnlineMagSettings online = SuiteOnlineMag(o, map.field_ut, map.dip_deg);
  HeadingRun run(calib::MagCalibrationChain(calib::MagCalibration{}, online), o);
  std::vector<int64_t> rv_t, our_t;
  std::vector<double> rv_az, our_az;
  for (const SensorEvent& e : t.events) {
    if (const auto* rv = std::get_if<RotationVectorSample>(&e)) {
      rv_t.push_back(rv->t_ns);
      rv_az.push_back(DeviceYAzimuth(rv->device_to_enu));
    } else if (const auto* s = std::get_if<ImuSample>(&e)) {
      run.Update(*s);
      if (!run.diagnostics().initialised) continue;
      our_t.push_back(s->t_ns);
      our_az.push_back(DeviceYAzimuth(run.attitude()));
    }
  }
  LegHeadings out;
  for (size_t i = 0; i + 1 < t.truth.size(); ++i) {
    const TrackPoint& a = t.truth[i];
    const TrackPoint& b = t.truth[i + 1];
    const double dx = b.x_m - a.x_m, dy = b.y_m - a.y_m;
    if (std::hypot(dx, dy) < 2.0 || b.t_ns - a.t_ns < 1'000'000'000) continue;
    const double leg = HeadingOf(dx, dy);
    double m;
    if (CircularMeanOver(rv_t, rv_az, a.t_ns, b.t_ns, &m))
      out.android.push_back(WrapPi(m + map.map_from_magnetic_rad - leg));
    if (CircularMeanOver(our_t, our_az, a.t_ns, b.t_ns, &m))
      out.ours.push_back(WrapPi(m + map.map_from_magnetic_rad - leg));
  }
  return out;
}

}  // namespace

absl::StatusOr<Struct> RunIpin(const AccuracyOptions& o) {
  Struct result;
  absl::StatusOr<std::vector<FilterConfig>> filter_configs = SuiteFilters(o);
  if (!filter_configs.ok()) return filter_configs.status();
  absl::StatusOr<CarryingModeClassifier> modes = LoadModes(o);
  if (!modes.ok()) return modes.status();
  // The published layout keeps the logfiles in training/ (and the
  // competition's other folders) beside READMEs: take every *.txt below
  // data_dir that is a logfile, and list what was skipped.
  absl::StatusOr<radio::IpinFolder> folder = radio::ReadIpinFolder(o.data_dir);
  if (!folder.ok()) return folder.status();
  for (const std::string& f : folder->skipped) AppendString(&result, "skipped_files", f);
  for (const auto& [file, why] : folder->unreadable)
    SkipSequence(&result,
                 fs::path(file).lexically_relative(o.data_dir).replace_extension().string(), why);
  std::vector<fs::path> logs(folder->logs.begin(), folder->logs.end());
  const std::vector<std::vector<io::IpinLandmark>>& all_marks = folder->marks;
  // One local frame for the folder: east-north of the first landmark (no
  // landmarks anywhere: nothing is scored).
  const std::pair<double, double> origin = folder->origin_deg.value_or(std::make_pair(0.0, 0.0));
  const std::optional<map::LocalTangentPlane> frame(std::in_place, origin.first, origin.second);

  // Trials with landmarks to score; with --radio, each one's survey for
  // the others' radio maps.
  const bool radio = o.radio == "leave-one-out";
  // With the venue's beacon list, BLE beacons at those positions, each
  // transmitter paired with a site and calibrated on the other trials.
  const std::string sites_path = radio::FindIpinBeaconSites(o.data_dir);
  std::vector<size_t> scored;
  std::vector<radio::Survey> surveys(logs.size());
  std::vector<std::vector<radio::BeaconReading>> ble(logs.size());
  for (size_t i = 0; i < logs.size(); ++i) {
    if (all_marks[i].size() >= 2) scored.push_back(i);
    if ((!radio && sites_path.empty()) || all_marks[i].size() < 2) continue;
    absl::StatusOr<radio::IpinSurvey> survey =
        radio::ReadIpinSurvey(logs[i].string(), all_marks[i], *frame);
    if (!survey.ok()) continue;  // the trial itself is skipped below, with why
    surveys[i] = std::move(survey->wifi);
    ble[i] = std::move(survey->ble);
  }
  std::vector<radio::BeaconSite> sites;
  if (!sites_path.empty()) {
    absl::StatusOr<std::vector<radio::BeaconSite>> read =
        radio::ReadIpinBeaconSites(sites_path, *frame);
    if (!read.ok()) return read.status();
    sites = *std::move(read);
  }

  // No map: the competition's raster maps are not redistributable. The
  // local frame is east-north (true north), so only the declination turns
  // magnetic headings into it.
  map::FloorMap floor_map;
  floor_map.id = "ipin-no-map";
  floor_map.declination_deg = kIpinDeclinationDeg;
  const filter::MapContext map_context(floor_map);
  // The phones' calibrated magnetometer stream (Android's): a trusted
  // start for the online calibration.
  UserState phone_calibrated;
  phone_calibrated.mag_calibration = calib::MagCalibration{};

  FilterTable table;
  std::map<std::string, std::vector<double>> scores;  // per filter, pooled
  int64_t landmarks_total = 0, floor_checks = 0, floor_hits = 0, floor_hits_constant = 0;
  // Runs scored by their own floors (no barometer): landmarks and hits.
  std::map<std::string, int64_t> own_floor_checks, own_floor_hits;
  std::vector<double> radio_fix_err, android_leg_err, our_leg_err, ble_fix_err;
  int64_t radio_scans = 0, radio_fixes = 0, radio_floor_hits = 0, ble_scans = 0;
  double ble_beacons = 0;
  int64_t skipped_scored = 0;  // trials with landmarks that could not be read
  for (size_t i = 0; i < logs.size(); ++i) {
    const std::string name = logs[i].lexically_relative(o.data_dir).replace_extension().string();
    landmarks_total += static_cast<int64_t>(all_marks[i].size());
    Struct seq;
    Set(&seq, "name", name);
    Set(&seq, "landmarks", static_cast<double>(all_marks[i].size()));
    if (all_marks[i].size() < 2) {
      // A scoring trial, or a damaged one: nothing to judge a track against.
      Set(&seq, "scored", 0.0);
      Append(&result, "sequences", std::move(seq));
      continue;
    }
    absl::StatusOr<Trial> trial = ReadTrial(logs[i], name, all_marks[i], *frame);
    if (!trial.ok()) {
      SkipSequence(&result, name, trial.status());
      landmarks_total -= static_cast<int64_t>(all_marks[i].size());
      ++skipped_scored;
      continue;
    }
    const Trial& t = *trial;
    Set(&seq, "duration_s", NsToS(t.marks.back().t_ns - t.marks.front().t_ns));
    Set(&seq, "imu_samples", static_cast<double>(t.merger.imu_out));
    Set(&seq, "other_events", static_cast<double>(t.merger.other_out));
    // Scans timed (AppTimestamp) behind the sensor clock's lookahead.
    Set(&seq, "late_events_dropped", static_cast<double>(t.merger.late_events_dropped));
    Struct* types = Child(&seq, "lines_by_type");
    for (const auto& [type, n] : t.lines.lines_by_type) Set(types, type, static_cast<double>(n));

    const LegHeadings legs = HeadingsOnLegs(t, o, map_context);
    Set(&seq, "heading_legs", static_cast<double>(legs.ours.size()));
    Set(&seq, "android_walking_heading_rmse_deg", RmsDeg(legs.android));
    Set(&seq, "attitude_walking_heading_rmse_deg", RmsDeg(legs.ours));
    // Signed: legs that all lean one way say the north is off.
    Set(&seq, "android_walking_heading_mean_deg", MeanDeg(legs.android));
    Set(&seq, "attitude_walking_heading_mean_deg", MeanDeg(legs.ours));
    android_leg_err.insert(android_leg_err.end(), legs.android.begin(), legs.android.end());
    our_leg_err.insert(our_leg_err.end(), legs.ours.begin(), legs.ours.end());

    // Floors: the barometer from the first landmark's floor, and what a
    // tracker without it would say (that floor throughout).
    const std::vector<int> floors = BarometerFloors(t);
    int hits = 0, hits_constant = 0;
    for (size_t k = 1; k < t.marks.size(); ++k) {
      hits += floors[k - 1] == t.marks[k].floor;
      hits_constant += t.marks.front().floor == t.marks[k].floor;
    }
    floor_checks += static_cast<int64_t>(t.marks.size()) - 1;
    floor_hits += hits;
    floor_hits_constant += hits_constant;
    Set(&seq, "floor_hits", hits);
    Set(&seq, "floor_checks", static_cast<double>(t.marks.size() - 1));

    // Positioning from the first landmark (position only, 1 m spread; the
    // heading comes from the sensors), errors at every later one.
    PositioningInput in;
    in.events = &t.events;
    in.truth = &t.truth;
    in.truth_is_sparse = true;
    // The first landmark's floor: the barometer counts floors from there.
    in.start_pose =
        filter::PoseInput{Eigen::Vector2d(t.truth[0].x_m, t.truth[0].y_m), 1.0, t.marks[0].floor};
    in.start_t_ns = t.truth[0].t_ns;
    in.feed.use_scans = false;  // inertial only: no map beacons, no radio map here
    std::vector<std::pair<std::string, std::vector<PositionEstimate>>> plotted;
    auto run_one = [&](const FilterConfig& c, const PositioningInput& input,
                       const filter::MapContext& context,
                       const std::vector<int>* scored_floors) -> absl::Status {
      absl::StatusOr<std::vector<PositioningRun>> runs =
          RunSeeds(input, context, &*modes, c, phone_calibrated, o.filter_seeds);
      if (!runs.ok()) return runs.status();
      if (c.name == "mpf" || c.name == "pdr" || c.name == "mpf_radio" || c.name == "mpf_nobeacons")
        plotted.emplace_back(c.name, runs->front().track);
      table.AddRuns(c.name, *runs, &seq);
      std::vector<double> trial_scores;
      for (const PositioningRun& run : *runs) {
        const std::vector<int> own = scored_floors ? std::vector<int>() : OwnFloors(t, run.track);
        const Scored s = ScoreRun(t, run.track, scored_floors ? *scored_floors : own);
        if (!scored_floors) {
          own_floor_checks[c.name] += static_cast<int64_t>(own.size());
          for (size_t k = 0; k < own.size(); ++k)
            own_floor_hits[c.name] += own[k] == t.marks[k + 1].floor;
        }
        trial_scores.insert(trial_scores.end(), s.score_m.begin(), s.score_m.end());
      }
      Struct* f = Child(Child(&seq, "filters"), c.name);
      // No estimate at all scores nothing (not 0 m).
      if (!trial_scores.empty()) Set(f, "competition_score_m", ComputeErrorStats(trial_scores).p75);
      std::vector<double>& pooled = scores[c.name];
      pooled.insert(pooled.end(), trial_scores.begin(), trial_scores.end());
      return absl::OkStatus();
    };
    // With the venue's beacons: the MPF (mpf) takes fixes from raw BLE
    // scans (Wi-Fi scans left out), and mpf_nobeacons is the inertial one.
    std::optional<filter::MapContext> ble_context;
    std::vector<SensorEvent> ble_events;
    PositioningInput with_ble = in;
    if (!sites.empty()) {
      map::FloorMap with_beacons = floor_map;
      std::vector<radio::BeaconReading> others;
      for (size_t j : scored) {
        if (j != i) others.insert(others.end(), ble[j].begin(), ble[j].end());
      }
      for (const radio::FittedBeacon& b : radio::FitBeacons(others, sites))
        with_beacons.beacons.push_back(b.beacon);
      ble_beacons += static_cast<double>(with_beacons.beacons.size());
      Set(&seq, "ble_beacons", static_cast<double>(with_beacons.beacons.size()));
      ble_context.emplace(with_beacons);
      const radio::Survey& own = surveys[i];
      for (const SensorEvent& ev : t.events) {
        const auto* scan = std::get_if<BeaconScan>(&ev);
        if (scan == nullptr) {
          ble_events.push_back(ev);
          continue;
        }
        if (radio::IsWifiScan(*scan)) continue;
        BeaconScan calibrated = *scan;
        // The fitted model, not the advertised power, gives the range.
        for (BeaconObservation& ob : calibrated.observations) ob.tx_power_dbm = 0;
        ++ble_scans;
        // On the walker's true floor: the fixes' own error.
        if (std::optional<BeaconFix> fix = filter::FixFromScan(
                calibrated, ble_context->beacons, radio::FloorAt(own.walk, scan->t_ns)))
          if (std::optional<Eigen::Vector2d> at = radio::PlaceAt(own.walk, scan->t_ns))
            ble_fix_err.push_back((Eigen::Vector2d(fix->x_m, fix->y_m) - *at).norm());
        ble_events.push_back(std::move(calibrated));
      }
      with_ble.events = &ble_events;
      with_ble.feed.use_scans = true;
    }
    for (const FilterConfig& c : *filter_configs) {
      if (c.name == "mpf" && !sites.empty()) {
        const FilterConfig inertial{"mpf_nobeacons", c.options};
        if (absl::Status st = run_one(inertial, in, map_context, &floors); !st.ok()) return st;
        if (absl::Status st = run_one(c, with_ble, *ble_context, &floors); !st.ok()) return st;
        continue;
      }
      if (absl::Status st = run_one(c, in, map_context, &floors); !st.ok()) return st;
    }
    if (radio) {
      // The MPF with Wi-Fi fixes located against the other trials' survey.
      radio::RadioMap map(o.radio_settings);
      for (size_t j : scored) {
        if (j != i) radio::AddSurvey(surveys[j], static_cast<int>(j), &map);
      }
      map.Prepare();
      // The fixes' errors only: the run below locates the scans itself.
      const RadioFixes rf = WithRadioFixes(t.events, map, surveys[i].walk, /*with_events=*/false);
      radio_scans += rf.scans;
      radio_fixes += rf.fixes;
      for (const auto& [fix, at] : rf.placed) {
        radio_fix_err.push_back((Eigen::Vector2d(fix.x_m, fix.y_m) - at).norm());
        // The landmark nearer in time gives the floor the walker was on.
        radio_floor_hits += fix.floor == radio::FloorAt(surveys[i].walk, fix.t_ns);
      }
      // The product's path: raw Wi-Fi scans located by the pipeline against
      // the radio map in the map context (BLE scans left out).
      std::vector<SensorEvent> wifi_events;
      wifi_events.reserve(t.events.size());
      for (const SensorEvent& ev : t.events) {
        const auto* scan = std::get_if<BeaconScan>(&ev);
        if (scan == nullptr || radio::IsWifiScan(*scan)) wifi_events.push_back(ev);
      }
      filter::MapContext radio_context = map_context;
      radio_context.radio = std::make_shared<const radio::RadioMap>(std::move(map));
      PositioningInput with_radio = in;
      with_radio.events = &wifi_events;
      with_radio.feed.use_scans = true;
      Set(&seq, "radio_map_scans", static_cast<double>(radio_context.radio->size()));
      const FilterConfig mpf{"mpf_radio", SuitePipeline(o, FilterKind::kMpf)};
      if (absl::Status st = run_one(mpf, with_radio, radio_context, &floors); !st.ok()) return st;
      // Without the barometer: floors from the radio map alone, scored by
      // the run's own floors.
      PositioningInput no_baro = with_radio;
      no_baro.feed.use_pressure = false;
      FilterConfig mpf_nb{"mpf_radio_no_barometer", SuitePipeline(o, FilterKind::kMpf)};
      mpf_nb.options.radio_floor_votes = 3;
      if (absl::Status st = run_one(mpf_nb, no_baro, radio_context, nullptr); !st.ok()) return st;
      const FilterConfig mpf_none{"mpf_no_barometer", SuitePipeline(o, FilterKind::kMpf)};
      PositioningInput inertial_no_baro = in;
      inertial_no_baro.feed.use_pressure = false;
      if (absl::Status st = run_one(mpf_none, inertial_no_baro, map_context, nullptr); !st.ok())
        return st;
    }
    if (!o.plots_dir.empty()) {
      std::string file = name;
      std::replace(file.begin(), file.end(), '/', '_');
      absl::Status st =
          PlotTrial((fs::path(o.plots_dir) / absl::StrCat("ipin_", file, "_tracks.png")).string(),
                    t, plotted);
      if (!st.ok()) return st;
    }
    Append(&result, "sequences", std::move(seq));
  }
  Struct* summary = Child(&result, "summary");
  Set(summary, "sequences", static_cast<double>(logs.size() - skipped_scored));
  if (static_cast<int64_t>(logs.size()) == skipped_scored) {
    return absl::NotFoundError(absl::StrCat(o.data_dir, ": no readable IPIN logfile (",
                                            SkippedCount(result), " skipped)"));
  }
  Set(summary, "sequences_scored", static_cast<double>(scored.size() - skipped_scored));
  Set(summary, "skipped_sequences", static_cast<double>(SkippedCount(result)));
  Set(summary, "landmarks", static_cast<double>(landmarks_total));
  Set(summary, "frame_origin_lat_deg", frame->lat0_deg());
  Set(summary, "frame_origin_lon_deg", frame->lon0_deg());
  Struct* android = Child(Child(summary, "peers"), "android_rotation_vector");
  Set(android, "heading_legs", static_cast<double>(android_leg_err.size()));
  Set(android, "walking_heading_rmse_deg", RmsDeg(android_leg_err));
  Set(summary, "heading_legs", static_cast<double>(our_leg_err.size()));
  Set(summary, "attitude_walking_heading_rmse_deg", RmsDeg(our_leg_err));
  Struct* fl = Child(summary, "floors");
  Set(fl, "checks", static_cast<double>(floor_checks));
  Set(fl, "barometer_hit_fraction",
      floor_checks ? static_cast<double>(floor_hits) / floor_checks : 0.0);
  Set(fl, "start_floor_hit_fraction",
      floor_checks ? static_cast<double>(floor_hits_constant) / floor_checks : 0.0);
  for (const auto& [name, checks] : own_floor_checks) {
    Set(fl, absl::StrCat(name, "_hit_fraction"),
        checks ? static_cast<double>(own_floor_hits[name]) / checks : 0.0);
  }
  if (static_cast<int64_t>(scored.size()) > skipped_scored) {
    table.Write(summary);
    for (const auto& [name, v] : scores) {
      if (!v.empty())
        Set(Child(Child(summary, "filters"), name), "competition_score_m",
            ComputeErrorStats(v).p75);
    }
    // The headline figures under the names issue 14 asks for: the MPF with
    // the venue's beacons where it lists them (mpf) and without
    // (mpf_nobeacons: the same run when there are none), its competition
    // score and the floor accuracy (the barometer's, which every barometer
    // run uses).
    Struct* filters = Child(summary, "filters");
    const auto mpf = filters->fields().find("mpf");
    if (mpf != filters->fields().end()) {
      const google::protobuf::Value copy = mpf->second;
      if (!filters->fields().contains("mpf_nobeacons"))
        (*filters->mutable_fields())["mpf_nobeacons"] = copy;
      const auto& f = copy.struct_value().fields();
      if (const auto score = f.find("competition_score_m"); score != f.end())
        Set(summary, "score_m", score->second.number_value());
    }
    Set(summary, "floor_accuracy",
        floor_checks ? static_cast<double>(floor_hits) / floor_checks : 0.0);
  }
  if (!sites.empty()) {
    // The pairing on all scored trials, for people to check.
    std::vector<radio::BeaconReading> all;
    for (size_t j : scored) all.insert(all.end(), ble[j].begin(), ble[j].end());
    Struct* b = Child(summary, "ble");
    Set(b, "sites", static_cast<double>(sites.size()));
    const double read_trials = static_cast<double>(scored.size()) - skipped_scored;
    Set(b, "beacons_per_trial_mean", read_trials > 0 ? ble_beacons / read_trials : 0.0);
    Set(b, "scans", static_cast<double>(ble_scans));
    SetStats(b, "fix_error_", ComputeErrorStats(ble_fix_err), "m");
    for (const radio::FittedBeacon& f : radio::FitBeacons(all, sites)) {
      Struct item;
      Set(&item, "site", f.site);
      Set(&item, "id", f.beacon.id);
      Set(&item, "readings", f.readings);
      Set(&item, "tx_power_dbm", f.beacon.tx_power_dbm);
      Set(&item, "path_loss_exponent", f.beacon.path_loss_exponent);
      Set(&item, "rms_db", f.rms_db);
      Append(b, "pairing", std::move(item));
    }
  }
  if (radio) {
    Struct* r = Child(summary, "radio");
    Set(r, "scans", static_cast<double>(radio_scans));
    Set(r, "fixes", static_cast<double>(radio_fixes));
    SetStats(r, "fix_error_", ComputeErrorStats(radio_fix_err), "m");
    Set(r, "fix_floor_hit_fraction",
        radio_fix_err.empty() ? 0.0 : static_cast<double>(radio_floor_hits) / radio_fix_err.size());
  }
  return result;
}

}  // namespace headway::eval::suite
