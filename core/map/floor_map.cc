#include "core/map/floor_map.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <optional>
#include <utility>

#include "Eigen/Geometry"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/io/image.h"
#include "core/io/json.h"
#include "core/io/yaml.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace headway::map {
namespace {

namespace fs = std::filesystem;
using io::YamlNode;

absl::Status At(const std::string& path, const YamlNode& n, const std::string& why) {
  return absl::InvalidArgumentError(absl::StrCat(path, ":", n.line, ": ", why));
}

absl::Status Number(const std::string& path, const YamlNode& n, const std::string& key,
                    double* out) {
  if (!n.IsScalar() || !absl::SimpleAtod(n.scalar, out) || !std::isfinite(*out)) {
    return At(path, n, absl::StrCat(key, ": expected a number"));
  }
  return absl::OkStatus();
}

// A floor number: an integer, |floor| <= 1000 (what a cast to int can hold
// with room for differences).
absl::Status Floor(const std::string& path, const YamlNode& n, int* out) {
  double d;
  if (absl::Status s = Number(path, n, "floor", &d); !s.ok()) return s;
  if (!(std::abs(d) <= 1000) || d != std::floor(d)) {
    return At(path, n, "floor: expected an integer in [-1000, 1000]");
  }
  *out = static_cast<int>(d);
  return absl::OkStatus();
}

// A list item's x and y keys, m (`missing` when either is absent).
absl::Status ItemXy(const std::string& path, const YamlNode& item, const std::string& missing,
                    Eigen::Vector2d* xy) {
  const YamlNode* x = item.Find("x");
  const YamlNode* y = item.Find("y");
  if (!x || !y) return At(path, item, missing);
  if (absl::Status s = Number(path, *x, "x", &xy->x()); !s.ok()) return s;
  return Number(path, *y, "y", &xy->y());
}

absl::Status Segments(const std::string& path, const YamlNode* list, const std::string& key,
                      std::vector<Segment>* out) {
  if (list == nullptr || list->kind == YamlNode::Kind::kNull) return absl::OkStatus();
  if (list->kind != YamlNode::Kind::kSeq)
    return At(path, *list, key + ": expected a list of [x0, y0, x1, y1]");
  for (const YamlNode& item : list->seq) {
    if (item.kind != YamlNode::Kind::kSeq || item.seq.size() != 4) {
      return At(path, item, key + ": each entry must be [x0, y0, x1, y1] in metres");
    }
    double v[4];
    for (int i = 0; i < 4; ++i) {
      if (absl::Status s = Number(path, item.seq[i], key, &v[i]); !s.ok()) return s;
    }
    out->push_back({Eigen::Vector2d(v[0], v[1]), Eigen::Vector2d(v[2], v[3])});
  }
  return absl::OkStatus();
}

}  // namespace

double FloorMap::Occupancy(const Eigen::Vector2d& xy) const {
  const int col = static_cast<int>(std::floor((xy.x() - origin_m.x()) / resolution_m));
  const int row =
      image.rows - 1 - static_cast<int>(std::floor((xy.y() - origin_m.y()) / resolution_m));
  if (col < 0 || row < 0 || col >= image.cols || row >= image.rows) return -1;
  const double v = image.at<uint8_t>(row, col);
  return negate ? v / 255.0 : (255.0 - v) / 255.0;
}

