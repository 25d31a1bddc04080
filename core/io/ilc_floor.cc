#include "core/io/ilc_floor.h"

#include "core/io/image.h"

#include "opencv2/imgproc.hpp"

#include <cmath>
#include <filesystem>

#include "absl/strings/str_cat.h"
#include "core/io/json.h"
#include "core/map/extraction.h"
#include "opencv2/imgcodecs.hpp"

namespace headway::io {
namespace {

// lon/lat (deg) -> map metres. From georef.json: a similarity of the local
// east/north plane. Without it, ILC's own convention (the data README):
// floor_info's extent is the spherical Web Mercator extent of the GeoJSON's
// bounding box, scaled, with the box's south-west corner at the origin.
struct GeoTransform {
  bool mercator = false;
  double lon0 = 0, lat0 = 0, m_lon = 0, m_lat = 0, theta_ccw_rad = 0, scale = 1, tx = 0, ty = 0;
  double kx = 1, ky = 1;  // mercator: map metres per Mercator metre
  static double MercatorX(double lon) { return kEarthRadiusM * lon * M_PI / 180; }
  static double MercatorY(double lat) {
    return kEarthRadiusM * std::log(std::tan(M_PI / 4 + lat * M_PI / 360));
  }
  Eigen::Vector2d Apply(double lon, double lat) const {
    if (mercator) {
      return {(MercatorX(lon) - MercatorX(lon0)) * kx, (MercatorY(lat) - MercatorY(lat0)) * ky};
    }
    const double e = (lon - lon0) * m_lon, n = (lat - lat0) * m_lat;
    const double c = std::cos(theta_ccw_rad), s = std::sin(theta_ccw_rad);
    return {scale * (c * e - s * n) + tx, scale * (s * e + c * n) + ty};
  }
  static constexpr double kEarthRadiusM = 6378137;
};

// The outer rings of a GeoJSON file's polygons, unplaced (lon, lat), with
// their feature index.
struct GeoRings {
  std::vector<std::vector<Eigen::Vector2d>> rings;
  std::vector<int> feature;
  int features = 0;
};

absl::Status ReadRing(const JsonValue& ring, const std::string& origin,
                      std::vector<Eigen::Vector2d>* out) {
  if (ring.kind_case() != JsonValue::kListValue) {
    return absl::InvalidArgumentError(absl::StrCat(origin, ": polygon ring is not a list"));
  }
  for (const JsonValue& p : ring.list_value().values()) {
    if (p.kind_case() != JsonValue::kListValue || p.list_value().values_size() < 2 ||
        p.list_value().values(0).kind_case() != JsonValue::kNumberValue ||
        p.list_value().values(1).kind_case() != JsonValue::kNumberValue) {
      return absl::InvalidArgumentError(absl::StrCat(origin, ": bad coordinate in polygon"));
    }
    const double lon = p.list_value().values(0).number_value();
    const double lat = p.list_value().values(1).number_value();
    if (!(std::abs(lon) <= 180 && std::abs(lat) < 90)) {
      return absl::InvalidArgumentError(
          absl::StrCat(origin, ": coordinate (", lon, ", ", lat, ") is not lon/lat in degrees"));
    }
    out->emplace_back(lon, lat);
  }
  return absl::OkStatus();
}

absl::StatusOr<GeoRings> ReadGeoRings(const std::string& geojson_path) {
  absl::StatusOr<JsonValue> geo = ReadJsonFile(geojson_path);
  if (!geo.ok()) return geo.status();
  const JsonValue* features = JsonMember(*geo, "features");
  if (features == nullptr || features->kind_case() != JsonValue::kListValue) {
    return absl::InvalidArgumentError(absl::StrCat(geojson_path, ": no 'features' list"));
  }
  GeoRings out;
  for (const JsonValue& feature : features->list_value().values()) {
    ++out.features;
    const JsonValue* type = JsonPath(feature, {"geometry", "type"});
    const JsonValue* coords = JsonPath(feature, {"geometry", "coordinates"});
    if (!type || !coords || coords->kind_case() != JsonValue::kListValue) {
      return absl::InvalidArgumentError(absl::StrCat(geojson_path, ": feature without geometry"));
    }
    std::vector<const JsonValue*> polygons;
    if (type->string_value() == "Polygon") {
      polygons.push_back(coords);
    } else if (type->string_value() == "MultiPolygon") {
      for (const JsonValue& p : coords->list_value().values()) polygons.push_back(&p);
    } else {
      continue;  // points and lines carry no area
    }
    for (const JsonValue* poly : polygons) {
      if (poly->kind_case() != JsonValue::kListValue || poly->list_value().values_size() == 0) {
        return absl::InvalidArgumentError(absl::StrCat(geojson_path, ": empty polygon"));
      }
      std::vector<Eigen::Vector2d> ring;
      absl::Status s = ReadRing(poly->list_value().values(0), geojson_path, &ring);
      if (!s.ok()) return s;
      out.rings.push_back(std::move(ring));
      out.feature.push_back(out.features - 1);
    }
  }
  return out;
}

// The GeoJSON's polygons in the map frame (georef.json, else the Web
// Mercator extent), the floor's name and north from georef.json.
absl::Status PlacePolygons(const std::string& dir, IlcFloor* floor) {
  namespace fs = std::filesystem;
  const std::string geojson_path = (fs::path(dir) / "geojson_map.json").string();
  const std::string georef_path = (fs::path(dir) / "georef.json").string();
  GeoTransform t;
  if (fs::exists(georef_path)) {
    absl::StatusOr<JsonValue> georef = ReadJsonFile(georef_path);
    if (!georef.ok()) return georef.status();
    absl::StatusOr<double> rot = JsonNumber(*georef, {"rotation_deg"}, georef_path);
    if (!rot.ok()) return rot.status();
    floor->rotation_deg = *rot;
    floor->georef = "georef.json";
    if (const JsonValue* name = JsonMember(*georef, "floor");
        name && name->kind_case() == JsonValue::kStringValue) {
      floor->name = name->string_value();
    }
    double* fields[] = {&t.lon0,          &t.lat0,  &t.m_lon, &t.m_lat,
                        &t.theta_ccw_rad, &t.scale, &t.tx,    &t.ty};
    const char* keys[] = {"lon0", "lat0", "m_lon", "m_lat", "theta_ccw_deg", "scale", "tx", "ty"};
    for (int i = 0; i < 8; ++i) {
      absl::StatusOr<double> v = JsonNumber(*georef, {"transform", keys[i]}, georef_path);
      if (!v.ok()) return v.status();
      *fields[i] = *v;
    }
    t.theta_ccw_rad *= M_PI / 180.0;
    floor->has_georef = true;
  }
  if (!fs::exists(geojson_path)) return absl::OkStatus();
  absl::StatusOr<GeoRings> geo = ReadGeoRings(geojson_path);
  if (!geo.ok()) return geo.status();
  floor->geojson_features = geo->features;
  if (geo->rings.empty()) return absl::OkStatus();
  if (!floor->has_georef) {
    Eigen::Vector2d lo(1e9, 1e9), hi(-1e9, -1e9);
    for (const auto& ring : geo->rings) {
      for (const Eigen::Vector2d& p : ring) lo = lo.cwiseMin(p), hi = hi.cwiseMax(p);
    }
    t.mercator = true;
    t.lon0 = lo.x();
    t.lat0 = lo.y();
    const double mx = GeoTransform::MercatorX(hi.x()) - GeoTransform::MercatorX(lo.x());
    const double my = GeoTransform::MercatorY(hi.y()) - GeoTransform::MercatorY(lo.y());
    if (!(mx > 1 && my > 1)) {
      return absl::InvalidArgumentError(
          absl::StrCat(geojson_path, ": the polygons span less than a metre; cannot place them"));
    }
    t.kx = floor->width_m / mx;
    t.ky = floor->height_m / my;
    floor->georef = "mercator-extent";
    floor->has_georef = true;
  }
  for (size_t i = 0; i < geo->rings.size(); ++i) {
    std::vector<Eigen::Vector2d> ring;
    ring.reserve(geo->rings[i].size());
    for (const Eigen::Vector2d& p : geo->rings[i]) ring.push_back(t.Apply(p.x(), p.y()));
    floor->polygons_m.push_back(std::move(ring));
    floor->polygon_feature.push_back(geo->feature[i]);
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<IlcFloor> ReadIlcFloor(const std::string& dir) {
  namespace fs = std::filesystem;
  IlcFloor floor;
  // The site's and the floor's folders ("site1/F1") name it, unless
  // georef.json does.
  const fs::path leaf = fs::path(dir).lexically_normal().filename().empty()
                            ? fs::path(dir).lexically_normal().parent_path()
                            : fs::path(dir).lexically_normal();
  floor.name = leaf.filename().string();
  if (!leaf.parent_path().filename().empty())
    floor.name = (leaf.parent_path().filename() / leaf.filename()).string();
  const std::string info_path = (fs::path(dir) / "floor_info.json").string();
  absl::StatusOr<JsonValue> info = ReadJsonFile(info_path);
  if (!info.ok()) return info.status();
  absl::StatusOr<double> w = JsonNumber(*info, {"map_info", "width"}, info_path);
  absl::StatusOr<double> h = JsonNumber(*info, {"map_info", "height"}, info_path);
  if (!w.ok()) return w.status();
  if (!h.ok()) return h.status();
  if (!(*w > 0 && *h > 0)) {
    return absl::InvalidArgumentError(absl::StrCat(info_path, ": width and height must be > 0"));
  }
  floor.width_m = *w;
  floor.height_m = *h;

  const std::string image_path = (fs::path(dir) / "floor_image.png").string();
  if (!fs::exists(image_path)) return absl::NotFoundError(absl::StrCat(image_path, ": missing"));
  absl::StatusOr<cv::Mat> image = ReadImageFile(image_path, cv::IMREAD_COLOR);
  if (!image.ok())
    return absl::InvalidArgumentError(absl::StrCat(dir, ": ", image.status().message()));
  floor.image = *std::move(image);

  // A floor whose polygons cannot be placed still has its traces: they get
  // the heading and step figures, and the map says why there is none.
  if (absl::Status st = PlacePolygons(dir, &floor); !st.ok()) {
    floor.polygons_m.clear();
    floor.polygon_feature.clear();
    floor.map_error = std::string(st.message());
  }
  return floor;
}

absl::StatusOr<map::FloorMap> ImportIlcFloor(const std::string& dir, double resolution_m,
                                             bool with_paths) {
  absl::StatusOr<IlcFloor> floor = ReadIlcFloor(dir);
  if (!floor.ok()) return floor.status();
  return FloorMapFromIlc(*floor, resolution_m, with_paths);
}

absl::StatusOr<map::FloorMap> FloorMapFromIlc(const IlcFloor& floor, double resolution_m,
                                              bool with_paths) {
  if (!floor.has_georef || floor.polygons_m.empty()) {
    return absl::FailedPreconditionError(
        absl::StrCat(floor.name, ": ",
                     floor.map_error.empty() ? "need geojson_map.json with polygons to build a map"
                                             : floor.map_error));
  }
  if (!(resolution_m >= 0.02 && resolution_m <= 1)) {
    return absl::InvalidArgumentError("resolution_m must be in [0.02, 1]");
  }
  map::FloorMap m;
  m.id = floor.name;
  std::replace(m.id.begin(), m.id.end(), '/', '_');
  m.image_file = m.id + ".png";
  m.resolution_m = resolution_m;
  m.north_rotation_deg = floor.rotation_deg;
  const int cols = static_cast<int>(std::ceil(floor.width_m / resolution_m));
  const int rows = static_cast<int>(std::ceil(floor.height_m / resolution_m));
  m.image = cv::Mat(rows, cols, CV_8UC1, cv::Scalar(205));  // unknown outside the building
  auto px = [&](const Eigen::Vector2d& p) {
    return cv::Point(static_cast<int>(std::lround(p.x() / resolution_m)),
                     static_cast<int>(std::lround(rows - p.y() / resolution_m)));
  };
  for (size_t i = 0; i < floor.polygons_m.size(); ++i) {
    const auto& ring = floor.polygons_m[i];
    std::vector<cv::Point> poly;
    for (const Eigen::Vector2d& p : ring) poly.push_back(px(p));
    const std::vector<std::vector<cv::Point>> polys = {poly};
    cv::fillPoly(m.image, polys, cv::Scalar(floor.polygon_feature[i] == 0 ? 254 : 0));
    for (size_t k = 0; k + 1 < ring.size(); ++k) {
      if ((ring[k + 1] - ring[k]).norm() > 1e-6) m.walls.push_back({ring[k], ring[k + 1]});
    }
  }
  if (with_paths) {
    map::ExtractionSettings settings;
    settings.min_path_length_m = kIlcMinPathLengthM;
    absl::StatusOr<map::Extraction> x = map::ExtractWallsAndPaths(m, settings);
    if (!x.ok()) return x.status();
    m.paths = x->paths;
  }
  return m;
}

}  // namespace headway::io
