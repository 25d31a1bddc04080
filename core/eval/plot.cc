#include "core/eval/plot.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace headway::eval {

cv::Scalar PlotColor(int i) {
  static const cv::Scalar kColors[] = {{0, 160, 0},   {220, 60, 0},  {0, 0, 220},     {200, 0, 200},
                                       {0, 140, 255}, {140, 90, 20}, {100, 100, 100}, {200, 200, 0},
                                       {60, 20, 120}, {0, 90, 0}};
  return kColors[i % 10];
}

FloorCanvas::FloorCanvas(const cv::Mat& background, double width_m, double height_m,
                         double px_per_m)
    : height_m_(height_m), px_per_m_(px_per_m) {
  const cv::Size size(std::max(1, static_cast<int>(std::lround(width_m * px_per_m))),
                      std::max(1, static_cast<int>(std::lround(height_m * px_per_m))));
  if (background.empty()) {
    image_ = cv::Mat(size, CV_8UC3, cv::Scalar(255, 255, 255));
  } else {
    cv::Mat bg;
    cv::resize(background, bg, size, 0, 0, cv::INTER_AREA);
    // Fade the plan so tracks stand out.
    bg.convertTo(image_, CV_8UC3, 0.5, 127);
  }
}

cv::Point FloorCanvas::ToPx(const Eigen::Vector2d& p) const {
  return {static_cast<int>(std::lround(p.x() * px_per_m_)),
          static_cast<int>(std::lround((height_m_ - p.y()) * px_per_m_))};
}

void FloorCanvas::DrawSegment(const Eigen::Vector2d& a, const Eigen::Vector2d& b,
                              const cv::Scalar& color, int thickness) {
  cv::line(image_, ToPx(a), ToPx(b), color, thickness, cv::LINE_AA);
}

void FloorCanvas::DrawSeries(const PlotSeries& s) {
  if (s.markers) {
    for (const auto& p : s.points) cv::circle(image_, ToPx(p), 3, s.color, -1, cv::LINE_AA);
  } else if (s.points.size() >= 2) {
    std::vector<cv::Point> px;
    px.reserve(s.points.size());
    for (const auto& p : s.points) px.push_back(ToPx(p));
    cv::polylines(image_, px, false, s.color, 2, cv::LINE_AA);
  }
  legend_.emplace_back(s.label, s.color);
}

absl::Status FloorCanvas::Write(const std::string& path, const std::string& title,
                                const Eigen::AlignedBox2d* crop) {
  cv::Mat image = image_;
  if (crop != nullptr && !crop->isEmpty()) {
    // Rows grow downwards: the box's top left is (min x, max y).
    const cv::Point a = ToPx(Eigen::Vector2d(crop->min().x(), crop->max().y()));
    const cv::Point b = ToPx(Eigen::Vector2d(crop->max().x(), crop->min().y()));
    const cv::Rect r = cv::Rect(a, b) & cv::Rect(0, 0, image_.cols, image_.rows);
    if (r.area() > 0) image = image_(r);
  }
  const int band = 28 + 22 * static_cast<int>(legend_.size());
  int baseline = 0;
  const int title_px =
      cv::getTextSize(title, cv::FONT_HERSHEY_SIMPLEX, 0.6, 1, &baseline).width + 16;
  cv::Mat out(image.rows + band, std::max({image.cols, 480, title_px}), CV_8UC3,
              cv::Scalar(255, 255, 255));
  image.copyTo(out(cv::Rect(0, band, image.cols, image.rows)));
  cv::putText(out, title, {8, 20}, cv::FONT_HERSHEY_SIMPLEX, 0.6, {0, 0, 0}, 1, cv::LINE_AA);
  for (size_t i = 0; i < legend_.size(); ++i) {
    const int y = 42 + 22 * static_cast<int>(i);
    cv::line(out, {10, y - 5}, {40, y - 5}, legend_[i].second, 3);
    cv::putText(out, legend_[i].first, {48, y}, cv::FONT_HERSHEY_SIMPLEX, 0.5, {0, 0, 0}, 1,
                cv::LINE_AA);
  }
  if (!cv::imwrite(path, out))
    return absl::PermissionDeniedError(absl::StrCat(path, ": cannot write PNG"));
  return absl::OkStatus();
}

