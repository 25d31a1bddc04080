// headwayd --http_listen: a small HTTP/1.1 listener beside the gRPC port
// (Debian's cpp-httplib), serving /metrics in the Prometheus text format.
// Read-only and unauthenticated, like any metrics endpoint: bind it to an
// address only the monitoring network reaches.
#ifndef HEADWAY_SERVER_HTTP_LISTENER_H_
#define HEADWAY_SERVER_HTTP_LISTENER_H_

#include <atomic>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <thread>

#include "absl/status/statusor.h"

namespace httplib {
class Server;
}

namespace headway::server {

class HttpListener {
 public:
  // A GET path's answer: (content type, body).
  using Handler = std::function<std::pair<std::string, std::string>()>;

  HttpListener();
  ~HttpListener();  // stops

  // Before Start.
  void Get(const std::string& path, Handler handler);
  // Listens on "HOST:PORT" (port 0 picks one) on its own threads; the port.
  absl::StatusOr<int> Start(const std::string& address);
  void Stop();

 private:
  std::unique_ptr<httplib::Server> server_;
  std::thread thread_;
  std::atomic<bool> listening_done_{false};
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_HTTP_LISTENER_H_
