#include "core/sim/office.h"

#include <algorithm>

#include "core/map/geometry2d.h"
#include "opencv2/imgproc.hpp"

namespace headway::sim {
namespace {

using V = Eigen::Vector2d;

// A straight wall from `from` to `to` along one axis with 1 m door gaps
// centred at `doors` (coordinates along the wall).
void AddWallWithDoors(std::vector<Segment>* walls, V from, V to, std::vector<double> doors,
                      double door_m = 1.0) {
  const bool horizontal = from.y() == to.y();
  double start = horizontal ? from.x() : from.y();
  const double end = horizontal ? to.x() : to.y();
  std::sort(doors.begin(), doors.end());
  auto point = [&](double u) { return horizontal ? V(u, from.y()) : V(from.x(), u); };
  for (double d : doors) {
    const double lo = d - door_m / 2, hi = d + door_m / 2;
    if (lo > start) walls->push_back({point(start), point(lo)});
    start = std::max(start, hi);
  }
  if (end > start) walls->push_back({point(start), point(end)});
}

OfficeLayout Build() {
  OfficeLayout o;
  o.width_m = 60;
  o.height_m = 40;
  auto& w = o.walls;
  // Outer shell.
  w.push_back({V(0, 0), V(60, 0)});
  w.push_back({V(60, 0), V(60, 40)});
  w.push_back({V(60, 40), V(0, 40)});
  w.push_back({V(0, 40), V(0, 0)});

  // Ring corridor centre lines: y = 5 and y = 35 (2.4 m wide), x = 5 and
  // x = 55 (2.0 m wide). Corridor edges:
  const double s_out = 3.8, s_in = 6.2, n_in = 33.8, n_out = 36.2;
  const double w_out = 4.0, w_in = 6.0, e_in = 54.0, e_out = 56.0;

  // Perimeter offices, 6 m wide, doors on the corridor.
  std::vector<double> south_doors, north_doors;
  for (double x = 7; x < 56; x += 6) south_doors.push_back(x);
  for (double x = 23; x < 56; x += 6) north_doors.push_back(x);
  AddWallWithDoors(&w, V(w_out, s_out), V(e_out, s_out), south_doors);
  for (double x = 10; x < 56; x += 6) w.push_back({V(x, 0), V(x, s_out)});
  // North side: open lounge for x < 20, offices beyond.
  AddWallWithDoors(&w, V(20, n_out), V(e_out, n_out), north_doors);
  for (double x = 26; x < 56; x += 6) w.push_back({V(x, n_out), V(x, 40)});
  w.push_back({V(20, n_out), V(20, 40)});
  // West and east perimeter offices (4 m deep strips), 8 m long.
  AddWallWithDoors(&w, V(w_out, s_out), V(w_out, n_out), {10, 18, 26});
  AddWallWithDoors(&w, V(e_out, s_out), V(e_out, n_out), {10, 18, 26, 33});
  for (double y = 14; y < 34; y += 8) {
    w.push_back({V(0, y), V(w_out, y)});
    w.push_back({V(e_out, y), V(60, y)});
  }

  // Inner blocks: x in [6, 28.5] and [31.5, 54], y in [6.2, 33.8], each split
  // at y = 20 into two rows of 4.5-5.5 m wide rooms with doors on the ring.
  const double c_w = 28.5, c_e = 31.5;  // cross corridor edges (x = 30)
  std::vector<double> inner_s, inner_n;
  for (double x = 9; x < c_w; x += 5.5) inner_s.push_back(x);
  for (double x = 34.5; x < e_in; x += 5.5) inner_s.push_back(x);
  inner_n = inner_s;
  AddWallWithDoors(&w, V(w_in, s_in), V(c_w, s_in), {9, 14.5, 20, 25.5});
  AddWallWithDoors(&w, V(c_e, s_in), V(e_in, s_in), {34.5, 40, 45.5, 51});
  AddWallWithDoors(&w, V(w_in, n_in), V(c_w, n_in), {9, 14.5, 20, 25.5});
  AddWallWithDoors(&w, V(c_e, n_in), V(e_in, n_in), {34.5, 40, 45.5, 51});
  AddWallWithDoors(&w, V(w_in, s_in), V(w_in, n_in), {13, 27});
  AddWallWithDoors(&w, V(e_in, s_in), V(e_in, n_in), {13, 27});
  AddWallWithDoors(&w, V(c_w, s_in), V(c_w, n_in), {17, 23});
  AddWallWithDoors(&w, V(c_e, s_in), V(c_e, n_in), {17, 23});
  w.push_back({V(w_in, 20), V(c_w, 20)});
  w.push_back({V(c_e, 20), V(e_in, 20)});
  for (double x = 11.75; x < c_w - 1; x += 5.5) {
    w.push_back({V(x, s_in), V(x, 20)});
    w.push_back({V(x, 20), V(x, n_in)});
  }
  for (double x = 37.25; x < e_in - 1; x += 5.5) {
    w.push_back({V(x, s_in), V(x, 20)});
    w.push_back({V(x, 20), V(x, n_in)});
  }

  // Corridor graph: ring corners, cross-corridor ends and centre, lounge.
  o.nodes = {V(5, 5), V(30, 5), V(55, 5), V(55, 35), V(30, 35), V(5, 35), V(30, 20), V(12, 38)};
  o.edges = {{0, 1}, {1, 2}, {2, 3}, {3, 4}, {4, 5}, {5, 0}, {1, 6}, {6, 4}, {5, 7}};
  // Standard lap (~300 m): the ring, then a figure of eight through the
  // cross corridor: 0-1-2-3-4-6-1-... see docs/simulator.md.
  o.lap = {0, 1, 6, 4, 3, 2, 1, 0, 5, 4, 6, 1};

  // Ten beacons along the corridors, 2.5 m high.
  const V beacon_xy[] = {V(5, 5),   V(17, 5),  V(30, 5),  V(43, 5),  V(55, 5),
                         V(55, 20), V(55, 35), V(30, 35), V(12, 38), V(30, 20)};
  int i = 0;
  for (const V& p : beacon_xy) o.beacons.push_back({"office-b" + std::to_string(++i), p});
  return o;
}

}  // namespace

const OfficeLayout& BuiltInOffice() {
  static const OfficeLayout* office = new OfficeLayout(Build());
  return *office;
}

int CountWallCrossings(const OfficeLayout& office, const V& a, const V& b) {
  int n = 0;
  for (const Segment& w : office.walls) n += map::SegmentsIntersect(a, b, w.a, w.b) ? 1 : 0;
  return n;
}

map::FloorMap OfficeFloorMap(double resolution_m) {
  const OfficeLayout& office = BuiltInOffice();
  map::FloorMap m;
  m.id = "office";
  m.image_file = "office.png";
  m.resolution_m = resolution_m;
  m.declination_deg = -5.6;  // the simulator's default site
  m.field_ut = 42.0;
  m.dip_deg = 46.0;
  m.walls = office.walls;
  for (auto [a, b] : office.edges) m.paths.push_back({office.nodes[a], office.nodes[b]});
  for (const SimBeacon& b : office.beacons) {
    m.beacons.push_back({b.id, b.xy_m, 0, b.tx_power_dbm, b.path_loss_exponent});
  }
  m.initial_poses.push_back({office.nodes[office.lap[0]], 2.0, false, 0});
  const int cols = static_cast<int>(std::lround(office.width_m / resolution_m));
  const int rows = static_cast<int>(std::lround(office.height_m / resolution_m));
  m.image = cv::Mat(rows, cols, CV_8UC1, cv::Scalar(254));  // free
  const int thickness = std::max(1, static_cast<int>(std::lround(0.15 / resolution_m)));
  for (const map::Segment& w : m.walls) {
    auto px = [&](const Eigen::Vector2d& p) {
      return cv::Point(static_cast<int>(std::lround(p.x() / resolution_m)),
                       static_cast<int>(std::lround(rows - p.y() / resolution_m)));
    };
    cv::line(m.image, px(w.a), px(w.b), cv::Scalar(0), thickness);
  }
  return m;
}

}  // namespace headway::sim
