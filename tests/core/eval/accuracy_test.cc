#include "core/eval/accuracy.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "core/calib/online_mag_calibration.h"
#include "core/io/json.h"
#include "core/map/geo.h"
#include "core/pipeline/pipeline.h"
#include "core/sim/office.h"
#include "core/sim/simulator.h"
#include "gtest/gtest.h"
#include "opencv2/imgcodecs.hpp"
#include "tests/test_util.h"

namespace headway::eval {
namespace {

double Num(const google::protobuf::Struct& s, std::initializer_list<std::string> path) {
  const google::protobuf::Value* v = nullptr;
  const google::protobuf::Struct* cur = &s;
  for (const std::string& k : path) {
    auto it = cur->fields().find(k);
    if (it == cur->fields().end()) {
      ADD_FAILURE() << "missing key " << k;
      return -1;
    }
    v = &it->second;
    cur = &v->struct_value();
  }
  return v->number_value();
}

// The options of a suite run on a folder (the filters: all when empty).
AccuracyOptions SuiteOn(const std::string& suite, const std::string& dir,
                        std::vector<std::string> filters = {}) {
  AccuracyOptions o;
  o.suite = suite;
  o.data_dir = dir;
  if (!filters.empty()) o.filters = std::move(filters);
  return o;
}

// One Inria walk of `root`, alone in a scratch folder (linked), with its
// --traces written beside it.
AccuracyOptions OneInriaWalkWithTraces(const std::string& root, const std::string& walk) {
  const std::string dir = ::headway::testing::ScratchDir();
  std::filesystem::create_directory_symlink(std::filesystem::absolute(root + "/" + walk),
                                            dir + "/" + walk);
  AccuracyOptions o = SuiteOn("inria", dir);
  o.traces_dir = dir + "/traces";
  return o;
}

TEST(AccuracyTest, SimSuiteReportsStableKeysAndPlots) {
  AccuracyOptions o;
  o.suite = "sim";
  o.sim_seeds = 2;
  o.sim_duration_s = 60;
  o.filter_seeds = 3;
  o.filters = {"mpf", "pdr"};
  o.plots_dir = ::headway::testing::ScratchDir();
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->fields().at("suite").string_value(), "sim");
  // The MPF ran each walk with three filter seeds; the pooled p67 lies in
  // the seeds' spread. PDR draws nothing: one run, no spread.
  const double lo = Num(*r, {"summary", "filters", "mpf", "filter_seed_p67_min_m"});
  const double hi = Num(*r, {"summary", "filters", "mpf", "filter_seed_p67_max_m"});
  EXPECT_EQ(Num(*r, {"summary", "filters", "mpf", "filter_seeds"}), 3);
  EXPECT_LE(lo, hi);
  EXPECT_GE(Num(*r, {"summary", "filters", "mpf", "p67_m"}), lo - 1e-9);
  EXPECT_LE(Num(*r, {"summary", "filters", "mpf", "p67_m"}), hi + 1e-9);
  EXPECT_EQ(r->fields()
                .at("summary")
                .struct_value()
                .fields()
                .at("filters")
                .struct_value()
                .fields()
                .at("pdr")
                .struct_value()
                .fields()
                .count("filter_seeds"),
            0u);
  // Per true carrying mode: the walking heading and step lengths. A 60 s
  // walk is all handheld; the heading is within tens of degrees there.
  EXPECT_LT(std::abs(Num(*r, {"summary", "filters", "pdr", "per_mode", "handheld",
                              "heading_error_mean_deg"})),
            30);
  EXPECT_GT(Num(*r, {"summary", "filters", "pdr", "per_mode", "handheld", "step_length_ratio"}),
            0.7);
  EXPECT_LT(Num(*r, {"summary", "filters", "pdr", "per_mode", "handheld", "step_length_ratio"}),
            1.3);
  EXPECT_EQ(r->fields().at("sequences").list_value().values_size(), 2);
  EXPECT_EQ(Num(*r, {"summary", "sequences"}), 2);
  EXPECT_GT(Num(*r, {"summary", "beacon_fix_error", "n"}), 100);
  EXPECT_GT(Num(*r, {"summary", "beacon_fix_error", "p95_m"}),
            Num(*r, {"summary", "beacon_fix_error", "p50_m"}));
  EXPECT_TRUE(std::filesystem::exists(o.plots_dir + "/sim_seed1_truth.png"));
  EXPECT_TRUE(std::filesystem::exists(o.plots_dir + "/sim_beacon_fix_cdf.png"));
  // The JSON text parses back.
  auto parsed = io::ParseJson(ToJson(*r), "result");
  ASSERT_TRUE(parsed.ok()) << parsed.status();
}

TEST(AccuracyTest, BadOptionsAreExplained) {
  AccuracyOptions o;
  o.suite = "nope";
  auto r = RunAccuracySuite(o);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("unknown suite 'nope'"), std::string::npos);
  o.suite = "inria";
  o.data_dir = "/nonexistent";
  r = RunAccuracySuite(o);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("not a directory"), std::string::npos);
  o.suite = "ipin";
  o.data_dir = ::headway::testing::ScratchDir();
  r = RunAccuracySuite(o);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), absl::StatusCode::kNotFound);
}

TEST(AccuracyTest, IpinSuiteSkipsFilesThatAreNotLogfiles) {
  const std::string dir = ::headway::testing::ScratchDir();
  std::filesystem::create_directories(dir + "/training");
  ::headway::testing::WriteFile(dir + "/training/trial.txt",
                                "ACCE;0.010;1.000;0.1;0.2;9.8;3\n"
                                "GYRO;0.011;1.001;0.01;0.02;0.03;3\n"
                                "ACCE;0.020;1.010;0.1;0.2;9.8;3\n"
                                "POSI;0.015;0;40.3132;-3.4836;0;0\n");
  ::headway::testing::WriteFile(dir + "/MISSING.txt", "Trial 02 is not in this copy.\n");
  AccuracyOptions o = SuiteOn("ipin", dir);
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(Num(*r, {"summary", "sequences"}), 1);
  ASSERT_EQ(r->fields().at("skipped_files").list_value().values_size(), 1);
  EXPECT_EQ(r->fields().at("skipped_files").list_value().values(0).string_value(), "MISSING.txt");
}

