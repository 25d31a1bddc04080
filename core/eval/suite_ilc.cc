#include <optional>

#include "absl/strings/str_format.h"
#include "core/eval/suite_util.h"
#include "core/io/files.h"

namespace headway::eval::suite {
namespace {

// Two surveys walked at once (another phone on the same walk, or a copy of
// the file) hear the same scans at the same places: one would give the
// other its own truth. ILC's times are Unix time, so spans compare. Any
// overlap excludes, a second surveyor elsewhere on the floor too: a survey
// lost is a smaller map, a survey kept could be the answer.
template <typename Walk>
bool WalksOverlap(const Walk& a, const Walk& b) {
  if (a.empty() || b.empty()) return false;
  return a.front().t_ns <= b.back().t_ns && b.front().t_ns <= a.back().t_ns;
}
bool Overlap(const radio::Survey& a, const radio::Survey& b) {
  return WalksOverlap(a.walk, b.walk);
}

// The radio map of a floor from every survey but the trace under test and
// those recorded while it was (`*excluded` counts the latter).
radio::RadioMap MapWithout(const std::vector<radio::Survey>& surveys, size_t left_out,
                           const radio::RadioMapSettings& settings, int64_t* excluded) {
  radio::RadioMap map(settings);
  for (size_t i = 0; i < surveys.size(); ++i) {
    if (i == left_out) continue;
    if (Overlap(surveys[i], surveys[left_out])) {
      ++*excluded;
      continue;
    }
    radio::AddSurvey(surveys[i], static_cast<int>(i), &map);
  }
  map.Prepare();
  return map;
}

// The field a floor's phones measure: the median magnitude and dip of
// Android's calibrated magnetometer over every sample of the floor's traces,
// the trace under test among them (gravity from the accelerometer averaged
// over ~1 s). The site's field for the calibration's checks, from the
// floor's own walks, not a constant of one city: WMM gives site1 49.4 uT and
// 46.4 deg, its F1 traces measure 49.3 and 46.3. Sensor data only, no truth.
// `readings` < 1,000: not measured (the caller falls back).
struct SiteField {
  double field_ut = 0, dip_deg = 0;
  int64_t readings = 0;
};

// One trace's merged events, read once for the field, the headings and the
// positioning runs.
struct TraceEvents {
  absl::Status read;  // why the events stop short, if they do
  std::vector<SensorEvent> events;
  MergerStats stats;
  // The trace logs only the raw magnetometer (IlcReader's fallback): no
  // phone calibration to start from, and no field to measure the site by.
  bool raw_magnetometer = false;
};
TraceEvents ReadTraceEvents(const fs::path& trace) {
  TraceEvents t;
  absl::StatusOr<std::unique_ptr<io::IlcReader>> reader = io::IlcReader::Open(trace.string());
  if (!reader.ok()) {
    t.read = reader.status();
    return t;
  }
  t.raw_magnetometer = (*reader)->options().uncalibrated_mag;
  ImuMerger merger(*std::move(reader));
  SensorEvent e;
  while (true) {
    absl::StatusOr<bool> got = merger.Next(&e);
    if (!got.ok()) t.read = got.status();
    if (!got.ok() || !*got) break;
    t.events.push_back(e);
  }
  t.stats = merger.stats();
  return t;
}

SiteField MeasuredField(const std::vector<TraceEvents>& traces) {
  std::vector<double> field, dip;
  for (const TraceEvents& trace : traces) {
    if (!trace.read.ok() || trace.raw_magnetometer) continue;  // reported by the main pass
    std::optional<Eigen::Vector3d> up;
    int64_t last_ns = 0;
    for (const SensorEvent& e : trace.events) {
      const auto* s = std::get_if<ImuSample>(&e);
      if (s == nullptr || !s->has_accel) continue;
      // A 1 s time constant whatever the rate.
      const double k = up ? 1 - std::exp(-std::clamp(NsToS(s->t_ns - last_ns), 0.0, 1.0)) : 1.0;
      up = up ? *up + k * (s->accel_mps2 - *up) : s->accel_mps2;
      last_ns = s->t_ns;
      const double b = s->mag_ut.norm(), g = up->norm();
      if (!s->has_mag || !(b > 1 && g > 1)) continue;
      field.push_back(b);
      dip.push_back(std::asin(std::clamp(-s->mag_ut.dot(*up) / (b * g), -1.0, 1.0)) * kDegPerRad);
    }
  }
  SiteField out;
  out.readings = static_cast<int64_t>(field.size());
  if (out.readings < 1000) return out;
  out.field_ut = ComputeErrorStats(field).p50;
  out.dip_deg = ComputeErrorStats(dip).p50;
  return out;
}

// One trace through the heading pipeline: our AHRS's device +y azimuth and
// Android's rotation vector (rad, magnetic) sample by sample, and the steps.
struct TraceHeadings {
  std::unique_ptr<HeadingRun> run;
  std::vector<int64_t> rv_t, our_t;
  std::vector<double> rv_az, our_az;
  int64_t scans = 0;
};
// Android's calibrated magnetometer stream is a trusted start (identity);
// a trace with only the raw one starts from nothing.
std::optional<calib::MagCalibration> PhoneCalibration(const TraceEvents& t) {
  if (t.raw_magnetometer) return std::nullopt;
  return calib::MagCalibration{};
}
TraceHeadings HeadingsOf(const TraceEvents& trace, const calib::OnlineMagSettings& online,
                         const AccuracyOptions& o) {
  TraceHeadings h;
  h.run =
      std::make_unique<HeadingRun>(calib::MagCalibrationChain(PhoneCalibration(trace), online), o);
  for (const SensorEvent& e : trace.events) {
    if (const auto* rv = std::get_if<RotationVectorSample>(&e)) {
      h.rv_t.push_back(rv->t_ns);
      h.rv_az.push_back(DeviceYAzimuth(rv->device_to_enu));
    } else if (std::holds_alternative<BeaconScan>(e)) {
      ++h.scans;
    } else if (const auto* s = std::get_if<ImuSample>(&e)) {
      h.run->Update(*s);
      if (!h.run->diagnostics().initialised) continue;
      h.our_t.push_back(s->t_ns);
      h.our_az.push_back(DeviceYAzimuth(h.run->attitude()));
    }
  }
  return h;
}

// The legs headings are judged on: consecutive waypoints at least 2 m and
// 1 s apart (straight enough to have one direction).
bool HeadingLeg(const io::IlcWaypoint& a, const io::IlcWaypoint& b) {
  return std::hypot(b.x_m - a.x_m, b.y_m - a.y_m) >= 2.0 && b.t_ns - a.t_ns >= 1'000'000'000;
}

// Each leg's direction (map frame) less our azimuth over it (magnetic):
// where the map puts magnetic north, as one survey leg sees it, rad.
std::vector<double> NorthOffsets(const std::vector<io::IlcWaypoint>& wps, const TraceHeadings& h) {
  std::vector<double> out;
  for (size_t i = 0; i + 1 < wps.size(); ++i) {
    const io::IlcWaypoint &a = wps[i], &b = wps[i + 1];
    double m;
    if (!HeadingLeg(a, b) || !CircularMeanOver(h.our_t, h.our_az, a.t_ns, b.t_ns, &m)) continue;
    out.push_back(WrapPi(HeadingOf(b.x_m - a.x_m, b.y_m - a.y_m) - m));
  }
  return out;
}

// Fewer survey legs than this leave the site's declination in charge.
constexpr size_t kMinNorthLegs = 10;

// The site field the calibration's checks use: the floor's, measured, or
// (too few readings) Hangzhou's.
SiteField FieldFor(const std::vector<TraceEvents>& traces) {
  SiteField site = MeasuredField(traces);
  if (site.readings < 1000) site.field_ut = kIlcFieldUt, site.dip_deg = kIlcDipDeg;
  return site;
}

// Each trace's legs' north offsets (empty for a trace that cannot be read or
// logs only the raw magnetometer), with the suites' default AHRS and
// calibration: the options of the heading figures do not move positioning.
// With `headings`, each readable trace's run with `o` (the figures') is kept
// there, and serves the offsets too when its AHRS is the default one.
std::vector<std::vector<double>> NorthOffsetsOf(
    const std::vector<TraceEvents>& traces,
    const std::vector<absl::StatusOr<std::vector<io::IlcWaypoint>>>& waypoints,
    const SiteField& site, const AccuracyOptions& o = {},
    std::vector<TraceHeadings>* headings = nullptr) {
  const AccuracyOptions defaults;
  // The azimuth depends on these alone (not on the walking-direction settings).
  const bool default_ahrs = o.ahrs == defaults.ahrs &&
                            o.mag_gyro_pairs == defaults.mag_gyro_pairs &&
                            o.mag_soft_iron == defaults.mag_soft_iron;
  const calib::OnlineMagSettings online = SuiteOnlineMag(o, site.field_ut, site.dip_deg);
  const calib::OnlineMagSettings online_defaults =
      SuiteOnlineMag(defaults, site.field_ut, site.dip_deg);
  std::vector<std::vector<double>> out(traces.size());
  if (headings != nullptr) headings->resize(traces.size());
  for (size_t i = 0; i < traces.size(); ++i) {
    if (!traces[i].read.ok()) continue;
    TraceHeadings* kept = headings != nullptr ? &(*headings)[i] : nullptr;
    if (kept != nullptr) *kept = HeadingsOf(traces[i], online, o);
    if (!waypoints[i].ok() || traces[i].raw_magnetometer) continue;
    out[i] = kept != nullptr && default_ahrs
                 ? NorthOffsets(*waypoints[i], *kept)
                 : NorthOffsets(*waypoints[i], HeadingsOf(traces[i], online_defaults, defaults));
  }
  return out;
}

// Waypoint spans that overlap in (Unix) time: a copy of a walk, or another
// phone on it, would lend a trace its own legs.
bool WalksOverlap(const absl::StatusOr<std::vector<io::IlcWaypoint>>& a,
                  const absl::StatusOr<std::vector<io::IlcWaypoint>>& b) {
  return a.ok() && b.ok() && WalksOverlap(*a, *b);
}

// The median of the legs' north offsets (rad), taken about their circular
// mean so that a map turned by ~180 deg does not split them at the wrap.
double MedianOffset(std::vector<double> offsets) {
  double sx = 0, sy = 0;
  for (double x : offsets) sx += std::sin(x), sy += std::cos(x);
  const double about = std::atan2(sx, sy);
  for (double& x : offsets) x = WrapPi(x - about);
  return WrapPi(about + ComputeErrorStats(offsets).p50);
}

// The survey north over the walks' legs: the median (MedianOffset) of every
// walk's but `left_out`'s (npos: none) and those recorded with it, a walk
// recorded with one already pooled (a copy, a second phone) counted once.
struct PooledNorth {
  double rad = std::nan("");  // NaN under kMinNorthLegs legs
  size_t legs = 0, walks = 0;
  size_t overlapping = 0;  // left out for overlapping `left_out`
};
PooledNorth PoolNorth(const std::vector<std::vector<double>>& offsets,
                      const std::vector<absl::StatusOr<std::vector<io::IlcWaypoint>>>& waypoints,
                      size_t left_out) {
  PooledNorth out;
  std::vector<double> pooled;
  std::vector<size_t> used;
  for (size_t j = 0; j < offsets.size(); ++j) {
    if (j == left_out || offsets[j].empty()) continue;
    if (left_out < waypoints.size() && WalksOverlap(waypoints[j], waypoints[left_out])) {
      ++out.overlapping;
      continue;
    }
    if (std::any_of(used.begin(), used.end(),
                    [&](size_t k) { return WalksOverlap(waypoints[j], waypoints[k]); }))
      continue;
    used.push_back(j);
    pooled.insert(pooled.end(), offsets[j].begin(), offsets[j].end());
  }
  out.walks = used.size();
  out.legs = pooled.size();
  if (out.legs >= kMinNorthLegs) out.rad = MedianOffset(std::move(pooled));
  return out;
}

}  // namespace

absl::StatusOr<Struct> RunIlc(const AccuracyOptions& o) {
  Struct result;
  absl::StatusOr<std::vector<FilterConfig>> filter_configs = SuiteFilters(o);
  if (!filter_configs.ok()) return filter_configs.status();
  const std::vector<FilterConfig>& configs = *filter_configs;
  absl::StatusOr<CarryingModeClassifier> modes = LoadModes(o);
  if (!modes.ok()) return modes.status();
  FilterTable table;
  absl::StatusOr<std::vector<fs::path>> floor_files = io::FilesBelow(
      o.data_dir, [](const fs::path& p) { return p.filename() == "floor_info.json"; });
  if (!floor_files.ok()) return floor_files.status();
  std::vector<fs::path> floors;
  for (const fs::path& f : *floor_files) floors.push_back(f.parent_path());
  Struct floor_fields;                  // the field each floor's traces measured
  Struct floor_norths;                  // where each floor's survey puts magnetic north
  int64_t north_overlaps_excluded = 0;  // survey walks recorded with the trace
  if (floors.empty())
    return absl::NotFoundError(
        absl::StrCat(o.data_dir, ": no ILC floor folders (floor_info.json)"));
  const bool radio = o.radio == "leave-one-out";
  const bool use_wifi = absl::StrContains(o.radio_kinds, "wifi");
  const bool use_ble = absl::StrContains(o.radio_kinds, "ble");
  std::vector<double> radio_fix_err, radio_err_over_accuracy;
  int64_t radio_scans = 0, radio_fixes = 0, radio_map_prints = 0, radio_maps = 0;
  int64_t radio_overlaps_excluded = 0;  // surveys recorded during the trace under test
  std::vector<double> radio_accuracy_scales;
  std::vector<double> all_heading_err, all_our_err, all_paper_err, all_principal_err,
      all_direction_err;
  std::vector<double> length_ratio_eq10, length_ratio_weinberg;
  int64_t all_steps = 0;
  int64_t traces = 0, waypoints_total = 0, waypoints_inside = 0;
  int64_t waypoints_checked = 0, waypoints_free = 0, map_paths = 0;
  for (const fs::path& floor_dir : floors) {
    absl::StatusOr<io::IlcFloor> floor = io::ReadIlcFloor(floor_dir.string());
    if (!floor.ok()) {  // no extent or image: none of its traces can be placed
      SkipItem(&result, "skipped_floors", floor_dir.lexically_relative(o.data_dir).string(),
               floor.status());
      continue;
    }
    const std::vector<fs::path> trace_files =
        SortedEntries(floor_dir / "path_data_files", false, ".txt");
    std::vector<TraceEvents> read_traces;
    for (const fs::path& trace : trace_files) read_traces.push_back(ReadTraceEvents(trace));
    const SiteField site = FieldFor(read_traces);
    const bool measured_field = site.readings >= 1000;
    std::printf("ilc: %s: field %.1f uT, dip %.1f deg (%s)\n", floor->name.c_str(), site.field_ut,
                site.dip_deg,
                measured_field ? absl::StrCat("measured on ", site.readings, " readings").c_str()
                               : "too few readings: Hangzhou's WMM field");
    Struct* measured = Child(&floor_fields, floor->name);
    Set(measured, "field_ut", site.field_ut);
    Set(measured, "dip_deg", site.dip_deg);
    Set(measured, "readings", static_cast<double>(site.readings));
    SetBool(measured, "measured", measured_field);
    FloorCanvas canvas(floor->image, floor->width_m, floor->height_m, 4.0);
    // The accessible area from the GeoJSON (outline minus shops).
    absl::StatusOr<map::FloorMap> floor_map = io::FloorMapFromIlc(*floor);
    std::optional<filter::MapContext> map_context;
    if (floor_map.ok()) {
      map_paths += static_cast<int64_t>(floor_map->paths.size());
      floor_map->declination_deg = o.ilc_declination_deg;
      floor_map->field_ut = site.field_ut;
      floor_map->dip_deg = site.dip_deg;
      map_context.emplace(*floor_map);
      if (floor->georef != "georef.json") {
        std::printf("ilc: %s: no georef.json, polygons placed by the Web Mercator extent\n",
                    floor->name.c_str());
      }
    } else {
      // Said, not silent: this floor's traces get heading and step figures only.
      std::printf("ilc: %s: no map (%s); its traces are not positioned\n", floor->name.c_str(),
                  std::string(floor_map.status().message()).c_str());
      AppendString(&result, "floors_not_positioned", floor->name);
    }
    int color = 0;
    std::vector<radio::Survey> surveys;
    if (radio) {
      for (const fs::path& trace : trace_files) {
        absl::StatusOr<radio::Survey> survey =
            radio::ReadIlcSurvey(trace.string(), use_ble ? o.ble_window_s : 0, use_wifi);
        // An unreadable trace adds nothing to the others' radio maps (it is
        // skipped below as well).
        surveys.push_back(survey.ok() ? *std::move(survey) : radio::Survey{});
      }
    }
    // Each trace's survey north comes from the floor's other traces (those
    // recorded at the same time left out too), so their legs come first.
    std::vector<absl::StatusOr<std::vector<io::IlcWaypoint>>> waypoints;
    for (const fs::path& trace : trace_files)
      waypoints.push_back(io::ReadIlcWaypoints(trace.string()));
    std::vector<TraceHeadings> headings;  // each trace's, for its figures
    const std::vector<std::vector<double>> north_offsets =
        NorthOffsetsOf(read_traces, waypoints, site, o, &headings);
    // The map's rotation from magnetic north for trace i: the site's
    // declination, or (--north survey) the median over the other traces'
    // legs, as a venue's survey walks would give it.
    const double site_north = (o.ilc_declination_deg + floor->rotation_deg) * kPi / 180;
    auto north_for = [&](size_t left_out, size_t* legs) {
      const PooledNorth n = PoolNorth(north_offsets, waypoints, left_out);
      north_overlaps_excluded += static_cast<int64_t>(n.overlapping);
      *legs = n.legs;
      return std::isnan(n.rad) ? site_north : n.rad;
    };
    {
      size_t legs = 0;
      const double all = north_for(std::string::npos, &legs);
      const bool enough = legs >= kMinNorthLegs;
      Struct* north = Child(&floor_norths, floor->name);
      Set(north, "survey_legs", static_cast<double>(legs));
      Set(north, "site_deg", site_north * kDegPerRad);
      Set(north, "survey_deg", enough ? all * kDegPerRad : std::nan(""));
      std::printf(
          "ilc: %s: magnetic north at %.1f deg in the map by the site's declination, "
          "%s by %zu survey legs\n",
          floor->name.c_str(), site_north * kDegPerRad,
          enough ? absl::StrFormat("%.1f deg", all * kDegPerRad).c_str()
                 : "unknown (too few: the declination stays)",
          legs);
    }
    for (size_t trace_index = 0; trace_index < trace_files.size(); ++trace_index) {
      const fs::path& trace = trace_files[trace_index];
      absl::StatusOr<std::vector<io::IlcWaypoint>>& wps = waypoints[trace_index];
      if (!wps.ok()) {
        SkipSequence(&result, trace.stem().string(), wps.status());
        continue;
      }
      TraceEvents& read = read_traces[trace_index];
      if (!read.read.ok()) {
        SkipSequence(&result, trace.stem().string(), read.read);
        continue;
      }
      // No calibration capture exists for these phones: Android's calibrated
      // magnetometer stream and the raw gyroscope (our AHRS learns the bias).
      const TraceHeadings h = std::move(headings[trace_index]);  // freed with the trace
      const HeadingRun& run = *h.run;
      const std::vector<int64_t>&rv_t = h.rv_t, &our_t = h.our_t;
      const std::vector<double>&rv_az = h.rv_az, &our_az = h.our_az;
      const int64_t scans = h.scans;
      // Kept for the positioning runs; freed with the trace.
      const std::vector<SensorEvent> events = std::move(read.events);
      // Headings vs walking direction on straight waypoint legs: circular
      // mean of each estimate over the leg against the leg's direction.
      std::vector<double> err, our_err, paper_err, principal_err, direction_err;
      // Step length on waypoint legs: estimated / surveyed distance.
      for (size_t i = 0; i + 1 < wps->size(); ++i) {
        const auto& a = (*wps)[i];
        const auto& b = (*wps)[i + 1];
        const double d = std::hypot(b.x_m - a.x_m, b.y_m - a.y_m);
        if (d < 3.0) continue;
        double eq10 = 0, weinberg = 0;
        int n = 0;
        for (const DetectedStep& st : run.steps) {
          if (st.t_ns <= a.t_ns || st.t_ns > b.t_ns) continue;
          eq10 += StepLengthModel().Length(st);
          weinberg += WeinbergModel().Length(st);
          ++n;
        }
        if (n < 3) continue;
        length_ratio_eq10.push_back(eq10 / d);
        length_ratio_weinberg.push_back(weinberg / d);
      }
      for (size_t i = 0; i + 1 < wps->size(); ++i) {
        const auto& a = (*wps)[i];
        const auto& b = (*wps)[i + 1];
        if (!HeadingLeg(a, b)) continue;
        const double leg = HeadingOf(b.x_m - a.x_m, b.y_m - a.y_m);
        double m;
        // Ours on Android's legs, so the two compare; a phone that logs no
        // rotation vector is judged on every leg.
        if (!rv_t.empty()) {
          if (!CircularMeanOver(rv_t, rv_az, a.t_ns, b.t_ns, &m)) continue;
          err.push_back(WrapPi(m + site_north - leg));
        }
        if (CircularMeanOver(our_t, our_az, a.t_ns, b.t_ns, &m))
          our_err.push_back(WrapPi(m + site_north - leg));
        if (CircularMeanOver(run.headings.t, run.headings.paper, a.t_ns, b.t_ns, &m))
          paper_err.push_back(WrapPi(m + site_north - leg));
        if (CircularMeanOver(run.headings.t, run.headings.principal, a.t_ns, b.t_ns, &m)) {
          principal_err.push_back(WrapPi(m + site_north - leg));
        }
        if (CircularMeanOver(run.headings.direction_t, run.headings.direction, a.t_ns, b.t_ns, &m))
          direction_err.push_back(WrapPi(m + site_north - leg));
      }
      all_our_err.insert(all_our_err.end(), our_err.begin(), our_err.end());
      all_paper_err.insert(all_paper_err.end(), paper_err.begin(), paper_err.end());
      all_principal_err.insert(all_principal_err.end(), principal_err.begin(), principal_err.end());
      all_direction_err.insert(all_direction_err.end(), direction_err.begin(), direction_err.end());
      all_steps += run.detector.steps();
      all_heading_err.insert(all_heading_err.end(), err.begin(), err.end());
      PlotSeries truth{absl::StrCat(trace.stem().string().substr(0, 10), " waypoints"),
                       PlotColor(color++),
                       {},
                       false};
      for (const auto& w : *wps) {
        truth.points.emplace_back(w.x_m, w.y_m);
        ++waypoints_total;
        waypoints_inside +=
            (w.x_m >= 0 && w.x_m <= floor->width_m && w.y_m >= 0 && w.y_m <= floor->height_m);
        if (floor_map.ok()) {
          ++waypoints_checked;
          waypoints_free += floor_map->IsFree(Eigen::Vector2d(w.x_m, w.y_m));
        }
      }
      canvas.DrawSeries(truth);
      const MergerStats& ms = read.stats;
      Struct seq;
      // Positioning from the first waypoint (position only: the heading
      // comes from the sensors and the map's north), errors at every later
      // waypoint.
      if (map_context && wps->size() >= 2) {
        std::vector<TrackPoint> truth_points;
        for (const auto& w : *wps) truth_points.push_back({w.t_ns, w.x_m, w.y_m, 0});
        PositioningInput in;
        in.events = &events;
        in.truth = &truth_points;
        in.truth_is_sparse = true;
        in.start_pose = filter::PoseInput{Eigen::Vector2d(wps->front().x_m, wps->front().y_m), 1.0};
        in.start_t_ns = wps->front().t_ns;
        // Android's calibrated magnetometer stream: a trusted (identity)
        // start for the online calibration, as a client that says so gets.
        UserState phone_calibrated;
        phone_calibrated.mag_calibration = PhoneCalibration(read);
        filter::MapContext trace_map = *map_context;
        size_t north_legs = 0;
        if (o.ilc_north == "survey") {
          trace_map.map_from_magnetic_rad = north_for(trace_index, &north_legs);
          Set(&seq, "north_legs", static_cast<double>(north_legs));
        }
        Set(&seq, "north_deg", trace_map.map_from_magnetic_rad * kDegPerRad);
        // --plots: this trace's waypoints and each filter's first run, the
        // floor cropped around them.
        std::optional<FloorCanvas> trace_canvas;
        Eigen::AlignedBox2d trace_box;
        int trace_color = 1;
        if (!o.plots_dir.empty()) {
          trace_canvas.emplace(floor->image, floor->width_m, floor->height_m, 8.0);
          PlotSeries marked{"waypoints", PlotColor(0), truth.points, true};
          for (const Eigen::Vector2d& p : marked.points) trace_box.extend(p);
          trace_canvas->DrawSeries(marked);
        }
        // The track as a plot series (also for the floor's plot).
        auto series_of = [](std::string label, cv::Scalar line_color,
                            const std::vector<PositionEstimate>& track) {
          PlotSeries est{std::move(label), line_color, {}, false};
          for (const PositionEstimate& p : track) est.points.emplace_back(p.x_m, p.y_m);
          return est;
        };
        auto plot_track = [&](const std::string& label,
                              const std::vector<PositionEstimate>& track) {
          if (!trace_canvas) return;
          const PlotSeries est = series_of(label, PlotColor(trace_color++), track);
          for (const Eigen::Vector2d& p : est.points) trace_box.extend(p);
          trace_canvas->DrawSeries(est);
        };
        for (const FilterConfig& c : configs) {
          absl::StatusOr<std::vector<PositioningRun>> runs =
              RunSeeds(in, trace_map, &*modes, c, phone_calibrated, o.filter_seeds);
          if (!runs.ok()) return runs.status();
          table.AddRuns(c.name, *runs, &seq);
          const PositioningRun* prun = &runs->front();
          if (c.name.find('-') == std::string::npos) plot_track(c.name, prun->track);
          if (c.name == "mpf") {
            canvas.DrawSeries(series_of(absl::StrCat(trace.stem().string().substr(0, 10), " mpf"),
                                        PlotColor(color++), prun->track));
          }
        }
        if (radio) {
          // The MPF with fixes from the floor's other traces' radio map in
          // place of this trace's Wi-Fi scans.
          const radio::RadioMap map =
              MapWithout(surveys, trace_index, o.radio_settings, &radio_overlaps_excluded);
          radio_map_prints += static_cast<int64_t>(map.size());
          ++radio_maps;
          radio_accuracy_scales.push_back(map.accuracy_scale());
          const RadioFixes rf = WithRadioFixes(events, map, surveys[trace_index].walk, true,
                                               use_wifi, use_ble ? o.ble_window_s : 0);
          radio_scans += rf.scans;
          radio_fixes += rf.fixes;
          for (const auto& [fix, at] : rf.placed) {
            radio_fix_err.push_back((Eigen::Vector2d(fix.x_m, fix.y_m) - at).norm());
            radio_err_over_accuracy.push_back(radio_fix_err.back() / fix.accuracy_m);
          }
          PositioningInput with_radio = in;
          with_radio.events = &rf.events;
          const FilterConfig mpf{"mpf_radio", SuitePipeline(o, FilterKind::kMpf)};
          absl::StatusOr<std::vector<PositioningRun>> runs =
              RunSeeds(with_radio, trace_map, &*modes, mpf, phone_calibrated, o.filter_seeds);
          if (!runs.ok()) return runs.status();
          table.AddRuns(mpf.name, *runs, &seq);
          plot_track(mpf.name, runs->front().track);
        }
        if (trace_canvas) {
          const Eigen::Vector2d margin(10, 10);  // m
          const Eigen::AlignedBox2d crop(trace_box.min() - margin, trace_box.max() + margin);
          std::string name = absl::StrCat(floor->name, "_", trace.stem().string());
          std::replace(name.begin(), name.end(), '/', '_');
          absl::Status st = trace_canvas->Write(
              (fs::path(o.plots_dir) / absl::StrCat("ilc_", name, "_tracks.png")).string(),
              absl::StrCat("ILC ", floor->name, " ", trace.stem().string(),
                           ": waypoints and tracks (first filter seed)"),
              &crop);
          if (!st.ok()) return st;
        }
      }
      Set(&seq, "name", trace.stem().string());
      Set(&seq, "floor", floor->name);
      SetBool(&seq, "raw_magnetometer", read.raw_magnetometer);
      Set(&seq, "waypoints", static_cast<double>(wps->size()));
      Set(&seq, "duration_s", wps->empty() ? 0.0 : NsToS(wps->back().t_ns - wps->front().t_ns));
      Set(&seq, "imu_samples", static_cast<double>(ms.imu_out));
      Set(&seq, "gyro_missing", static_cast<double>(ms.gyro_missing));
      Set(&seq, "mag_missing", static_cast<double>(ms.mag_missing));
      Set(&seq, "out_of_order_dropped", static_cast<double>(ms.out_of_order_dropped));
      Set(&seq, "beacon_scans", static_cast<double>(scans));
      // Android's legs; ours when the phone logs no rotation vector.
      Set(&seq, "heading_legs", static_cast<double>(rv_t.empty() ? our_err.size() : err.size()));
      Set(&seq, "android_walking_heading_rmse_deg", RmsDeg(err));
      Set(&seq, "attitude_walking_heading_rmse_deg", RmsDeg(our_err));
      // Signed: a floor whose legs all lean one way has its north off.
      Set(&seq, "android_walking_heading_mean_deg", MeanDeg(err));
      Set(&seq, "attitude_walking_heading_mean_deg", MeanDeg(our_err));
      Set(&seq, "walking_heading_rmse_deg", RmsDeg(principal_err));
      Set(&seq, "walking_heading_paper_rmse_deg", RmsDeg(paper_err));
      Set(&seq, "walking_direction_rmse_deg", RmsDeg(direction_err));
      Set(&seq, "detected_steps", static_cast<double>(run.detector.steps()));
      Append(&result, "sequences", std::move(seq));
      ++traces;
    }
    if (!o.plots_dir.empty()) {
      std::string name = floor->name;
      std::replace(name.begin(), name.end(), '/', '_');
      absl::Status st =
          canvas.Write((fs::path(o.plots_dir) / absl::StrCat("ilc_", name, "_truth.png")).string(),
                       absl::StrCat("ILC ", floor->name, ": surveyed waypoint tracks"));
      if (!st.ok()) return st;
    }
  }
  if (traces == 0) {
    return absl::NotFoundError(
        absl::StrCat(o.data_dir, ": no readable ILC trace (", SkippedCount(result), " skipped)"));
  }
  Struct* summary = Child(&result, "summary");
  Set(summary, "sequences", static_cast<double>(traces));
  Set(summary, "skipped_sequences", static_cast<double>(SkippedCount(result)));
  Set(summary, "floors", static_cast<double>(floors.size()));
  *Child(summary, "site_field") = floor_fields;
  *Child(summary, "north") = floor_norths;
  Set(summary, "north_from", o.ilc_north);
  Set(summary, "north_overlapping_walks_excluded", static_cast<double>(north_overlaps_excluded));
  Set(summary, "map_paths", static_cast<double>(map_paths));  // extracted, all floors
  Set(summary, "waypoints", static_cast<double>(waypoints_total));
  // Waypoints in the accessible area (GeoJSON outline minus shops).
  Set(summary, "waypoints_accessible_fraction",
      waypoints_checked ? static_cast<double>(waypoints_free) / waypoints_checked : 0.0);
  Set(summary, "waypoints_inside_floor_fraction",
      waypoints_total ? static_cast<double>(waypoints_inside) / waypoints_total : 0.0);
  Struct* android = Child(Child(summary, "peers"), "android_rotation_vector");
  Set(android, "heading_legs", static_cast<double>(all_heading_err.size()));
  Set(android, "walking_heading_rmse_deg", RmsDeg(all_heading_err));
  // Ours on the same legs as Android's (every leg of a trace without a
  // rotation vector): the AHRS's device +y azimuth (the phone is held flat
  // in front) and the two walking-heading estimators.
  Set(summary, "attitude_walking_heading_rmse_deg", RmsDeg(all_our_err));
  Set(summary, "walking_heading_rmse_deg", RmsDeg(all_principal_err));
  Set(summary, "walking_heading_paper_rmse_deg", RmsDeg(all_paper_err));
  Set(summary, "walking_direction_rmse_deg", RmsDeg(all_direction_err));
  Set(summary, "detected_steps", static_cast<double>(all_steps));
  // Estimated / surveyed leg length (legs >= 3 m). Straight-line legs are a
  // lower bound on the walked distance, so ratios slightly above 1 are right.
  Set(summary, "step_length_legs", static_cast<double>(length_ratio_eq10.size()));
  Set(summary, "step_length_ratio_median_eq10", ComputeErrorStats(length_ratio_eq10).p50);
  Set(summary, "step_length_ratio_median_weinberg", ComputeErrorStats(length_ratio_weinberg).p50);
  table.Write(summary);
  if (radio) {
    // The radio fixes alone, at the surveyed track interpolated to each scan.
    Struct* r = Child(summary, "radio");
    Set(r, "overlapping_surveys_excluded", static_cast<double>(radio_overlaps_excluded));
    Set(r, "scans", static_cast<double>(radio_scans));
    Set(r, "fixes", static_cast<double>(radio_fixes));
    Set(r, "map_scans_mean", radio_maps ? static_cast<double>(radio_map_prints) / radio_maps : 0.0);
    // What each map's own walk-against-walk check multiplied the stated
    // accuracy by (RadioMap::accuracy_scale), the median over the maps.
    Set(r, "accuracy_scale_median", ComputeErrorStats(radio_accuracy_scales).p50);
    SetStats(r, "fix_error_", ComputeErrorStats(radio_fix_err), "m");
    // Is the stated accuracy honest? Error / stated 1-sigma radius: for a 2-D
    // Gaussian the median is 1.18.
    Set(r, "error_over_accuracy_median", ComputeErrorStats(radio_err_over_accuracy).p50);
  }
  if (!o.plots_dir.empty()) {
    absl::Status st =
        WriteCdfPlot((fs::path(o.plots_dir) / "ilc_position_error_cdf.png").string(),
                     "ILC: position error at waypoints", "error (m)", table.Cdfs(o.filters));
    if (!st.ok()) return st;
  }
  return result;
}

}  // namespace headway::eval::suite

