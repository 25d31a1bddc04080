// headwayd's options file: the same options as its flags, one per line,
//   # comment
//   max_sessions = 5000
//   state_dir = "/var/lib/headway"
// Flags given on the command line win over the file.
#ifndef HEADWAY_SERVER_OPTIONS_FILE_H_
#define HEADWAY_SERVER_OPTIONS_FILE_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace headway::server {

struct OptionLine {
  std::string name, value;
  int line = 0;  // 1-based, for errors
};

// Parses the file; errors name the file and line. A name given twice is an
// error (the later one would silently win otherwise).
absl::StatusOr<std::vector<OptionLine>> ReadOptionsFile(const std::string& path);

}  // namespace headway::server

#endif  // HEADWAY_SERVER_OPTIONS_FILE_H_