// A simulated walk written as an IPIN logfile (what the GetSensorData app
// writes): the phone in the hand, its magnetometer calibrated (Android's
// stream), the average walker, a landmark every 10 s from the truth, and a barometer that
// goes down one storey (3.5 m) at 100 s while the landmarks say floor -1.
// With `ble`, the office's beacons are heard all the way (BLE4 iBeacon
// lines, major 1, minor k for office-bk).
const map::LocalTangentPlane kSimIpinFrame(49.46115, 11.11115);
constexpr char kSimUuid[] = "FDA50693-A4E2-4FB1-AFCF-C6EB07647825";
std::string WriteSimulatedIpinLog(const std::string& path, uint64_t seed, bool ble = false) {
  sim::SimOptions so;
  so.seed = seed;
  so.duration_s = 200;
  so.initial_stand_s = 20;
  so.modes = {{0, CarryingMode::kHandheld}};
  so.declination_deg = 3.9;  // the suite's Nuremberg declination
  so.errors.hard_iron_ut = 0;
  so.errors.soft_iron = 0;
  so.beacons_until_s = ble ? -1 : 0;
  // The average walker: without a map nothing learns a walker's own step
  // length, and this checks the suite, not eq. (10)'s spread.
  so.walker_param_spread = 0;
  std::string err;
  EXPECT_TRUE(so.IsValid(&err)) << err;
  const map::LocalTangentPlane& frame = kSimIpinFrame;
  std::FILE* f = std::fopen(path.c_str(), "w");
  std::fprintf(f, "%% LogFile created by headway's accuracy_test from a simulated walk\n");
  sim::Simulator sim(so);
  sim::SimEvent e;
  int64_t next_mark_ns = so.start_time_ns + 20'000'000'000, next_pres_ns = 0;
  int counter = 0;
  while (sim.Next(&e)) {
    if (const auto* s = std::get_if<ImuSample>(&e)) {
      const double t = s->t_ns * 1e-9;
      auto line = [&](const char* tag, const Eigen::Vector3d& v) {
        std::fprintf(f, "%s;%.4f;%.4f;%.5f;%.5f;%.5f;3\n", tag, t, t, v.x(), v.y(), v.z());
      };
      if (s->has_accel) line("ACCE", s->accel_mps2);
      if (s->has_gyro) line("GYRO", s->gyro_radps);
      if (s->has_mag) line("MAGN", s->mag_ut);
      if (s->t_ns >= next_pres_ns) {  // 5 Hz
        const double h = s->t_ns >= so.start_time_ns + 95'000'000'000 ? -3.5 : 0.0;
        std::fprintf(f, "PRES;%.4f;%.4f;%.4f;3\n", t, t,
                     976.87 * std::pow(1 - h / 44330.8, 5.25588));
        next_pres_ns = s->t_ns + 200'000'000;
      }
    } else if (const auto* scan = std::get_if<BeaconScan>(&e)) {
      for (const BeaconObservation& o : scan->observations) {
        const int minor = std::stoi(o.id.substr(o.id.rfind('b') + 1));
        std::fprintf(f, "BLE4;%.4f;iBeacon;C0:00:00:00:00:%02d;%.0f;-59;1;%d;%s\n",
                     scan->t_ns * 1e-9, minor, o.rssi_dbm, minor, kSimUuid);
      }
    } else if (const auto* p = std::get_if<PoseTruth>(&e); p && p->t_ns >= next_mark_ns) {
      const Eigen::Vector2d ll = frame.ToWgs84(p->position_m.head<2>());
      const int floor = p->t_ns >= so.start_time_ns + 95'000'000'000 ? -1 : 0;
      std::fprintf(f, "POSI;%.4f;%d;%.12f;%.12f;%d;100\n", p->t_ns * 1e-9, ++counter, ll.x(),
                   ll.y(), floor);
      next_mark_ns += 10'000'000'000;
    }
  }
  std::fclose(f);
  return path;
}

TEST(AccuracyTest, IpinSuiteScoresASimulatedWalkAtItsLandmarks) {
  const std::string dir = ::headway::testing::ScratchDir();
  std::filesystem::create_directories(dir + "/training");
  WriteSimulatedIpinLog(dir + "/training/sim_trial01.txt", 3);
  AccuracyOptions o = SuiteOn("ipin", dir, {"mpf", "pdr"});
  o.plots_dir = dir + "/plots";
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(Num(*r, {"summary", "sequences_scored"}), 1);
  EXPECT_EQ(Num(*r, {"summary", "landmarks"}), 18);  // 20 s to 190 s, every 10 s
  // Every landmark after the first is scored, in each of the MPF's filter
  // seeds' runs (PDR draws nothing: one run); the barometer follows the
  // storey down, a floor held from the start misses the later half.
  EXPECT_EQ(Num(*r, {"summary", "filters", "mpf", "n"}), 17 * o.filter_seeds);
  EXPECT_EQ(Num(*r, {"summary", "filters", "pdr", "n"}), 17);
  EXPECT_EQ(Num(*r, {"summary", "floors", "barometer_hit_fraction"}), 1.0);
  EXPECT_NEAR(Num(*r, {"summary", "floors", "start_floor_hit_fraction"}), 7.0 / 17,
              1e-9);  // 30-90 s
  // No map, so dead reckoning drifts; a wrong heading, frame or clock
  // would put the track tens of metres off within the 180 s. The drift
  // itself is 1.6-12 m at the 75th percentile over walks 1-8 (PDR; the MPF
  // alike), measured on this simulator and the one before it; this walk
  // gives 7.9 / 8.6 m (MPF / PDR).
  const double mpf_p75 = Num(*r, {"summary", "filters", "mpf", "p75_m"});
  std::printf("ipin sim: mpf p75 %.2f m, pdr p75 %.2f m\n", mpf_p75,
              Num(*r, {"summary", "filters", "pdr", "p75_m"}));
  EXPECT_GT(mpf_p75, 0.0);
  EXPECT_LT(mpf_p75, 12.0);
  EXPECT_LT(Num(*r, {"summary", "filters", "pdr", "p75_m"}), 12.0);
  // Right floors: the competition score is the horizontal p75.
  EXPECT_NEAR(Num(*r, {"summary", "filters", "mpf", "competition_score_m"}), mpf_p75, 1e-9);
  // Under issue 14's names too.
  EXPECT_EQ(Num(*r, {"summary", "score_m"}),
            Num(*r, {"summary", "filters", "mpf", "competition_score_m"}));
  EXPECT_EQ(Num(*r, {"summary", "filters", "mpf_nobeacons", "p75_m"}), mpf_p75);
  EXPECT_EQ(Num(*r, {"summary", "floor_accuracy"}), 1.0);
  // Our AHRS's heading on the legs between landmarks (no peer: no AHRS lines).
  EXPECT_GE(Num(*r, {"summary", "heading_legs"}), 14);
  EXPECT_GT(Num(*r, {"summary", "attitude_walking_heading_rmse_deg"}), 0.0);
  EXPECT_LT(Num(*r, {"summary", "attitude_walking_heading_rmse_deg"}), 15.0);
}

// The list of what a suite left out, and why.
std::vector<std::string> Skipped(const google::protobuf::Struct& r, const char* key) {
  std::vector<std::string> out;
  auto it = r.fields().find(key);
  if (it == r.fields().end()) return out;
  for (const auto& v : it->second.list_value().values()) {
    out.push_back(v.has_struct_value()
                      ? v.struct_value().fields().at("name").string_value() + ": " +
                            v.struct_value().fields().at("error").string_value()
                      : v.string_value());
  }
  return out;
}

// Copies the first `lines` lines of `from` and ends with `tail`: a recording
// damaged part-way.
std::string WriteDamagedCopy(const std::string& from, const std::string& to, int lines,
                             const std::string& tail) {
  std::ifstream in(from);
  std::string line, content;
  for (int i = 0; i < lines && std::getline(in, line); ++i) content += line + "\n";
  return ::headway::testing::WriteFile(to, content + tail);
}

