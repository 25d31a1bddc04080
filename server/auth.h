// Bearer tokens: who is calling.
#ifndef HEADWAY_SERVER_AUTH_H_
#define HEADWAY_SERVER_AUTH_H_

#include <map>
#include <set>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "grpcpp/grpcpp.h"

namespace headway::server {

// Token -> user.
using TokenMap = std::map<std::string, std::string>;

// Reads "TOKEN USER" or "TOKEN USER operator" lines (# comments, blank
// lines allowed); operator tokens (whose callers see every session on the
// live map page) go into `operators` when given. Errors name the file and
// line.
absl::StatusOr<TokenMap> ReadTokensFile(const std::string& path,
                                        std::set<std::string>* operators = nullptr);

// The user of an "authorization" value "Bearer TOKEN" (gRPC metadata or an
// HTTP header; `token` gets TOKEN), or UNAUTHENTICATED. With no tokens every
// caller is "anonymous".
absl::StatusOr<std::string> UserForBearer(const TokenMap& tokens, absl::string_view authorization,
                                          std::string* token = nullptr);

// The caller's user from its "authorization: Bearer TOKEN" metadata, or
// UNAUTHENTICATED. With no tokens every caller is "anonymous".
grpc::Status Authenticate(const TokenMap& tokens, const grpc::ServerContextBase& context,
                          std::string* user);

}  // namespace headway::server

#endif  // HEADWAY_SERVER_AUTH_H_
