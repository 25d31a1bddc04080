#include "server/auth.h"

#include <fstream>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"

namespace headway::server {

absl::StatusOr<TokenMap> ReadTokensFile(const std::string& path, std::set<std::string>* operators) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat(path, ": cannot open the tokens file"));
  TokenMap tokens;
  std::string line;
  for (int n = 1; std::getline(in, line); ++n) {
    absl::string_view l = absl::StripAsciiWhitespace(line);
    if (l.empty() || l[0] == '#') continue;
    std::vector<std::string> parts = absl::StrSplit(l, ' ', absl::SkipWhitespace());
    if (parts.size() != 2 && !(parts.size() == 3 && parts[2] == "operator"))
      return absl::InvalidArgumentError(
          absl::StrCat(path, ":", n, ": expected 'TOKEN USER' or 'TOKEN USER operator'"));
    if (parts.size() == 3 && operators != nullptr) operators->insert(parts[0]);
    if (!tokens.emplace(parts[0], parts[1]).second)
      return absl::InvalidArgumentError(absl::StrCat(path, ":", n, ": token given twice"));
  }
  return tokens;
}

grpc::Status Authenticate(const TokenMap& tokens, const grpc::ServerContextBase& context,
                          std::string* user) {
  if (tokens.empty()) {
    *user = "anonymous";
    return grpc::Status::OK;
  }
  const auto& md = context.client_metadata();
  auto it = md.find("authorization");
  if (it == md.end())
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                        "missing 'authorization: Bearer TOKEN' metadata");
  const absl::string_view value(it->second.data(), it->second.size());
  constexpr absl::string_view kBearer = "Bearer ";
  auto t = absl::StartsWith(value, kBearer) ? tokens.find(std::string(value.substr(kBearer.size())))
                                            : tokens.end();
  if (t == tokens.end())
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED, "unknown bearer token");
  *user = t->second;
  return grpc::Status::OK;
}

}  // namespace headway::server
