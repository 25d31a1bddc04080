// Structured logs: one logfmt line per event on stderr, e.g.
//   ts=2026-12-13T23:10:02.117Z level=info event=listening addr=127.0.0.1:0 port=40511
// so that operators can grep and machines can parse the same text. Values
// with spaces, quotes or '=' are quoted; values are cut at 256 bytes and
// bytes outside printable ASCII are written as \xNN (see Echo).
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

// User-given text fit to be echoed in a status message or a log line: at
// most `max_bytes` of it, bytes outside printable ASCII as \xNN, and the
// full length noted when cut ("abc...(1048576 bytes)").
std::string Echo(absl::string_view text, size_t max_bytes = 64);

// Writes FormatLogLine(now, ...) to stderr in one write, so that lines from
// several threads never interleave.
void Log(LogLevel level, absl::string_view event, std::initializer_list<LogField> fields = {});

}  // namespace headway::server

#endif  // HEADWAY_SERVER_LOG_H_
