#include "client/cli_flags.h"

#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/reflection.h"
#include "gtest/gtest.h"

ABSL_FLAG(std::string, t_one_data_dir, "", "a folder");
ABSL_FLAG(double, t_one_duration, 30, "seconds");
ABSL_FLAG(int64_t, t_one_seed, 1, "seed");
ABSL_FLAG(bool, t_one_insecure, false, "plaintext");
ABSL_FLAG(std::string, t_one_o, "", "output");
ABSL_FLAG(headway::cli::Range, t_one_band, (headway::cli::Range{1, 2}), "band, Hz");
ABSL_FLAG(double, t_two_duration, 5, "another command's duration");

namespace headway::cli {
namespace {

const Subcommand kOne{"headway one", "t_one_", "The first test command.", {"data-dir"}};

// Parses `args` as given after "headway one". Tests that parse hold an
// absl::FlagSaver, so each starts from the defaults.
absl::Status Parse(std::vector<std::string> args, bool* help = nullptr) {
  std::vector<char*> argv = {const_cast<char*>("headway"), const_cast<char*>("one")};
  for (std::string& a : args) argv.push_back(a.data());
  bool h = false;
  return ParseFlags(kOne, static_cast<int>(argv.size()), argv.data(), 2, help ? help : &h);
}

TEST(CliFlagsTest, EveryWayOfWritingAValue) {
  absl::FlagSaver saver;
  bool help = true;
  ASSERT_TRUE(Parse({"--data_dir=d", "--duration", "12.5", "--seed=7", "--insecure", "-o", "x.csv",
                     "--band", "0.5", "3"},
                    &help)
                  .ok());
  EXPECT_FALSE(help);
  EXPECT_EQ(absl::GetFlag(FLAGS_t_one_data_dir), "d");
  EXPECT_EQ(absl::GetFlag(FLAGS_t_one_duration), 12.5);
  EXPECT_EQ(absl::GetFlag(FLAGS_t_one_seed), 7);
  EXPECT_TRUE(absl::GetFlag(FLAGS_t_one_insecure));
  EXPECT_EQ(absl::GetFlag(FLAGS_t_one_o), "x.csv");
  EXPECT_EQ(absl::GetFlag(FLAGS_t_one_band).lo, 0.5);
  EXPECT_EQ(absl::GetFlag(FLAGS_t_one_band).hi, 3);
  EXPECT_EQ(absl::GetFlag(FLAGS_t_two_duration), 5);  // another command's flag is untouched
}

TEST(CliFlagsTest, NoPrefixTurnsABoolOff) {
  absl::FlagSaver saver;
  absl::SetFlag(&FLAGS_t_one_insecure, true);
  ASSERT_TRUE(Parse({"--data-dir", "d", "--no-insecure"}).ok());
  EXPECT_FALSE(absl::GetFlag(FLAGS_t_one_insecure));
}

TEST(CliFlagsTest, ErrorsNameTheFlagAsTheUserWroteIt) {
  const struct {
    std::vector<std::string> args;
    const char* expect;
  } cases[] = {
      {{"--data-dir", "d", "--bogus", "1"}, "unknown flag --bogus (see 'headway one --help')"},
      // A flag of another subcommand is not one of this one's.
      {{"--data-dir", "d", "--two-duration", "1"}, "unknown flag --two-duration"},
      {{"--duration", "1"}, "--data-dir is required"},
      {{"--data-dir", "d", "--seed"}, "--seed needs a value"},
      {{"--data-dir", "d", "--seed", "x"}, "--seed: Illegal value 'x'"},
      {{"--data-dir", "d", "--band", "1"}, "--band: Illegal value '1'; needs two numbers"},
      {{"--data-dir", "d", "stray"}, "unexpected argument 'stray'"},
      {{"--data-dir", "d", "--no-seed"}, "unknown flag --no-seed"},  // not a bool
  };
  for (const auto& c : cases) {
    absl::FlagSaver saver;
    const absl::Status s = Parse(c.args);
    ASSERT_FALSE(s.ok()) << c.expect;
    EXPECT_NE(s.message().find(c.expect), std::string::npos) << s.message();
    EXPECT_EQ(s.message().find("t_one_"), std::string::npos) << s.message();
  }
}

TEST(CliFlagsTest, HelpListsOnlyThisCommandsFlags) {
  bool help = false;
  EXPECT_TRUE(Parse({"--help"}, &help).ok());
  EXPECT_TRUE(help);
  const std::string usage = Usage(kOne);
  EXPECT_NE(usage.find("The first test command."), std::string::npos);
  EXPECT_NE(usage.find("--data-dir STRING"), std::string::npos);
  EXPECT_NE(usage.find("a folder (required)"), std::string::npos);
  EXPECT_NE(usage.find("--duration NUMBER"), std::string::npos);
  EXPECT_NE(usage.find("(default: 30)"), std::string::npos);
  EXPECT_NE(usage.find("--band LO HI"), std::string::npos);
  EXPECT_NE(usage.find("(default: 1 2)"), std::string::npos);
  EXPECT_EQ(usage.find("another command's duration"), std::string::npos);
}

}  // namespace
}  // namespace headway::cli
