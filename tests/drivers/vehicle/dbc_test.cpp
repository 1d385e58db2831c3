// DBC parsing (messages, signals, tolerated sections, errors with line:column) and bit-field
// extraction in Intel and Motorola order against an independent 64-bit-word reference.
#include "drivers/can/dbc/dbc.h"

#include <gtest/gtest.h>

#include "drivers/can/odometry/j1939.h"
#include "tests/support/test_support.h"

namespace retrace::drivers::dbc {
namespace {

constexpr const char* kMachine = R"(VERSION "1.2"

NS_ :
	NS_DESC_
	CM_
	BA_DEF_
	VAL_

BS_:

BU_: ECU Retrace

BO_ 2566844672 CCVS: 8 ECU
 SG_ WheelBasedVehicleSpeed : 8|16@1+ (0.00390625,0) [0|250.996] "km/h" Retrace,Logger

BO_ 291 WheelPulses: 4 ECU
 SG_ Count : 7|16@0+ (1,0) [0|65535] "pulses" Retrace
 SG_ Temperature : 16|8@1- (0.5,-10) [-74|53.5] "degC" Vector__XXX

CM_ SG_ 291 Count "Rear axle pulses; wraps at 65535.
Second line of the comment.";
BA_DEF_ SG_ "SPN" INT 0 524287;
BA_ "SPN" SG_ 2566844672 WheelBasedVehicleSpeed 84;
VAL_ 291 Temperature 255 "not available" ;
)";

TEST(Dbc, ParsesMessagesAndSignals) {
  auto db = parse(kMachine, "machine.dbc");
  ASSERT_TRUE(db) << db.message();
  EXPECT_EQ(db->nodes, (std::vector<std::string>{"ECU", "Retrace"}));
  ASSERT_EQ(db->messages.size(), 2u);
  const Message& ccvs = db->messages[0];
  EXPECT_EQ(ccvs.name, "CCVS");
  EXPECT_TRUE(ccvs.extended);
  EXPECT_EQ(ccvs.id, 0x18FEF100u);
  EXPECT_EQ(ccvs.length, 8);
  EXPECT_EQ(ccvs.transmitter, "ECU");
  ASSERT_EQ(ccvs.signals.size(), 1u);
  const Signal& speed = ccvs.signals[0];
  EXPECT_EQ(speed.field.start_bit, 8);
  EXPECT_EQ(speed.field.length, 16);
  EXPECT_FALSE(speed.field.big_endian);
  EXPECT_FALSE(speed.field.is_signed);
  EXPECT_DOUBLE_EQ(speed.field.factor, 1.0 / 256);
  EXPECT_DOUBLE_EQ(speed.maximum, 250.996);
  EXPECT_EQ(speed.unit, "km/h");
  EXPECT_EQ(speed.receivers, (std::vector<std::string>{"Retrace", "Logger"}));

  auto temperature = db->find_signal("WheelPulses", "Temperature");
  ASSERT_TRUE(temperature) << temperature.message();
  EXPECT_TRUE(temperature->field.is_signed);
  EXPECT_DOUBLE_EQ(temperature->field.offset, -10);
  EXPECT_DOUBLE_EQ(temperature->minimum, -74);
  EXPECT_FALSE(temperature->field.extended);
  EXPECT_EQ(temperature->field.id, 291u);
  EXPECT_TRUE(db->find_signal("WheelPulses", "Count")->field.big_endian);
}

TEST(Dbc, DecodesLikeTheJ1939Decoder) {
  auto db = parse(kMachine, "machine.dbc");
  ASSERT_TRUE(db) << db.message();
  const auto speed = db->find_signal("CCVS", "WheelBasedVehicleSpeed");
  ASSERT_TRUE(speed);
  for (double mps : {0.0, 0.4, 3.3, 12.5, 69.0}) {
    const CanFrame frame = j1939::encode_ccvs(0, mps, 0x00);
    const auto kmh = decode(speed->field, frame);
    ASSERT_TRUE(kmh);
    EXPECT_DOUBLE_EQ(*kmh / 3.6, *j1939::decode_ccvs_speed_mps(frame));
  }
  CanFrame other = j1939::encode_ccvs(0, 1.0, 0x00);
  other.id ^= 1;  // another source address: not this message's id
  EXPECT_FALSE(decode(speed->field, other));
}

TEST(Dbc, MotorolaAndSignedValues) {
  CanBitField motorola16{0x10, false, 7, 16, true, false, 1, 0};
  CanFrame f;
  f.id = 0x10;
  f.length = 2;
  f.data[0] = 0x12;
  f.data[1] = 0x34;
  EXPECT_EQ(*extract_raw(motorola16, f), 0x1234u);
  CanBitField motorola12{0x10, false, 3, 12, true, false, 1, 0};  // low nibble of byte 0, then byte 1
  f.data[0] = 0x0A;
  f.data[1] = 0xBC;
  EXPECT_EQ(*extract_raw(motorola12, f), 0xABCu);
  CanBitField signed8{0x10, false, 8, 8, false, true, 0.5, -10};
  f.data[1] = 0xFE;  // -2
  EXPECT_DOUBLE_EQ(*decode(signed8, f), -11.0);
  f.length = 1;
  EXPECT_FALSE(decode(signed8, f));  // frame too short
}

// Reference: Intel fields are bits of the little-endian 64-bit word; Motorola fields are a run of
// bits of the big-endian word, starting at the start bit's position counted from the MSB.
std::uint64_t reference_raw(const CanBitField& field, const std::array<std::uint8_t, 8>& data) {
  std::uint64_t le = 0;
  std::uint64_t be = 0;
  for (int i = 0; i < 8; ++i) {
    le |= std::uint64_t{data[i]} << (8 * i);
    be = (be << 8) | data[i];
  }
  const std::uint64_t mask = field.length == 64 ? ~0ull : (1ull << field.length) - 1;
  if (!field.big_endian) return (le >> field.start_bit) & mask;
  const int msb_from_top = (field.start_bit / 8) * 8 + (7 - field.start_bit % 8);
  return (be >> (64 - msb_from_top - field.length)) & mask;
}

TEST(Dbc, ExtractionMatchesTheReferenceForRandomFields) {
  auto rng = testing::seeded_rng(5);
  int checked = 0;
  while (checked < 5000) {
    CanBitField field;
    field.big_endian = rng() % 2;
    field.start_bit = static_cast<int>(rng() % 64);
    field.length = 1 + static_cast<int>(rng() % 64);
    if (!validate(field)) continue;
    CanFrame frame;
    frame.length = 8;
    for (auto& b : frame.data) b = static_cast<std::uint8_t>(rng());
    const auto raw = extract_raw(field, frame);
    ASSERT_TRUE(raw);
    ASSERT_EQ(*raw, reference_raw(field, frame.data))
        << (field.big_endian ? "Motorola" : "Intel") << " start " << field.start_bit << " length "
        << field.length;
    CanFrame written;
    written.length = 8;
    insert_raw(field, *raw, written);
    ASSERT_EQ(*extract_raw(field, written), *raw);
    ++checked;
  }
}

TEST(Dbc, ValidatesFieldsThatLeaveTheFrame) {
  EXPECT_FALSE(validate(CanBitField{0, false, 60, 8, false, false, 1, 0}));
  EXPECT_FALSE(validate(CanBitField{0, false, 63, 9, true, false, 1, 0}));  // Motorola runs past byte 7
  EXPECT_FALSE(validate(CanBitField{0, false, 56, 2, true, false, 1, 0}));  // from bit 0 of byte 7 onwards
  EXPECT_TRUE(validate(CanBitField{0, false, 63, 8, true, false, 1, 0}));
  EXPECT_FALSE(validate(CanBitField{0x800, false, 0, 8, false, false, 1, 0}));
}

TEST(Dbc, ErrorsNameLineColumnAndWhatWasExpected) {
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"BO_ 100 Msg 8 ECU\n", "x.dbc:1:13: expected ':', got '8'"},
      {"BO_ 100 Msg: 8 ECU\n SG_ Speed : 8|16@2+ (1,0) [0|1] \"\" X\n", "x.dbc:2:19: expected byte order"},
      {"BO_ 100 Msg: 8 ECU\n SG_ Speed : 8|16@1* (1,0) [0|1] \"\" X\n",
       "x.dbc:2:20: unexpected character '*'"},
      {"BO_ 100 Msg: 2 ECU\n SG_ Speed : 8|16@1+ (1,0) [0|1] \"\" X\n",
       "x.dbc:2:14: signal 'Speed' needs 3 bytes"},
      {"BO_ 100 Msg: 8 ECU\n SG_ Mode M : 0|8@1+ (1,0) [0|1] \"\" X\n",
       "x.dbc:2:11: signal 'Mode': multiplexed"},
      {"BO_ 100 Msg: 8 ECU\n SG_ A m1 : 0|8@1+ (1,0) [0|1] \"\" X\n", "multiplexed signals ('m1')"},
      {" SG_ A : 0|8@1+ (1,0) [0|1] \"\" X\n", "x.dbc:1:2: signal outside a message"},
      {"BO_ 100 Msg: 12 ECU\n", "CAN FD is not supported"},
      {"BO_ 4096 Msg: 8 ECU\n", "identifier 4096 exceeds 11 bits"},
      {"CM_ \"never closed;\n", "x.dbc:1:5: unterminated string"},
      {"CM_ BO_ 100 \"ok\"\n", "CM_ section is not terminated"},
      {"BO_ 100 Msg: 8 ECU\nBO_ 100 Other: 8 ECU\n", "has the identifier of message 'Msg'"},
      {"FOO_ 1;\n", "x.dbc:1:1: expected a section keyword"},
      {"BO_ 100 Msg: 8 ECU\n SG_ A : 0|8@1+ (1,0) [0|1] \"\" X\nSIG_VALTYPE_ 100 A : 1;\n", "floating-point"},
  };
  for (const auto& [text, expected] : cases) {
    auto db = parse(text, "x.dbc");
    ASSERT_FALSE(db) << text;
    EXPECT_NE(db.message().find(expected), std::string::npos) << text << "\n -> " << db.message();
  }
}

TEST(Dbc, FindSignalListsWhatExists) {
  auto db = parse(kMachine, "machine.dbc");
  ASSERT_TRUE(db);
  auto missing = db->find_signal("CCVS", "Speed");
  ASSERT_FALSE(missing);
  EXPECT_NE(missing.message().find("signals: WheelBasedVehicleSpeed"), std::string::npos)
      << missing.message();
  auto no_message = db->find_signal("EEC1", "Rpm");
  ASSERT_FALSE(no_message);
  EXPECT_NE(no_message.message().find("messages: CCVS, WheelPulses"), std::string::npos)
      << no_message.message();
}

}  // namespace
}  // namespace retrace::drivers::dbc
