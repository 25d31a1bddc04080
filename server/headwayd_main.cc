// headwayd: the headway positioning server.
//
// Serves headway.v1.Positioning (proto/headway/v1/positioning.proto), the
// standard grpc.health.v1 health service and server reflection.
#include <algorithm>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <set>
#include <string>
#include <thread>

#include <unistd.h>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/reflection.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "core/io/json.h"
#include "core/radio/radio_map.h"
#include "core/sim/office.h"
#include "grpcpp/ext/proto_server_reflection_plugin.h"
#include "grpcpp/grpcpp.h"
#include "grpcpp/health_check_service_interface.h"
#include "server/http_listener.h"
#include "server/log.h"
#include "server/options_file.h"
#include "server/positioning_service.h"
#include "server/transport.h"
#include "server/web_api.h"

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
          "tokens file: 'TOKEN USER' (or 'TOKEN USER operator': sees every session on the live "
          "map page) per line; clients send 'authorization: Bearer TOKEN'. "
          "Without it every caller is the user 'anonymous' (testing only)");
ABSL_FLAG(int, max_sessions, 10000, "most sessions held at once");
ABSL_FLAG(int, max_sessions_per_user, 64, "most sessions one user may hold at once");
ABSL_FLAG(double, stream_idle_timeout_s, 120,
          "cut Track streams that send nothing for this long (the session stays); 0 = never");
ABSL_FLAG(double, handshake_timeout_s, 10,
          "close connections that have not completed the TLS/HTTP2 handshake in this long");
ABSL_FLAG(double, max_connection_idle_s, 300, "close connections without a call for this long");
ABSL_FLAG(double, keepalive_time_s, 10,
          "ping connections quiet for this long; with --keepalive_timeout_s, how soon a phone "
          "that vanished without closing is found");
ABSL_FLAG(double, keepalive_timeout_s, 5,
          "close a connection whose ping is not answered in this long");
ABSL_FLAG(std::string, state_dir, "",
          "folder for session snapshots: written every --snapshot_interval_s and on SIGTERM, "
          "read at start (empty: sessions do not survive a restart)");
ABSL_FLAG(std::string, store, "",
          "redis://HOST:PORT[/DB]: keep sessions, acknowledgements and users' learnt state in "
          "Redis, shared by several replicas (one replica holds a session at a time, under a "
          "lease); instead of --state_dir");
ABSL_FLAG(std::string, replica_id, "",
          "this replica's name in session leases, logs and metrics (default: HOSTNAME-PID, "
          "unique per process)");
ABSL_FLAG(double, lease_ttl_s, 10,
          "with --store: a session lease lasts this long unrenewed, so a dead replica's "
          "sessions move after at most this long");
ABSL_FLAG(double, store_timeout_s, 1, "with --store: connect and command timeout, seconds");
ABSL_FLAG(std::string, http_listen, "",
          "HOST:PORT for an HTTP listener: /metrics (Prometheus text format, unauthenticated: "
          "bind it where only monitoring reaches) and the live map page at "
          "/?token=TOKEN (tokens as the gRPC API; 'TOKEN USER operator' sees every session). "
          "Empty: none");
ABSL_FLAG(double, snapshot_interval_s, 30,
          "seconds between periodic session snapshots; 0 = only on SIGTERM");
ABSL_FLAG(double, idle_timeout_s, 3600,
          "end sessions without a stream for this long (their user state is kept); 0 = never");
ABSL_FLAG(double, stats_interval_s, 60, "seconds between stats log lines; 0 = none");
ABSL_FLAG(double, wedge_timeout_s, 10,
          "report NOT_SERVING on grpc.health.v1 when the workers have not run a heartbeat for "
          "this long");
ABSL_FLAG(int, workers, 0,
          "worker threads for the positioning work; 0: twice the CPU cores (measured on 2 "
          "cores: 4 workers hold more users in real time than 2, docs/server.md)");
ABSL_FLAG(std::string, filter, "mpf", "filter of every session: mpf, opf, kf or pdr");
ABSL_FLAG(std::string, pipeline, "full",
          "'full', or 'null': batches are checked and acknowledged but not positioned "
          "(measures the transport alone)");
ABSL_FLAG(std::string, modes_model, "",
          "carrying-mode model (default: the shipped one; 'none': no mode recognition)");
ABSL_FLAG(std::string, options, "",
          "options file: 'name = value' lines with the names of these flags (# comments); "
          "flags given on the command line win");

