// A small YAML reader for map descriptors: block mappings and sequences by
// indentation, flow sequences ([1, 2], nested), plain or quoted scalars and
// comments. Enough for ROS map_server files and headway's descriptors;
// anchors, multi-line scalars and flow mappings are rejected with file:line.
#ifndef HEADWAY_CORE_IO_YAML_H_
#define HEADWAY_CORE_IO_YAML_H_

#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"

namespace headway::io {

struct YamlNode {
  enum class Kind { kNull, kScalar, kMap, kSeq };
  Kind kind = Kind::kNull;
  std::string scalar;
  std::vector<std::pair<std::string, YamlNode>> map;
  std::vector<YamlNode> seq;
  int line = 0;  // 1-based source line

  const YamlNode* Find(const std::string& key) const;
  bool IsScalar() const { return kind == Kind::kScalar; }
};

absl::StatusOr<YamlNode> ParseYaml(const std::string& text, const std::string& origin);
absl::StatusOr<YamlNode> ReadYamlFile(const std::string& path);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_YAML_H_
