// The live map page (headwayd --http_listen): the page itself, plain HTML,
// CSS and JavaScript from server/web/ compiled into the binary, and the data
// it polls, with the same bearer tokens as the gRPC API (an operator token
// sees every session, a user's only their own; anything else answers 401).
//   GET /?token=TOKEN             the page (401 and a token form without one)
//   GET /app.js, /style.css       its script and style
//   GET /api/maps                 the served maps (JSON)
//   GET /api/maps/ID.png          a map's occupancy image
//   GET /api/sessions             the caller's sessions (JSON), with the replica
//   GET /api/events               server-sent events: every session, then what changes
//   GET /api/sessions/USER/ID/particles         one session's MPF particles (JSON)
//   GET /api/sessions/USER/ID/particles/events  the same, pushed after each batch
// At most HttpListener::kMaxStreams event streams are open at once.
#ifndef HEADWAY_SERVER_WEB_API_H_
#define HEADWAY_SERVER_WEB_API_H_

#include <string>

#include "server/http_listener.h"
#include "server/positioning_service.h"

namespace headway::server {

namespace web {
extern const char kIndexHtml[], kAppJs[], kStyleCss[];
}  // namespace web

// Registers the page and its data on `http` (before it starts); `service`
// must outlive it.
void AddLiveMap(const PositioningService* service, const std::string& replica, HttpListener* http);

}  // namespace headway::server

#endif  // HEADWAY_SERVER_WEB_API_H_
