// Streaming line reader with file:line error reporting and a line-length cap,
// so garbage input (binary, no newlines) cannot exhaust memory.
#ifndef HEADWAY_CORE_IO_LINE_READER_H_
#define HEADWAY_CORE_IO_LINE_READER_H_

#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace headway::io {

class LineReader {
 public:
  static constexpr size_t kDefaultMaxLineBytes = 1 << 20;

  // Opens `path`; NOT_FOUND / PERMISSION_DENIED style errors name the file.
  static absl::StatusOr<std::unique_ptr<LineReader>> Open(
      const std::string& path, size_t max_line_bytes = kDefaultMaxLineBytes);
  ~LineReader();
  LineReader(const LineReader&) = delete;
  LineReader& operator=(const LineReader&) = delete;

  // Reads the next line without its "\n" or "\r\n". Returns false at end of
  // file; an error for an over-long line or a read failure.
  absl::StatusOr<bool> Next(absl::string_view* line);

  // 1-based number of the line last returned by Next().
  int64_t line_number() const { return line_number_; }
  const std::string& path() const { return path_; }

  // INVALID_ARGUMENT "path:line: reason".
  absl::Status Error(absl::string_view reason) const;

 private:
  LineReader(std::FILE* file, std::string path, size_t max_line_bytes);
  bool Refill();

  std::FILE* file_;
  std::string path_;
  size_t max_line_bytes_;
  std::vector<char> buffer_;
  size_t begin_ = 0;  // unread data is buffer_[begin_, end_)
  size_t end_ = 0;
  bool eof_ = false;
  std::string line_;  // storage for lines that straddle refills
  int64_t line_number_ = 0;
};

// Splits on any of `delimiters`, keeping empty fields.
std::vector<absl::string_view> SplitFields(absl::string_view line, absl::string_view delimiters);
// Splits on runs of spaces/tabs, dropping empty fields.
std::vector<absl::string_view> SplitWhitespace(absl::string_view line);

// Number parsing that rejects trailing garbage, NaN and infinities.
bool ParseFiniteDouble(absl::string_view text, double* value);
bool ParseInt64(absl::string_view text, int64_t* value);
// Seconds (decimal text) to nanoseconds without going through float rounding
// of the integer part; false when malformed or out of range.
bool ParseSecondsToNs(absl::string_view text, int64_t* t_ns);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_LINE_READER_H_
