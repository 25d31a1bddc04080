// The live map's page and data over real HTTP on loopback, against a real
// service with replayed walks: tokens (none, unknown, a user's, an
// operator's), what each caller sees, maps, the event streams (deltas,
// particle clouds), and sessions that end while watched.
#include "server/web_api.h"

#include <algorithm>
#include <chrono>
#include <functional>
#include <thread>

#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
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
    port_ = *port;
    client_ = std::make_unique<httplib::Client>("127.0.0.1", port_);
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
  // A walk left open on the server (the client vanished after 10 batches),
  // once the server has seen its stream go.
  void OpenSession(const std::string& id, const std::string& token) {
    client::ReplayOptions o = Options(id, token);
    o.vanish_after_batches = 10;
    ASSERT_TRUE(client::Replay([&] { return Channel(); }, walk_->events, o).ok());
    for (int i = 0; i < 500; ++i) {
      const std::string all = Get("/api/sessions", "tok-ops")->body;
      const std::string detached = "\"streaming\":false";
      const size_t at = all.find("\"id\":" + io::JsonQuote(id));
      if (at != std::string::npos &&
          all.compare(all.find("\"streaming\":", at), detached.size(), detached) == 0)
        return;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    FAIL() << id << " still streaming";
  }

  // Reads server-sent events from `path` into on_event(name, data) while
  // it returns true, for at most 30 s; false when the stream ended first.
  bool ReadEvents(const std::string& path, const std::string& token,
                  const std::function<bool(const std::string&, const std::string&)>& on_event) {
    httplib::Client c("127.0.0.1", port_);
    c.set_read_timeout(30, 0);
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    std::string buffer;
    bool stopped = false;
    c.Get(path.c_str(), {{"Authorization", "Bearer " + token}}, [&](const char* data, size_t n) {
      buffer.append(data, n);
      for (size_t end; (end = buffer.find("\n\n")) != std::string::npos;) {
        std::string name = "message", payload;
        for (absl::string_view line : absl::StrSplit(buffer.substr(0, end), '\n')) {
          if (absl::ConsumePrefix(&line, "event: ")) name = std::string(line);
          if (absl::ConsumePrefix(&line, "data: ")) payload = std::string(line);
        }
        buffer.erase(0, end + 2);
        if (!payload.empty() && !on_event(name, payload)) stopped = true;
        if (stopped) return false;
      }
      return std::chrono::steady_clock::now() < deadline;
    });
    return stopped;
  }
  static const io::JsonValue& Member(const io::JsonValue& v, const char* name) {
    static const io::JsonValue kNone;
    const io::JsonValue* m = io::JsonMember(v, name);
    EXPECT_NE(m, nullptr) << name;
    return m ? *m : kNone;
  }
  static std::string JsonString(const io::JsonValue& v, const char* name) {
    return Member(v, name).string_value();
  }
  // The session ids in an event's "sessions" (objects) or "gone" ([user, id]).
  static std::vector<std::string> Ids(const io::JsonValue& event, const char* list) {
    std::vector<std::string> ids;
    for (const io::JsonValue& v : Member(event, list).list_value().values())
      ids.push_back(v.has_list_value() ? v.list_value().values(1).string_value()
                                       : JsonString(v, "id"));
    std::sort(ids.begin(), ids.end());
    return ids;
  }
  static io::JsonValue Session(const io::JsonValue& event, const std::string& id) {
    for (const io::JsonValue& v : Member(event, "sessions").list_value().values())
      if (JsonString(v, "id") == id) return v;
    ADD_FAILURE() << "no session " << id;
    return {};
  }

  HttpListener http_;
  int port_ = 0;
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

// The first event carries every session the caller sees; later ones only
// the sessions that changed, each with only its new steps, and the ended
// ones under "gone". Nothing is polled: the events follow the batches.
TEST_F(WebApiTest, EventsPushWhatChangedAndWhatEnded) {
  OpenSession("walk-a", "tok-alice");
  OpenSession("walk-b", "tok-alice");
  EXPECT_EQ(Get("/api/events")->status, 401);
  std::vector<io::JsonValue> events;
  bool acted = false;
  const bool ok =
      ReadEvents("/api/events", "tok-alice", [&](const std::string& name, const std::string& data) {
        if (name != "message") return true;
        absl::StatusOr<io::JsonValue> e = io::ParseJson(data, "event");
        EXPECT_TRUE(e.ok()) << e.status();
        if (!e.ok()) return false;
        events.push_back(*e);
        if (!acted) {  // watched: walk-a walks on two batches, then walk-b ends
          acted = true;
          client::ReplayOptions o = Options("walk-a", "tok-alice");
          o.vanish_after_batches = 12;  // batches 11 and 12
          EXPECT_TRUE(client::Replay([&] { return Channel(); }, walk_->events, o).ok());
          EXPECT_TRUE(EndSessionRpc(Channel(), "walk-b", "tok-alice").ok());
        }
        return Ids(events.back(), "gone").empty();  // until walk-b is gone
      });
  ASSERT_TRUE(ok) << "no event said walk-b was gone";
  ASSERT_GE(events.size(), 2u);
  EXPECT_EQ(Member(events[0], "full").bool_value(), true);
  EXPECT_EQ(Ids(events[0], "sessions"), (std::vector<std::string>{"walk-a", "walk-b"}));
  EXPECT_EQ(JsonString(events[0], "replica"), "replica-1");
  const io::JsonValue a0 = Session(events[0], "walk-a");
  const double steps0 = Member(a0, "steps").number_value();
  double new_points = 0, steps1 = steps0;
  for (size_t i = 1; i < events.size(); ++i) {
    EXPECT_EQ(Member(events[i], "full").bool_value(), false) << i;
    for (const std::string& id : Ids(events[i], "sessions")) {
      EXPECT_EQ(id, "walk-a") << "only walk-a changed, in event " << i;
      const io::JsonValue a = Session(events[i], "walk-a");
      new_points += Member(a, "recent").list_value().values_size();
      steps1 = Member(a, "steps").number_value();
    }
  }
  EXPECT_EQ(Ids(events.back(), "gone"), (std::vector<std::string>{"walk-b"}));
  EXPECT_GT(steps1, steps0);
  // The tail grows by the new steps alone, not the whole tail again.
  EXPECT_EQ(new_points, steps1 - steps0);
  EXPECT_GT(Member(a0, "recent").list_value().values_size(), new_points);
}

// A session that ends and opens again under the same id (the same walk, so
// the same batch count) is not taken for the old one: the next event says
// it is gone and sends it whole. Also: nothing changed, no event.
TEST_F(WebApiTest, ASessionOpenedAgainUnderTheSameIdIsGoneThenWhole) {
  OpenSession("walk-r", "tok-alice");
  const PositioningService::WebCaller alice{"alice", false};
  PositioningService::WebView view;
  absl::StatusOr<io::JsonValue> first =
      io::ParseJson(service_->SessionsEventJson(alice, "r", &view), "first");
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_EQ(Ids(*first, "sessions"), std::vector<std::string>{"walk-r"});
  EXPECT_EQ(service_->SessionsEventJson(alice, "r", &view), "");
  ASSERT_TRUE(EndSessionRpc(Channel(), "walk-r", "tok-alice").ok());
  OpenSession("walk-r", "tok-alice");
  absl::StatusOr<io::JsonValue> next =
      io::ParseJson(service_->SessionsEventJson(alice, "r", &view), "next");
  ASSERT_TRUE(next.ok()) << next.status();
  EXPECT_EQ(Ids(*next, "gone"), std::vector<std::string>{"walk-r"});
  ASSERT_EQ(Ids(*next, "sessions"), std::vector<std::string>{"walk-r"});
  EXPECT_EQ(Member(Session(*next, "walk-r"), "recent").list_value().values_size(),
            Member(Session(*first, "walk-r"), "recent").list_value().values_size());
  EXPECT_GT(Member(Session(*next, "walk-r"), "recent").list_value().values_size(), 0);
}

// The selected session's cloud is pushed after its batches, and the stream
// says when the session ends, then ends.
TEST_F(WebApiTest, TheParticleCloudIsPushedUntilTheSessionEnds) {
  OpenSession("walk-c", "tok-alice");
  const std::string path = "/api/sessions/alice/walk-c/particles/events";
  EXPECT_EQ(Get(path)->status, 401);
  EXPECT_EQ(Get(path, "tok-bob")->status, 404);
  EXPECT_EQ(Get("/api/sessions/alice/nope/particles/events", "tok-alice")->status, 404);
  std::vector<std::string> names;
  std::vector<std::string> clouds;
  const bool ended =
      !ReadEvents(path, "tok-alice", [&](const std::string& name, const std::string& data) {
        names.push_back(name);
        if (name == "message") clouds.push_back(data);
        if (clouds.size() == 1 && names.size() == 1) {
          client::ReplayOptions o = Options("walk-c", "tok-alice");
          o.vanish_after_batches = 11;  // batch 11
          EXPECT_TRUE(client::Replay([&] { return Channel(); }, walk_->events, o).ok());
        } else if (clouds.size() == 2 && names.back() == "message") {
          EXPECT_TRUE(EndSessionRpc(Channel(), "walk-c", "tok-alice").ok());
        }
        return names.size() < 10;  // the server ends the stream before
      });
  EXPECT_TRUE(ended) << "the stream did not end with the session";
  ASSERT_EQ(names, (std::vector<std::string>{"message", "message", "gone"}));
  EXPECT_NE(clouds[0], clouds[1]);  // a new batch, a new cloud
  EXPECT_NE(clouds[1].find("\"particles\":[["), std::string::npos);
}

TEST_F(WebApiTest, ASessionsDetailsHaveItsRecoveriesMagnetometerAndLastFix) {
  OpenSession("walk-d", "tok-alice");
  absl::StatusOr<io::JsonValue> r = io::ParseJson(Get("/api/sessions", "tok-alice")->body, "r");
  ASSERT_TRUE(r.ok()) << r.status();
  const io::JsonValue d = Session(*r, "walk-d");
  EXPECT_GE(Member(d, "recoveries").number_value(), 0);
  EXPECT_TRUE(Member(Member(d, "mag"), "coverage").has_number_value());
  EXPECT_TRUE(Member(Member(d, "mag"), "trusted").has_bool_value());
  // The simulated walk has beacon fixes in its first 20 s.
  EXPECT_GT(Member(d, "fixes").number_value(), 0);
  const io::JsonValue fix = Member(d, "last_fix");
  EXPECT_GT(Member(fix, "t_s").number_value(), 0);
  EXPECT_LE(Member(fix, "t_s").number_value(), 11);
  EXPECT_GT(Member(fix, "accuracy_m").number_value(), 0);
}

}  // namespace
}  // namespace headway::server
