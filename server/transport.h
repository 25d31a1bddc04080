// Connection-level limits of the gRPC server: handshakes, idle connections,
// dead peers, message sizes and the process's file-descriptor limit. Without
// them, sockets that never speak hold a descriptor each until the server
// runs out (issue 13, probe findings 2, 3 and 12).
#ifndef HEADWAY_SERVER_TRANSPORT_H_
#define HEADWAY_SERVER_TRANSPORT_H_

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "grpcpp/grpcpp.h"

namespace headway::server {

struct TransportOptions {
  // A connection that has not completed its (TLS and HTTP/2) handshake in
  // this long is closed.
  double handshake_timeout_s = 10;
  // A connection with no call for this long is closed (clients reconnect
  // transparently).
  double max_connection_idle_s = 300;
  // The server pings each connection after this long without traffic and
  // closes it when no answer comes within keepalive_timeout_s: a phone that
  // vanished without a FIN is found within their sum.
  double keepalive_time_s = 10;
  double keepalive_timeout_s = 5;
  // Largest request message (a 20,000-sample batch is ~0.8 MB).
  int max_receive_message_bytes = 4 << 20;

  bool IsValid(std::string* error) const;
};

void ConfigureTransport(const TransportOptions& options, grpc::ServerBuilder* builder);

// Sends gRPC's own log lines to the server log, watching for a failed
// accept(): after one (EMFILE), gRPC 1.51 stops listening on that port for
// good (grpc/grpc#16058), so the server must build a new listener.
void RouteGrpcLogs();
// True once after each failed accept reported since the last call.
bool TakeAcceptFailure();

// Raises the soft limit of open files to the hard limit; returns the limit
// now in force.
absl::StatusOr<uint64_t> RaiseFileLimit();

}  // namespace headway::server

#endif  // HEADWAY_SERVER_TRANSPORT_H_
