#include "server/log.h"

#include <algorithm>
#include <cstdio>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"

namespace headway::server {
namespace {

void AppendValue(absl::string_view value, std::string* out) {
  constexpr size_t kMaxValueBytes = 256;
  std::string v(value.substr(0, kMaxValueBytes));
  if (v.size() < value.size()) absl::StrAppend(&v, "...(", value.size(), " bytes)");
  const bool plain = !v.empty() && std::all_of(v.begin(), v.end(), [](char c) {
    return c > 0x20 && c < 0x7f && c != '"' && c != '=' && c != '\\';
  });
  if (plain) {
    out->append(v.data(), v.size());
  } else {
    out->push_back('"');
    for (const char c : v) {
      if (c == '"' || c == '\\') {
        out->push_back('\\');
        out->push_back(c);
      } else if (c == '\n') {
        out->append("\\n");
      } else if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) {
        absl::StrAppend(out, "\\x", absl::Hex(static_cast<unsigned char>(c), absl::kZeroPad2));
      } else {
        out->push_back(c);
      }
    }
    out->push_back('"');
  }
}

}  // namespace

std::string Echo(absl::string_view text, size_t max_bytes) {
  std::string out;
  const absl::string_view shown = text.substr(0, max_bytes);
  for (unsigned char c : shown) {
    if (c >= 0x20 && c < 0x7f) {
      out.push_back(static_cast<char>(c));
    } else {
      absl::StrAppend(&out, "\\x", absl::Hex(c, absl::kZeroPad2));
    }
  }
  if (shown.size() < text.size()) absl::StrAppend(&out, "...(", text.size(), " bytes)");
  return out;
}

std::string FormatLogLine(int64_t unix_us, LogLevel level, absl::string_view event,
                          std::initializer_list<LogField> fields) {
  static const char* const kLevels[] = {"info", "warning", "error"};
  std::string line = absl::StrCat(
      "ts=",
      absl::FormatTime("%Y-%m-%dT%H:%M:%E3SZ", absl::FromUnixMicros(unix_us), absl::UTCTimeZone()),
      " level=", kLevels[static_cast<int>(level)], " event=");
  AppendValue(event, &line);
  for (const auto& [key, value] : fields) {
    absl::StrAppend(&line, " ", key, "=");
    AppendValue(value, &line);
  }
  return line;
}

void Log(LogLevel level, absl::string_view event, std::initializer_list<LogField> fields) {
  std::string line = FormatLogLine(absl::ToUnixMicros(absl::Now()), level, event, fields) + "\n";
  std::fwrite(line.data(), 1, line.size(), stderr);
  std::fflush(stderr);
}

}  // namespace headway::server
