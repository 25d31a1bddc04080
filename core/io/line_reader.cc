#include "core/io/line_reader.h"

#include <cerrno>
#include <cmath>
#include <cstring>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace headway::io {
namespace {
constexpr size_t kBufferBytes = 64 * 1024;
}  // namespace

absl::StatusOr<std::unique_ptr<LineReader>> LineReader::Open(const std::string& path,
                                                             size_t max_line_bytes) {
  std::FILE* file = std::fopen(path.c_str(), "rb");
  if (file == nullptr) {
    const int err = errno;
    const std::string msg = absl::StrCat(path, ": cannot open: ", std::strerror(err));
    return err == ENOENT ? absl::NotFoundError(msg) : absl::PermissionDeniedError(msg);
  }
  return std::unique_ptr<LineReader>(new LineReader(file, path, max_line_bytes));
}

LineReader::LineReader(std::FILE* file, std::string path, size_t max_line_bytes)
    : file_(file), path_(std::move(path)), max_line_bytes_(max_line_bytes), buffer_(kBufferBytes) {}

LineReader::~LineReader() { std::fclose(file_); }

bool LineReader::Refill() {
  if (eof_) return false;
  begin_ = 0;
  end_ = std::fread(buffer_.data(), 1, buffer_.size(), file_);
  if (end_ == 0) eof_ = true;
  return end_ > 0;
}

absl::StatusOr<bool> LineReader::Next(absl::string_view* line) {
  line_.clear();
  bool have_any = false;
  while (true) {
    if (begin_ == end_ && !Refill()) {
      if (std::ferror(file_)) return absl::DataLossError(absl::StrCat(path_, ": read error"));
      if (!have_any) return false;
      break;  // last line without a trailing newline
    }
    have_any = true;
    const char* start = buffer_.data() + begin_;
    const char* nl = static_cast<const char*>(std::memchr(start, '\n', end_ - begin_));
    const size_t n = nl ? static_cast<size_t>(nl - start) : end_ - begin_;
    if (line_.size() + n > max_line_bytes_) {
      ++line_number_;
      return Error(absl::StrCat("line longer than ", max_line_bytes_, " bytes"));
    }
    if (nl != nullptr && line_.empty()) {
      // Fast path: the whole line is inside the buffer.
      *line = absl::string_view(start, n);
      begin_ += n + 1;
      ++line_number_;
      if (!line->empty() && line->back() == '\r') line->remove_suffix(1);
      return true;
    }
    line_.append(start, n);
    begin_ += n + (nl ? 1 : 0);
    if (nl) break;
  }
  ++line_number_;
  if (!line_.empty() && line_.back() == '\r') line_.pop_back();
  *line = line_;
  return true;
}

absl::Status LineReader::Error(absl::string_view reason) const {
  return absl::InvalidArgumentError(absl::StrCat(path_, ":", line_number_, ": ", reason));
}

std::vector<absl::string_view> SplitFields(absl::string_view line, absl::string_view delimiters) {
  std::vector<absl::string_view> fields;
  size_t start = 0;
  while (true) {
    const size_t pos = line.find_first_of(delimiters, start);
    if (pos == absl::string_view::npos) {
      fields.push_back(line.substr(start));
      return fields;
    }
    fields.push_back(line.substr(start, pos - start));
    start = pos + 1;
  }
}

std::vector<absl::string_view> SplitWhitespace(absl::string_view line) {
  std::vector<absl::string_view> fields;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    const size_t start = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t') ++i;
    if (i > start) fields.push_back(line.substr(start, i - start));
  }
  return fields;
}

bool ParseFiniteDouble(absl::string_view text, double* value) {
  text = absl::StripAsciiWhitespace(text);
  if (text.empty()) return false;
  double v;
  if (!absl::SimpleAtod(text, &v) || !std::isfinite(v)) return false;
  *value = v;
  return true;
}

bool ParseInt64(absl::string_view text, int64_t* value) {
  return absl::SimpleAtoi(absl::StripAsciiWhitespace(text), value);
}

bool ParseSecondsToNs(absl::string_view text, int64_t* t_ns) {
  text = absl::StripAsciiWhitespace(text);
  double s;
  if (!ParseFiniteDouble(text, &s) || std::abs(s) > 9.0e9) return false;
  // Split at the decimal point so that e.g. 1234567.123456789 keeps its ns.
  const size_t dot = text.find('.');
  if (dot == absl::string_view::npos || text.find_first_of("eE") != absl::string_view::npos) {
    *t_ns = static_cast<int64_t>(std::llround(s * 1e9));
    return true;
  }
  int64_t whole = 0;
  absl::string_view int_part = text.substr(0, dot);
  const bool negative = !int_part.empty() && int_part[0] == '-';
  if (negative || (!int_part.empty() && int_part[0] == '+')) int_part.remove_prefix(1);
  if (!int_part.empty() && !absl::SimpleAtoi(int_part, &whole)) return false;
  int64_t frac_ns = 0;
  absl::string_view frac = text.substr(dot + 1);
  int digits = 0;
  for (char c : frac) {
    if (c < '0' || c > '9') return false;
    if (digits < 9) {
      frac_ns = frac_ns * 10 + (c - '0');
      ++digits;
    }
  }
  for (; digits < 9; ++digits) frac_ns *= 10;
  const int64_t ns = whole * 1000000000LL + frac_ns;
  *t_ns = negative ? -ns : ns;
  return true;
}

}  // namespace headway::io
