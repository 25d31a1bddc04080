// YAML map descriptors (ROS map_server files and headway's own), read with
// yaml-cpp, so every YAML a user's tools write is understood (anchors and
// aliases, flow mappings, quoted and multi-line scalars), and handed on as a
// small tree that keeps each node's line for file:line errors.
//
// Limits, so a hostile file costs little: nesting deeper than kMaxYamlDepth,
// more than kMaxYamlNodes nodes or kMaxYamlBytes of keys and values once
// aliases are expanded (an alias is a copy here), and duplicate keys are
// refused; the work is bounded by those limits.
#ifndef HEADWAY_CORE_IO_YAML_H_
#define HEADWAY_CORE_IO_YAML_H_

#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"

namespace headway::io {

inline constexpr int kMaxYamlDepth = 64;
inline constexpr size_t kMaxYamlNodes = 1'000'000;
inline constexpr size_t kMaxYamlBytes = 64 << 20;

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