// A damaged recording costs its own figures, not the run's: it is listed
// with file:line and every other recording is still judged.
TEST(AccuracyTest, AnUnreadableRecordingIsSkippedAndListed) {
  const std::string dir = ::headway::testing::ScratchDir();
  std::filesystem::create_directories(dir + "/training");
  const std::string good = WriteSimulatedIpinLog(dir + "/training/sim_trial01.txt", 3);
  WriteDamagedCopy(good, dir + "/training/sim_trial02.txt", 30000, "ACCE;1.0;1.0;x;0;9.8;3\n");
  AccuracyOptions o = SuiteOn("ipin", dir, {"pdr"});
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(Num(*r, {"summary", "sequences_scored"}), 1);
  EXPECT_EQ(Num(*r, {"summary", "skipped_sequences"}), 1);
  std::vector<std::string> skipped = Skipped(*r, "skipped_sequences");
  ASSERT_EQ(skipped.size(), 1u);
  EXPECT_NE(skipped[0].find("sim_trial02.txt:30001: ACCE"), std::string::npos) << skipped[0];
  // Nothing readable at all: an error, not an empty table.
  std::filesystem::remove(good);
  EXPECT_FALSE(RunAccuracySuite(o).ok());
}

TEST(AccuracyTest, OxfordAndIlcSuitesSkipUnreadableWalksAndListThem) {
  HEADWAY_REQUIRE_DATA("oxford-steps", oxford);
  HEADWAY_REQUIRE_DATA("ilc2020", ilc);
  namespace fs = std::filesystem;
  // Oxford's validation layout: a walk, a damaged walk and a file that is
  // not a walk at all.
  const std::string ox = ::headway::testing::ScratchDir();
  fs::create_symlink(oxford + "/user1_hand_1506421989895.csv",
                     ox + "/user1_hand_1506421989895.csv");
  WriteDamagedCopy(oxford + "/user1_bag_1506423095164.csv", ox + "/user1_bag_1506423095164.csv",
                   200, "1506423097000,1.0,oops\n");
  ::headway::testing::WriteFile(ox + "/summary.csv", "walk,steps\nhand,326\n");
  AccuracyOptions o = SuiteOn("oxford-steps", ox);
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(Num(*r, {"summary", "sequences"}), 1);
  std::vector<std::string> skipped = Skipped(*r, "skipped_walks");
  ASSERT_EQ(skipped.size(), 2u);  // in name order
  EXPECT_NE(skipped[0].find("summary.csv: not a walk"), std::string::npos) << skipped[0];
  EXPECT_NE(skipped[1].find("user1_bag_1506423095164.csv:201"), std::string::npos) << skipped[1];

  // An ILC floor with one trace and one cut short by a bad line.
  const std::string root = ::headway::testing::ScratchDir();
  const std::string floor = root + "/site1/F1";
  fs::create_directories(floor + "/path_data_files");
  for (const char* f : {"floor_info.json", "geojson_map.json", "floor_image.png", "georef.json"})
    fs::create_symlink(ilc + "/site1/F1/" + f, floor + "/" + f);
  const std::string trace = "/path_data_files/5dd9e7aac5b77e0006b1732b.txt";
  fs::create_symlink(ilc + "/site1/F1" + trace, floor + trace);
  WriteDamagedCopy(ilc + "/site1/F1" + trace, floor + "/path_data_files/damaged.txt", 500,
                   "1574559495401\tTYPE_ACCELEROMETER\t1.0\n");
  // A second floor whose GeoJSON is in metres, not lon/lat: its trace is
  // judged without a map. A link back up the tree is not followed twice.
  const std::string f2 = root + "/site1/F2";
  fs::create_directories(f2 + "/path_data_files");
  for (const char* f : {"floor_info.json", "floor_image.png"})
    fs::create_symlink(ilc + "/site1/F2/" + f, f2 + "/" + f);
  ::headway::testing::WriteFile(f2 + "/geojson_map.json",
                                R"({"features": [{"geometry": {"type": "Polygon",
                "coordinates": [[[13000000, 3500000], [13000100, 3500000], [13000100, 3500100]]]}}]})");
  for (const auto& e : fs::directory_iterator(ilc + "/site1/F2/path_data_files")) {
    fs::create_symlink(e.path(), f2 + "/path_data_files/" + e.path().filename().string());
    break;  // one trace
  }
  fs::create_directory_symlink("..", root + "/site1/up");
  o.suite = "ilc";
  o.data_dir = root;
  o.filters = {"pdr"};
  r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(Num(*r, {"summary", "sequences"}), 2);
  EXPECT_EQ(Num(*r, {"summary", "floors"}), 2);
  skipped = Skipped(*r, "skipped_sequences");
  ASSERT_EQ(skipped.size(), 1u);
  EXPECT_NE(skipped[0].find("damaged.txt:501: "), std::string::npos) << skipped[0];
  const auto& unplaced = r->fields().at("floors_not_positioned").list_value();
  ASSERT_EQ(unplaced.values_size(), 1);
  EXPECT_EQ(unplaced.values(0).string_value(), "site1/F2");
}

// A walker the model never saw is held out in every walk, undisturbed too;
// a walk it was trained on is not. ("Jakob" is Thibaud's walk under another
// name: this checks the bookkeeping, not the model on a new walker.)
TEST(AccuracyTest, InriaModeFiguresAreOnWalksTheModelWasNotTrainedOn) {
  HEADWAY_REQUIRE_DATA("inria-attitude", root);
  namespace fs = std::filesystem;
  const std::string dir = ::headway::testing::ScratchDir();
  fs::create_directory_symlink(fs::absolute(root + "/Thibaud_Nexus5_NoDist_Phoning"),
                               dir + "/Thibaud_Nexus5_NoDist_Phoning");
  fs::create_directory_symlink(fs::absolute(root + "/Thibaud_Nexus5_NoDist_Phoning"),
                               dir + "/Jakob_Nexus5_NoDist_Phoning");
  AccuracyOptions o = SuiteOn("inria", dir);
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  const auto& seqs = r->fields().at("sequences").list_value();
  ASSERT_EQ(seqs.values_size(), 2);
  for (const auto& v : seqs.values()) {
    const auto& f = v.struct_value().fields();
    EXPECT_EQ(f.at("mode_heldout").bool_value(), f.at("user").string_value() == "Jakob");
  }
  // The summary is the never-seen walker's alone.
  EXPECT_EQ(Num(*r, {"summary", "mode_accuracy"}),
            Num(*r, {"summary", "per_user", "Jakob", "per_mode", "calling", "mode_accuracy"}));
  EXPECT_GT(Num(*r, {"summary", "mode_accuracy"}), 0.5);
  EXPECT_EQ(Num(*r, {"summary", "mode_accuracy_unseen_walkers"}),
            Num(*r, {"summary", "mode_accuracy"}));
}