namespace headway::eval {

absl::StatusOr<IlcSurveyNorth> SurveyNorthOfIlcFloor(const std::string& floor_dir) {
  const std::vector<suite::fs::path> trace_files =
      suite::SortedEntries(suite::fs::path(floor_dir) / "path_data_files", false, ".txt");
  if (trace_files.empty())
    return absl::NotFoundError(
        absl::StrCat(floor_dir, ": no survey traces (path_data_files/*.txt)"));
  std::vector<suite::TraceEvents> traces;
  std::vector<absl::StatusOr<std::vector<io::IlcWaypoint>>> waypoints;
  IlcSurveyNorth out;
  absl::Status first_error;
  for (const auto& t : trace_files) {
    traces.push_back(suite::ReadTraceEvents(t));
    waypoints.push_back(io::ReadIlcWaypoints(t.string()));
    if (!traces.back().read.ok() || !waypoints.back().ok()) {  // a damaged walk says nothing
      if (first_error.ok())
        first_error = traces.back().read.ok() ? waypoints.back().status() : traces.back().read;
      ++out.skipped;
    }
  }
  if (out.skipped == static_cast<int64_t>(trace_files.size())) return first_error;
  const suite::PooledNorth n =
      suite::PoolNorth(suite::NorthOffsetsOf(traces, waypoints, suite::FieldFor(traces)), waypoints,
                       std::string::npos);
  out.traces = static_cast<int64_t>(n.walks);
  out.legs = static_cast<int64_t>(n.legs);
  out.map_from_magnetic_deg = n.rad * kDegPerRad;  // NaN stays NaN
  return out;
}

}  // namespace headway::eval
