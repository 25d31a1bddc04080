// PNG plots a person can read: tracks over a floor plan, and error CDFs.
#ifndef HEADWAY_CORE_EVAL_PLOT_H_
#define HEADWAY_CORE_EVAL_PLOT_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "Eigen/Geometry"
#include "absl/status/status.h"
#include "opencv2/core.hpp"

namespace headway::eval {

struct PlotSeries {
  std::string label;
  cv::Scalar color;                     // BGR
  std::vector<Eigen::Vector2d> points;  // map metres (tracks) or values (CDF)
  bool markers = false;                 // draw points instead of a polyline
};

// A floor plan canvas: map metres -> pixels with y up.
class FloorCanvas {
 public:
  // `background` is the floor image covering [0, width_m] x [0, height_m];
  // it is scaled to `px_per_m` (empty background = white).
  FloorCanvas(const cv::Mat& background, double width_m, double height_m, double px_per_m);
  void DrawSegment(const Eigen::Vector2d& a, const Eigen::Vector2d& b, const cv::Scalar& color,
                   int thickness = 1);
  void DrawSeries(const PlotSeries& series);
  // Title and a legend of the series drawn so far; with `crop`, only that
  // part of the floor (map metres, clamped to the floor).
  absl::Status Write(const std::string& path, const std::string& title,
                     const Eigen::AlignedBox2d* crop = nullptr);

 private:
  cv::Point ToPx(const Eigen::Vector2d& p) const;
  cv::Mat image_;
  double height_m_, px_per_m_;
  std::vector<std::pair<std::string, cv::Scalar>> legend_;
};

// Empirical CDFs of several error sets on one chart; points[i].x() = error.
absl::Status WriteCdfPlot(const std::string& path, const std::string& title,
                          const std::string& x_label, const std::vector<PlotSeries>& series);

// A palette of distinguishable BGR colours.
cv::Scalar PlotColor(int i);

}  // namespace headway::eval

#endif  // HEADWAY_CORE_EVAL_PLOT_H_