namespace {

volatile std::sig_atomic_t g_stop = 0;
void OnSignal(int) { g_stop = 1; }  // async-signal-safe; main polls it

using headway::server::Log;
using headway::server::LogLevel;

// A startup error: logged, then the exit code.
int Fail(int code, const std::string& error) {
  Log(LogLevel::kError, "startup_failed", {{"error", error}});
  return code;
}

// Names of the flags given on the command line ("--name", "--name=v",
// "--noname" for booleans), so that the options file does not override them.
std::set<std::string> FlagsOnCommandLine(int argc, char** argv) {
  std::set<std::string> names;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    if (a == "--") break;
    if (a.empty() || a[0] != '-') continue;
    a = a.substr(a.find_first_not_of('-'));
    a = a.substr(0, a.find('='));
    if (!absl::FindCommandLineFlag(a) && a.rfind("no", 0) == 0) a = a.substr(2);
    names.insert(a);
  }
  return names;
}

// Applies an options file to this file's flags. `origin` gets "FILE:LINE"
// per option it set, for validation errors.
absl::Status ApplyOptionsFile(const std::string& path, const std::set<std::string>& given,
                              std::map<std::string, std::string>* origin) {
  absl::StatusOr<std::vector<headway::server::OptionLine>> lines =
      headway::server::ReadOptionsFile(path);
  if (!lines.ok()) return lines.status();
  for (const headway::server::OptionLine& o : *lines) {
    const std::string where = absl::StrCat(path, ":", o.line);
    absl::CommandLineFlag* flag = absl::FindCommandLineFlag(o.name);
    // Only headwayd's own flags (not absl's --flagfile, --help, ...).
    static const std::string kOurs = absl::FindCommandLineFlag("listen")->Filename();
    if (!flag || flag->Filename() != kOurs || o.name == "options")
      return absl::InvalidArgumentError(
          absl::StrCat(where, ": unknown option '", o.name, "' (see headwayd --help)"));
    if (given.count(o.name)) continue;  // the command line wins
    std::string error;
    if (!flag->ParseFrom(o.value, &error))
      return absl::InvalidArgumentError(absl::StrCat(where, ": ", o.name, ": ", error));
    (*origin)[o.name] = where;
  }
  return absl::OkStatus();
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "headway positioning server.\n"
      "  headwayd --listen 0.0.0.0:50051 --tls_cert cert.pem --tls_key key.pem\n"
      "  headwayd --insecure --listen 127.0.0.1:50051   (testing only)");
  absl::ParseCommandLine(argc, argv);
  // Debian's Abseil is built without NDEBUG, so every absl::Mutex lock
  // (gRPC's own, on every completion) also keeps a lock graph for deadlock
  // detection, with a node per mutex (docs/performance.md, "Memory per
  // session": 2-4 KiB of RSS per session under load).
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
  std::map<std::string, std::string> origin;  // flag -> options file line
  if (const std::string path = absl::GetFlag(FLAGS_options); !path.empty()) {
    if (absl::Status st = ApplyOptionsFile(path, FlagsOnCommandLine(argc, argv), &origin); !st.ok())
      return Fail(2, std::string(st.message()));
  }

  std::shared_ptr<grpc::ServerCredentials> creds;
  const std::string cert_path = absl::GetFlag(FLAGS_tls_cert),
                    key_path = absl::GetFlag(FLAGS_tls_key);
  if (!cert_path.empty() || !key_path.empty()) {
    grpc::SslServerCredentialsOptions ssl;
    grpc::SslServerCredentialsOptions::PemKeyCertPair pair;
    constexpr size_t kMaxPemBytes = 1 << 20;
    absl::StatusOr<std::string> cert = headway::io::ReadFileToString(cert_path, kMaxPemBytes);
    if (!cert.ok()) return Fail(2, absl::StrCat("tls_cert: ", cert.status().message()));
    absl::StatusOr<std::string> key = headway::io::ReadFileToString(key_path, kMaxPemBytes);
    if (!key.ok()) return Fail(2, absl::StrCat("tls_key: ", key.status().message()));
    pair.cert_chain = *std::move(cert);
    pair.private_key = *std::move(key);
    ssl.pem_key_cert_pairs.push_back(pair);
    creds = grpc::SslServerCredentials(ssl);
  } else if (absl::GetFlag(FLAGS_insecure)) {
    Log(LogLevel::kWarning, "insecure", {{"error", "serving plaintext without TLS"}});
    creds = grpc::InsecureServerCredentials();
  } else {
    return Fail(2,
                "no TLS configured: pass --tls_cert and --tls_key, or --insecure for plaintext "
                "testing");
  }

  // Maps, the mode model and the service.
  std::map<std::string, std::unique_ptr<headway::server::ServedMap>> maps;
  maps["office"] = std::make_unique<headway::server::ServedMap>(headway::sim::OfficeFloorMap());
  if (const std::string dir = absl::GetFlag(FLAGS_maps_dir); !dir.empty()) {
    std::error_code ec;
    for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
      if (e.path().extension() != ".yaml") continue;
      absl::StatusOr<headway::map::FloorMap> m = headway::map::LoadFloorMap(e.path().string());
      if (!m.ok()) return Fail(1, absl::StrCat("maps_dir: ", m.status().message()));
      auto served = std::make_unique<headway::server::ServedMap>(*std::move(m));
      // Its radio map, when one was built beside it (headway radiomap build).
      std::filesystem::path radio = e.path();
      radio.replace_extension(".radio");
      if (std::error_code radio_ec; std::filesystem::exists(radio, radio_ec)) {
        absl::StatusOr<headway::radio::RadioMap> r = headway::radio::RadioMap::Load(radio.string());
        if (!r.ok()) return Fail(1, absl::StrCat("maps_dir: ", r.status().message()));
        Log(LogLevel::kInfo, "radio_map",
            {{"map", e.path().stem().string()},
             {"scans", absl::StrCat(r->size())},
             {"access_points", absl::StrCat(r->access_points())}});
        served->context.radio = std::make_shared<headway::radio::RadioMap>(*std::move(r));
      }
      maps[e.path().stem().string()] = std::move(served);
    }
    if (ec) return Fail(2, absl::StrCat("maps_dir: ", dir, ": ", ec.message()));
    // A venue's levels: one map per floor, or a floor change could not
    // tell which to move to.
    std::map<std::pair<std::string, int>, std::string> levels;
    for (const auto& [id, served] : maps) {
      const headway::filter::MapContext& c = served->context;
      if (c.venue.empty()) continue;
      const auto [it, fresh] = levels.emplace(std::make_pair(c.venue, c.floor), id);
      if (!fresh)
        return Fail(1, absl::StrCat("maps_dir: maps '", it->second, "' and '", id,
                                    "' are both floor ", c.floor, " of venue '", c.venue, "'"));
    }
    for (const auto& [level, id] : levels)
      Log(LogLevel::kInfo, "venue_level",
          {{"venue", level.first}, {"floor", absl::StrCat(level.second)}, {"map", id}});
  }
  std::optional<headway::CarryingModeClassifier> modes;
  if (const std::string path = absl::GetFlag(FLAGS_modes_model); path != "none") {
    absl::StatusOr<headway::CarryingModeClassifier> c = headway::CarryingModeClassifier::Load(
        path.empty() ? headway::DefaultModeModelPath() : path);
    if (!c.ok()) return Fail(1, absl::StrCat("modes_model: ", c.status().message()));
    modes = *std::move(c);
  }
  headway::server::ServiceOptions options;
  if (const std::string path = absl::GetFlag(FLAGS_tokens); !path.empty()) {
    absl::StatusOr<std::map<std::string, std::string>> t =
        headway::server::ReadTokensFile(path, &options.operator_tokens);
    if (!t.ok()) return Fail(2, absl::StrCat("tokens: ", t.status().message()));
    options.tokens = *std::move(t);
  } else {
    Log(LogLevel::kWarning, "no_tokens", {{"error", "every caller is 'anonymous'"}});
  }
  options.max_sessions = absl::GetFlag(FLAGS_max_sessions);
  options.max_sessions_per_user = absl::GetFlag(FLAGS_max_sessions_per_user);
  options.stream_idle_timeout_s = absl::GetFlag(FLAGS_stream_idle_timeout_s);
  headway::server::TransportOptions transport;
  transport.handshake_timeout_s = absl::GetFlag(FLAGS_handshake_timeout_s);
  transport.max_connection_idle_s = absl::GetFlag(FLAGS_max_connection_idle_s);
  transport.keepalive_time_s = absl::GetFlag(FLAGS_keepalive_time_s);
  transport.keepalive_timeout_s = absl::GetFlag(FLAGS_keepalive_timeout_s);
  // A validation error names its field: add the options file line that set it.
  auto with_origin = [&origin](std::string error) {
    if (auto o = origin.find(error.substr(0, error.find(':'))); o != origin.end())
      absl::StrAppend(&error, " (", o->second, ")");
    return error;
  };
  if (std::string error; !transport.IsValid(&error)) return Fail(2, with_origin(error));
  options.state_dir = absl::GetFlag(FLAGS_state_dir);
  std::string replica = absl::GetFlag(FLAGS_replica_id);
  if (replica.empty()) {
    char host[256] = {};
    gethostname(host, sizeof(host) - 1);
    replica = absl::StrCat(host[0] != 0 ? host : "headwayd", "-", getpid());
  }
  if (const std::string url = absl::GetFlag(FLAGS_store); !url.empty()) {
    headway::server::RedisStoreOptions redis;
    if (absl::Status st = headway::server::ParseRedisUrl(url, &redis); !st.ok())
      return Fail(2, with_origin(std::string(st.message())));
    redis.replica = replica;
    redis.lease_ttl_s = absl::GetFlag(FLAGS_lease_ttl_s);
    redis.timeout_s = absl::GetFlag(FLAGS_store_timeout_s);
    // A session whose replica died and that nobody reopens goes as an idle
    // one would.
    redis.session_ttl_s = absl::GetFlag(FLAGS_idle_timeout_s);
    options.redis = redis;
  }
  options.snapshot_interval_s = absl::GetFlag(FLAGS_snapshot_interval_s);
  options.idle_timeout_s = absl::GetFlag(FLAGS_idle_timeout_s);
  options.stats_interval_s = absl::GetFlag(FLAGS_stats_interval_s);
  options.worker_threads = absl::GetFlag(FLAGS_workers);
  if (options.worker_threads == 0)
    options.worker_threads = std::max(2, 2 * static_cast<int>(std::thread::hardware_concurrency()));
  options.wedge_timeout_s = absl::GetFlag(FLAGS_wedge_timeout_s);
  headway::FilterKind kind;
  if (!headway::ParseFilterKind(absl::GetFlag(FLAGS_filter), &kind)) {
    return Fail(2, absl::StrCat("filter: must be mpf, opf, kf or pdr, got '",
                                absl::GetFlag(FLAGS_filter), "'"));
  }
  options.pipeline = headway::PipelineOptions::ForFilter(kind);
  if (absl::GetFlag(FLAGS_pipeline) == "null") {
    options.null_pipeline = true;
  } else if (absl::GetFlag(FLAGS_pipeline) != "full") {
    return Fail(2, absl::StrCat("pipeline: must be full or null, got '",
                                absl::GetFlag(FLAGS_pipeline), "'"));
  }
  if (std::string error; !options.IsValid(&error)) return Fail(2, with_origin(error));
  const int workers = options.worker_threads;
  headway::server::PositioningService service(std::move(options), std::move(maps),
                                              modes ? &*modes : nullptr);
  if (absl::StatusOr<int> n = service.LoadAll(); !n.ok()) {
    return Fail(1, absl::StrCat("state_dir: ", n.status().message()));
  } else if (*n > 0) {
    Log(LogLevel::kInfo, "sessions_restored",
        {{"sessions", absl::StrCat(*n)}, {"state_dir", absl::GetFlag(FLAGS_state_dir)}});
  }

  headway::server::HttpListener http;
  if (const std::string addr = absl::GetFlag(FLAGS_http_listen); !addr.empty()) {
    http.Get("/metrics", [&service, &http, replica](const headway::server::HttpListener::Request&) {
      std::string text = service.MetricsText(replica);
      headway::server::AppendMetric("headway_http_event_streams", "gauge",
                                    "Live map event streams open.", http.open_streams(), &text);
      headway::server::AppendMetric("headway_http_event_bytes_total", "counter",
                                    "Bytes the live map's event streams wrote.",
                                    static_cast<double>(http.stream_bytes()), &text);
      return headway::server::HttpListener::Response{
          200, "text/plain; version=0.0.4; charset=utf-8", std::move(text)};
    });
    headway::server::AddLiveMap(&service, replica, &http);
    absl::StatusOr<int> port = http.Start(addr);
    if (!port.ok())
      return Fail(absl::IsInvalidArgument(port.status()) ? 2 : 1,
                  with_origin(std::string(port.status().message())));
    Log(LogLevel::kInfo, "http_listening", {{"addr", addr}, {"port", absl::StrCat(*port)}});
  }

  // Every connection holds a descriptor: take what the system allows.
  absl::StatusOr<uint64_t> fd_limit = headway::server::RaiseFileLimit();
  if (!fd_limit.ok()) return Fail(1, std::string(fd_limit.status().message()));

  headway::server::RouteGrpcLogs();
  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  const std::string listen = absl::GetFlag(FLAGS_listen);
  int port = 0, bound_port = 0;
  auto build = [&]() -> std::unique_ptr<grpc::Server> {
    grpc::ServerBuilder builder;
    // After the first build, the port it got (a --listen port of 0 picks one).
    builder.AddListeningPort(
        bound_port == 0 ? listen
                        : absl::StrCat(listen.substr(0, listen.rfind(':')), ":", bound_port),
        creds, &port);
    headway::server::ConfigureTransport(transport, &builder);
    builder.RegisterService(&service);
    return builder.BuildAndStart();
  };
  std::unique_ptr<grpc::Server> server = build();
  if (!server || port == 0) return Fail(1, absl::StrCat("listen: cannot listen on '", listen, "'"));
  bound_port = port;
  Log(LogLevel::kInfo, "listening",
      {{"addr", listen},
       {"port", absl::StrCat(port)},
       {"filter", absl::GetFlag(FLAGS_filter)},
       {"pipeline", absl::GetFlag(FLAGS_pipeline)},
       {"workers", absl::StrCat(workers)},
       {"store", absl::GetFlag(FLAGS_store).empty() ? absl::GetFlag(FLAGS_state_dir)
                                                    : absl::GetFlag(FLAGS_store)},
       {"replica", replica},
       {"fd_limit", absl::StrCat(*fd_limit)}});

  std::signal(SIGTERM, OnSignal);
  std::signal(SIGINT, OnSignal);
  bool healthy = true, store_healthy = true;
  // The store's own health: positioning goes on without it (the server
  // stays SERVING), but durable_seq stops, which operators must see.
  constexpr char kStoreHealth[] = "headway.store";
  server->GetHealthCheckService()->SetServingStatus(kStoreHealth, true);
  auto relisten_at = std::chrono::steady_clock::time_point::max();
  while (!g_stop) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    if (headway::server::TakeAcceptFailure()) {
      // Out of descriptors (the silent connections holding them are closed
      // by the handshake and idle timeouts): listen again in a second. The
      // sessions live in the service; their clients reconnect and resume.
      Log(LogLevel::kError, "listener_failed",
          {{"error", "accept failed; listening again in 1 s"}});
      relisten_at = std::chrono::steady_clock::now() + std::chrono::seconds(1);
    }
    if (std::chrono::steady_clock::now() >= relisten_at) {
      if (server) {  // null after a failed rebuild
        server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(1));
        server.reset();
      }
      server = build();
      relisten_at = server ? std::chrono::steady_clock::time_point::max()
                           : std::chrono::steady_clock::now() + std::chrono::seconds(1);
      if (server) {
        Log(LogLevel::kInfo, "listening_again", {{"port", absl::StrCat(bound_port)}});
      } else {
        Log(LogLevel::kError, "listener_failed", {{"error", "cannot listen; trying again in 1 s"}});
        continue;
      }
      healthy = store_healthy = true;
      server->GetHealthCheckService()->SetServingStatus(kStoreHealth, true);
    }
    if (!server) continue;
    if (const bool h = service.Healthy(); h != healthy) {
      healthy = h;
      server->GetHealthCheckService()->SetServingStatus(h);  // every service, the store's too
      if (h) server->GetHealthCheckService()->SetServingStatus(kStoreHealth, store_healthy);
      Log(h ? LogLevel::kInfo : LogLevel::kError, "health",
          {{"status", h ? "SERVING" : "NOT_SERVING"}});
    }
    if (const bool h = service.StoreHealthy(); h != store_healthy) {
      store_healthy = h;
      if (healthy) server->GetHealthCheckService()->SetServingStatus(kStoreHealth, h);
    }
  }
  Log(LogLevel::kInfo, "shutting_down");
  if (server)
    server->Shutdown(std::chrono::system_clock::now() +
                     std::chrono::milliseconds(
                         static_cast<int64_t>(absl::GetFlag(FLAGS_shutdown_grace_s) * 1000)));
  // Everything acknowledged is in the sessions: keep them for the restart.
  const absl::Status saved = service.SaveAll();
  // Then the leases go, so other replicas take the sessions over at once
  // (a failed save still lets go: the phones resend after durable_seq).
  service.ReleaseLeases();
  if (!saved.ok()) {
    Log(LogLevel::kError, "save_failed", {{"error", std::string(saved.message())}});
    return 1;
  }
  Log(LogLevel::kInfo, "stopped");
  return 0;
}
