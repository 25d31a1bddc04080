#include "server/web_api.h"

#include <chrono>
#include <thread>

#include "absl/strings/str_cat.h"
#include "core/io/json.h"

namespace headway::server {
namespace {

using Request = HttpListener::Request;
using Response = HttpListener::Response;

Response Json(int status, std::string body) {
  return {status, "application/json; charset=utf-8", std::move(body)};
}
Response Error(int status, const absl::Status& st) {
  return Json(status, absl::StrCat("{\"error\":", io::JsonQuote(st.message()), "}"));
}

// The form a page load without a valid token gets, with its 401.
constexpr char kTokenForm[] = R"html(<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>headway: token</title></head>
<body><form method="get" action="/"><p>This page needs a headway token.</p>
<input name="token" type="password" autofocus> <button>Open</button></form></body></html>
)html";

// A data route: the caller authenticated by its bearer header, else 401.
template <typename F>
HttpListener::Handler Authed(const PositioningService* service, F f) {
  return [service, f](const Request& r) {
    absl::StatusOr<PositioningService::WebCaller> c = service->WebAuthenticate(r.authorization);
    if (!c.ok()) return Error(401, c.status());
    return f(*c, r);
  };
}

}  // namespace

void AddLiveMap(const PositioningService* service, const std::string& replica, HttpListener* http) {
  // The page's token is in its address; the data requests send it as a
  // bearer header.
  http->Get("/", [service](const Request& r) {
    auto t = r.query.find("token");
    const std::string token = t == r.query.end() ? "" : t->second;
    if (!service->WebAuthenticate("Bearer " + token).ok())
      return Response{401, "text/html; charset=utf-8", kTokenForm};
    return Response{200, "text/html; charset=utf-8", web::kIndexHtml};
  });
  http->Get("/app.js", [](const Request&) {
    return Response{200, "text/javascript; charset=utf-8", web::kAppJs};
  });
  http->Get("/style.css", [](const Request&) {
    return Response{200, "text/css; charset=utf-8", web::kStyleCss};
  });
  using Caller = PositioningService::WebCaller;
  http->Get("/api/maps", Authed(service, [service](const Caller&, const Request&) {
              return Json(200, service->MapsJson());
            }));
  http->Get(R"(/api/maps/([^/]+)\.png)",
            Authed(service, [service](const Caller&, const Request& r) {
              absl::StatusOr<std::string> png = service->MapPng(r.matches.at(0));
              if (!png.ok()) return Error(absl::IsNotFound(png.status()) ? 404 : 500, png.status());
              return Response{200, "image/png", *std::move(png)};
            }));
  // Server-sent events: the caller's sessions twice a second, for as long
  // as the page is open (each event one /api/sessions document).
  http->Get("/api/events", Authed(service, [service, replica](const Caller& c, const Request&) {
              Response out(200, "text/event-stream", "");
              out.stream = [service, replica, caller = c,
                            first = true](std::string* chunk) mutable {
                if (!first) std::this_thread::sleep_for(std::chrono::milliseconds(500));
                first = false;
                *chunk = absl::StrCat("data: ", service->SessionsJson(caller, replica), "\n\n");
                return true;
              };
              return out;
            }));
  http->Get("/api/sessions/([^/]+)/([^/]+)/particles",
            Authed(service, [service](const Caller& c, const Request& r) {
              absl::StatusOr<std::string> p =
                  service->ParticlesJson(c, r.matches.at(0), r.matches.at(1));
              if (!p.ok()) return Error(404, p.status());
              return Json(200, *std::move(p));
            }));
  http->Get("/api/sessions", Authed(service, [service, replica](const Caller& c, const Request&) {
              return Json(200, service->SessionsJson(c, replica));
            }));
}

}  // namespace headway::server
