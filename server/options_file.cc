#include "server/options_file.h"

#include <fstream>
#include <set>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"

namespace headway::server {

absl::StatusOr<std::vector<OptionLine>> ReadOptionsFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat(path, ": cannot open the options file"));
  std::vector<OptionLine> out;
  std::set<std::string> seen;
  std::string text;
  for (int n = 1; std::getline(in, text); ++n) {
    absl::string_view l = absl::StripAsciiWhitespace(text);
    if (l.empty() || l[0] == '#') continue;
    const size_t eq = l.find('=');
    if (eq == absl::string_view::npos)
      return absl::InvalidArgumentError(absl::StrCat(path, ":", n, ": expected 'name = value'"));
    OptionLine o;
    o.name = std::string(absl::StripAsciiWhitespace(l.substr(0, eq)));
    absl::string_view v = absl::StripAsciiWhitespace(l.substr(eq + 1));
    if (v.size() >= 2 && v.front() == '"' && v.back() == '"') v = v.substr(1, v.size() - 2);
    o.value = std::string(v);
    o.line = n;
    if (o.name.empty() || o.name.find_first_of(" \t\"") != std::string::npos)
      return absl::InvalidArgumentError(
          absl::StrCat(path, ":", n, ": bad option name '", o.name, "'"));
    if (!seen.insert(o.name).second)
      return absl::InvalidArgumentError(absl::StrCat(path, ":", n, ": ", o.name, ": given twice"));
    out.push_back(std::move(o));
  }
  return out;
}

}  // namespace headway::server
