// The live map's page and data over real HTTP on loopback, against a real
// service with replayed walks: tokens (none, unknown, a user's, an
// operator's), what each caller sees, maps, and a session that ends while
// it is watched.
#include "server/web_api.h"

#include "core/io/json.h"
#include "tests/server/service_fixture.h"

// Last: its macros trip over Eigen's headers when before them.
#include <httplib.h>  // NOLINT(build/include_order)

namespace headway::server {
namespace {

class WebApiTest : public PositioningServiceTest {
 protected:
  void SetUp() override {
    Start("", 3600, [](ServiceOptions* o) {
      o->tokens["tok-ops"] = "ops";
      o->operator_tokens = {"tok-ops"};
    });
    AddLiveMap(service_.get(), "replica-1", &http_);
    absl::StatusOr<int> port = http_.Start("127.0.0.1:0");
    ASSERT_TRUE(port.ok()) << port.status();
    client_ = std::make_unique<httplib::Client>("127.0.0.1", *port);
  }
  void TearDown() override {
    http_.Stop();
    PositioningServiceTest::TearDown();
  }
  httplib::Result Get(const std::string& path, const std::string& token = "") {
    httplib::Headers h;
    if (!token.empty()) h.emplace("Authorization", "Bearer " + token);
    return client_->Get(path.c_str(), h);
  }
  // A walk left open on the server (the client vanished after 10 batches).
  void OpenSession(const std::string& id, const std::string& token) {
    client::ReplayOptions o = Options(id, token);
    o.vanish_after_batches = 10;
    ASSERT_TRUE(client::Replay([&] { return Channel(); }, walk_->events, o).ok());
  }

