// headwayd: the headway positioning server.
//
// This build serves the standard grpc.health.v1 health service and server
// reflection; the Positioning API arrives with proto/headway/v1's service.
#include <csignal>
#include <cstdio>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <thread>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/time/time.h"
#include "grpcpp/ext/proto_server_reflection_plugin.h"
#include "grpcpp/grpcpp.h"
#include "grpcpp/health_check_service_interface.h"

ABSL_FLAG(std::string, listen, "127.0.0.1:50051", "address:port to listen on");
ABSL_FLAG(bool, insecure, false,
          "serve without TLS (plaintext); only for loopback testing, logs a warning");
ABSL_FLAG(std::string, tls_cert, "", "PEM certificate chain file for TLS");
ABSL_FLAG(std::string, tls_key, "", "PEM private key file for TLS");
ABSL_FLAG(double, shutdown_grace_s, 5.0, "seconds to let in-flight RPCs finish on SIGTERM");

namespace {

volatile std::sig_atomic_t g_stop = 0;
void OnSignal(int) { g_stop = 1; }  // async-signal-safe; main polls it

bool ReadFile(const std::string& path, std::string* out) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return false;
  std::stringstream ss;
  ss << in.rdbuf();
  *out = ss.str();
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "headway positioning server.\n"
      "  headwayd --listen 0.0.0.0:50051 --tls_cert cert.pem --tls_key key.pem\n"
      "  headwayd --insecure --listen 127.0.0.1:50051   (testing only)");
  absl::ParseCommandLine(argc, argv);

  std::shared_ptr<grpc::ServerCredentials> creds;
  const std::string cert_path = absl::GetFlag(FLAGS_tls_cert),
                    key_path = absl::GetFlag(FLAGS_tls_key);
  if (!cert_path.empty() || !key_path.empty()) {
    grpc::SslServerCredentialsOptions ssl;
    grpc::SslServerCredentialsOptions::PemKeyCertPair pair;
    if (!ReadFile(cert_path, &pair.cert_chain) || !ReadFile(key_path, &pair.private_key)) {
      std::fprintf(stderr, "headwayd: cannot read --tls_cert '%s' or --tls_key '%s'\n",
                   cert_path.c_str(), key_path.c_str());
      return 2;
    }
    ssl.pem_key_cert_pairs.push_back(pair);
    creds = grpc::SslServerCredentials(ssl);
  } else if (absl::GetFlag(FLAGS_insecure)) {
    std::fprintf(stderr, "headwayd: WARNING: --insecure: serving plaintext without TLS\n");
    creds = grpc::InsecureServerCredentials();
  } else {
    std::fprintf(stderr,
                 "headwayd: no TLS configured: pass --tls_cert and --tls_key, or --insecure for "
                 "plaintext testing\n");
    return 2;
  }

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort(absl::GetFlag(FLAGS_listen), creds, &port);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (!server || port == 0) {
    std::fprintf(stderr, "headwayd: cannot listen on %s\n", absl::GetFlag(FLAGS_listen).c_str());
    return 1;
  }
  std::printf("headwayd: listening on %s (port %d)\n", absl::GetFlag(FLAGS_listen).c_str(), port);
  std::fflush(stdout);

  std::signal(SIGTERM, OnSignal);
  std::signal(SIGINT, OnSignal);
  while (!g_stop) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  std::printf("headwayd: shutting down\n");
  server->Shutdown(std::chrono::system_clock::now() +
                   std::chrono::milliseconds(
                       static_cast<int64_t>(absl::GetFlag(FLAGS_shutdown_grace_s) * 1000)));
  return 0;
}
