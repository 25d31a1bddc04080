#include "core/map/extraction.h"

#include <algorithm>
#include <cmath>

#include "opencv2/imgproc.hpp"

namespace headway::map {
namespace {

constexpr double kPi = 3.14159265358979323846;

// Zhang-Suen thinning of a 0/255 mask to a one-pixel skeleton.
cv::Mat Thin(const cv::Mat& mask) {
  cv::Mat img;
  cv::threshold(mask, img, 127, 1, cv::THRESH_BINARY);
  cv::copyMakeBorder(img, img, 1, 1, 1, 1, cv::BORDER_CONSTANT, 0);
  std::vector<cv::Point> remove;
  bool changed = true;
  while (changed) {
    changed = false;
    for (int pass = 0; pass < 2; ++pass) {
      remove.clear();
      for (int y = 1; y < img.rows - 1; ++y) {
        const uint8_t* up = img.ptr<uint8_t>(y - 1);
        const uint8_t* row = img.ptr<uint8_t>(y);
        const uint8_t* dn = img.ptr<uint8_t>(y + 1);
        for (int x = 1; x < img.cols - 1; ++x) {
          if (!row[x]) continue;
          const int p2 = up[x], p3 = up[x + 1], p4 = row[x + 1], p5 = dn[x + 1], p6 = dn[x],
                    p7 = dn[x - 1], p8 = row[x - 1], p9 = up[x - 1];
          const int b = p2 + p3 + p4 + p5 + p6 + p7 + p8 + p9;
          if (b < 2 || b > 6) continue;
          const int a = (!p2 && p3) + (!p3 && p4) + (!p4 && p5) + (!p5 && p6) + (!p6 && p7) +
                        (!p7 && p8) + (!p8 && p9) + (!p9 && p2);
          if (a != 1) continue;
          if (pass == 0 ? (p2 * p4 * p6 == 0 && p4 * p6 * p8 == 0)
                        : (p2 * p4 * p8 == 0 && p2 * p6 * p8 == 0)) {
            remove.emplace_back(x, y);
          }
        }
      }
      for (const cv::Point& p : remove) img.at<uint8_t>(p) = 0;
      changed = changed || !remove.empty();
    }
  }
  return img(cv::Rect(1, 1, mask.cols, mask.rows)) * 255;
}

std::vector<Segment> Hough(const cv::Mat& binary, double min_len_px, double gap_px) {
  std::vector<cv::Vec4i> lines;
  cv::HoughLinesP(binary, lines, 1, kPi / 180, std::max(8, static_cast<int>(min_len_px / 2)),
                  min_len_px, gap_px);
  std::vector<Segment> out;
  for (const cv::Vec4i& l : lines) {
    out.push_back({Eigen::Vector2d(l[0], l[1]), Eigen::Vector2d(l[2], l[3])});
  }
  return out;
}

// Refines path end points: thinning shortens ends and Hough stops early at
// junctions. An end moves along its line while the distance to the walls
// stays at the path's own half width (to the centre of a corridor's end or
// corner); then ends near the crossing point of two non-parallel paths snap
// to it (L-corners, T-junctions).
void RefineEnds(const cv::Mat& dist, std::vector<Segment>* paths) {
  auto d_at = [&](const Eigen::Vector2d& p) {
    const int x = static_cast<int>(std::lround(p.x())), y = static_cast<int>(std::lround(p.y()));
    if (x < 0 || y < 0 || x >= dist.cols || y >= dist.rows) return 0.0f;
    return dist.at<float>(y, x);
  };
  std::vector<double> half(paths->size(), 0);
  for (size_t i = 0; i < paths->size(); ++i) {
    Segment& s = (*paths)[i];
    const double len = (s.b - s.a).norm();
    if (len < 1) continue;
    std::vector<float> d;
    for (double t = 0; t <= len; t += 1) d.push_back(d_at(s.a + (s.b - s.a) * (t / len)));
    std::nth_element(d.begin(), d.begin() + d.size() / 2, d.end());
    half[i] = d[d.size() / 2];
    const Eigen::Vector2d u = (s.b - s.a) / len;
    for (Eigen::Vector2d* end : {&s.a, &s.b}) {
      const Eigen::Vector2d out = end == &s.a ? -u : u;
      int steps = 0;
      while (steps < 4 * half[i] && d_at(*end + out) >= half[i] - 1.0) {
        *end += out;
        ++steps;
      }
    }
  }
  for (size_t i = 0; i < paths->size(); ++i) {
    for (size_t j = 0; j < paths->size(); ++j) {
      if (i == j) continue;
      Segment& a = (*paths)[i];
      const Segment& b = (*paths)[j];
      const Eigen::Vector2d da = a.b - a.a, db = b.b - b.a;
      const double cross = da.x() * db.y() - da.y() * db.x();
      if (std::abs(cross) < std::sin(20 * kPi / 180) * da.norm() * db.norm()) continue;
      const Eigen::Vector2d w = b.a - a.a;
      const double t = (w.x() * db.y() - w.y() * db.x()) / cross;
      const Eigen::Vector2d x = a.a + t * da;
      // The crossing must lie on (or just past the end of) the other path.
      const double tb = (x - b.a).dot(db) / db.squaredNorm();
      if (tb < -0.05 || tb > 1.05) continue;
      const double snap = half[i] + half[j] + 3;
      if ((a.a - x).norm() < snap) a.a = x;
      if ((a.b - x).norm() < snap) a.b = x;
    }
  }
}

}  // namespace

bool ExtractionSettings::IsValid(std::string* error) const {
  if (!(open_m >= 0 && close_m >= 0 && min_path_length_m > 0 && min_wall_length_m > 0 &&
        hough_gap_m >= 0)) {
    *error = "lengths must be positive (open_m, close_m, hough_gap_m may be 0)";
  } else if (!(merge_angle_deg > 0 && merge_angle_deg < 45 && merge_offset_m >= 0)) {
    *error = "merge_angle_deg must be in (0, 45) and merge_offset_m >= 0";
  } else {
    return true;
  }
  return false;
}

std::vector<Segment> MergeCollinear(std::vector<Segment> segs, double angle_rad, double offset,
                                    double max_gap) {
  // Longest first; each segment absorbs the later ones that line up with it.
  // A pass is O(n^2); passes repeat until nothing merges (usually two).
  const double sin_max = std::sin(angle_rad);
  bool merged = true;
  while (merged) {
    merged = false;
    std::sort(segs.begin(), segs.end(), [](const Segment& a, const Segment& b) {
      return (a.b - a.a).squaredNorm() > (b.b - b.a).squaredNorm();
    });
    std::vector<bool> gone(segs.size(), false);
    for (size_t i = 0; i < segs.size(); ++i) {
      if (gone[i]) continue;
      for (size_t j = i + 1; j < segs.size(); ++j) {
        if (gone[j]) continue;
        const Eigen::Vector2d d = (segs[i].b - segs[i].a).normalized();
        const Eigen::Vector2d n(-d.y(), d.x());
        const Eigen::Vector2d e = (segs[j].b - segs[j].a).normalized();
        if (std::abs(d.x() * e.y() - d.y() * e.x()) > sin_max) continue;
        if (std::abs(n.dot(segs[j].a - segs[i].a)) > offset ||
            std::abs(n.dot(segs[j].b - segs[i].a)) > offset) {
          continue;
        }
        const double i1 = d.dot(segs[i].b - segs[i].a);
        double j0 = d.dot(segs[j].a - segs[i].a), j1 = d.dot(segs[j].b - segs[i].a);
        if (j0 > j1) std::swap(j0, j1);
        if (j0 > i1 + max_gap || j1 < -max_gap) continue;
        const Eigen::Vector2d a = segs[i].a;
        segs[i] = {a + std::min(0.0, j0) * d, a + std::max(i1, j1) * d};
        gone[j] = true;
        merged = true;
      }
    }
    std::vector<Segment> kept;
    for (size_t i = 0; i < segs.size(); ++i) {
      if (!gone[i]) kept.push_back(segs[i]);
    }
    segs = std::move(kept);
  }
  return segs;
}

absl::StatusOr<Extraction> ExtractWallsAndPaths(const FloorMap& map, const ExtractionSettings& s) {
  std::string error;
  if (!s.IsValid(&error)) return absl::InvalidArgumentError(error);
  if (map.image.empty() || map.image.type() != CV_8UC1) {
    return absl::InvalidArgumentError("map image must be 8-bit grey and non-empty");
  }
  const double res = map.resolution_m;
  Extraction out;
  // Free space by the map's own thresholds.
  cv::Mat free_mask;
  if (map.negate) {
    cv::threshold(map.image, free_mask, 255.0 * map.free_thresh, 255, cv::THRESH_BINARY_INV);
  } else {
    cv::threshold(map.image, free_mask, 255.0 * (1 - map.free_thresh), 255, cv::THRESH_BINARY);
  }
  auto morph = [&](double size_m, int op) {
    if (size_m <= 0) return;
    const int k = std::max(1, static_cast<int>(std::lround(size_m / res)));
    const cv::Mat element = cv::getStructuringElement(cv::MORPH_ELLIPSE, {2 * k + 1, 2 * k + 1});
    cv::morphologyEx(free_mask, free_mask, op, element);
  };
  morph(s.close_m, cv::MORPH_CLOSE);
  morph(s.open_m, cv::MORPH_OPEN);
  if (s.keep_largest_region) {
    cv::Mat labels, stats, centroids;
    const int n = cv::connectedComponentsWithStats(free_mask, labels, stats, centroids, 8);
    int best = 0, best_area = 0;
    for (int i = 1; i < n; ++i) {
      if (stats.at<int>(i, cv::CC_STAT_AREA) > best_area) {
        best_area = stats.at<int>(i, cv::CC_STAT_AREA);
        best = i;
      }
    }
    if (best == 0) return absl::FailedPreconditionError("the map has no free space");
    free_mask = labels == best;
  }
  if (cv::countNonZero(free_mask) == 0)
    return absl::FailedPreconditionError("the map has no free space");
  out.accessible = free_mask;
  auto to_map = [&](const std::vector<Segment>& px) {
    std::vector<Segment> m;
    for (const Segment& sg : px) {
      auto conv = [&](const Eigen::Vector2d& p) {
        return Eigen::Vector2d(map.origin_m.x() + (p.x() + 0.5) * res,
                               map.origin_m.y() + (map.image.rows - p.y() - 0.5) * res);
      };
      m.push_back({conv(sg.a), conv(sg.b)});
    }
    return m;
  };
  const double merge_angle = s.merge_angle_deg * kPi / 180;
  // Walls: boundary of the accessible area.
  cv::Mat edges;
  cv::Canny(free_mask, edges, 50, 150);
  std::vector<Segment> walls =
      MergeCollinear(Hough(edges, s.min_wall_length_m / res, 2.0), merge_angle, 1.5, 2.0);
  out.walls = to_map(walls);
  // Paths: centre lines.
  const cv::Mat skeleton = Thin(free_mask);
  std::vector<Segment> paths =
      MergeCollinear(Hough(skeleton, s.min_path_length_m / res / 2, s.hough_gap_m / res),
                     merge_angle, s.merge_offset_m / res, s.hough_gap_m / res);
  cv::Mat dist;
  cv::distanceTransform(free_mask, dist, cv::DIST_L2, 5);
  RefineEnds(dist, &paths);
  paths.erase(std::remove_if(
                  paths.begin(), paths.end(),
                  [&](const Segment& p) { return (p.b - p.a).norm() * res < s.min_path_length_m; }),
              paths.end());
  out.paths = to_map(paths);
  return out;
}

}  // namespace headway::map
