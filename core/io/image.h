// Reading an image file that may be hostile: its size is checked from the
// header before decoding, and a decoder's exception becomes an error.
#ifndef HEADWAY_CORE_IO_IMAGE_H_
#define HEADWAY_CORE_IO_IMAGE_H_

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "opencv2/core.hpp"

namespace headway::io {

// Images with more pixels than this are refused before they are decoded
// (10,000 x 10,000: 500 m square at 5 cm).
inline constexpr int64_t kMaxImagePixels = 100'000'000;

// cv::imread with `flags`; INVALID_ARGUMENT naming the file when it is too
// large, unreadable or empty.
absl::StatusOr<cv::Mat> ReadImageFile(const std::string& path, int flags);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_IMAGE_H_
