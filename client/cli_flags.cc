#include "client/cli_flags.h"

#include <algorithm>
#include <cstdio>
#include <set>

#include "absl/flags/commandlineflag.h"
#include "absl/flags/reflection.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_replace.h"
#include "absl/strings/str_split.h"

namespace headway::cli {

bool AbslParseFlag(absl::string_view text, Range* r, std::string* error) {
  const std::vector<absl::string_view> parts = absl::StrSplit(text, absl::ByAnyChar(", "));
  if (parts.size() != 2 || !absl::SimpleAtod(parts[0], &r->lo) ||
      !absl::SimpleAtod(parts[1], &r->hi)) {
    *error = "needs two numbers: LO HI";
    return false;
  }
  return true;
}

std::string AbslUnparseFlag(const Range& r) { return absl::StrFormat("%g,%g", r.lo, r.hi); }

namespace {

// The flag behind a command-line name (dashes allowed), or null.
absl::CommandLineFlag* Find(const Subcommand& cmd, absl::string_view name) {
  return absl::FindCommandLineFlag(
      absl::StrCat(cmd.prefix, absl::StrReplaceAll(name, {{"-", "_"}})));
}

std::string Kind(const absl::CommandLineFlag& f) {
  if (f.IsOfType<bool>()) return "";
  if (f.IsOfType<std::string>()) return "STRING";
  if (f.IsOfType<double>()) return "NUMBER";
  if (f.IsOfType<Range>()) return "LO HI";
  return "INT";
}

}  // namespace

absl::Status ParseFlags(const Subcommand& cmd, int argc, char** argv, int first, bool* help) {
  *help = false;
  std::set<std::string> given;
  for (int i = first; i < argc; ++i) {
    std::string arg = argv[i];
    if (arg == "--help" || arg == "-h") {
      *help = true;
      return absl::OkStatus();
    }
    if (arg.size() == 2 && arg[0] == '-' && arg[1] != '-') arg = "-" + arg;  // -o
    if (arg.rfind("--", 0) != 0 || arg.size() == 2)
      return absl::InvalidArgumentError(
          absl::StrCat("unexpected argument '", arg, "' (flags start with --)"));
    std::string name = arg.substr(2), value;
    const size_t eq = name.find('=');
    const bool has_value = eq != std::string::npos;
    if (has_value) {
      value = name.substr(eq + 1);
      name.resize(eq);
    }
    absl::CommandLineFlag* f = Find(cmd, name);
    if (f == nullptr && !has_value && name.rfind("no-", 0) == 0) {
      if (absl::CommandLineFlag* b = Find(cmd, name.substr(3)); b && b->IsOfType<bool>()) {
        f = b;
        name = name.substr(3);
        value = "false";
      }
    } else if (f != nullptr && !has_value) {
      if (f->IsOfType<bool>()) {
        value = "true";
      } else if (i + 1 < argc) {
        value = argv[++i];
        if (f->IsOfType<Range>() && i + 1 < argc) absl::StrAppend(&value, ",", argv[++i]);
      } else {
        return absl::InvalidArgumentError(absl::StrCat("--", name, " needs a value"));
      }
    }
    if (f == nullptr)
      return absl::InvalidArgumentError(
          absl::StrCat("unknown flag --", name, " (see '", cmd.name, " --help')"));
    std::string error;
    if (!f->ParseFrom(value, &error)) {
      // absl names the flag by its prefixed name; the user wrote --name.
      const std::string internal = absl::StrCat(" specified for flag '", f->Name(), "'");
      return absl::InvalidArgumentError(
          absl::StrCat("--", name, ": ", absl::StrReplaceAll(error, {{internal, ""}})));
    }
    given.insert(absl::StrReplaceAll(name, {{"_", "-"}}));
  }
  for (const std::string& r : cmd.required) {
    if (!given.count(r)) return absl::InvalidArgumentError(absl::StrCat("--", r, " is required"));
  }
  return absl::OkStatus();
}

std::optional<int> ParseFlagsOrExitCode(const Subcommand& cmd, int argc, char** argv, int first) {
  bool help = false;
  const absl::Status s = ParseFlags(cmd, argc, argv, first, &help);
  if (help) {
    std::fputs(Usage(cmd).c_str(), stdout);
    return 0;
  }
  if (!s.ok()) {
    std::fprintf(stderr, "%s: %s\n", cmd.name.c_str(), std::string(s.message()).c_str());
    return 2;
  }
  return std::nullopt;
}

std::string Usage(const Subcommand& cmd) {
  std::vector<std::pair<std::string, const absl::CommandLineFlag*>> flags;
  for (const auto& [name, flag] : absl::GetAllFlags()) {
    if (absl::StartsWith(name, cmd.prefix))
      flags.emplace_back(absl::StrReplaceAll(name.substr(cmd.prefix.size()), {{"_", "-"}}), flag);
  }
  std::sort(flags.begin(), flags.end());
  std::string out = absl::StrCat("usage: ", cmd.name, " [flags]\n\n", cmd.summary, "\n\nflags:\n");
  for (const auto& [name, f] : flags) {
    const std::string kind = Kind(*f);
    const std::string left = absl::StrCat("  --", name, kind.empty() ? "" : " " + kind);
    absl::StrAppend(&out, absl::StrFormat("%-30s %s", left, f->Help()));
    const std::string def = f->DefaultValue();
    if (std::count(cmd.required.begin(), cmd.required.end(), name)) {
      absl::StrAppend(&out, " (required)");
    } else if (!def.empty()) {
      absl::StrAppend(&out, " (default: ",
                      f->IsOfType<Range>() ? absl::StrReplaceAll(def, {{",", " "}}) : def, ")");
    }
    absl::StrAppend(&out, "\n");
  }
  return out;
}

std::optional<int> NeedArgument(const Subcommand& cmd, int argc, char** argv,
                                const char* usage_line) {
  if (argc >= 4 && argv[3][0] != '-') return std::nullopt;
  if (argc >= 4 && (std::string(argv[3]) == "--help" || std::string(argv[3]) == "-h")) {
    std::fputs(Usage(cmd).c_str(), stdout);
    return 0;
  }
  std::fprintf(stderr, "usage: %s\n", usage_line);
  return 2;
}

}  // namespace headway::cli
