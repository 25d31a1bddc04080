// A small per-subcommand flag parser: --name=value, --name value, --flag,
// --no-flag; unknown flags and stray arguments are errors; --help prints
// usage generated from the declarations.
#ifndef HEADWAY_CLIENT_CLI_FLAGS_H_
#define HEADWAY_CLIENT_CLI_FLAGS_H_

#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"

namespace headway::cli {

class Flags {
 public:
  Flags(std::string command, std::string summary);
  void String(const std::string& name, std::string* value, const std::string& help);
  void Double(const std::string& name, double* value, const std::string& help);
  void Int(const std::string& name, int64_t* value, const std::string& help);
  void Bool(const std::string& name, bool* value, const std::string& help);
  // A flag followed by two numbers: --band LO HI.
  void DoublePair(const std::string& name, double* first, double* second, const std::string& help);
  // Marks a declared flag as required.
  void Require(const std::string& name);

  // Parses argv[first..argc). Returns OK, or INVALID_ARGUMENT with a message
  // that names the flag. help_requested() tells whether --help was given.
  absl::Status Parse(int argc, char** argv, int first);
  bool help_requested() const { return help_; }
  // Parses; on --help prints the usage to stdout and on errors the message
  // to stderr (prefixed with the command). Returns the exit code to end the
  // command with (0 for --help, 2 for a bad command line), or nullopt to go on.
  std::optional<int> ParseOrExitCode(int argc, char** argv, int first);
  std::string Usage() const;

 private:
  struct Flag {
    std::string name, help, kind, default_text;
    bool required = false, seen = false;
    std::function<bool(const std::string&)> set;
    std::function<bool(const std::string&)> set_second;  // pair flags only
  };
  Flag* Find(const std::string& name);
  std::string command_, summary_;
  std::vector<Flag> flags_;
  bool help_ = false;
};

}  // namespace headway::cli

#endif  // HEADWAY_CLIENT_CLI_FLAGS_H_