TEST(AccuracyTest, InriaSuiteSkipsAnUnreadableWalk) {
  HEADWAY_REQUIRE_DATA("inria-attitude", root);
  namespace fs = std::filesystem;
  const std::string dir = ::headway::testing::ScratchDir();
  const std::string walk = "Thibaud_Nexus5_NoDist_Phoning";
  fs::create_directory_symlink(fs::absolute(root + "/" + walk), dir + "/" + walk);
  // The same walk again (a repetition), its accelerometer cut by a bad line.
  const std::string copy = dir + "/" + walk + "_2";
  fs::create_directories(copy);
  for (const auto& e : fs::directory_iterator(root + "/" + walk)) {
    if (e.path().filename() != "accelerometer.txt")
      fs::create_symlink(fs::absolute(e.path()), copy + "/" + e.path().filename().string());
  }
  WriteDamagedCopy(root + "/" + walk + "/accelerometer.txt", copy + "/accelerometer.txt", 2000,
                   "12.5 0.1 nan-ish 9.8\n");
  AccuracyOptions o = SuiteOn("inria", dir);
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(Num(*r, {"summary", "sequences"}), 1);
  const std::vector<std::string> skipped = Skipped(*r, "skipped_sequences");
  ASSERT_EQ(skipped.size(), 1u);
  EXPECT_NE(skipped[0].find(walk + "_2: "), std::string::npos) << skipped[0];
  EXPECT_NE(skipped[0].find("accelerometer.txt:2001"), std::string::npos) << skipped[0];
}

// The venue's beacons listed as IPIN does (BLE_Locations.csv, WGS84): the
// suite pairs each with its transmitter and calibrates it on the other
// trials, and mpf takes fixes from the raw BLE scans while mpf_nobeacons
// is the inertial MPF. In the office every corridor hears three beacons:
// with them the track holds where dead reckoning drifts.
TEST(AccuracyTest, IpinSuiteCalibratesTheListedBeaconsAndUsesThem) {
  const std::string dir = ::headway::testing::ScratchDir();
  std::filesystem::create_directories(dir + "/training");
  WriteSimulatedIpinLog(dir + "/training/sim_trial01.txt", 3, /*ble=*/true);
  WriteSimulatedIpinLog(dir + "/training/sim_trial02.txt", 4, /*ble=*/true);
  std::string sites = "bleID,Lat,Lon,floor\n";
  const std::vector<sim::SimBeacon>& beacons = sim::BuiltInOffice().beacons;
  for (size_t k = 0; k < beacons.size(); ++k) {
    const Eigen::Vector2d ll = kSimIpinFrame.ToWgs84(beacons[k].xy_m);
    absl::StrAppendFormat(&sites, "BLE%d,%.10f,%.10f,0\n", static_cast<int>(k + 1), ll.x(), ll.y());
  }
  ::headway::testing::WriteFile(dir + "/BLE_Locations.csv", sites);
  AccuracyOptions o = SuiteOn("ipin", dir, {"mpf"});
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  const auto& pairing =
      r->fields().at("summary").struct_value().fields().at("ble").struct_value().fields().at(
          "pairing");
  ASSERT_GE(pairing.list_value().values_size(), 6);
  for (const auto& v : pairing.list_value().values()) {
    const auto& f = v.struct_value().fields();
    const std::string site = f.at("site").string_value();
    EXPECT_EQ(f.at("id").string_value(), absl::StrCat(kSimUuid, ":1:", site.substr(3))) << site;
    // The simulator's exponent is 2 plus a loss per wall crossed, which
    // grows with distance: the fitted exponent is above 2.
    EXPECT_GT(f.at("path_loss_exponent").number_value(), 2.0) << site;
    EXPECT_LT(f.at("path_loss_exponent").number_value(), 4.0) << site;
  }
  const double with = Num(*r, {"summary", "filters", "mpf", "p75_m"});
  const double without = Num(*r, {"summary", "filters", "mpf_nobeacons", "p75_m"});
  std::printf("p75 with the beacons %.2f m, without %.2f m\n", with, without);
  EXPECT_LT(with, 0.75 * without);  // a clear gain, not noise
  EXPECT_EQ(Num(*r, {"summary", "score_m"}),
            Num(*r, {"summary", "filters", "mpf", "competition_score_m"}));
}

TEST(AccuracyTest, InriaSuiteNeedsNoCalibrationCaptureAndReportsPerUser) {
  HEADWAY_REQUIRE_DATA("inria-attitude", root);
  // A folder in the benchmark's layout with two walks of one walker and no
  // calib_mag_* capture at all.
  const std::string dir = ::headway::testing::ScratchDir();
  for (const char* walk : {"Thibaud_Nexus5_NoDist_Phoning", "Thibaud_Nexus5_Dist_Phoning"}) {
    std::filesystem::create_directory_symlink(std::filesystem::absolute(root + "/" + walk),
                                              dir + "/" + walk);
  }
  AccuracyOptions o = SuiteOn("inria", dir);
  for (const char* cal : {"none", "auto"}) {
    o.calibration = cal;
    auto r = RunAccuracySuite(o);
    ASSERT_TRUE(r.ok()) << r.status();
    const auto& c = r->fields().at("summary").struct_value().fields().at("calibration");
    EXPECT_EQ(c.struct_value().fields().at("capture").string_value(), "none");
    const auto cell = [&](const char* key) {
      return Num(*r, {"summary", "per_user", "Thibaud", "per_mode", "calling", "nodist", key});
    };
    const double yaw = cell("attitude_yaw_rmse_deg");
    const double settled = cell("attitude_yaw_after_30s_rmse_deg");
    std::printf("calibration %s: Thibaud calling NoDist yaw RMSE %.1f deg (after 30 s %.1f)\n", cal,
                yaw, settled);
    // Raw readings carry ~400 uT of hard iron: without calibration the yaw is
    // meaningless; the online fit must bring it near the phone's own fusion.
    // (NoDist_Phoning was recorded first, so it starts from nothing: its
    // first seconds, before the first fit, are as meaningless.)
    if (std::string(cal) == "none") {
      EXPECT_GT(yaw, 30);
    } else {
      EXPECT_LT(settled, 5);
      EXPECT_LT(settled, cell("android_yaw_after_30s_rmse_deg"));
      // The calibrated figure judges that walk from its first fit on.
      const double calibrated = cell("attitude_yaw_calibrated_rmse_deg");
      std::printf("calibrated: %.1f deg\n", calibrated);
      EXPECT_LT(calibrated, yaw);
      bool found = false;
      for (const auto& v : r->fields().at("sequences").list_value().values()) {
        const auto& f = v.struct_value().fields();
        if (f.at("name").string_value() != "Thibaud_Nexus5_NoDist_Phoning") continue;
        found = true;
        ASSERT_TRUE(f.contains("calibrated_from_s"));
        EXPECT_GT(f.at("calibrated_from_s").number_value(), 0);
        EXPECT_LT(f.at("calibrated_from_s").number_value(), 30);
      }
      EXPECT_TRUE(found);
    }
  }
  o.calibration = "sometimes";
  EXPECT_FALSE(RunAccuracySuite(o).ok());
}

