#include "core/io/yaml.h"

#include <optional>

#include "absl/container/flat_hash_set.h"
#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "core/io/json.h"

namespace headway::io {
namespace {

struct Line {
  int number;
  int indent;
  std::string text;  // without indentation and comment
};

std::string StripComment(const std::string& s) {
  bool in_quote = false;
  char quote = 0;
  for (size_t i = 0; i < s.size(); ++i) {
    const char c = s[i];
    if (in_quote) {
      if (c == quote) in_quote = false;
    } else if (c == '"' || c == '\'') {
      in_quote = true;
      quote = c;
    } else if (c == '#' && (i == 0 || s[i - 1] == ' ' || s[i - 1] == '\t')) {
      return s.substr(0, i);
    }
  }
  return s;
}

class Parser {
 public:
  Parser(std::vector<Line> lines, std::string origin)
      : lines_(std::move(lines)), origin_(std::move(origin)) {}

  absl::Status Error(int line, const std::string& why) const {
    return absl::InvalidArgumentError(absl::StrCat(origin_, ":", line, ": ", why));
  }

  // Nesting beyond this (blocks and flow sequences together) is refused:
  // 50,000 '[' overflowed the stack. Map descriptors nest 3 deep.
  static constexpr int kMaxDepth = 64;

  // Parses the block starting at lines_[pos_] with exactly `indent`.
  absl::StatusOr<YamlNode> Block(int indent, int depth = 0) {
    YamlNode node;
    if (pos_ >= lines_.size()) return node;
    if (depth > kMaxDepth)
      return Error(lines_[pos_].number, absl::StrCat("nested deeper than ", kMaxDepth, " levels"));
    absl::flat_hash_set<std::string> keys;  // linear-time duplicate check
    node.line = lines_[pos_].number;
    const bool seq = lines_[pos_].text.rfind("- ", 0) == 0 || lines_[pos_].text == "-";
    node.kind = seq ? YamlNode::Kind::kSeq : YamlNode::Kind::kMap;
    while (pos_ < lines_.size() && lines_[pos_].indent >= indent) {
      const Line& l = lines_[pos_];
      if (l.indent > indent) return Error(l.number, "unexpected indentation");
      const bool is_item = l.text.rfind("- ", 0) == 0 || l.text == "-";
      if (is_item != seq) return Error(l.number, "mixed sequence items and mapping keys");
      if (seq) {
        // "- value", "- key: value" (a mapping item), or "-" then a block.
        const std::string rest =
            l.text == "-" ? "" : std::string(absl::StripLeadingAsciiWhitespace(l.text.substr(2)));
        if (rest.empty()) {
          ++pos_;
          absl::StatusOr<YamlNode> child = pos_ < lines_.size() && lines_[pos_].indent > indent
                                               ? Block(lines_[pos_].indent, depth + 1)
                                               : absl::StatusOr<YamlNode>(YamlNode());
          if (!child.ok()) return child.status();
          node.seq.push_back(*std::move(child));
        } else if (KeyOf(rest).has_value()) {
          // A mapping whose first key sits on the dash line: re-read it as a
          // block at the column after "- ".
          lines_[pos_].indent = indent + 2 + static_cast<int>(l.text.size() - 2 - rest.size());
          lines_[pos_].text = rest;
          absl::StatusOr<YamlNode> child = Block(lines_[pos_].indent, depth + 1);
          if (!child.ok()) return child.status();
          node.seq.push_back(*std::move(child));
        } else {
          absl::StatusOr<YamlNode> v = Value(rest, l.number, depth + 1);
          if (!v.ok()) return v.status();
          node.seq.push_back(*std::move(v));
          ++pos_;
        }
        continue;
      }
      const std::optional<size_t> colon = KeyOf(l.text);
      if (!colon) return Error(l.number, absl::StrCat("expected 'key: value', got '", l.text, "'"));
      std::string key(absl::StripAsciiWhitespace(l.text.substr(0, *colon)));
      if (key.size() >= 2 && (key[0] == '"' || key[0] == '\'')) key = key.substr(1, key.size() - 2);
      if (!keys.insert(key).second)
        return Error(l.number, absl::StrCat("duplicate key '", key, "'"));
      const std::string rest(absl::StripAsciiWhitespace(l.text.substr(*colon + 1)));
      ++pos_;
      if (rest.empty()) {
        absl::StatusOr<YamlNode> child = pos_ < lines_.size() && lines_[pos_].indent > indent
                                             ? Block(lines_[pos_].indent, depth + 1)
                                             : absl::StatusOr<YamlNode>(YamlNode());
        // A sequence may sit at the key's own indentation ("key:\n- a").
        if (pos_ < lines_.size() && lines_[pos_].indent == indent && child.ok() &&
            child->kind == YamlNode::Kind::kNull && lines_[pos_].text.rfind("- ", 0) == 0) {
          child = Block(indent, depth + 1);
        }
        if (!child.ok()) return child.status();
        node.map.emplace_back(key, *std::move(child));
      } else {
        absl::StatusOr<YamlNode> v = Value(rest, l.number, depth + 1);
        if (!v.ok()) return v.status();
        node.map.emplace_back(key, *std::move(v));
      }
    }
    return node;
  }