absl::StatusOr<FloorMap> LoadFloorMap(const std::string& path) {
  absl::StatusOr<YamlNode> root = io::ReadYamlFile(path);
  if (!root.ok()) return root.status();
  if (root->kind != YamlNode::Kind::kMap) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a map descriptor (expected keys)"));
  }
  FloorMap m;
  m.id = fs::path(path).stem().string();
  const YamlNode* image = root->Find("image");
  if (!image || !image->IsScalar() || image->scalar.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": missing 'image'"));
  }
  m.image_file = image->scalar;
  const YamlNode* res = root->Find("resolution");
  if (!res) return absl::InvalidArgumentError(absl::StrCat(path, ": missing 'resolution' (m/px)"));
  if (absl::Status s = Number(path, *res, "resolution", &m.resolution_m); !s.ok()) return s;
  if (!(m.resolution_m > 1e-4 && m.resolution_m < 10)) {
    return At(path, *res, "resolution must be in (0.0001, 10) m/px");
  }
  if (const YamlNode* o = root->Find("origin")) {
    if (o->kind != YamlNode::Kind::kSeq || o->seq.size() < 2)
      return At(path, *o, "origin: expected [x, y, yaw]");
    double v[3] = {0, 0, 0};
    for (size_t i = 0; i < std::min<size_t>(3, o->seq.size()); ++i) {
      if (absl::Status s = Number(path, o->seq[i], "origin", &v[i]); !s.ok()) return s;
    }
    if (v[2] != 0) return At(path, *o, "origin yaw must be 0 (rotated maps are not supported)");
    m.origin_m = Eigen::Vector2d(v[0], v[1]);
  }
  if (const YamlNode* n = root->Find("negate"))
    m.negate = n->IsScalar() && (n->scalar == "1" || n->scalar == "true");
  if (const YamlNode* t = root->Find("occupied_thresh")) {
    if (absl::Status s = Number(path, *t, "occupied_thresh", &m.occupied_thresh); !s.ok()) return s;
  }
  if (const YamlNode* t = root->Find("free_thresh")) {
    if (absl::Status s = Number(path, *t, "free_thresh", &m.free_thresh); !s.ok()) return s;
  }
  if (!(0 <= m.free_thresh && m.free_thresh < m.occupied_thresh && m.occupied_thresh <= 1)) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": need 0 <= free_thresh < occupied_thresh <= 1"));
  }
  if (const YamlNode* h = root->Find("headway")) {
    if (h->kind != YamlNode::Kind::kMap) return At(path, *h, "headway: expected a mapping");
    if (const YamlNode* v = h->Find("map_id"); v && v->IsScalar()) m.id = v->scalar;
    if (const YamlNode* v = h->Find("venue"); v && v->IsScalar()) m.venue = v->scalar;
    if (const YamlNode* v = h->Find("floor")) {
      if (absl::Status s = Floor(path, *v, &m.floor); !s.ok()) return s;
    }
    if (const YamlNode* v = h->Find("north_rotation_deg")) {
      if (absl::Status s = Number(path, *v, "north_rotation_deg", &m.north_rotation_deg); !s.ok())
        return s;
    }
    if (const YamlNode* v = h->Find("declination_deg")) {
      if (absl::Status s = Number(path, *v, "declination_deg", &m.declination_deg); !s.ok())
        return s;
    }
    if (const YamlNode* v = h->Find("field_ut")) {
      if (absl::Status s = Number(path, *v, "field_ut", &m.field_ut); !s.ok()) return s;
      if (!(m.field_ut >= 0 && m.field_ut <= 100)) {
        return At(path, *v, "field_ut: must be in [0, 100] (uT; 0 = unknown)");
      }
    }
    if (const YamlNode* v = h->Find("dip_deg")) {
      if (absl::Status s = Number(path, *v, "dip_deg", &m.dip_deg); !s.ok()) return s;
      if (!(std::abs(m.dip_deg) <= 90)) return At(path, *v, "dip_deg: must be in [-90, 90]");
    }
    if (absl::Status s = Segments(path, h->Find("walls"), "walls", &m.walls); !s.ok()) return s;
    if (const YamlNode* g = h->Find("walls_geojson"); g && g->IsScalar()) {
      absl::StatusOr<std::vector<Segment>> more =
          ReadGeoJsonSegments((fs::path(path).parent_path() / g->scalar).string());
      if (!more.ok()) return At(path, *g, std::string(more.status().message()));
      m.walls.insert(m.walls.end(), more->begin(), more->end());
    }
    if (const YamlNode* g = h->Find("paths_geojson"); g && g->IsScalar()) {
      absl::StatusOr<std::vector<Segment>> more =
          ReadGeoJsonSegments((fs::path(path).parent_path() / g->scalar).string());
      if (!more.ok()) return At(path, *g, std::string(more.status().message()));
      m.paths.insert(m.paths.end(), more->begin(), more->end());
    }
    if (absl::Status s = Segments(path, h->Find("paths"), "paths", &m.paths); !s.ok()) return s;
    if (const YamlNode* b = h->Find("beacons"); b && b->kind == YamlNode::Kind::kSeq) {
      for (const YamlNode& item : b->seq) {
        MapBeacon beacon;
        beacon.floor = m.floor;  // unless it says otherwise: its ranges assume a floor
        const YamlNode* id = item.Find("id");
        if (!id || !id->IsScalar()) return At(path, item, "beacons: each needs id, x, y");
        beacon.id = id->scalar;
        if (absl::Status s = ItemXy(path, item, "beacons: each needs id, x, y", &beacon.xy_m);
            !s.ok())
          return s;
        if (const YamlNode* v = item.Find("floor")) {
          if (absl::Status s = Floor(path, *v, &beacon.floor); !s.ok()) return s;
        }
        if (const YamlNode* v = item.Find("tx_power_dbm")) {
          if (absl::Status s = Number(path, *v, "tx_power_dbm", &beacon.tx_power_dbm); !s.ok())
            return s;
        }
        if (const YamlNode* v = item.Find("path_loss_exponent")) {
          if (absl::Status s = Number(path, *v, "path_loss_exponent", &beacon.path_loss_exponent);
              !s.ok())
            return s;
        }
        m.beacons.push_back(beacon);
      }
    }
    if (const YamlNode* t = h->Find("transitions"); t && t->kind == YamlNode::Kind::kSeq) {
      for (const YamlNode& item : t->seq) {
        Transition tr;
        if (absl::Status s = ItemXy(path, item, "transitions: each needs x, y", &tr.xy_m); !s.ok())
          return s;
        if (const YamlNode* k = item.Find("kind"); k && k->IsScalar()) tr.kind = k->scalar;
        if (const YamlNode* i = item.Find("id"); i && i->IsScalar()) tr.id = i->scalar;
        m.transitions.push_back(tr);
      }
    }
    if (const YamlNode* p = h->Find("initial_poses"); p && p->kind == YamlNode::Kind::kSeq) {
      for (const YamlNode& item : p->seq) {
        InitialPoseHint hint;
        if (absl::Status s = ItemXy(path, item, "initial_poses: each needs x, y", &hint.xy_m);
            !s.ok())
          return s;
        if (const YamlNode* v = item.Find("radius_m")) {
          if (absl::Status s = Number(path, *v, "radius_m", &hint.radius_m); !s.ok()) return s;
        }
        if (const YamlNode* v = item.Find("heading_deg")) {
          if (absl::Status s = Number(path, *v, "heading_deg", &hint.heading_deg); !s.ok())
            return s;
          hint.has_heading = true;
        }
        m.initial_poses.push_back(hint);
      }
    }
  }
  const fs::path image_path = fs::path(path).parent_path() / m.image_file;
  if (!fs::exists(image_path)) {
    return At(path, *image,
              absl::StrCat("image '", m.image_file, "' not found (", image_path.string(), ")"));
  }
  absl::StatusOr<cv::Mat> img = io::ReadImageFile(image_path.string(), cv::IMREAD_GRAYSCALE);
  if (!img.ok()) return At(path, *image, std::string(img.status().message()));
  m.image = *std::move(img);
  if (m.image.cols < 2 || m.image.rows < 2) return At(path, *image, "the image is empty");
  if (absl::Status s = CheckFloorExtent(m); !s.ok())
    return absl::InvalidArgumentError(absl::StrCat(path, ": ", s.message()));
  return m;
}