  HttpListener http_;
  std::unique_ptr<httplib::Client> client_;
};

TEST_F(WebApiTest, ThePageNeedsAValidTokenInItsAddress) {
  for (const char* path : {"/", "/?token=", "/?token=not-a-token"}) {
    httplib::Result r = Get(path);
    ASSERT_TRUE(r) << path;
    EXPECT_EQ(r->status, 401) << path;
    EXPECT_NE(r->body.find("<form"), std::string::npos) << path;  // it asks for one
  }
  httplib::Result page = Get("/?token=tok-alice");
  ASSERT_TRUE(page);
  EXPECT_EQ(page->status, 200);
  EXPECT_NE(page->body.find("app.js"), std::string::npos);
  httplib::Result js = Get("/app.js");
  ASSERT_TRUE(js);
  EXPECT_EQ(js->get_header_value("Content-Type"), "text/javascript; charset=utf-8");
  EXPECT_NE(js->body.find("/api/sessions"), std::string::npos);
  EXPECT_EQ(Get("/style.css")->status, 200);
  EXPECT_EQ(Get("/nothing")->status, 404);
}

TEST_F(WebApiTest, DataAnswers401WithoutAValidBearerToken) {
  for (const char* path : {"/api/sessions", "/api/maps", "/api/maps/office.png"}) {
    EXPECT_EQ(Get(path)->status, 401) << path;
    EXPECT_EQ(Get(path, "forged")->status, 401) << path;
    // The token in the address is for the page, not the data.
    EXPECT_EQ(Get(std::string(path) + "?token=tok-alice")->status, 401) << path;
  }
}

TEST_F(WebApiTest, AUserSeesTheirOwnSessionsAndAnOperatorSeesAll) {
  OpenSession("walk-a", "tok-alice");
  OpenSession("walk-b", "tok-bob");
  const std::string alice = Get("/api/sessions", "tok-alice")->body;
  EXPECT_NE(alice.find("\"id\":\"walk-a\""), std::string::npos) << alice;
  EXPECT_EQ(alice.find("walk-b"), std::string::npos) << alice;
  EXPECT_NE(alice.find("\"replica\":\"replica-1\""), std::string::npos);
  EXPECT_NE(alice.find("\"radius67_m\""), std::string::npos);
  EXPECT_NE(alice.find("\"recent\":[["), std::string::npos);  // its tail
  const std::string carol = Get("/api/sessions", "tok-carol")->body;
  EXPECT_EQ(carol, "{\"replica\":\"replica-1\",\"sessions\":[]}");
  const std::string ops = Get("/api/sessions", "tok-ops")->body;
  EXPECT_NE(ops.find("walk-a"), std::string::npos);
  EXPECT_NE(ops.find("walk-b"), std::string::npos);
  // Parses as JSON, with the fields the page draws.
  absl::StatusOr<io::JsonValue> parsed = io::ParseJson(ops, "sessions");
  ASSERT_TRUE(parsed.ok()) << parsed.status();
}

TEST_F(WebApiTest, MapsAndTheirImagesAndUnknownMaps) {
  httplib::Result maps = Get("/api/maps", "tok-alice");
  ASSERT_TRUE(maps);
  EXPECT_NE(maps->body.find("\"id\":\"office\""), std::string::npos) << maps->body;
  httplib::Result png = Get("/api/maps/office.png", "tok-alice");
  ASSERT_TRUE(png);
  EXPECT_EQ(png->status, 200);
  EXPECT_EQ(png->body.substr(0, 4), "\x89PNG");
  httplib::Result unknown = Get("/api/maps/atlantis.png", "tok-alice");
  EXPECT_EQ(unknown->status, 404);
  EXPECT_NE(unknown->body.find("unknown map 'atlantis'"), std::string::npos);
}

TEST_F(WebApiTest, ASessionThatEndsWhileWatchedLeavesTheList) {
  OpenSession("walk-e", "tok-alice");
  ASSERT_NE(Get("/api/sessions", "tok-alice")->body.find("walk-e"), std::string::npos);
  ASSERT_TRUE(EndSessionRpc(Channel(), "walk-e", "tok-alice").ok());
  EXPECT_EQ(Get("/api/sessions", "tok-alice")->body.find("walk-e"), std::string::npos);
}

TEST_F(WebApiTest, AParticleCloudForThoseWhoMaySeeTheSession) {
  OpenSession("walk-p", "tok-alice");
  httplib::Result own = Get("/api/sessions/alice/walk-p/particles", "tok-alice");
  ASSERT_TRUE(own);
  ASSERT_EQ(own->status, 200) << own->body;
  absl::StatusOr<io::JsonValue> cloud = io::ParseJson(own->body, "particles");
  ASSERT_TRUE(cloud.ok()) << cloud.status();
  const io::JsonValue* particles = io::JsonMember(*cloud, "particles");
  ASSERT_NE(particles, nullptr);
  ASSERT_TRUE(particles->has_list_value());
  EXPECT_GT(particles->list_value().values_size(), 100);    // an MPF's live set
  EXPECT_NE(own->body.find(",1.000,"), std::string::npos);  // the heaviest is 1
  EXPECT_EQ(Get("/api/sessions/alice/walk-p/particles", "tok-ops")->status, 200);
  EXPECT_EQ(Get("/api/sessions/alice/walk-p/particles", "tok-bob")->status, 404);
  EXPECT_EQ(Get("/api/sessions/alice/nope/particles", "tok-alice")->status, 404);
  EXPECT_EQ(Get("/api/sessions/alice/walk-p/particles")->status, 401);
}

// The event stream: a sessions document per event, live; a session that
// ends while watched is gone from the next events.
TEST_F(WebApiTest, EventsStreamTheSessionsLive) {
  OpenSession("walk-s", "tok-alice");
  EXPECT_EQ(Get("/api/events")->status, 401);
  std::vector<std::string> events;
  std::string buffer;
  bool ended = false;
  httplib::Headers h = {{"Authorization", "Bearer tok-alice"}};
  httplib::Result r = client_->Get("/api/events", h, [&](const char* data, size_t n) {
    buffer.append(data, n);
    for (size_t end; (end = buffer.find("\n\n")) != std::string::npos;) {
      events.push_back(buffer.substr(0, end));
      buffer.erase(0, end + 2);
    }
    if (events.size() == 1 && !ended) {  // watched: now it ends
      ended = true;
      EXPECT_TRUE(EndSessionRpc(Channel(), "walk-s", "tok-alice").ok());
    }
    return events.size() < 3;
  });
  ASSERT_GE(events.size(), 3u);
  EXPECT_EQ(events[0].rfind("data: {\"replica\":\"replica-1\"", 0), 0u) << events[0];
  EXPECT_NE(events[0].find("walk-s"), std::string::npos);
  EXPECT_EQ(events[2].find("walk-s"), std::string::npos) << events[2];
}

}  // namespace
}  // namespace headway::server