absl::Status WriteCdfPlot(const std::string& path, const std::string& title,
                          const std::string& x_label, const std::vector<PlotSeries>& series) {
  const int w = 960, h = 520, left = 70, right = 340, top = 40, bottom = 60;
  cv::Mat img(h, w, CV_8UC3, cv::Scalar(255, 255, 255));
  // The axis ends at the largest 99th percentile, so one long tail does not
  // squash every curve; curves are clipped there.
  double xmax = 0;
  for (const auto& s : series) {
    std::vector<double> v;
    for (const auto& p : s.points) v.push_back(p.x());
    if (v.empty()) continue;
    std::sort(v.begin(), v.end());
    xmax = std::max(xmax, v[static_cast<size_t>(0.99 * (v.size() - 1))]);
  }
  // Round the axis up to a 1-2-5 step.
  double step = 1;
  if (xmax > 0) {
    const double raw = xmax / 5, mag = std::pow(10.0, std::floor(std::log10(raw)));
    step = raw / mag <= 1 ? mag : raw / mag <= 2 ? 2 * mag : raw / mag <= 5 ? 5 * mag : 10 * mag;
  }
  const double xaxis = std::max(step, std::ceil(xmax / step) * step);
  auto px = [&](double x, double y) {
    return cv::Point(left + static_cast<int>((w - left - right) * x / xaxis),
                     h - bottom - static_cast<int>((h - top - bottom) * y));
  };
  for (int i = 0; i <= 10; ++i) {
    const double y = i / 10.0;
    cv::line(img, px(0, y), px(xaxis, y), {225, 225, 225}, 1);
    if (i % 2 == 0) {
      cv::putText(img, absl::StrFormat("%.1f", y), px(0, y) + cv::Point(-38, 5),
                  cv::FONT_HERSHEY_SIMPLEX, 0.45, {0, 0, 0}, 1, cv::LINE_AA);
    }
  }
  for (double x = 0; x <= xaxis + 1e-9; x += step) {
    cv::line(img, px(x, 0), px(x, 1), {225, 225, 225}, 1);
    cv::putText(img, absl::StrFormat("%g", x), px(x, 0) + cv::Point(-10, 20),
                cv::FONT_HERSHEY_SIMPLEX, 0.45, {0, 0, 0}, 1, cv::LINE_AA);
  }
  cv::rectangle(img, px(0, 0), px(xaxis, 1), {0, 0, 0}, 1);
  cv::putText(img, title, {left, 25}, cv::FONT_HERSHEY_SIMPLEX, 0.6, {0, 0, 0}, 1, cv::LINE_AA);
  cv::putText(img, x_label, {w / 2 - 60, h - 15}, cv::FONT_HERSHEY_SIMPLEX, 0.5, {0, 0, 0}, 1,
              cv::LINE_AA);
  cv::putText(img, "CDF", {8, top - 8}, cv::FONT_HERSHEY_SIMPLEX, 0.5, {0, 0, 0}, 1, cv::LINE_AA);
  int row = 0;
  for (const auto& s : series) {
    std::vector<double> v;
    for (const auto& p : s.points) v.push_back(p.x());
    std::sort(v.begin(), v.end());
    std::vector<cv::Point> curve;
    for (size_t i = 0; i < v.size(); ++i) {
      curve.push_back(px(std::min(v[i], xaxis), (i + 1.0) / v.size()));
    }
    if (curve.size() >= 2) cv::polylines(img, curve, false, s.color, 2, cv::LINE_AA);
    const cv::Point at(w - right + 15, top + 10 + 22 * row++);
    cv::line(img, at, at + cv::Point(25, 0), s.color, 3);
    cv::putText(img, absl::StrCat(s.label, " (n=", v.size(), ")"), at + cv::Point(32, 5),
                cv::FONT_HERSHEY_SIMPLEX, 0.45, {0, 0, 0}, 1, cv::LINE_AA);
  }
  if (!cv::imwrite(path, img))
    return absl::PermissionDeniedError(absl::StrCat(path, ": cannot write PNG"));
  return absl::OkStatus();
}

}  // namespace headway::eval