absl::Status CheckFloorExtent(const FloorMap& m) {
  Eigen::AlignedBox2d box;
  if (!m.image.empty()) {
    box.extend(m.origin_m);
    box.extend(m.origin_m + Eigen::Vector2d(m.width_m(), m.height_m()));
  }
  for (const auto* segments : {&m.walls, &m.paths})
    for (const Segment& seg : *segments) box.extend(seg.a).extend(seg.b);
  for (const MapBeacon& b : m.beacons) box.extend(b.xy_m);
  for (const Transition& t : m.transitions) box.extend(t.xy_m);
  for (const InitialPoseHint& h : m.initial_poses) box.extend(h.xy_m);
  if (box.isEmpty()) return absl::OkStatus();
  const Eigen::Vector2d size = box.sizes();
  if (size.maxCoeff() <= kMaxFloorSpanM) return absl::OkStatus();
  return absl::InvalidArgumentError(absl::StrFormat(
      "the image, walls, paths, beacons, transitions and start poses span %.0f x %.0f m "
      "(x %.0f..%.0f, y %.0f..%.0f); a floor is at most %.0f m on a side: metres mixed with "
      "UTM or another frame?",
      size.x(), size.y(), box.min().x(), box.max().x(), box.min().y(), box.max().y(),
      kMaxFloorSpanM));
}

