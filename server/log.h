// Structured logs: one logfmt line per event on stderr, e.g.
//   ts=2026-12-13T23:10:02.117Z level=info event=listening addr=127.0.0.1:0 port=40511
// so that operators can grep and machines can parse the same text. Values
// with spaces, quotes or '=' are quoted.
#ifndef HEADWAY_SERVER_LOG_H_
#define HEADWAY_SERVER_LOG_H_

#include <cstdint>
#include <initializer_list>
#include <string>
#include <utility>

#include "absl/strings/string_view.h"

namespace headway::server {

enum class LogLevel { kInfo, kWarning, kError };

using LogField = std::pair<absl::string_view, std::string>;

// Formats one line (without the newline) stamped `unix_us`.
std::string FormatLogLine(int64_t unix_us, LogLevel level, absl::string_view event,
                          std::initializer_list<LogField> fields);

// Writes FormatLogLine(now, ...) to stderr in one write, so that lines from
// several threads never interleave.
void Log(LogLevel level, absl::string_view event, std::initializer_list<LogField> fields = {});

}  // namespace headway::server

#endif  // HEADWAY_SERVER_LOG_H_
