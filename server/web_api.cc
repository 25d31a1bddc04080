#include "server/web_api.h"

#include <chrono>
#include <cstdint>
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

// When an event stream looks for news: at once the first time, then after
// a change, no sooner than kEventGap after it last looked (so a stream wakes
// at most 10 times a second however busy the server, and changes in
// between go out together); a comment line when nothing was written for
// kKeepAlive (two failed writes tell a reader that vanished). Each wait is
// at most a second, so that the listener can stop.
struct EventPacer {
  static constexpr auto kEventGap = std::chrono::milliseconds(100);
  static constexpr auto kKeepAlive = std::chrono::seconds(5);
  bool looked = false;
  uint64_t seen = 0;
  std::chrono::steady_clock::time_point last_look, last_write = std::chrono::steady_clock::now();

  // The change count to remember once the event is built.
  uint64_t Wait(const ChangeFeed& changes) {
    if (!looked) {
      looked = true;
      return changes.count();
    }
    std::this_thread::sleep_until(last_look + kEventGap);
    return changes.WaitPast(seen, std::chrono::seconds(1));
  }
  void Sent(uint64_t now_seen, std::string* chunk) {
    const auto now = std::chrono::steady_clock::now();
    if (now_seen != seen) last_look = now;  // not after a wait that timed out
    seen = now_seen;
    if (!chunk->empty()) {
      last_write = now;
    } else if (now - last_write >= kKeepAlive) {
      *chunk = ":\n\n";
      last_write = now;
    }
  }
};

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
  // Server-sent events: the caller's sessions, pushed when they change (at
  // most every kEventGap; changes in between go out together) and only
  // what changed: the first event every session, then the sessions with a
  // new batch, each with its new steps, and those that ended.
  http->Get("/api/events", Authed(service, [service, replica](const Caller& c, const Request&) {
              Response out(200, "text/event-stream", "");
              out.stream = [service, replica, caller = c, pacer = EventPacer(),
                            view = PositioningService::WebView()](std::string* chunk) mutable {
                const uint64_t seen = pacer.Wait(service->changes());
                if (std::string e = service->SessionsEventJson(caller, replica, &view);
                    !e.empty()) {
                  *chunk = absl::StrCat("data: ", e, "\n\n");
                }
                pacer.Sent(seen, chunk);
                return true;
              };
              return out;
            }));
  // The selected session's particle cloud, pushed after each of its batches
  // while the page has it open; "event: gone" when the session ends.
  http->Get("/api/sessions/([^/]+)/(.+)/particles/events",
            Authed(service, [service](const Caller& c, const Request& r) {
              const std::string user = r.matches.at(0), id = r.matches.at(1);
              // The first cloud answers the request (or its 404) and is the
              // stream's first event.
              PositioningService::WebView::Shown shown;
              EventPacer pacer;
              const uint64_t first_seen = pacer.Wait(service->changes());
              absl::StatusOr<std::string> first = service->ParticlesJson(c, user, id, &shown);
              if (!first.ok()) return Error(404, first.status());
              Response out(200, "text/event-stream", "");
              out.stream = [service, caller = c, user, id, pacer, shown, first_seen,
                            pending = absl::StrCat("data: ", *first, "\n\n"),
                            gone = false](std::string* chunk) mutable {
                if (!pending.empty()) {
                  *chunk = std::move(pending);
                  pending.clear();
                  pacer.Sent(first_seen, chunk);
                  return true;
                }
                if (gone) return false;
                const uint64_t seen = pacer.Wait(service->changes());
                absl::StatusOr<std::string> p = service->ParticlesJson(caller, user, id, &shown);
                if (!p.ok()) {
                  *chunk = "event: gone\ndata: {}\n\n";
                  gone = true;
                } else if (!p->empty()) {
                  *chunk = absl::StrCat("data: ", *p, "\n\n");
                }
                pacer.Sent(seen, chunk);
                return true;
              };
              return out;
            }));
  http->Get("/api/sessions/([^/]+)/(.+)/particles",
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