// A walk starts from what the walker's previous recording learnt, as a
// session starts from the user's stored state: previous in time, not in
// name (Thibaud's NoDist_BackPocket was recorded three minutes before his
// NoDist_AR; by name AR came first and started from a later day's walk).
TEST(AccuracyTest, InriaSuiteCarriesTheCalibrationInRecordingOrder) {
  HEADWAY_REQUIRE_DATA("inria-attitude", root);
  namespace fs = std::filesystem;
  const std::string ar = "Thibaud_Nexus5_NoDist_AR", pocket = "Thibaud_Nexus5_NoDist_BackPocket";
  auto starts = [](const google::protobuf::Struct& r) {
    std::map<std::string, std::string> out;
    for (const auto& v : r.fields().at("sequences").list_value().values()) {
      const auto& f = v.struct_value().fields();
      out[f.at("name").string_value()] = f.at("calibration_start").string_value();
    }
    return out;
  };
  for (bool dated : {true, false}) {
    SCOPED_TRACE(dated ? "with record.properties" : "without");
    const std::string dir = ::headway::testing::ScratchDir();
    for (const std::string& walk : {ar, pocket}) {
      // The walk's files linked one by one, record.properties left out when
      // the folder is not to say when it was recorded.
      fs::create_directory(dir + "/" + walk);
      for (const auto& e : fs::directory_iterator(root + "/" + walk)) {
        if (!dated && e.path().filename() == "record.properties") continue;
        fs::create_symlink(fs::absolute(e.path()),
                           dir + "/" + walk + "/" + e.path().filename().string());
      }
    }
    // A stray folder (no walk) does not decide the order; it is listed as
    // skipped.
    fs::create_directory(dir + "/notes");
    auto r = RunAccuracySuite(SuiteOn("inria", dir));
    ASSERT_TRUE(r.ok()) << r.status();
    const std::string order = r->fields()
                                  .at("summary")
                                  .struct_value()
                                  .fields()
                                  .at("calibration")
                                  .struct_value()
                                  .fields()
                                  .at("carry_order")
                                  .string_value();
    const std::map<std::string, std::string> start = starts(*r);
    if (dated) {
      EXPECT_EQ(order, "recording start");
      EXPECT_EQ(start.at(pocket), "none");
      EXPECT_EQ(start.at(ar), "carried from " + pocket);
    } else {
      EXPECT_NE(order.find("name ("), std::string::npos) << order;
      EXPECT_NE(order.find("record.properties"), std::string::npos) << order;
      EXPECT_EQ(start.at(ar), "none");
      EXPECT_EQ(start.at(pocket), "carried from " + ar);
    }
  }
}

// --traces writes what the figures are made of: the RMS of the attitude
// trace's yaw column is the walk's yaw figure, ours and Android's.
TEST(AccuracyTest, InriaTracesAddUpToTheWalksFigures) {
  HEADWAY_REQUIRE_DATA("inria-attitude", root);
  const std::string walk = "Thibaud_Nexus5_NoDist_Phoning";
  AccuracyOptions o = OneInriaWalkWithTraces(root, walk);
  const std::string dir = o.data_dir;
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  const auto& seq = r->fields().at("sequences").list_value().values(0).struct_value();
  std::ifstream in(o.traces_dir + "/" + walk + "_attitude.csv");
  ASSERT_TRUE(in) << "no attitude trace";
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line, "t_s,yaw_error_deg,tilt_error_deg,android_yaw_error_deg,android_tilt_error_deg");
  double ours2 = 0, android2 = 0, tilt2 = 0, after2 = 0;
  int ours_n = 0, android_n = 0, tilt_n = 0, after_n = 0;
  while (std::getline(in, line)) {
    const std::vector<std::string> c = absl::StrSplit(line, ',');
    ASSERT_EQ(c.size(), 5u) << line;
    double v;
    double t_s;
    ASSERT_TRUE(absl::SimpleAtod(c[0], &t_s)) << line;
    if (absl::SimpleAtod(c[1], &v)) {
      ours2 += v * v, ++ours_n;
      if (t_s >= 30) after2 += v * v, ++after_n;
    }
    if (absl::SimpleAtod(c[3], &v)) android2 += v * v, ++android_n;
    if (absl::SimpleAtod(c[2], &v)) tilt2 += v * v, ++tilt_n;
  }
  ASSERT_GT(ours_n, 1000);
  const auto num = [&](const char* k) { return seq.fields().at(k).number_value(); };
  // The trace rounds to 0.01 deg.
  EXPECT_NEAR(std::sqrt(ours2 / ours_n), num("attitude_yaw_rmse_deg"), 0.01);
  EXPECT_NEAR(std::sqrt(android2 / android_n), num("android_yaw_rmse_deg"), 0.01);
  // The settled figure leaves out the walk's first 30 s.
  ASSERT_GT(after_n, 0);
  ASSERT_LT(after_n, ours_n);
  EXPECT_NEAR(std::sqrt(after2 / after_n), num("attitude_yaw_after_30s_rmse_deg"), 0.01);
  EXPECT_EQ(android_n, static_cast<int>(num("yaw_frames")));  // Android's frame count
  // The tilt is part of the whole attitude's error, at every frame.
  ASSERT_GT(tilt_n, ours_n);
  EXPECT_LE(std::sqrt(tilt2 / tilt_n), num("attitude_rmse_deg") + 0.01);
  EXPECT_GT(std::sqrt(tilt2 / tilt_n), 0.1);
  // The calibration once a second over the walk's ~2 minutes.
  std::ifstream mag(o.traces_dir + "/" + walk + "_magnetometer.csv");
  int rows = -1;  // the header
  while (std::getline(mag, line)) ++rows;
  EXPECT_NEAR(rows, 120, 10);

  // A traces path that is a file is an error naming it, not silence; and
  // only the inria suite writes traces.
  o.traces_dir = dir + "/" + walk + "/groundtruth.csv";
  auto bad = RunAccuracySuite(o);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("groundtruth.csv"), std::string::npos) << bad.status();
  o.suite = "sim";
  o.traces_dir = dir + "/traces";
  EXPECT_FALSE(RunAccuracySuite(o).ok());
}

// The calibration's pair gate lapses: Thibaud's NoDist AR walk started from
// nothing, where before the AHRS has learnt the Nexus 5's gyro z bias the
// pairs disagree with every fit (28 s without an accepted fit here, 39 s
// after the walker's other walks, when the gate held until the data
// changed). No stale span without an accepted fit outlasts
// pair_gate_timeout_s by more than a check (2 s) and the trace's 1 s rows.
TEST(AccuracyTest, ThePairGateHoldsAStaleOffsetNoLongerThanItsTimeOut) {
  HEADWAY_REQUIRE_DATA("inria-attitude", root);
  const std::string walk = "Thibaud_Nexus5_NoDist_AR";
  const AccuracyOptions o = OneInriaWalkWithTraces(root, walk);
  ASSERT_TRUE(RunAccuracySuite(o).ok());
  std::ifstream in(o.traces_dir + "/" + walk + "_magnetometer.csv");
  std::string line;
  std::getline(in, line);
  const std::vector<std::string> header = absl::StrSplit(line, ',');
  const auto column = [&](const char* name) {
    return static_cast<size_t>(std::find(header.begin(), header.end(), name) - header.begin());
  };
  const size_t t_col = column("t_s"), stale_col = column("stale"),
               fits_col = column("accepted_fits");
  ASSERT_LT(std::max({t_col, stale_col, fits_col}), header.size()) << header.size();
  double longest_s = 0, since_s = NAN;
  std::string fits_then;
  while (std::getline(in, line)) {
    const std::vector<std::string> c = absl::StrSplit(line, ',');
    ASSERT_EQ(c.size(), header.size()) << line;
    double t = 0;
    ASSERT_TRUE(absl::SimpleAtod(c[t_col], &t)) << line;
    if (c[stale_col] != "1") {
      since_s = NAN;
    } else if (std::isnan(since_s) || c[fits_col] != fits_then) {
      since_s = t, fits_then = c[fits_col];
    }
    if (!std::isnan(since_s)) longest_s = std::max(longest_s, t - since_s);
  }
  std::printf("%s: longest stale span without an accepted fit %.0f s\n", walk.c_str(), longest_s);
  EXPECT_EQ(calib::OnlineMagSettings().pair_gate_timeout_s, 20);  // the suite's setting
  EXPECT_LE(longest_s, 20 + 3);                                   // 28 s without the time-out
}

