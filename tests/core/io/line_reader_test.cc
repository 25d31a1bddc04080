#include "core/io/line_reader.h"

#include <string>

#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway::io {
namespace {

using ::headway::testing::ScratchDir;
using ::headway::testing::WriteFile;

std::vector<std::string> ReadLines(const std::string& path,
                                   size_t max = LineReader::kDefaultMaxLineBytes) {
  auto r = LineReader::Open(path, max);
  EXPECT_TRUE(r.ok()) << r.status();
  std::vector<std::string> out;
  absl::string_view line;
  while (true) {
    auto got = (*r)->Next(&line);
    EXPECT_TRUE(got.ok()) << got.status();
    if (!got.ok() || !*got) break;
    out.emplace_back(line);
  }
  return out;
}

TEST(LineReaderTest, HandlesCrLfMissingFinalNewlineAndEmptyLines) {
  const std::string p = WriteFile(ScratchDir() + "/a.txt", "one\r\n\ntwo\nthree");
  EXPECT_EQ(ReadLines(p), (std::vector<std::string>{"one", "", "two", "three"}));
}

TEST(LineReaderTest, LinesLongerThanTheBufferArriveWhole) {
  const std::string big(200000, 'x');
  const std::string p = WriteFile(ScratchDir() + "/b.txt", big + "\nend\n");
  const auto lines = ReadLines(p);
  ASSERT_EQ(lines.size(), 2u);
  EXPECT_EQ(lines[0], big);
  EXPECT_EQ(lines[1], "end");
}

TEST(LineReaderTest, OverlongLineIsAnErrorWithFileAndLine) {
  const std::string p = WriteFile(ScratchDir() + "/c.txt", "ok\n" + std::string(5000, 'y') + "\n");
  auto r = LineReader::Open(p, 1000);
  ASSERT_TRUE(r.ok());
  absl::string_view line;
  ASSERT_TRUE(*(*r)->Next(&line));
  auto got = (*r)->Next(&line);
  ASSERT_FALSE(got.ok());
  EXPECT_NE(got.status().message().find("c.txt:2: line longer than 1000 bytes"), std::string::npos)
      << got.status();
}

TEST(LineReaderTest, MissingFileIsNotFound) {
  auto r = LineReader::Open("/nonexistent/headway.txt");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), absl::StatusCode::kNotFound);
  EXPECT_NE(r.status().message().find("/nonexistent/headway.txt"), std::string::npos);
}

TEST(ParseTest, FiniteDoublesOnlyAndJavaExponents) {
  double v;
  EXPECT_TRUE(ParseFiniteDouble("-6.2561035E-4", &v));
  EXPECT_DOUBLE_EQ(v, -6.2561035e-4);
  EXPECT_TRUE(ParseFiniteDouble(" 9.81 ", &v));
  EXPECT_FALSE(ParseFiniteDouble("nan", &v));
  EXPECT_FALSE(ParseFiniteDouble("inf", &v));
  EXPECT_FALSE(ParseFiniteDouble("1.5x", &v));
  EXPECT_FALSE(ParseFiniteDouble("", &v));
}

TEST(ParseTest, SecondsToNanosecondsKeepsEveryDigit) {
  int64_t t;
  ASSERT_TRUE(ParseSecondsToNs("1234567.123456789", &t));
  EXPECT_EQ(t, 1234567123456789LL);
  ASSERT_TRUE(ParseSecondsToNs("0.485377476", &t));
  EXPECT_EQ(t, 485377476);
  ASSERT_TRUE(ParseSecondsToNs("-2.5", &t));
  EXPECT_EQ(t, -2500000000LL);
  ASSERT_TRUE(ParseSecondsToNs("12", &t));
  EXPECT_EQ(t, 12000000000LL);
  EXPECT_FALSE(ParseSecondsToNs("1.2.3", &t));
  EXPECT_FALSE(ParseSecondsToNs("abc", &t));
}

TEST(SplitTest, FieldsKeepEmptiesWhitespaceDropsThem) {
  EXPECT_EQ(SplitFields("a;;b", ";").size(), 3u);
  EXPECT_EQ(SplitWhitespace("  a \t b  ").size(), 2u);
}

}  // namespace
}  // namespace headway::io
