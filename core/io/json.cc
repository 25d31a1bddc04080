#include "core/io/json.h"

#include <cerrno>
#include <cstdio>
#include <cstring>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "google/protobuf/util/json_util.h"

namespace headway::io {

absl::StatusOr<std::string> ReadFileToString(const std::string& path, size_t max_bytes) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (f == nullptr) {
    const int err = errno;
    const std::string msg = absl::StrCat(path, ": cannot open: ", std::strerror(err));
    return err == ENOENT ? absl::NotFoundError(msg) : absl::PermissionDeniedError(msg);
  }
  std::string out;
  char buf[65536];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) {
    if (out.size() + n > max_bytes) {
      std::fclose(f);
      return absl::InvalidArgumentError(absl::StrCat(path, ": larger than ", max_bytes, " bytes"));
    }
    out.append(buf, n);
  }
  const bool failed = std::ferror(f);
  std::fclose(f);
  if (failed) return absl::DataLossError(absl::StrCat(path, ": read error"));
  return out;
}

absl::StatusOr<JsonValue> ParseJson(absl::string_view text, absl::string_view origin) {
  JsonValue value;
  const auto status = google::protobuf::util::JsonStringToMessage(
      google::protobuf::StringPiece(text.data(), text.size()), &value);
  if (!status.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat(origin, ": invalid JSON: ", std::string(status.message())));
  }
  return value;
}

absl::StatusOr<JsonValue> ReadJsonFile(const std::string& path, size_t max_bytes) {
  absl::StatusOr<std::string> text = ReadFileToString(path, max_bytes);
  if (!text.ok()) return text.status();
  return ParseJson(*text, path);
}

const JsonValue* JsonMember(const JsonValue& object, absl::string_view key) {
  if (object.kind_case() != JsonValue::kStructValue) return nullptr;
  const auto& fields = object.struct_value().fields();
  auto it = fields.find(std::string(key));
  return it == fields.end() ? nullptr : &it->second;
}

const JsonValue* JsonPath(const JsonValue& root, std::initializer_list<absl::string_view> keys) {
  const JsonValue* v = &root;
  for (absl::string_view k : keys) {
    v = JsonMember(*v, k);
    if (v == nullptr) return nullptr;
  }
  return v;
}

absl::StatusOr<double> JsonNumber(const JsonValue& root,
                                  std::initializer_list<absl::string_view> keys,
                                  absl::string_view origin) {
  const JsonValue* v = JsonPath(root, keys);
  if (v == nullptr || v->kind_case() != JsonValue::kNumberValue) {
    return absl::InvalidArgumentError(
        absl::StrCat(origin, ": expected a number at '", absl::StrJoin(keys, "."), "'"));
  }
  return v->number_value();
}

std::string JsonQuote(absl::string_view text) {
  std::string out = "\"";
  for (const char c : text) {
    switch (c) {
      case '"':
        out += "\\\"";
        break;
      case '\\':
        out += "\\\\";
        break;
      case '\n':
        out += "\\n";
        break;
      default:
        if (static_cast<unsigned char>(c) < 0x20) {
          out += absl::StrFormat("\\u%04x", static_cast<unsigned char>(c));
        } else {
          out += c;
        }
    }
  }
  return out + "\"";
}

}  // namespace headway::io