// --calibration folder takes the folder's capture whatever it is called
// after calib_mag (another phone, another day), fixed: the suite names it
// and the AHRS starts from it instead of the raw readings.
TEST(AccuracyTest, InriaSuiteTakesACaptureOfAnyName) {
  HEADWAY_REQUIRE_DATA("inria-attitude", root);
  const std::string dir = ::headway::testing::ScratchDir();
  std::filesystem::create_directory_symlink(
      std::filesystem::absolute(root + "/calib_mag_Nexus5_d3"), dir + "/calib_mag_phone_tuesday");
  std::filesystem::create_directory_symlink(
      std::filesystem::absolute(root + "/Thibaud_Nexus5_NoDist_Phoning"),
      dir + "/Thibaud_Nexus5_NoDist_Phoning");
  AccuracyOptions o = SuiteOn("inria", dir);
  double yaw[2];
  int k = 0;
  for (const char* cal : {"folder", "none"}) {
    o.calibration = cal;
    auto r = RunAccuracySuite(o);
    ASSERT_TRUE(r.ok()) << r.status();
    const auto& c = r->fields().at("summary").struct_value().fields().at("calibration");
    EXPECT_EQ(c.struct_value().fields().at("capture").string_value(),
              std::string(cal) == "none" ? "none" : "calib_mag_phone_tuesday");
    EXPECT_GT(Num(*r, {"summary", "mag_calibration", "calib_mag_phone_tuesday",
                       "variance_reduction_pct"}),
              90);
    yaw[k++] = Num(*r, {"summary", "per_user", "Thibaud", "per_mode", "calling", "nodist",
                        "attitude_yaw_rmse_deg"});
  }
  std::printf("Thibaud calling NoDist yaw RMSE: %.1f deg from the capture, %.1f raw\n", yaw[0],
              yaw[1]);
  EXPECT_LT(yaw[0], 0.5 * yaw[1]);
}

// The peer baseline must reproduce the figures the dataset's own README
// derived independently (NoDist_Texting: RMS 4.56 deg, mean -1.43 deg).
TEST(AccuracyTest, InriaAndroidYawMatchesTheDatasetVerification) {
  HEADWAY_REQUIRE_DATA("inria-attitude", root);
  AccuracyOptions o = SuiteOn("inria", root);
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  bool found = false;
  for (const auto& v : r->fields().at("sequences").list_value().values()) {
    const auto& s = v.struct_value();
    if (s.fields().at("name").string_value() != "Guillaume_Nexus5_NoDist_Texting") continue;
    found = true;
    EXPECT_NEAR(s.fields().at("android_yaw_rmse_deg").number_value(), 4.56, 0.1);
    EXPECT_NEAR(s.fields().at("android_yaw_mean_deg").number_value(), -1.43, 0.1);
  }
  EXPECT_TRUE(found);
  for (const char* mode : {"handheld", "calling", "swinging", "pocket"}) {
    EXPECT_GT(Num(*r, {"summary", "per_mode", mode, "android_yaw_rmse_deg"}), 1.0) << mode;
  }
}

TEST(AccuracyTest, OxfordSuiteCountsTruthSteps) {
  HEADWAY_REQUIRE_DATA("oxford-steps", root);
  AccuracyOptions o = SuiteOn("oxford-steps", root);
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  const double n = Num(*r, {"summary", "sequences"});
  EXPECT_GT(n, 0);
  EXPECT_GT(Num(*r, {"summary", "truth_steps"}), 300 * n);
  // The figure is the step counter's; it only ever drops detections.
  for (const auto& seq : r->fields().at("sequences").list_value().values()) {
    const auto& f = seq.struct_value().fields();
    EXPECT_LE(f.at("counted_steps").number_value(), f.at("detected_steps").number_value());
    EXPECT_GT(f.at("counted_steps").number_value(), 0.9 * f.at("truth_steps").number_value());
    EXPECT_TRUE(f.contains("detected_step_count_accuracy"));
  }
}

TEST(AccuracyTest, IlcSuiteFindsAllTracesInsideTheFloors) {
  HEADWAY_REQUIRE_DATA("ilc2020", root);
  AccuracyOptions o = SuiteOn("ilc", root);
  o.plots_dir = ::headway::testing::ScratchDir();
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_GT(Num(*r, {"summary", "sequences"}), 0);
  // --plots: each floor's waypoints, and each positioned trace's tracks on
  // the floor cropped around them.
  int trace_plots = 0;
  for (const auto& e : std::filesystem::directory_iterator(o.plots_dir)) {
    const std::string name = e.path().filename().string();
    if (absl::StartsWith(name, "ilc_site1_F1_") && absl::EndsWith(name, "_tracks.png")) {
      ++trace_plots;
      const cv::Mat png = cv::imread(e.path().string());
      ASSERT_FALSE(png.empty()) << name;
      // Cropped: the whole floor is 240 x 176 m, 1,918 x 1,411 px at 8 px/m.
      EXPECT_LT(png.cols, 1918) << name;
      EXPECT_LT(png.rows, 1411) << name;
    }
  }
  EXPECT_GE(trace_plots, 5);
  EXPECT_TRUE(std::filesystem::exists(o.plots_dir + "/ilc_site1_F1_truth.png"));
  EXPECT_DOUBLE_EQ(Num(*r, {"summary", "waypoints_inside_floor_fraction"}), 1.0);
  // Imported floors get the accessible area's corridor axes as paths (eqs.
  // (5)-(6) need them; FloorMapTest checks that no short piece is kept).
  EXPECT_GT(Num(*r, {"summary", "map_paths"}), 0);
  EXPECT_GT(Num(*r, {"summary", "peers", "android_rotation_vector", "heading_legs"}), 50);
}

