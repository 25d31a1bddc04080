// gRPC statuses from the server's checks.
#ifndef HEADWAY_SERVER_STATUS_H_
#define HEADWAY_SERVER_STATUS_H_

#include <string>

#include "absl/status/status.h"
#include "grpcpp/grpcpp.h"

namespace headway::server {

inline grpc::Status Invalid(const std::string& message) {
  return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, message);
}
// The codes are the same numbers in absl and gRPC.
inline grpc::Status FromAbsl(const absl::Status& s) {
  return grpc::Status(static_cast<grpc::StatusCode>(s.code()), std::string(s.message()));
}

}  // namespace headway::server

#endif  // HEADWAY_SERVER_STATUS_H_
