// Per-subcommand flags on absl flags (the library headwayd uses). Each
// subcommand defines its flags with ABSL_FLAG under its own prefix:
//
//   ABSL_FLAG(std::string, locate_map, "office", "map descriptor ...");
//
// is `headway locate --map`. The same name can so mean different things in
// different subcommands, and another subcommand's flag is unknown here.
// absl parses and types the values and holds defaults and help; this layer
// maps the command line onto the prefix: --name=value, --name value, --flag,
// --no-flag, -o, dashes for underscores (--data-dir), and two numbers for a
// Range flag (--band 0.5 3).
#ifndef HEADWAY_CLIENT_CLI_FLAGS_H_
#define HEADWAY_CLIENT_CLI_FLAGS_H_

#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace headway::cli {

// Two numbers, written "LO HI" on the command line (or --band=LO,HI).
struct Range {
  double lo = 0, hi = 0;
};
bool AbslParseFlag(absl::string_view text, Range* r, std::string* error);
std::string AbslUnparseFlag(const Range& r);

struct Subcommand {
  std::string name;                        // "headway locate"
  std::string prefix;                      // "locate_": its flags are FLAGS_locate_*
  std::string summary;                     // for --help
  std::vector<std::string> required = {};  // command-line names: "map", "data-dir"
};

// Parses argv[first..argc) into cmd's flags. OK, or INVALID_ARGUMENT naming
// the flag; *help is set when --help was given (nothing else is parsed).
absl::Status ParseFlags(const Subcommand& cmd, int argc, char** argv, int first, bool* help);
// Parses; on --help prints the usage to stdout, on errors the message to
// stderr (prefixed with the command). Returns the exit code to end the
// command with (0 for --help, 2 for a bad command line), or nullopt to go on.
std::optional<int> ParseFlagsOrExitCode(const Subcommand& cmd, int argc, char** argv, int first);
std::string Usage(const Subcommand& cmd);
// For `headway GROUP VERB ARG [flags]`: nullopt when argv[3] is the
// argument; else the exit code after printing the usage (for --help, to
// stdout) or `usage_line` (to stderr).
std::optional<int> NeedArgument(const Subcommand& cmd, int argc, char** argv,
                                const char* usage_line);

}  // namespace headway::cli

#endif  // HEADWAY_CLIENT_CLI_FLAGS_H_
