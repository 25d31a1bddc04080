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
    // A user names paths of the live map's data (/api/sessions/USER/ID/...).
    if (absl::StrContains(parts[1], '/'))
      return absl::InvalidArgumentError(
          absl::StrCat(path, ":", n, ": a user name cannot contain '/'"));
    if (parts.size() == 3 && operators != nullptr) operators->insert(parts[0]);
    if (!tokens.emplace(parts[0], parts[1]).second)
      return absl::InvalidArgumentError(absl::StrCat(path, ":", n, ": token given twice"));
  }
  return tokens;
}

absl::StatusOr<std::string> UserForBearer(const TokenMap& tokens, absl::string_view authorization,
                                          std::string* token) {
  if (tokens.empty()) return std::string("anonymous");
  constexpr absl::string_view kBearer = "Bearer ";
  if (!absl::StartsWith(authorization, kBearer))
    return absl::UnauthenticatedError("missing 'authorization: Bearer TOKEN' metadata");
  auto t = tokens.find(std::string(authorization.substr(kBearer.size())));
  if (t == tokens.end()) return absl::UnauthenticatedError("unknown bearer token");
  if (token != nullptr) *token = t->first;
  return t->second;
}

grpc::Status Authenticate(const TokenMap& tokens, const grpc::ServerContextBase& context,
                          std::string* user) {
  const auto& md = context.client_metadata();
  auto it = md.find("authorization");
  const absl::string_view value = it == md.end()
                                      ? absl::string_view()
                                      : absl::string_view(it->second.data(), it->second.size());
  absl::StatusOr<std::string> u = UserForBearer(tokens, value);
  if (!u.ok())
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED, std::string(u.status().message()));
  *user = *std::move(u);
  return grpc::Status::OK;
}

}  // namespace headway::server