  size_t pos() const { return pos_; }

 private:
  // Position of the ':' that ends a mapping key, if the text is "key: ...".
  static std::optional<size_t> KeyOf(const std::string& t) {
    if (t.empty() || t[0] == '[' || t[0] == '{') return std::nullopt;
    bool in_quote = false;
    char quote = 0;
    for (size_t i = 0; i < t.size(); ++i) {
      const char c = t[i];
      if (in_quote) {
        if (c == quote) in_quote = false;
      } else if (c == '"' || c == '\'') {
        in_quote = true;
        quote = c;
      } else if (c == ':' && (i + 1 == t.size() || t[i + 1] == ' ')) {
        return i;
      }
    }
    return std::nullopt;
  }

  absl::StatusOr<YamlNode> Value(const std::string& text, int line, int depth) {
    if (text[0] == '{') return Error(line, "flow mappings ({...}) are not supported; use a block");
    if (text[0] == '&' || text[0] == '*' || text[0] == '|' || text[0] == '>') {
      return Error(line, "anchors, aliases and multi-line scalars are not supported");
    }
    size_t i = 0;
    absl::StatusOr<YamlNode> v = Flow(text, &i, line, depth);
    if (!v.ok()) return v;
    while (i < text.size() && text[i] == ' ') ++i;
    if (i != text.size())
      return Error(line, absl::StrCat("trailing text after value: '", text.substr(i), "'"));
    return v;
  }

  absl::StatusOr<YamlNode> Flow(const std::string& t, size_t* i, int line, int depth) {
    if (depth > kMaxDepth)
      return Error(line, absl::StrCat("nested deeper than ", kMaxDepth, " levels"));
    while (*i < t.size() && t[*i] == ' ') ++*i;
    YamlNode node;
    node.line = line;
    if (*i < t.size() && t[*i] == '[') {
      node.kind = YamlNode::Kind::kSeq;
      ++*i;
      while (true) {
        while (*i < t.size() && t[*i] == ' ') ++*i;
        if (*i >= t.size()) return Error(line, "unterminated '['");
        if (t[*i] == ']') {
          ++*i;
          return node;
        }
        absl::StatusOr<YamlNode> item = Flow(t, i, line, depth + 1);
        if (!item.ok()) return item;
        node.seq.push_back(*std::move(item));
        while (*i < t.size() && t[*i] == ' ') ++*i;
        if (*i < t.size() && t[*i] == ',') ++*i;
      }
    }
    node.kind = YamlNode::Kind::kScalar;
    if (*i < t.size() && (t[*i] == '"' || t[*i] == '\'')) {
      const char q = t[(*i)++];
      const size_t end = t.find(q, *i);
      if (end == std::string::npos) return Error(line, "unterminated quote");
      node.scalar = t.substr(*i, end - *i);
      *i = end + 1;
      return node;
    }
    const size_t start = *i;
    while (*i < t.size() && t[*i] != ',' && t[*i] != ']') ++*i;
    node.scalar = std::string(absl::StripAsciiWhitespace(t.substr(start, *i - start)));
    return node;
  }

  std::vector<Line> lines_;
  std::string origin_;
  size_t pos_ = 0;
};

}  // namespace

const YamlNode* YamlNode::Find(const std::string& key) const {
  for (const auto& [k, v] : map) {
    if (k == key) return &v;
  }
  return nullptr;
}

absl::StatusOr<YamlNode> ParseYaml(const std::string& text, const std::string& origin) {
  std::vector<Line> lines;
  int number = 0;
  for (absl::string_view raw : absl::StrSplit(text, '\n')) {
    ++number;
    std::string s(raw);
    if (!s.empty() && s.back() == '\r') s.pop_back();
    if (s.find('\t') != std::string::npos && s.find_first_not_of(" \t") != std::string::npos &&
        s.find_first_not_of(' ') < s.size() && s[s.find_first_not_of(' ')] == '\t') {
      return absl::InvalidArgumentError(
          absl::StrCat(origin, ":", number, ": tabs are not allowed for indentation"));
    }
    s = StripComment(s);
    const size_t first = s.find_first_not_of(' ');
    if (first == std::string::npos) continue;
    std::string body(absl::StripTrailingAsciiWhitespace(s.substr(first)));
    if (body == "---" || body.rfind("%YAML", 0) == 0) continue;
    lines.push_back({number, static_cast<int>(first), body});
  }
  if (lines.empty()) return YamlNode();
  Parser p(lines, origin);
  absl::StatusOr<YamlNode> root = p.Block(lines[0].indent);
  if (!root.ok()) return root;
  if (p.pos() != lines.size()) {
    return absl::InvalidArgumentError(
        absl::StrCat(origin, ":", lines[p.pos()].number, ": unexpected indentation"));
  }
  return root;
}

absl::StatusOr<YamlNode> ReadYamlFile(const std::string& path) {
  absl::StatusOr<std::string> text = ReadFileToString(path, 16 << 20);
  if (!text.ok()) return text.status();
  return ParseYaml(*text, path);
}

}  // namespace headway::io
