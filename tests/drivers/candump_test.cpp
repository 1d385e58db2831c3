// candump -l parsing and formatting: round trips for every frame kind and each malformed case.
#include "drivers/can/candump/candump.h"

#include <random>

#include <gtest/gtest.h>

#include "tests/support/test_support.h"

namespace retrace::drivers::candump {
namespace {

TEST(Candump, ParsesExtendedFrame) {
  auto record = parse_line("(1436509052.249713) can0 18FEF100#FF0A1BFFFFFFFFFF");
  ASSERT_TRUE(record) << record.message();
  EXPECT_EQ(record->interface, "can0");
  EXPECT_EQ(record->frame.t_ns, 1436509052249713000LL);
  EXPECT_TRUE(record->frame.extended);
  EXPECT_FALSE(record->frame.remote);
  EXPECT_FALSE(record->frame.error);
  EXPECT_EQ(record->frame.id, 0x18FEF100u);
  EXPECT_EQ(record->frame.length, 8);
  EXPECT_EQ(record->frame.data[1], 0x0A);
  EXPECT_EQ(record->frame.data[2], 0x1B);
}

TEST(Candump, ParsesStandardRemoteAndErrorFrames) {
  auto standard = parse_line("(0000000001.000000) vcan1 123#DEAD");
  ASSERT_TRUE(standard) << standard.message();
  EXPECT_FALSE(standard->frame.extended);
  EXPECT_EQ(standard->frame.id, 0x123u);
  EXPECT_EQ(standard->frame.length, 2);
  EXPECT_EQ(standard->frame.t_ns, 1'000'000'000);

  auto empty = parse_line("(1.000001) can0 7FF#");
  ASSERT_TRUE(empty) << empty.message();
  EXPECT_EQ(empty->frame.length, 0);
  EXPECT_EQ(empty->frame.t_ns, 1'000'001'000);

  auto remote = parse_line("(1436509052.250112) can0 123#R");
  ASSERT_TRUE(remote) << remote.message();
  EXPECT_TRUE(remote->frame.remote);
  EXPECT_EQ(remote->frame.length, 0);
  auto remote_dlc = parse_line("(1436509052.250112) can0 123#R4");
  ASSERT_TRUE(remote_dlc) << remote_dlc.message();
  EXPECT_EQ(remote_dlc->frame.length, 4);

  auto error = parse_line("(1436509052.250300) can0 20000080#0000000000000000");
  ASSERT_TRUE(error) << error.message();
  EXPECT_TRUE(error->frame.error);
  EXPECT_FALSE(error->frame.extended);
  EXPECT_EQ(error->frame.id, 0x80u);
}

TEST(Candump, FormatsLikeCandump) {
  CanFrame frame;
  frame.t_ns = 1436509052249713000LL;
  frame.id = 0x18FEF100;
  frame.extended = true;
  frame.length = 8;
  frame.data = {0xFF, 0x0A, 0x1B, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF};
  EXPECT_EQ(format_line(frame, "can0"), "(1436509052.249713) can0 18FEF100#FF0A1BFFFFFFFFFF");

  CanFrame small;
  small.t_ns = 12'500'000'999;  // sub-microsecond digits are truncated
  small.id = 0x12;
  small.length = 1;
  small.data[0] = 0xAB;
  EXPECT_EQ(format_line(small, "can1"), "(0000000012.500000) can1 012#AB");

  CanFrame remote;
  remote.id = 0x123;
  remote.remote = true;
  remote.length = 3;
  EXPECT_EQ(format_line(remote, "can0"), "(0000000000.000000) can0 123#R3");

  CanFrame error;
  error.error = true;
  error.id = 0x80;
  error.length = 8;
  EXPECT_EQ(format_line(error, "can0"), "(0000000000.000000) can0 20000080#0000000000000000");
}

TEST(Candump, RandomFramesRoundTrip) {
  auto rng = retrace::testing::seeded_rng(1234);
  for (int i = 0; i < 2000; ++i) {
    CanFrame frame;
    frame.t_ns = static_cast<platform::TimeNs>(rng() % 4'000'000'000'000'000ULL) / 1000 * 1000;
    const int kind = static_cast<int>(rng() % 4);
    frame.extended = kind == 1;
    frame.remote = kind == 2;
    frame.error = kind == 3;
    frame.id = static_cast<std::uint32_t>(rng()) & (frame.extended || frame.error ? 0x1FFFFFFFu : 0x7FFu);
    frame.length = static_cast<std::uint8_t>(rng() % 9);
    if (!frame.remote) {
      for (int b = 0; b < frame.length; ++b) frame.data[b] = static_cast<std::uint8_t>(rng());
    }
    const std::string line = format_line(frame, "can0");
    auto parsed = parse_line(line);
    ASSERT_TRUE(parsed) << line << ": " << parsed.message();
    EXPECT_EQ(parsed->frame, frame) << line;
    EXPECT_EQ(format_line(parsed->frame, parsed->interface), line);
  }
}

struct Malformed {
  const char* line;
  const char* says;  // part of the expected message
};

void PrintTo(const Malformed& m, std::ostream* os) { *os << '"' << m.line << '"'; }

class CandumpMalformed : public ::testing::TestWithParam<Malformed> {};

TEST_P(CandumpMalformed, IsRejectedWithReason) {
  auto record = parse_line(GetParam().line);
  ASSERT_FALSE(record) << GetParam().line;
  EXPECT_NE(record.message().find(GetParam().says), std::string::npos) << record.message();
}

INSTANTIATE_TEST_SUITE_P(
    Lines, CandumpMalformed,
    ::testing::Values(Malformed{"", "expected 3 fields"}, Malformed{"(1.000000) can0", "expected 3 fields"},
                      Malformed{"(1.000000) can0 123#00 extra", "expected 3 fields"},
                      Malformed{"1.000000 can0 123#00", "timestamp"},
                      Malformed{"(1.000000 can0 123#00", "timestamp"},
                      Malformed{"(1) can0 123#00", "six decimals"},
                      Malformed{"(1.00000) can0 123#00", "exactly six decimals"},
                      Malformed{"(1.0000000) can0 123#00", "exactly six decimals"},
                      Malformed{"(-1.000000) can0 123#00", "not a decimal"},
                      Malformed{"(1x.000000) can0 123#00", "not a decimal"},
                      Malformed{"(99999999999.000000) can0 123#00", "out of range"},
                      Malformed{"(1.000000) can0 12300", "expected '<id>#<data>'"},
                      Malformed{"(1.000000) can0 12#00", "3 (standard) or 8 (extended)"},
                      Malformed{"(1.000000) can0 1234#00", "3 (standard) or 8 (extended)"},
                      Malformed{"(1.000000) can0 G23#00", "3 (standard) or 8 (extended)"},
                      Malformed{"(1.000000) can0 800#00", "exceeds 0x7FF"},
                      Malformed{"(1.000000) can0 40000000#00", "exceeds 29 bits"},
                      Malformed{"(1.000000) can0 123#0", "odd number"},
                      Malformed{"(1.000000) can0 123#000000000000000000", "more than 8"},
                      Malformed{"(1.000000) can0 123#0G", "not hexadecimal"},
                      Malformed{"(1.000000) can0 123#R9", "remote frame length"},
                      Malformed{"(1.000000) can0 123#R12", "remote frame length"},
                      Malformed{"(1.000000) can0 20000080#R", "error frame cannot be a remote"},
                      Malformed{"(1.000000) can0 123##100", "CAN FD"},
                      Malformed{"(1.000000) can0123456789abcdef 123#00", "longer than 15"}));

TEST(Candump, LogNamesSourceAndLine) {
  const std::string text =
      "(0000000001.000000) can0 123#00\n"
      "(0000000001.000100) can0 123#01\r\n"
      "(0000000001.000200) can0 123#0\n";
  auto records = parse_log(text, "run/can.log");
  ASSERT_FALSE(records);
  EXPECT_EQ(records.message().rfind("run/can.log:3: ", 0), 0u) << records.message();
  EXPECT_NE(records.message().find("odd number"), std::string::npos);
}

TEST(Candump, LogRejectsDecreasingTimeAndEmptyLines) {
  auto back = parse_log("(2.000000) can0 123#00\n(1.000000) can0 123#00\n", "can.log");
  ASSERT_FALSE(back);
  EXPECT_EQ(back.message().rfind("can.log:2: ", 0), 0u) << back.message();
  EXPECT_NE(back.message().find("before the previous"), std::string::npos);

  auto blank = parse_log("(1.000000) can0 123#00\n\n(2.000000) can0 123#00\n", "can.log");
  ASSERT_FALSE(blank);
  EXPECT_EQ(blank.message().rfind("can.log:2: ", 0), 0u) << blank.message();
}

TEST(Candump, LogAcceptsEqualTimesAndCrLf) {
  auto records = parse_log("(1.000000) can0 123#00\r\n(1.000000) can1 18FEF100#\r\n", "can.log");
  ASSERT_TRUE(records) << records.message();
  ASSERT_EQ(records->size(), 2u);
  EXPECT_EQ((*records)[1].interface, "can1");
  EXPECT_TRUE(parse_log("", "can.log"));
}

}  // namespace
}  // namespace retrace::drivers::candump
