// headwayd: the headway positioning server.
//
// Serves headway.v1.Positioning (proto/headway/v1/positioning.proto), the
// standard grpc.health.v1 health service and server reflection.
#include <csignal>
#include <cstdio>
#include <filesystem>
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
#include "server/positioning_service.h"

ABSL_FLAG(std::string, listen, "127.0.0.1:50051", "address:port to listen on");
ABSL_FLAG(bool, insecure, false,
          "serve without TLS (plaintext); only for loopback testing, logs a warning");
ABSL_FLAG(std::string, tls_cert, "", "PEM certificate chain file for TLS");
ABSL_FLAG(std::string, tls_key, "", "PEM private key file for TLS");
ABSL_FLAG(double, shutdown_grace_s, 5.0, "seconds to let in-flight RPCs finish on SIGTERM");
ABSL_FLAG(std::string, maps_dir, "",
          "folder of map descriptors (*.yaml) to serve, by file stem; the built-in 'office' is "
          "always served");
ABSL_FLAG(std::string, tokens, "",
          "tokens file: 'TOKEN USER' per line; clients send 'authorization: Bearer TOKEN'. "
          "Without it every caller is the user 'anonymous' (testing only)");
ABSL_FLAG(int, max_sessions, 10000, "most sessions held at once");
ABSL_FLAG(std::string, state_dir, "",
          "folder for session snapshots: written every --snapshot_interval_s and on SIGTERM, "
          "read at start (empty: sessions do not survive a restart)");
ABSL_FLAG(double, snapshot_interval_s, 30, "seconds between periodic session snapshots");
ABSL_FLAG(double, idle_timeout_s, 3600,
          "end sessions without a stream for this long (their user state is kept); 0 = never");
ABSL_FLAG(double, stats_interval_s, 60, "seconds between stats log lines; 0 = none");
ABSL_FLAG(int, workers, 2, "worker threads for the positioning work");
ABSL_FLAG(std::string, filter, "mpf", "filter of every session: mpf, opf, kf or pdr");
ABSL_FLAG(std::string, pipeline, "full",
          "'full', or 'null': batches are checked and acknowledged but not positioned "
          "(measures the transport alone)");
ABSL_FLAG(std::string, modes_model, "",
          "carrying-mode model (default: the shipped one; 'none': no mode recognition)");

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

  // Maps, the mode model and the service.
  std::map<std::string, std::unique_ptr<headway::server::ServedMap>> maps;
  maps["office"] = std::make_unique<headway::server::ServedMap>(headway::map::OfficeFloorMap());
  if (const std::string dir = absl::GetFlag(FLAGS_maps_dir); !dir.empty()) {
    std::error_code ec;
    for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
      if (e.path().extension() != ".yaml") continue;
      absl::StatusOr<headway::map::FloorMap> m = headway::map::LoadFloorMap(e.path().string());
      if (!m.ok()) {
        std::fprintf(stderr, "headwayd: %s\n", std::string(m.status().message()).c_str());
        return 1;
      }
      maps[e.path().stem().string()] = std::make_unique<headway::server::ServedMap>(*std::move(m));
    }
    if (ec) {
      std::fprintf(stderr, "headwayd: --maps_dir %s: %s\n", dir.c_str(), ec.message().c_str());
      return 2;
    }
  }
  std::optional<headway::CarryingModeClassifier> modes;
  if (const std::string path = absl::GetFlag(FLAGS_modes_model); path != "none") {
    absl::StatusOr<headway::CarryingModeClassifier> c = headway::CarryingModeClassifier::Load(
        path.empty() ? headway::DefaultModeModelPath() : path);
    if (!c.ok()) {
      std::fprintf(stderr, "headwayd: %s\n", std::string(c.status().message()).c_str());
      return 1;
    }
    modes = *std::move(c);
  }
  headway::server::ServiceOptions options;
  if (const std::string path = absl::GetFlag(FLAGS_tokens); !path.empty()) {
    absl::StatusOr<std::map<std::string, std::string>> t = headway::server::ReadTokensFile(path);
    if (!t.ok()) {
      std::fprintf(stderr, "headwayd: %s\n", std::string(t.status().message()).c_str());
      return 2;
    }
    options.tokens = *std::move(t);
  } else {
    std::fprintf(stderr, "headwayd: WARNING: no --tokens file: every caller is 'anonymous'\n");
  }
  options.max_sessions = absl::GetFlag(FLAGS_max_sessions);
  options.state_dir = absl::GetFlag(FLAGS_state_dir);
  options.snapshot_interval_s = absl::GetFlag(FLAGS_snapshot_interval_s);
  options.idle_timeout_s = absl::GetFlag(FLAGS_idle_timeout_s);
  options.stats_interval_s = absl::GetFlag(FLAGS_stats_interval_s);
  if (!(options.snapshot_interval_s >= 0 && options.idle_timeout_s >= 0 &&
        options.stats_interval_s >= 0)) {
    std::fprintf(stderr,
                 "headwayd: --snapshot_interval_s, --idle_timeout_s and --stats_interval_s must "
                 "be >= 0\n");
    return 2;
  }
  options.worker_threads = absl::GetFlag(FLAGS_workers);
  headway::FilterKind kind;
  if (!headway::ParseFilterKind(absl::GetFlag(FLAGS_filter), &kind)) {
    std::fprintf(stderr, "headwayd: --filter must be mpf, opf, kf or pdr\n");
    return 2;
  }
  options.pipeline = headway::PipelineOptions::ForFilter(kind);
  if (absl::GetFlag(FLAGS_pipeline) == "null") {
    options.null_pipeline = true;
  } else if (absl::GetFlag(FLAGS_pipeline) != "full") {
    std::fprintf(stderr, "headwayd: --pipeline must be full or null\n");
    return 2;
  }
  if (options.max_sessions < 1 || options.worker_threads < 1 || options.worker_threads > 256) {
    std::fprintf(stderr, "headwayd: --max_sessions must be >= 1 and --workers in [1, 256]\n");
    return 2;
  }
  headway::server::PositioningService service(std::move(options), std::move(maps),
                                              modes ? &*modes : nullptr);
  if (absl::StatusOr<int> n = service.LoadAll(); !n.ok()) {
    std::fprintf(stderr, "headwayd: %s\n", std::string(n.status().message()).c_str());
    return 1;
  } else if (*n > 0) {
    std::printf("headwayd: restored %d sessions from %s\n", *n,
                absl::GetFlag(FLAGS_state_dir).c_str());
  }

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort(absl::GetFlag(FLAGS_listen), creds, &port);
  builder.RegisterService(&service);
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
  // Everything acknowledged is in the sessions: keep them for the restart.
  if (absl::Status st = service.SaveAll(); !st.ok()) {
    std::fprintf(stderr, "headwayd: saving sessions: %s\n", std::string(st.message()).c_str());
    return 1;
  }
  return 0;
}
