// The state_dir store: protobuf files under digest names, older byte
// layouts, and what a folder left by a crash or an older build holds.
#include "server/session_store.h"

#include <filesystem>
#include <fstream>

#include "absl/strings/str_cat.h"
#include "core/state_io.h"
#include "gtest/gtest.h"
#include "headway/v1/positioning.pb.h"
#include "headway/v1/state.pb.h"
#include "tests/test_util.h"

namespace headway::server {
namespace {

SessionRecord Record(const std::string& user, const std::string& id, uint64_t seq) {
  SessionRecord r;
  r.user = user;
  r.id = id;
  r.map_id = "office";
  r.last_acked_seq = seq;
  r.samples = 100 * seq;
  r.pipeline = "pipeline bytes " + std::to_string(seq);
  PositionEstimate a, b;
  a.step = 1;
  b.step = 2;
  b.x_m = 1.5;
  r.recent = {{seq, {a, b}}};
  return r;
}

// A session file as the 2026-12-14 builds wrote it: HWSESS2, named after
// the hex of the id alone.
std::string WriteLegacy(const std::string& dir, const SessionRecord& r) {
  StateWriter w;
  w.Raw("HWSESS2", 8);
  w.Put(r.id);
  w.Put(r.user);
  w.Put(r.map_id);
  w.Put(r.last_acked_seq);
  w.Put(r.samples);
  w.Put(r.pipeline);
  w.Put<uint64_t>(0);
  std::string name;
  for (unsigned char c : r.id) absl::StrAppend(&name, absl::Hex(c, absl::kZeroPad2));
  const std::string path = dir + "/" + name + ".session";
  std::ofstream(path, std::ios::binary) << w.bytes();
  return path;
}

TEST(FileSessionStoreTest, RoundTripsUnderDistinctNamesPerUser) {
  const std::string dir = testing::ScratchDir();
  FileSessionStore store(dir);
  EXPECT_NE(store.PathFor("alice", "s1"), store.PathFor("bob", "s1"));
  EXPECT_NE(store.PathFor("a", "b\\0c"), store.PathFor("a\\0b", "c"));
  const std::string longest(128, 'x');
  for (const absl::Status& st :
       store.Save({Record("alice", "s1", 3), Record("bob", "s1", 5), Record("bob", longest, 1)}))
    ASSERT_TRUE(st.ok()) << st;
  std::vector<std::pair<std::string, std::string>> errors;
  std::vector<SessionRecord> loaded = store.LoadAll(&errors);
  EXPECT_TRUE(errors.empty());
  ASSERT_EQ(loaded.size(), 3u);
  int found = 0;
  for (const SessionRecord& r : loaded) {
    if (r.user == "bob" && r.id == "s1") {
      ++found;
      EXPECT_EQ(r.last_acked_seq, 5u);
      EXPECT_EQ(r.pipeline, "pipeline bytes 5");
      ASSERT_EQ(r.recent.size(), 1u);
      ASSERT_EQ(r.recent[0].second.size(), 2u);
      EXPECT_EQ(r.recent[0].second[1].step, 2);
      EXPECT_EQ(r.recent[0].second[1].x_m, 1.5);
    }
  }
  EXPECT_EQ(found, 1);
  ASSERT_TRUE(store.Remove("bob", "s1", "").ok());
  ASSERT_TRUE(store.Remove("bob", "s1", "").ok());  // gone already: fine
  EXPECT_EQ(store.LoadAll(&errors).size(), 2u);
}

TEST(FileSessionStoreTest, OlderFilesLoadAndTheNewerCopyWins) {
  const std::string dir = testing::ScratchDir();
  FileSessionStore store(dir);
  const std::string only_legacy = WriteLegacy(dir, Record("alice", "old", 7));
  // The same session twice: an older legacy copy and a newer current one.
  const std::string stale = WriteLegacy(dir, Record("alice", "both", 2));
  ASSERT_TRUE(store.Save({Record("alice", "both", 9)})[0].ok());
  std::vector<std::pair<std::string, std::string>> errors;
  std::vector<SessionRecord> loaded = store.LoadAll(&errors);
  EXPECT_TRUE(errors.empty()) << errors[0].second;
  ASSERT_EQ(loaded.size(), 2u);
  for (const SessionRecord& r : loaded)
    EXPECT_EQ(r.last_acked_seq, r.id == "old" ? 7u : 9u) << r.id;
  EXPECT_FALSE(std::filesystem::exists(only_legacy));  // renamed to its digest name
  EXPECT_TRUE(std::filesystem::exists(store.PathFor("alice", "old")));
  EXPECT_FALSE(std::filesystem::exists(stale));
  // A second load sees the same, from the current files only.
  EXPECT_EQ(store.LoadAll(&errors).size(), 2u);
  EXPECT_TRUE(errors.empty());
}

// Recent updates as the 2026-12-14 builds wrote them (serialised
// TrackResponses) load; a damaged one costs its batch's resend, not the
// session.
TEST(FileSessionStoreTest, RecentUpdatesLoadAndADamagedOneCostsOnlyItsBatch) {
  const std::string dir = testing::ScratchDir();
  FileSessionStore store(dir);
  v1::SessionFile f;
  f.set_format_version(3);
  f.set_session_id("s");
  f.set_user("alice");
  f.set_map_id("office");
  f.set_last_acked_seq(4);
  v1::TrackResponse u;
  u.mutable_update()->set_step(7);
  u.mutable_update()->set_x_m(2.5);
  v1::RecentBatch* good = f.add_recent();
  good->set_seq(3);
  good->add_updates(u.SerializeAsString());
  v1::RecentBatch* bad = f.add_recent();
  bad->set_seq(4);
  bad->add_updates("\xff\xff not a message");
  std::ofstream(store.PathFor("alice", "s"), std::ios::binary) << f.SerializeAsString();
  std::vector<std::pair<std::string, std::string>> errors;
  const std::vector<SessionRecord> loaded = store.LoadAll(&errors);
  EXPECT_TRUE(errors.empty());
  ASSERT_EQ(loaded.size(), 1u);
  EXPECT_EQ(loaded[0].last_acked_seq, 4u);
  ASSERT_EQ(loaded[0].recent.size(), 1u);
  EXPECT_EQ(loaded[0].recent[0].first, 3u);
  ASSERT_EQ(loaded[0].recent[0].second.size(), 1u);
  EXPECT_EQ(loaded[0].recent[0].second[0].step, 7);
  EXPECT_EQ(loaded[0].recent[0].second[0].x_m, 2.5);
}

TEST(FileSessionStoreTest, AFileOfAnotherVersionIsRefusedByName) {
  const std::string dir = testing::ScratchDir();
  FileSessionStore store(dir);
  v1::SessionFile f;
  f.set_format_version(99);
  f.set_session_id("future");
  std::ofstream(dir + "/future.session", std::ios::binary) << f.SerializeAsString();
  std::vector<std::pair<std::string, std::string>> errors;
  EXPECT_TRUE(store.LoadAll(&errors).empty());
  ASSERT_EQ(errors.size(), 1u);
  EXPECT_NE(errors[0].first.find("future.session"), std::string::npos);
  EXPECT_NE(errors[0].second.find("format_version 99 is not one this build reads (3)"),
            std::string::npos)
      << errors[0].second;
  EXPECT_TRUE(std::filesystem::exists(dir + "/future.session"));  // left for the operator
}

}  // namespace
}  // namespace headway::server
