#include "client/cli_flags.h"

#include <cstdio>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace headway::cli {

Flags::Flags(std::string command, std::string summary)
    : command_(std::move(command)), summary_(std::move(summary)) {}

void Flags::String(const std::string& name, std::string* value, const std::string& help) {
  flags_.push_back({name, help, "STRING", *value, false, false,
                    [value](const std::string& s) {
                      *value = s;
                      return true;
                    },
                    nullptr});
}

void Flags::Double(const std::string& name, double* value, const std::string& help) {
  flags_.push_back({name, help, "NUMBER", absl::StrFormat("%g", *value), false, false,
                    [value](const std::string& s) { return absl::SimpleAtod(s, value); }, nullptr});
}

void Flags::Int(const std::string& name, int64_t* value, const std::string& help) {
  flags_.push_back({name, help, "INT", absl::StrCat(*value), false, false,
                    [value](const std::string& s) { return absl::SimpleAtoi(s, value); }, nullptr});
}

void Flags::Bool(const std::string& name, bool* value, const std::string& help) {
  flags_.push_back({name, help, "", *value ? "true" : "false", false, false,
                    [value](const std::string& s) { return absl::SimpleAtob(s, value); }, nullptr});
}

void Flags::DoublePair(const std::string& name, double* first, double* second,
                       const std::string& help) {
  Flag f{name,
         help,
         "LO HI",
         absl::StrFormat("%g %g", *first, *second),
         false,
         false,
         [first](const std::string& v) { return absl::SimpleAtod(v, first); },
         nullptr};
  f.set_second = [second](const std::string& v) { return absl::SimpleAtod(v, second); };
  flags_.push_back(std::move(f));
}

void Flags::Require(const std::string& name) {
  if (Flag* f = Find(name)) f->required = true;
}

Flags::Flag* Flags::Find(const std::string& name) {
  for (Flag& f : flags_) {
    if (f.name == name) return &f;
  }
  return nullptr;
}

absl::Status Flags::Parse(int argc, char** argv, int first) {
  for (int i = first; i < argc; ++i) {
    std::string arg = argv[i];
    if (arg == "--help" || arg == "-h") {
      help_ = true;
      return absl::OkStatus();
    }
    // One-letter flags may also be written -o.
    if (arg.size() == 2 && arg[0] == '-' && arg[1] != '-') arg = "-" + arg;
    if (arg.rfind("--", 0) != 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("unexpected argument '", arg, "' (flags start with --)"));
    }
    arg = arg.substr(2);
    std::string value;
    bool has_value = false;
    if (const size_t eq = arg.find('='); eq != std::string::npos) {
      value = arg.substr(eq + 1);
      arg = arg.substr(0, eq);
      has_value = true;
    }
    Flag* f = Find(arg);
    if (f == nullptr && !has_value && arg.rfind("no-", 0) == 0) {
      Flag* b = Find(arg.substr(3));
      if (b != nullptr && b->kind.empty()) {
        b->set("false");
        b->seen = true;
        continue;
      }
    }
    if (f == nullptr) {
      return absl::InvalidArgumentError(
          absl::StrCat("unknown flag --", arg, " (see '", command_, " --help')"));
    }
    if (!has_value) {
      if (f->kind.empty()) {
        value = "true";
      } else if (i + 1 < argc) {
        value = argv[++i];
      } else {
        return absl::InvalidArgumentError(absl::StrCat("--", arg, " needs a value"));
      }
    }
    if (f->set_second) {
      if (has_value || i + 1 >= argc) {
        return absl::InvalidArgumentError(
            absl::StrCat("--", arg, " needs two numbers: --", arg, " LO HI"));
      }
      const std::string second = argv[++i];
      if (!f->set(value) || !f->set_second(second)) {
        return absl::InvalidArgumentError(
            absl::StrCat("--", arg, ": cannot parse '", value, " ", second, "' as two numbers"));
      }
      f->seen = true;
      continue;
    }
    if (!f->set(value)) {
      return absl::InvalidArgumentError(absl::StrCat("--", arg, ": cannot parse '", value, "' as ",
                                                     f->kind.empty() ? "true/false" : f->kind));
    }
    f->seen = true;
  }
  for (const Flag& f : flags_) {
    if (f.required && !f.seen)
      return absl::InvalidArgumentError(absl::StrCat("--", f.name, " is required"));
  }
  return absl::OkStatus();
}

std::optional<int> Flags::ParseOrExitCode(int argc, char** argv, int first) {
  const absl::Status s = Parse(argc, argv, first);
  if (help_) {
    std::fputs(Usage().c_str(), stdout);
    return 0;
  }
  if (!s.ok()) {
    std::fprintf(stderr, "%s: %s\n", command_.c_str(), std::string(s.message()).c_str());
    return 2;
  }
  return std::nullopt;
}

std::string Flags::Usage() const {
  std::string out = absl::StrCat("usage: ", command_, " [flags]\n\n", summary_, "\n\nflags:\n");
  for (const Flag& f : flags_) {
    const std::string left = absl::StrCat("  --", f.name, f.kind.empty() ? "" : " " + f.kind);
    absl::StrAppend(&out, absl::StrFormat("%-28s %s", left, f.help));
    if (f.required) {
      absl::StrAppend(&out, " (required)");
    } else if (!f.default_text.empty()) {
      absl::StrAppend(&out, " (default: ", f.default_text, ")");
    }
    absl::StrAppend(&out, "\n");
  }
  return out;
}

}  // namespace headway::cli
