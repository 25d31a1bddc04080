// headway health: asks a server's grpc.health.v1 service whether it is
// serving; the exit code says (the container image's HEALTHCHECK runs it).
#include <chrono>
#include <cstdio>

#include "absl/flags/flag.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "client/replay.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "grpcpp/grpcpp.h"

ABSL_FLAG(std::string, health_server, "127.0.0.1:50051", "server address");
ABSL_FLAG(std::string, health_service, "",
          "service name to check (default: the server as a whole)");
ABSL_FLAG(bool, health_insecure, false, "plaintext (no TLS)");
ABSL_FLAG(std::string, health_tls_ca, "", "PEM root certificates to trust (default: the system's)");
ABSL_FLAG(double, health_timeout_s, 3, "deadline of the check, seconds");

namespace headway::cli {

int RunHealthCommand(int argc, char** argv) {
  if (std::optional<int> code = ParseFlagsOrExitCode(
          {"headway health",
           "health_",
           "Calls grpc.health.v1.Health/Check on a server. Prints the status; exits 0 when\n"
           "it is SERVING, 1 when it is not or does not answer within --timeout-s.",
           {}},
          argc, argv, 2))
    return *code;
  const std::string server = absl::GetFlag(FLAGS_health_server);
  const std::string service = absl::GetFlag(FLAGS_health_service);
  const bool insecure = absl::GetFlag(FLAGS_health_insecure);
  const std::string tls_ca = absl::GetFlag(FLAGS_health_tls_ca);
  const double timeout_s = absl::GetFlag(FLAGS_health_timeout_s);
  if (!(timeout_s > 0)) {
    std::fprintf(stderr, "headway health: --timeout-s must be > 0\n");
    return kExitUsage;
  }
  absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> creds =
      client::ClientCredentials(insecure, tls_ca);
  if (!creds.ok()) {
    std::fprintf(stderr, "headway health: %s\n", std::string(creds.status().message()).c_str());
    return kExitFailure;
  }
  auto stub = grpc::health::v1::Health::NewStub(grpc::CreateChannel(server, *creds));
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() +
                   std::chrono::milliseconds(static_cast<int64_t>(timeout_s * 1000)));
  grpc::health::v1::HealthCheckRequest req;
  req.set_service(service);
  grpc::health::v1::HealthCheckResponse resp;
  const grpc::Status st = stub->Check(&ctx, req, &resp);
  if (!st.ok()) {
    std::printf("%s: unreachable (%s)\n", server.c_str(), st.error_message().c_str());
    return kExitFailure;
  }
  std::printf("%s: %s\n", server.c_str(),
              grpc::health::v1::HealthCheckResponse::ServingStatus_Name(resp.status()).c_str());
  return resp.status() == grpc::health::v1::HealthCheckResponse::SERVING ? kExitOk : kExitFailure;
}

}  // namespace headway::cli
