#include "platform/text.h"

#include <gtest/gtest.h>

namespace retrace::platform {
namespace {

TEST(Text, NumbersAreParsedStrictly) {
  EXPECT_EQ(parse_int64("-42"), -42);
  EXPECT_EQ(parse_int64("42x"), std::nullopt);
  EXPECT_EQ(parse_int64(""), std::nullopt);
  EXPECT_EQ(parse_int64(" 1"), std::nullopt);
  EXPECT_EQ(parse_uint64("-1"), std::nullopt);
  EXPECT_EQ(parse_hex("18FEF100"), 0x18FEF100u);
  EXPECT_EQ(parse_hex("0x10"), std::nullopt);
  EXPECT_DOUBLE_EQ(*parse_double("1.5e3"), 1500.0);
  EXPECT_EQ(parse_double("nan"), std::nullopt);
  EXPECT_EQ(parse_double("inf"), std::nullopt);
  EXPECT_EQ(parse_double("1.0.0"), std::nullopt);
}

TEST(Text, SplitKeepsEmptyFieldsAndWhitespaceSplitDropsThem) {
  auto fields = split("a,,b,", ',');
  ASSERT_EQ(fields.size(), 4u);
  EXPECT_EQ(fields[1], "");
  EXPECT_EQ(fields[3], "");
  auto words = split_whitespace("  1 \t 2   3 ");
  ASSERT_EQ(words.size(), 3u);
  EXPECT_EQ(words[2], "3");
}

TEST(Text, LineReaderCountsLinesAndStripsCarriageReturns) {
  LineReader reader("one\r\ntwo\n\nfour");
  std::string_view line;
  ASSERT_TRUE(reader.next(line));
  EXPECT_EQ(line, "one");
  ASSERT_TRUE(reader.next(line));
  EXPECT_EQ(line, "two");
  ASSERT_TRUE(reader.next(line));
  EXPECT_EQ(line, "");
  ASSERT_TRUE(reader.next(line));
  EXPECT_EQ(line, "four");
  EXPECT_EQ(reader.line_number(), 4);
  EXPECT_FALSE(reader.next(line));
}

}  // namespace
}  // namespace retrace::platform
