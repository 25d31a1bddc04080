#include "server/http_listener.h"

#include <httplib.h>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace headway::server {

HttpListener::HttpListener() : server_(std::make_unique<httplib::Server>()) {
  // Scrapers and browsers only: small requests, and a client that stalls
  // or never reads holds a thread for seconds, not forever.
  server_->set_payload_max_length(64 << 10);
  server_->set_read_timeout(5, 0);
  server_->set_write_timeout(5, 0);
  server_->set_keep_alive_max_count(100);
  // Open event streams hold a thread each: room for kMaxStreams of them and
  // as many ordinary requests.
  server_->new_task_queue = [] { return new httplib::ThreadPool(2 * kMaxStreams); };
  server_->set_error_handler([](const httplib::Request& req, httplib::Response& res) {
    if (res.body.empty())
      res.set_content(absl::StrCat(res.status, ": ", req.path, "\n"), "text/plain");
  });
}

HttpListener::~HttpListener() { Stop(); }

void HttpListener::Get(const std::string& pattern, Handler handler) {
  server_->Get(pattern, [handler, streams = streams_, bytes = stream_bytes_](
                            const httplib::Request& req, httplib::Response& res) {
    Request r;
    for (size_t i = 1; i < req.matches.size(); ++i) r.matches.push_back(req.matches[i]);
    r.authorization = req.get_header_value("Authorization");
    for (const auto& [k, v] : req.params) r.query[k] = v;
    Response out = handler(r);
    res.status = out.status;
    if (!out.stream) {
      res.set_content(std::move(out.body), out.type.c_str());
      return;
    }
    if (streams->fetch_add(1) >= kMaxStreams) {
      streams->fetch_sub(1);
      res.status = 503;
      res.set_content("too many open streams; try again later\n", "text/plain");
      return;
    }
    res.set_header("Cache-Control", "no-cache");
    res.set_chunked_content_provider(
        out.type,
        [next = out.stream, bytes](size_t, httplib::DataSink& sink) {
          std::string chunk;
          if (!next(&chunk)) {
            sink.done();
            return true;
          }
          if (chunk.empty()) return true;  // nothing yet: asked again
          *bytes += chunk.size();
          return sink.write(chunk.data(), chunk.size());  // false: the client went
        },
        [streams](bool) { streams->fetch_sub(1); });
  });
}

absl::StatusOr<int> HttpListener::Start(const std::string& address) {
  const size_t colon = address.rfind(':');
  int port = -1;
  if (colon == std::string::npos || !absl::SimpleAtoi(address.substr(colon + 1), &port) ||
      port < 0 || port > 65535)
    return absl::InvalidArgumentError(
        absl::StrCat("http_listen: '", address, "' is not HOST:PORT"));
  std::string host = address.substr(0, colon);
  if (host.size() > 2 && host.front() == '[' && host.back() == ']')
    host = host.substr(1, host.size() - 2);
  if (port == 0) {
    port = server_->bind_to_any_port(host);
  } else if (!server_->bind_to_port(host, port)) {
    port = -1;
  }
  if (port <= 0)
    return absl::UnavailableError(absl::StrCat("http_listen: cannot listen on '", address, "'"));
  thread_ = std::thread([this] {
    server_->listen_after_bind();
    listening_done_ = true;
  });
  return port;
}

void HttpListener::Stop() {
  if (!thread_.joinable()) return;
  // httplib's stop() does nothing until the listen loop runs: repeat it.
  while (!listening_done_) {
    server_->stop();
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  thread_.join();
}

}  // namespace headway::server
