// Walls and accessible paths from a floor-plan image (paper section II.C):
// the accessible area is the free space after a morphological opening (and
// optionally closing) and, optionally, only its largest region; walls are
// its boundary (Canny edges -> probabilistic Hough -> merged); paths are the
// corridor centre lines (the area's skeleton -> probabilistic Hough ->
// merged collinear segments, short ones dropped), so that a corridor yields
// one path with its direction. Settings are in metres.
#ifndef HEADWAY_CORE_MAP_EXTRACTION_H_
#define HEADWAY_CORE_MAP_EXTRACTION_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/map/floor_map.h"

namespace headway::map {

struct ExtractionSettings {
  // Opening (erode, dilate) of the free space removes free specks and thin
  // slivers; closing (dilate, erode) would also fill occupied specks such as
  // text, but erases walls thinner than twice its size, so it is off by
  // default.
  double open_m = 0.3;              // m
  double close_m = 0.0;             // m
  bool keep_largest_region = true;  // drop free islands (text, furniture gaps)
  double min_path_length_m = 2.0;   // shorter path segments are dropped
  double min_wall_length_m = 0.5;
  double hough_gap_m = 0.6;      // gaps bridged along a line, m
  double merge_angle_deg = 6.0;  // collinear when directions differ less
  double merge_offset_m = 0.5;   // ... and lie this close to one line

  bool IsValid(std::string* error) const;
};

struct Extraction {
  cv::Mat accessible;                 // 255 = accessible, row 0 = top
  std::vector<Segment> walls, paths;  // map metres
};

absl::StatusOr<Extraction> ExtractWallsAndPaths(const FloorMap& map,
                                                const ExtractionSettings& settings = {});

// Merges segments that are collinear within angle/offset and overlap or
// leave a gap below max_gap (units of the input).
std::vector<Segment> MergeCollinear(std::vector<Segment> segments, double angle_rad, double offset,
                                    double max_gap);

}  // namespace headway::map

#endif  // HEADWAY_CORE_MAP_EXTRACTION_H_
