// Minimal JSON access on top of protobuf's JSON parser (google.protobuf.Value),
// so that core needs no extra JSON dependency.
#ifndef HEADWAY_CORE_IO_JSON_H_
#define HEADWAY_CORE_IO_JSON_H_

#include <string>
#include <string_view>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "google/protobuf/struct.pb.h"

namespace headway::io {

using JsonValue = google::protobuf::Value;

// Parses a JSON document; errors name `origin` (usually the file path).
absl::StatusOr<JsonValue> ParseJson(absl::string_view text, absl::string_view origin);
// `text` as a JSON string literal, quotes included (for hand-written JSON).
std::string JsonQuote(absl::string_view text);
absl::StatusOr<JsonValue> ReadJsonFile(const std::string& path, size_t max_bytes = 64 << 20);

// Member `key` of an object, or nullptr when absent or not an object.
const JsonValue* JsonMember(const JsonValue& object, absl::string_view key);
// Follows a path of object keys, e.g. {"map_info", "width"}.
const JsonValue* JsonPath(const JsonValue& root, std::initializer_list<absl::string_view> keys);
// Number at a path; an error that names `origin` and the path otherwise.
absl::StatusOr<double> JsonNumber(const JsonValue& root,
                                  std::initializer_list<absl::string_view> keys,
                                  absl::string_view origin);

// Reads a whole file (up to max_bytes) into a string.
absl::StatusOr<std::string> ReadFileToString(const std::string& path, size_t max_bytes);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_JSON_H_
