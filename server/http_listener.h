// headwayd --http_listen: a small HTTP/1.1 listener beside the gRPC port
// (Debian's cpp-httplib): /metrics in the Prometheus text format (read-only
// and unauthenticated, like any metrics endpoint) and the live map's data
// (web_api.h: bearer tokens).
#ifndef HEADWAY_SERVER_HTTP_LISTENER_H_
#define HEADWAY_SERVER_HTTP_LISTENER_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/statusor.h"

namespace httplib {
class Server;
}

namespace headway::server {

class HttpListener {
 public:
  struct Request {
    std::vector<std::string> matches;  // the path pattern's groups
    std::string authorization;         // the Authorization header
    std::map<std::string, std::string> query;
  };
  struct Response {
    Response() = default;
    Response(int code, std::string content_type, std::string content)
        : status(code), type(std::move(content_type)), body(std::move(content)) {}
    int status = 200;
    std::string type = "text/plain; charset=utf-8";
    std::string body;
    // Set: a stream (server-sent events) instead of `body`: each call gives
    // the next chunk (empty: none yet; it should not wait for more than a
    // second, so that Stop is not held up); false ends it.
    std::function<bool(std::string* chunk)> stream;
  };
  // Streams hold one of the listener's threads each: beyond this many, 503.
  // (A page holds one, two while a session's cloud is open.)
  static constexpr int kMaxStreams = 16;
  using Handler = std::function<Response(const Request&)>;

  HttpListener();
  ~HttpListener();  // stops

  // Before Start. `pattern`: a regular expression over the whole path.
  void Get(const std::string& pattern, Handler handler);
  // Listens on "HOST:PORT" (port 0 picks one) on its own threads; the port.
  absl::StatusOr<int> Start(const std::string& address);
  void Stop();
  // Event streams open now, and the bytes all of them have written.
  int open_streams() const { return streams_->load(); }
  uint64_t stream_bytes() const { return stream_bytes_->load(); }

 private:
  std::unique_ptr<httplib::Server> server_;
  std::thread thread_;
  std::atomic<bool> listening_done_{false};
  std::shared_ptr<std::atomic<int>> streams_ = std::make_shared<std::atomic<int>>(0);
  std::shared_ptr<std::atomic<uint64_t>> stream_bytes_ = std::make_shared<std::atomic<uint64_t>>(0);
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_HTTP_LISTENER_H_