absl::Status SaveFloorMap(const FloorMap& m, const std::string& path, bool write_image) {
  std::string out = absl::StrCat(
      "# headway map descriptor: ROS map_server keys plus a 'headway' section (maps/README.md)\n",
      "image: ", m.image_file, "\n", absl::StrFormat("resolution: %g\n", m.resolution_m),
      absl::StrFormat("origin: [%g, %g, 0.0]\n", m.origin_m.x(), m.origin_m.y()),
      "negate: ", m.negate ? 1 : 0, "\n",
      absl::StrFormat("occupied_thresh: %g\n", m.occupied_thresh),
      absl::StrFormat("free_thresh: %g\n", m.free_thresh), "headway:\n  map_id: ", m.id, "\n",
      "  floor: ", m.floor, "\n", m.venue.empty() ? "" : absl::StrCat("  venue: ", m.venue, "\n"),
      absl::StrFormat("  north_rotation_deg: %g\n", m.north_rotation_deg),
      absl::StrFormat("  declination_deg: %g\n", m.declination_deg),
      absl::StrFormat("  field_ut: %g\n  dip_deg: %g\n", m.field_ut, m.dip_deg));
  for (const auto& [key, list] :
       {std::pair<const char*, const std::vector<Segment>*>{"walls", &m.walls},
        {"paths", &m.paths}}) {
    absl::StrAppend(&out, "  ", key, ":", list->empty() ? " []\n" : "\n");
    for (const Segment& s : *list) {
      absl::StrAppend(
          &out, absl::StrFormat("    - [%g, %g, %g, %g]\n", s.a.x(), s.a.y(), s.b.x(), s.b.y()));
    }
  }
  absl::StrAppend(&out, "  beacons:", m.beacons.empty() ? " []\n" : "\n");
  for (const MapBeacon& b : m.beacons) {
    absl::StrAppend(&out,
                    absl::StrFormat("    - id: %s\n      x: %g\n      y: %g\n      floor: %d\n"
                                    "      tx_power_dbm: %g\n      path_loss_exponent: %g\n",
                                    b.id, b.xy_m.x(), b.xy_m.y(), b.floor, b.tx_power_dbm,
                                    b.path_loss_exponent));
  }
  if (!m.transitions.empty()) absl::StrAppend(&out, "  transitions:\n");
  for (const Transition& t : m.transitions) {
    absl::StrAppend(&out, absl::StrFormat("    - x: %g\n      y: %g\n", t.xy_m.x(), t.xy_m.y()));
    if (!t.kind.empty()) absl::StrAppend(&out, "      kind: ", t.kind, "\n");
    if (!t.id.empty()) absl::StrAppend(&out, "      id: ", t.id, "\n");
  }
  absl::StrAppend(&out, "  initial_poses:", m.initial_poses.empty() ? " []\n" : "\n");
  for (const InitialPoseHint& h : m.initial_poses) {
    absl::StrAppend(&out, absl::StrFormat("    - x: %g\n      y: %g\n      radius_m: %g\n",
                                          h.xy_m.x(), h.xy_m.y(), h.radius_m));
    if (h.has_heading)
      absl::StrAppend(&out, absl::StrFormat("      heading_deg: %g\n", h.heading_deg));
  }
  std::ofstream f(path);
  f << out;
  f.close();
  if (!f) return absl::PermissionDeniedError(absl::StrCat(path, ": cannot write"));
  if (write_image) {
    const std::string image_path = (fs::path(path).parent_path() / m.image_file).string();
    if (!cv::imwrite(image_path, m.image)) {
      return absl::PermissionDeniedError(absl::StrCat(image_path, ": cannot write"));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<Segment>> ReadGeoJsonSegments(const std::string& path) {
  absl::StatusOr<io::JsonValue> doc = io::ReadJsonFile(path);
  if (!doc.ok()) return doc.status();
  const io::JsonValue* features = io::JsonMember(*doc, "features");
  if (!features || features->kind_case() != io::JsonValue::kListValue) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a GeoJSON FeatureCollection"));
  }
  // A million points in all, as for IMDF venues; a ring's self-crossing
  // test is quadratic in its points, so one ring has at most 20,000.
  constexpr size_t kMaxPoints = 1'000'000, kMaxRingPoints = 20'000;
  size_t total_points = 0;
  std::vector<Segment> walls;
  int index = 0;
  for (const io::JsonValue& f : features->list_value().values()) {
    const std::string where = absl::StrCat(path, ": feature ", index++);
    const io::JsonValue* type = io::JsonPath(f, {"geometry", "type"});
    const io::JsonValue* coords = io::JsonPath(f, {"geometry", "coordinates"});
    if (!type || !coords || coords->kind_case() != io::JsonValue::kListValue) {
      return absl::InvalidArgumentError(absl::StrCat(where, ": no geometry"));
    }
    // Reads a list of [x, y] points.
    auto points = [&](const io::JsonValue& list,
                      std::vector<Eigen::Vector2d>* out) -> absl::Status {
      if (list.kind_case() != io::JsonValue::kListValue)
        return absl::InvalidArgumentError(where + ": bad coordinates");
      for (const io::JsonValue& p : list.list_value().values()) {
        if (p.kind_case() != io::JsonValue::kListValue || p.list_value().values_size() < 2 ||
            p.list_value().values(0).kind_case() != io::JsonValue::kNumberValue ||
            p.list_value().values(1).kind_case() != io::JsonValue::kNumberValue) {
          return absl::InvalidArgumentError(where + ": a coordinate is not [x, y]");
        }
        if (++total_points > kMaxPoints)
          return absl::InvalidArgumentError(
              absl::StrCat(where, ": more than ", kMaxPoints, " points in the file"));
        out->emplace_back(p.list_value().values(0).number_value(),
                          p.list_value().values(1).number_value());
      }
      if (out->size() < 2) return absl::InvalidArgumentError(where + ": fewer than two points");
      return absl::OkStatus();
    };
    auto add_line = [&](const std::vector<Eigen::Vector2d>& pts) {
      for (size_t k = 0; k + 1 < pts.size(); ++k) {
        if ((pts[k + 1] - pts[k]).norm() > 1e-9) walls.push_back({pts[k], pts[k + 1]});
      }
    };
    auto add_ring = [&](const std::vector<Eigen::Vector2d>& ring) -> absl::Status {
      if (ring.size() < 4)
        return absl::InvalidArgumentError(where + ": a polygon ring needs >= 4 points");
      if (ring.size() > kMaxRingPoints)
        return absl::InvalidArgumentError(absl::StrCat(where, ": a polygon ring of ", ring.size(),
                                                       " points (at most ", kMaxRingPoints,
                                                       "): simplify the outline"));
      // Non-adjacent edges must not meet.
      const size_t n = ring.size() - 1;
      for (size_t a = 0; a < n; ++a) {
        for (size_t b = a + 2; b < n; ++b) {
          if (a == 0 && b == n - 1) continue;  // they share the closing vertex
          if (SegmentsIntersect(ring[a], ring[a + 1], ring[b], ring[b + 1])) {
            return absl::InvalidArgumentError(
                absl::StrCat(where, ": self-intersecting polygon (edges ", a, " and ", b, ")"));
          }
        }
      }
      add_line(ring);
      return absl::OkStatus();
    };
    const std::string& t = type->string_value();
    const auto& c = coords->list_value().values();
    if (t == "LineString") {
      std::vector<Eigen::Vector2d> pts;
      if (absl::Status s = points(*coords, &pts); !s.ok()) return s;
      add_line(pts);
    } else if (t == "MultiLineString" || t == "Polygon") {
      for (const io::JsonValue& part : c) {
        std::vector<Eigen::Vector2d> pts;
        if (absl::Status s = points(part, &pts); !s.ok()) return s;
        if (t == "Polygon") {
          if (absl::Status s = add_ring(pts); !s.ok()) return s;
        } else {
          add_line(pts);
        }
      }
    } else if (t == "MultiPolygon") {
      for (const io::JsonValue& poly : c) {
        if (poly.kind_case() != io::JsonValue::kListValue)
          return absl::InvalidArgumentError(where + ": bad polygon");
        for (const io::JsonValue& ring : poly.list_value().values()) {
          std::vector<Eigen::Vector2d> pts;
          if (absl::Status s = points(ring, &pts); !s.ok()) return s;
          if (absl::Status s = add_ring(pts); !s.ok()) return s;
        }
      }
    } else {
      return absl::InvalidArgumentError(
          absl::StrCat(where, ": geometry '", t, "' carries no walls"));
    }
  }
  if (walls.empty()) return absl::InvalidArgumentError(absl::StrCat(path, ": no walls"));
  return walls;
}

cv::Mat RenderFloorMap(const FloorMap& m, double px_per_m) {
  cv::Mat grey, img;
  const cv::Size size(std::max(1, static_cast<int>(m.width_m() * px_per_m)),
                      std::max(1, static_cast<int>(m.height_m() * px_per_m)));
  cv::resize(m.image, grey, size, 0, 0, cv::INTER_AREA);
  cv::cvtColor(grey, img, cv::COLOR_GRAY2BGR);
  img.convertTo(img, CV_8UC3, 0.6, 100);
  auto px = [&](const Eigen::Vector2d& p) {
    return cv::Point(
        static_cast<int>(std::lround((p.x() - m.origin_m.x()) * px_per_m)),
        static_cast<int>(std::lround(size.height - (p.y() - m.origin_m.y()) * px_per_m)));
  };
  for (const Segment& w : m.walls) cv::line(img, px(w.a), px(w.b), {0, 0, 220}, 2, cv::LINE_AA);
  for (const Segment& p : m.paths) {
    cv::arrowedLine(img, px(p.a), px(p.b), {220, 80, 0}, 2, cv::LINE_AA, 0,
                    std::min(0.3, 20.0 / std::max(1.0, cv::norm(px(p.b) - px(p.a)))));
  }
  for (const MapBeacon& b : m.beacons) {
    cv::circle(img, px(b.xy_m), 6, {0, 170, 0}, -1, cv::LINE_AA);
    cv::putText(img, b.id, px(b.xy_m) + cv::Point(8, -8), cv::FONT_HERSHEY_SIMPLEX, 0.4,
                {0, 120, 0}, 1, cv::LINE_AA);
  }
  for (const InitialPoseHint& h : m.initial_poses) {
    cv::circle(img, px(h.xy_m), static_cast<int>(h.radius_m * px_per_m), {200, 0, 200}, 2,
               cv::LINE_AA);
  }
  return img;
}

}  // namespace headway::map
