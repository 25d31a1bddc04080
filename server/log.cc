#include "server/log.h"

#include <cstdio>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"

namespace headway::server {
namespace {

void AppendValue(absl::string_view v, std::string* out) {
  const bool plain = !v.empty() && v.find_first_of(" \"=\t\n\\") == absl::string_view::npos;
  if (plain) {
    out->append(v.data(), v.size());
    return;
  }
  out->push_back('"');
  for (char c : v) {
    if (c == '"' || c == '\\') out->push_back('\\');
    if (c == '\n') {
      out->append("\\n");
      continue;
    }
    out->push_back(c);
  }
  out->push_back('"');
}

}  // namespace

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