// A venue's survey walks say where magnetic north is in its map, wherever
// the venue is: simulated handheld walks written as ILC traces (Android's
// calibrated magnetometer, raw gyroscope, a waypoint every 4 s) at sites
// with declinations of 12 and -20 deg (the simulator's usual site: -5.6).
// The same walks at both sites: the phones' yaw in the hand (5 deg spread
// per walk) is the same, so the two answers differ by the declinations.
TEST(AccuracyTest, SurveyNorthOfAnIlcFloorIsWhereItsWalksPutMagneticNorth) {
  namespace fs = std::filesystem;
  const std::string root = ::headway::testing::ScratchDir();
  auto survey = [&](double declination_deg) -> absl::StatusOr<IlcSurveyNorth> {
    const std::string dir = absl::StrCat(root, "/site_", declination_deg, "/F1");
    fs::create_directories(dir + "/path_data_files");
    for (uint64_t seed : {1, 2, 3}) {
      sim::SimOptions so;
      so.seed = seed;
      so.duration_s = 120;
      so.modes = {{0, CarryingMode::kHandheld}};
      so.declination_deg = declination_deg;
      // Walks at different times (walks that overlap in time are one walk).
      so.start_time_ns = static_cast<int64_t>(seed) * 1'000'000'000'000;
      so.errors.hard_iron_ut = 0;
      so.errors.soft_iron = 0;
      std::string err;
      EXPECT_TRUE(so.IsValid(&err)) << err;
      std::FILE* f =
          std::fopen(absl::StrCat(dir, "/path_data_files/walk", seed, ".txt").c_str(), "w");
      if (f == nullptr) return absl::InternalError("cannot write the trace");
      std::fprintf(f, "#\tstartTime:1000\n");
      sim::Simulator sim(so);
      sim::SimEvent e;
      int64_t next_waypoint_ns = 0;
      while (sim.Next(&e)) {
        if (const auto* s = std::get_if<ImuSample>(&e)) {
          const int64_t t_ms = s->t_ns / 1'000'000;
          auto line = [&](const char* tag, const Eigen::Vector3d& v, const char* rest) {
            std::fprintf(f, "%lld\t%s\t%.5f\t%.5f\t%.5f%s\t3\n", static_cast<long long>(t_ms), tag,
                         v.x(), v.y(), v.z(), rest);
          };
          if (s->has_accel) line("TYPE_ACCELEROMETER", s->accel_mps2, "");
          if (s->has_gyro) line("TYPE_GYROSCOPE_UNCALIBRATED", s->gyro_radps, "\t0\t0\t0");
          if (s->has_mag) line("TYPE_MAGNETIC_FIELD", s->mag_ut, "");
        } else if (const auto* p = std::get_if<PoseTruth>(&e); p && p->t_ns >= next_waypoint_ns) {
          std::fprintf(f, "%lld\tTYPE_WAYPOINT\t%.3f\t%.3f\n",
                       static_cast<long long>(p->t_ns / 1'000'000), p->position_m.x(),
                       p->position_m.y());
          next_waypoint_ns = p->t_ns + 4'000'000'000;
        }
      }
      std::fclose(f);
    }
    return SurveyNorthOfIlcFloor(dir);
  };
  absl::StatusOr<IlcSurveyNorth> east = survey(12), west = survey(-20);
  ASSERT_TRUE(east.ok()) << east.status();
  ASSERT_TRUE(west.ok()) << west.status();
  std::printf("survey north %.2f / %.2f deg from %lld legs\n", east->map_from_magnetic_deg,
              west->map_from_magnetic_deg, static_cast<long long>(east->legs));
  for (const IlcSurveyNorth& n : {*east, *west}) {
    EXPECT_EQ(n.traces, 3);
    EXPECT_EQ(n.skipped, 0);
    EXPECT_GT(n.legs, 40);
  }
  // (the field's disturbances turn with the site, not quite exactly)
  EXPECT_NEAR(east->map_from_magnetic_deg - west->map_from_magnetic_deg, 32, 2);
  EXPECT_NEAR(east->map_from_magnetic_deg, 12, 6);  // the walks' mean hold: within 2 sigma
  // A copy of a walk (or a second phone on it) counts once.
  const std::string east_walks = absl::StrCat(root, "/site_12/F1/path_data_files/");
  fs::copy_file(east_walks + "walk1.txt", east_walks + "walk1_copy.txt");
  absl::StatusOr<IlcSurveyNorth> copied = SurveyNorthOfIlcFloor(root + "/site_12/F1");
  ASSERT_TRUE(copied.ok()) << copied.status();
  EXPECT_EQ(copied->traces, 3);
  EXPECT_EQ(copied->legs, east->legs);
  // A floor without survey walks says so.
  fs::create_directories(root + "/empty/F1");
  absl::StatusOr<IlcSurveyNorth> none = SurveyNorthOfIlcFloor(root + "/empty/F1");
  ASSERT_FALSE(none.ok());
  EXPECT_NE(none.status().message().find("no survey traces"), std::string::npos);
}

// The ilc suite's survey north comes from each trace's floor mates, so it
// does not depend on the site's declination, where the site's north does.
// And each floor's field comes from its own traces, not from one city's
// model: on site1/F1 the phones' median is WMM's (49.4 uT, dip 46.4 deg).
TEST(AccuracyTest, IlcNorthAndFieldComeFromEachFloorsOwnTraces) {
  HEADWAY_REQUIRE_DATA("ilc2020", root);
  auto run = [&](const std::string& north, double declination_deg) {
    AccuracyOptions o = SuiteOn("ilc", root, {"pdr"});
    o.ilc_north = north;
    o.ilc_declination_deg = declination_deg;
    auto r = RunAccuracySuite(o);
    EXPECT_TRUE(r.ok()) << r.status();
    return r.ok() ? *r : google::protobuf::Struct();
  };
  const auto survey = run("survey", -5.63), survey_far = run("survey", 20);
  const auto site = run("site", -5.63), site_far = run("site", 20);
  auto pdr_mean = [](const google::protobuf::Struct& r) {
    return Num(r, {"summary", "filters", "pdr", "mean_m"});
  };
  EXPECT_DOUBLE_EQ(pdr_mean(survey), pdr_mean(survey_far));
  EXPECT_GT(pdr_mean(site_far), pdr_mean(site) + 1);  // 25 deg off north
  // site1's survey finds magnetic north within a few degrees of WMM's.
  EXPECT_NEAR(Num(survey, {"summary", "north", "site1/F1", "survey_deg"}), -5.6, 6);
  EXPECT_NEAR(Num(survey, {"summary", "north", "site1/F2", "survey_deg"}), -5.6, 6);
  // Each trace's north leaves its own legs out: it is not the floor's north
  // from every walk, and two traces of one floor get different ones.
  const auto& seqs = survey.fields().at("sequences").list_value().values();
  ASSERT_GE(seqs.size(), 2);
  const auto &a = seqs[0].struct_value().fields(), &b = seqs[1].struct_value().fields();
  ASSERT_EQ(a.at("floor").string_value(), b.at("floor").string_value());
  const double floor_north =
      Num(survey, {"summary", "north", a.at("floor").string_value(), "survey_deg"});
  EXPECT_NE(a.at("north_deg").number_value(), floor_north);
  EXPECT_NE(a.at("north_deg").number_value(), b.at("north_deg").number_value());
  EXPECT_LT(a.at("north_legs").number_value(),
            Num(survey, {"summary", "north", a.at("floor").string_value(), "survey_legs"}));
  EXPECT_EQ(Num(survey, {"summary", "north_overlapping_walks_excluded"}), 0);
  EXPECT_NEAR(Num(survey, {"summary", "site_field", "site1/F1", "field_ut"}), 49.4, 1.5);
  EXPECT_NEAR(Num(survey, {"summary", "site_field", "site1/F1", "dip_deg"}), 46.4, 1.5);
  // F2's steel lowers what its phones measure; the checks follow the floor.
  EXPECT_LT(Num(survey, {"summary", "site_field", "site1/F2", "field_ut"}), 45);
  const auto& fields = survey.fields().at("summary").struct_value().fields().at("site_field");
  EXPECT_TRUE(fields.struct_value()
                  .fields()
                  .at("site1/F1")
                  .struct_value()
                  .fields()
                  .at("measured")
                  .bool_value());
}

