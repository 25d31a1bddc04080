#include "core/io/yaml.h"

#include "absl/container/flat_hash_set.h"
#include "absl/strings/str_cat.h"
#include "core/io/json.h"
#include "yaml-cpp/depthguard.h"
#include "yaml-cpp/yaml.h"

namespace headway::io {
namespace {

// yaml-cpp's tree -> YamlNode, with the depth, size and duplicate-key limits.
class Converter {
 public:
  explicit Converter(const std::string& origin) : origin_(origin) {}

  absl::Status Convert(const YAML::Node& in, int depth, int parent_line, YamlNode* out) {
    out->line = in.Mark().is_null() ? parent_line : in.Mark().line + 1;
    if (depth > kMaxYamlDepth)
      return Error(out->line, absl::StrCat("nested deeper than ", kMaxYamlDepth, " levels"));
    if (++nodes_ > kMaxYamlNodes)
      return Error(out->line,
                   absl::StrCat("more than ", kMaxYamlNodes, " nodes (aliases expanded)"));
    switch (in.Type()) {
      case YAML::NodeType::Undefined:
      case YAML::NodeType::Null:
        out->kind = YamlNode::Kind::kNull;
        return absl::OkStatus();
      case YAML::NodeType::Scalar:
        if (absl::Status st = Spend(out->line, in.Scalar().size()); !st.ok()) return st;
        out->kind = YamlNode::Kind::kScalar;
        out->scalar = in.Scalar();
        return absl::OkStatus();
      case YAML::NodeType::Sequence:
        out->kind = YamlNode::Kind::kSeq;
        out->seq.resize(in.size());
        for (size_t i = 0; i < in.size(); ++i) {
          if (absl::Status st = Convert(in[i], depth + 1, out->line, &out->seq[i]); !st.ok())
            return st;
        }
        return absl::OkStatus();
      case YAML::NodeType::Map: {
        out->kind = YamlNode::Kind::kMap;
        out->map.reserve(in.size());
        absl::flat_hash_set<std::string> seen;
        for (const auto& kv : in) {
          const int key_line = kv.first.Mark().is_null() ? out->line : kv.first.Mark().line + 1;
          if (!kv.first.IsScalar()) return Error(key_line, "keys must be plain values");
          const std::string& key = kv.first.Scalar();
          if (absl::Status st = Spend(key_line, key.size()); !st.ok()) return st;
          if (!seen.insert(key).second)
            return Error(key_line, absl::StrCat("duplicate key '", Echo(key), "'"));
          out->map.emplace_back(key, YamlNode());
          if (absl::Status st = Convert(kv.second, depth + 1, key_line, &out->map.back().second);
              !st.ok())
            return st;
        }
        return absl::OkStatus();
      }
    }
    return Error(out->line, "unknown node type");
  }

  // Text copied out of yaml-cpp's tree, where an alias shares its target.
  absl::Status Spend(int line, size_t bytes) {
    bytes_ += bytes;
    if (bytes_ <= kMaxYamlBytes) return absl::OkStatus();
    return Error(line, absl::StrCat("more than ", kMaxYamlBytes >> 20,
                                    " MiB of keys and values (aliases expanded)"));
  }

  absl::Status Error(int line, const std::string& what) const {
    return absl::InvalidArgumentError(absl::StrCat(origin_, ":", line, ": ", what));
  }

 private:
  // Keys are user input: cut long ones in messages.
  static std::string Echo(const std::string& s) {
    return s.size() <= 64 ? s : absl::StrCat(s.substr(0, 64), "...");
  }
  const std::string& origin_;
  size_t nodes_ = 0, bytes_ = 0;
};

}  // namespace

const YamlNode* YamlNode::Find(const std::string& key) const {
  for (const auto& [k, v] : map) {
    if (k == key) return &v;
  }
  return nullptr;
}

absl::StatusOr<YamlNode> ParseYaml(const std::string& text, const std::string& origin) {
  Converter converter(origin);
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::DeepRecursion& e) {
    // yaml-cpp's own guard (a few hundred levels) fires before ours can.
    return converter.Error(e.mark.line + 1,
                           absl::StrCat("nested deeper than ", kMaxYamlDepth, " levels"));
  } catch (const YAML::Exception& e) {
    return converter.Error(e.mark.is_null() ? 1 : e.mark.line + 1, e.msg);
  }
  YamlNode out;
  try {
    if (absl::Status st = converter.Convert(root, 0, 1, &out); !st.ok()) return st;
  } catch (const YAML::Exception& e) {  // access on a damaged tree
    return converter.Error(e.mark.is_null() ? 1 : e.mark.line + 1, e.msg);
  }
  return out;
}

absl::StatusOr<YamlNode> ReadYamlFile(const std::string& path) {
  absl::StatusOr<std::string> text = ReadFileToString(path, 16 << 20);
  if (!text.ok()) return text.status();
  return ParseYaml(*text, path);
}

}  // namespace headway::io
