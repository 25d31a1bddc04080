#include "core/io/image.h"

#include <cctype>
#include <filesystem>
#include <fstream>
#include <optional>
#include <utility>

#include "absl/strings/str_cat.h"
#include "opencv2/imgcodecs.hpp"

namespace headway::io {
namespace {

// Width and height from a PNG or PGM header, read before decoding (a
// 948 KB PNG declaring 30000 x 30000 pixels took 6 GB to decode); nullopt
// for other formats, which OpenCV's own pixel cap bounds.
std::optional<std::pair<int64_t, int64_t>> HeaderDimensions(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  char head[512] = {};
  in.read(head, sizeof head);
  const std::string h(head, static_cast<size_t>(in.gcount()));
  if (h.size() >= 24 && h.compare(0, 8, "\x89PNG\r\n\x1a\n") == 0 &&
      h.compare(12, 4, "IHDR") == 0) {
    auto be32 = [&h](size_t i) {
      return (int64_t{static_cast<unsigned char>(h[i])} << 24) |
             (int64_t{static_cast<unsigned char>(h[i + 1])} << 16) |
             (int64_t{static_cast<unsigned char>(h[i + 2])} << 8) |
             int64_t{static_cast<unsigned char>(h[i + 3])};
    };
    return std::make_pair(be32(16), be32(20));
  }
  if (h.size() >= 2 && h[0] == 'P' && (h[1] == '2' || h[1] == '5')) {
    int64_t v[2] = {0, 0};
    size_t i = 2;
    for (int64_t& x : v) {
      while (i < h.size() && (std::isspace(static_cast<unsigned char>(h[i])) || h[i] == '#')) {
        if (h[i] == '#') {
          while (i < h.size() && h[i] != '\n') ++i;
        } else {
          ++i;
        }
      }
      while (i < h.size() && std::isdigit(static_cast<unsigned char>(h[i])) && x < (1 << 30))
        x = x * 10 + (h[i++] - '0');
    }
    return std::make_pair(v[0], v[1]);
  }
  return std::nullopt;
}

}  // namespace

absl::StatusOr<cv::Mat> ReadImageFile(const std::string& path, int flags) {
  const std::string name = std::filesystem::path(path).filename().string();
  if (const auto dims = HeaderDimensions(path);
      dims && (dims->first < 1 || dims->second < 1 || dims->first * dims->second > kMaxImagePixels))
    return absl::InvalidArgumentError(absl::StrCat("'", name, "' declares ", dims->first, " x ",
                                                   dims->second, " pixels; at most ",
                                                   kMaxImagePixels, " are read"));
  cv::Mat image;
  try {
    image = cv::imread(path, flags);
  } catch (const cv::Exception& e) {  // a damaged file can throw (found by fuzz_map_image)
    return absl::InvalidArgumentError(
        absl::StrCat("'", name, "' is not a readable image: ", e.msg));
  }
  if (image.empty())
    return absl::InvalidArgumentError(absl::StrCat("'", name, "' is not a readable image"));
  return image;
}

}  // namespace headway::io