// Radio leave-one-out: every trace's map comes from the other traces of its
// floor, so a trace's own scans never locate it.
TEST(AccuracyTest, IlcRadioLeaveOneOutAddsTheRadioFilter) {
  HEADWAY_REQUIRE_DATA("ilc2020", root);
  AccuracyOptions o = SuiteOn("ilc", root, {"mpf"});
  o.radio = "leave-one-out";
  auto r = RunAccuracySuite(o);
  ASSERT_TRUE(r.ok()) << r.status();
  const double scans = Num(*r, {"summary", "radio", "scans"});
  EXPECT_GT(scans, 100);
  EXPECT_GT(Num(*r, {"summary", "radio", "fixes"}), 0.5 * scans);
  EXPECT_GT(Num(*r, {"summary", "filters", "mpf_radio", "n"}), 50);
  EXPECT_GT(Num(*r, {"summary", "radio", "fix_error_p50_m"}), 0);
  EXPECT_EQ(Num(*r, {"summary", "radio", "overlapping_surveys_excluded"}), 0);
  // A copy of a trace (as another phone on the same walk would be) must not
  // lend the trace its own scans: the two are kept out of each other's map
  // (and survey north).
  {
    namespace fs = std::filesystem;
    const std::string dir = ::headway::testing::ScratchDir() + "/site1/F2";
    fs::create_directories(dir + "/path_data_files");
    for (const char* f : {"floor_info.json", "geojson_map.json", "floor_image.png", "georef.json"})
      fs::create_symlink(root + "/site1/F2/" + f, dir + "/" + f);
    int n = 0;
    for (const auto& e : fs::directory_iterator(root + "/site1/F2/path_data_files")) {
      if (n++ == 3) break;
      fs::create_symlink(e.path(), dir + "/path_data_files/" + e.path().filename().string());
      if (n == 1)
        fs::create_symlink(e.path(), dir + "/path_data_files/copy_" + e.path().filename().string());
    }
    AccuracyOptions c = o;
    c.data_dir = fs::path(dir).parent_path().parent_path().string();
    auto rc = RunAccuracySuite(c);
    ASSERT_TRUE(rc.ok()) << rc.status();
    EXPECT_EQ(Num(*rc, {"summary", "sequences"}), 4);
    EXPECT_EQ(Num(*rc, {"summary", "radio", "overlapping_surveys_excluded"}), 2);
    // Nor its own legs to its survey north.
    EXPECT_EQ(Num(*rc, {"summary", "north_overlapping_walks_excluded"}), 2);
  }
  o.radio = "everything";
  std::string error;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("leave-one-out"), std::string::npos);
  o.radio = "leave-one-out";
  o.radio_settings.k = 0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("radio: k must"), std::string::npos) << error;
}

// StepLengthModel's defaults were fitted this way for the positioning's
// step detector (16 walkers x 4 modes) on the simulator before its arm
// stopped jerking (2026-12-24). On the corrected one the least-squares fit
// moved along the alpha-gamma ridge and found a beta (0.319 / 0.0092 /
// 0.093); the defaults were kept (docs/heading.md, "Step length"). What
// must hold: they predict the simulated steps nearly as well as the best
// fit does, and agree with it at the cadence walkers keep most.
TEST(StepLengthFitTest, TheShippedDefaultsStayNearTheFitForThePositioningDetector) {
  absl::StatusOr<StepLengthFit> fit =
      FitStepLengthOnSimulation(StepSettingsForPositioning(), 16, 120, 1);
  ASSERT_TRUE(fit.ok()) << fit.status();
  const StepLengthModel shipped;
  std::printf(
      "fit: alpha %.3f m/Hz, beta %.5f, gamma %.3f m, RMS %.3f m over %ld steps; "
      "defaults RMS %.3f m; mean |a| variance %.2f (m/s^2)^2\n",
      fit->model.alpha_m_per_hz, fit->model.beta_m_per_var, fit->model.gamma_m, fit->rms_m,
      static_cast<long>(fit->steps), fit->default_rms_m, fit->mean_variance);
  EXPECT_GT(fit->steps, 5000);
  EXPECT_LT(fit->rms_m, 0.12);
  EXPECT_LT(fit->default_rms_m, 1.1 * fit->rms_m);
  DetectedStep st;
  st.frequency_hz = 1.8;
  st.accel_variance = fit->mean_variance;
  EXPECT_NEAR(fit->model.Length(st), shipped.Length(st), 0.02);
  if (std::getenv("HEADWAY_FIT_DEFAULT_DETECTOR") != nullptr) {
    absl::StatusOr<StepLengthFit> d = FitStepLengthOnSimulation(StepDetectorSettings(), 16, 120, 1);
    ASSERT_TRUE(d.ok());
    std::printf("default detector: alpha %.3f, beta %.5f, gamma %.3f, RMS %.3f m, %ld steps\n",
                d->model.alpha_m_per_hz, d->model.beta_m_per_var, d->model.gamma_m, d->rms_m,
                static_cast<long>(d->steps));
  }
}

// The motion capture's step-length truth follows the walker, not the phone
// swinging about them, and never bridges a gap in the capture.
TEST(StepLengthFitTest, MotionCaptureSegmentsFollowTheWalkerNotTheSwingingPhone) {
  std::vector<PoseTruth> truth;
  for (int i = 0; i <= 3500; ++i) {  // 35 s at 100 Hz, 1.2 m/s along x
    const double t = i * 0.01;
    PoseTruth p;
    p.t_ns = SToNs(t);
    p.position_m = {1.2 * t + 0.3 * std::sin(2 * kPi * 0.9 * t),  // the arm, once per stride
                    0.03 * std::sin(2 * kPi * 1.8 * t), 1.0};     // the body, once per step
    p.has_attitude = t < 20.0 || t >= 21.0;                       // markers lost for 1 s
    truth.push_back(p);
  }
  std::vector<DetectedStep> steps;
  for (double t = 0.25; t < 35; t += 0.5) {
    DetectedStep s;
    s.t_ns = SToNs(t);
    s.frequency_hz = 2;
    steps.push_back(s);
  }
  const std::vector<KnownWalk> segments = MocapStepSegments(truth, steps);
  // 0.6-10.6 s; 10.6-20.6 s is cut by the gap; 21.5-31.5 s; 31.5-41.5 s
  // runs past the end.
  ASSERT_EQ(segments.size(), 2u);
  for (const KnownWalk& w : segments) {
    EXPECT_EQ(w.steps.size(), 20u);
    EXPECT_NEAR(w.distance_m, 12.0, 0.25);  // the phone itself travels ~14 m
  }
  EXPECT_LT(segments[0].steps.back().t_ns, SToNs(10.6));
  EXPECT_GT(segments[1].steps.front().t_ns, SToNs(21.5));
  EXPECT_TRUE(MocapStepSegments({}, steps).empty());
}

TEST(StepLengthFitTest, RefusesBadArguments) {
  EXPECT_FALSE(FitStepLengthOnSimulation(StepSettingsForPositioning(), 0, 120, 1).ok());
  StepDetectorSettings bad;
  bad.lowpass_hz = -1;
  EXPECT_FALSE(FitStepLengthOnSimulation(bad, 1, 120, 1).ok());
}

}  // namespace
}  // namespace headway::eval
