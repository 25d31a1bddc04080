#include "server/transport.h"

#include <sys/resource.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <utility>

#include <atomic>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "grpc/support/log.h"
#include "server/log.h"

namespace headway::server {
namespace {

int Ms(double s) { return static_cast<int>(std::lround(s * 1000)); }

std::atomic<bool> g_accept_failed{false};

void OnGrpcLog(gpr_log_func_args* args) {
  const absl::string_view message = args->message;
  if (absl::StrContains(message, "Failed accept")) g_accept_failed = true;
  Log(args->severity == GPR_LOG_SEVERITY_ERROR ? LogLevel::kError : LogLevel::kWarning, "grpc",
      {{"where", absl::StrCat(args->file, ":", args->line)}, {"message", std::string(message)}});
}

}  // namespace

bool TransportOptions::IsValid(std::string* error) const {
  const std::pair<const char*, double> times[] = {{"handshake_timeout_s", handshake_timeout_s},
                                                  {"max_connection_idle_s", max_connection_idle_s},
                                                  {"keepalive_time_s", keepalive_time_s},
                                                  {"keepalive_timeout_s", keepalive_timeout_s}};
  for (const auto& [name, v] : times) {
    if (!(v >= 0.001 && v <= 86400)) {
      *error = absl::StrCat(name, ": must be within [0.001, 86400] s, got ", v);
      return false;
    }
  }
  if (max_receive_message_bytes < 1024) {
    *error =
        absl::StrCat("max_receive_message_bytes: must be >= 1024, got ", max_receive_message_bytes);
    return false;
  }
  return true;
}

void ConfigureTransport(const TransportOptions& o, grpc::ServerBuilder* b) {
  b->AddChannelArgument(GRPC_ARG_SERVER_HANDSHAKE_TIMEOUT_MS, Ms(o.handshake_timeout_s));
  b->AddChannelArgument(GRPC_ARG_MAX_CONNECTION_IDLE_MS, Ms(o.max_connection_idle_s));
  b->AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS, Ms(o.keepalive_time_s));
  b->AddChannelArgument(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, Ms(o.keepalive_timeout_s));
  // Phones' own keepalive pings (every 10 s or more) are welcome; faster
  // ones are a misbehaving client and end with GOAWAY.
  b->AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 10000);
  b->AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  b->SetMaxReceiveMessageSize(o.max_receive_message_bytes);
}

void RouteGrpcLogs() { gpr_set_log_function(OnGrpcLog); }

bool TakeAcceptFailure() { return g_accept_failed.exchange(false); }

absl::StatusOr<uint64_t> RaiseFileLimit() {
  rlimit l{};
  if (::getrlimit(RLIMIT_NOFILE, &l) != 0)
    return absl::InternalError(absl::StrCat("getrlimit: ", std::strerror(errno)));
  if (l.rlim_cur < l.rlim_max) {
    rlimit raised = l;
    raised.rlim_cur = l.rlim_max;
    if (::setrlimit(RLIMIT_NOFILE, &raised) == 0) l = raised;
  }
  return static_cast<uint64_t>(l.rlim_cur);
}

}  // namespace headway::server
