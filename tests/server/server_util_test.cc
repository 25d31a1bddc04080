// The server's structured log lines and options file parser.
#include <unistd.h>

#include <fstream>

#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/auth.h"
#include "server/log.h"
#include "server/options_file.h"

namespace headway::server {
namespace {

TEST(LogTest, FormatsLogfmtWithQuotedValues) {
  // 2026-12-13T23:10:02.117Z
  const int64_t t = 1797203402117000;  // us
  EXPECT_EQ(FormatLogLine(t, LogLevel::kWarning, "stream_refused",
                          {{"user", "alice"}, {"error", "batch 3: t \"went\" back"}, {"n", ""}}),
            "ts=2026-12-13T23:10:02.117Z level=warning event=stream_refused user=alice "
            "error=\"batch 3: t \\\"went\\\" back\" n=\"\"");
  EXPECT_EQ(FormatLogLine(t, LogLevel::kInfo, "stats", {{"a", "x=y"}, {"b", "2\n3"}}),
            "ts=2026-12-13T23:10:02.117Z level=info event=stats a=\"x=y\" b=\"2\\n3\"");
}

TEST(LogTest, UserTextIsCutAndEscaped) {
  // A 1 MB map id made a 1 MB log line (issue 13, probe finding 13).
  const std::string huge(1 << 20, 'm');
  const std::string line = FormatLogLine(0, LogLevel::kInfo, "e", {{"map", huge}});
  EXPECT_LT(line.size(), 400u);
  EXPECT_THAT(line, testing::HasSubstr("...(1048576 bytes)"));
  EXPECT_THAT(FormatLogLine(0, LogLevel::kInfo, "e", {{"v", "a\x1b[2Jb"}}),
              testing::EndsWith("v=\"a\\x1b[2Jb\""));
  EXPECT_EQ(Echo("s\xff\n"), "s\\xff\\x0a");
  EXPECT_EQ(Echo(std::string(100, 'x'), 4), "xxxx...(100 bytes)");
}

class OptionsFileTest : public ::testing::Test {
 protected:
  std::string Write(const std::string& text) {
    const std::string path = ::testing::TempDir() + "/headway_options_" + std::to_string(getpid());
    std::ofstream(path) << text;
    return path;
  }
};

TEST_F(OptionsFileTest, ReadsNamesValuesAndLines) {
  const std::string path = Write(
      "# headwayd\n\nmax_sessions = 5000\n  state_dir=\"/var/lib/headway state\"  \n"
      "insecure = true # not a comment: part of the value\n");
  absl::StatusOr<std::vector<OptionLine>> o = ReadOptionsFile(path);
  ASSERT_TRUE(o.ok()) << o.status();
  ASSERT_EQ(o->size(), 3u);
  EXPECT_EQ((*o)[0].name, "max_sessions");
  EXPECT_EQ((*o)[0].value, "5000");
  EXPECT_EQ((*o)[0].line, 3);
  EXPECT_EQ((*o)[1].value, "/var/lib/headway state");
  EXPECT_EQ((*o)[2].value, "true # not a comment: part of the value");
}

TEST_F(OptionsFileTest, ErrorsNameTheFileAndLine) {
  std::string path = Write("workers = 2\nworkers = 3\n");
  EXPECT_THAT(std::string(ReadOptionsFile(path).status().message()),
              testing::EndsWith(":2: workers: given twice"));
  path = Write("\nworkers\n");
  EXPECT_THAT(std::string(ReadOptionsFile(path).status().message()),
              testing::EndsWith(":2: expected 'name = value'"));
  path = Write("max sessions = 2\n");
  EXPECT_THAT(std::string(ReadOptionsFile(path).status().message()),
              testing::HasSubstr(":1: bad option name"));
  EXPECT_EQ(ReadOptionsFile("/nonexistent/headway.options").status().code(),
            absl::StatusCode::kNotFound);
}

TEST(TokensFileTest, UsersAndOperatorsAndErrorsByLine) {
  const std::string path = ::testing::TempDir() + "/tokens_" + std::to_string(getpid());
  std::ofstream(path) << "# tokens\ntok-a alice\n\ntok-op ops operator\ntok-a2 alice\n";
  std::set<std::string> operators;
  absl::StatusOr<TokenMap> t = ReadTokensFile(path, &operators);
  ASSERT_TRUE(t.ok()) << t.status();
  EXPECT_EQ(t->size(), 3u);
  EXPECT_EQ(t->at("tok-op"), "ops");
  EXPECT_EQ(operators, std::set<std::string>{"tok-op"});  // the token, not every token of ops
  for (const auto& [text, error] : std::vector<std::pair<std::string, std::string>>{
           {"tok-a alice admin\n", ":1: expected 'TOKEN USER' or 'TOKEN USER operator'"},
           {"tok-a\n", ":1: expected"},
           {"tok-a alice\ntok-a bob\n", ":2: token given twice"},
           {"tok-a alice\ntok-b ali/ce\n", ":2: a user name cannot contain '/'"}}) {
    std::ofstream(path) << text;
    absl::StatusOr<TokenMap> bad = ReadTokensFile(path);
    EXPECT_FALSE(bad.ok()) << text;
    EXPECT_THAT(std::string(bad.status().message()), testing::HasSubstr(error)) << text;
  }
}

}  // namespace
}  // namespace headway::server
