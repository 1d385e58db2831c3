// J1939 CCVS wheel speed and VDC2 yaw rate: identifiers, scaling, resolution, range and the
// "not available" / error values.
#include "drivers/can/odometry/j1939.h"

#include <cmath>

#include <gtest/gtest.h>

namespace retrace::drivers::j1939 {
namespace {

TEST(J1939, IdentifierFields) {
  const std::uint32_t id = make_id(kPgnCcvs, 0x0B);
  EXPECT_EQ(id, 0x18FEF10Bu);  // priority 6
  EXPECT_EQ(pgn_of(id), kPgnCcvs);
  EXPECT_EQ(source_of(id), 0x0B);
  EXPECT_EQ(pgn_of(make_id(kPgnVdc2, 3, 3)), kPgnVdc2);
  EXPECT_EQ(make_id(kPgnVdc2, 3, 3) >> 26, 3u);
  // PDU1: the destination byte is not part of the PGN.
  EXPECT_EQ(pgn_of(0x18EA2A00u), 0xEA00u);
}

TEST(J1939, CcvsLayoutAndUnusedBytes) {
  const CanFrame frame = encode_ccvs(42, 10.0 / 3.6, 0x00);  // 10 km/h = 2560 bits = 0x0A00
  EXPECT_TRUE(frame.extended);
  EXPECT_EQ(frame.t_ns, 42);
  EXPECT_EQ(frame.length, 8);
  EXPECT_EQ(frame.data[0], 0xFF);
  EXPECT_EQ(frame.data[1], 0x00);
  EXPECT_EQ(frame.data[2], 0x0A);
  for (int i = 3; i < 8; ++i) EXPECT_EQ(frame.data[i], 0xFF);
}

TEST(J1939, CcvsRoundTripWithinResolution) {
  const double resolution_mps = 1.0 / 256.0 / 3.6;
  for (double v = 0; v < 69.0; v += 0.137) {
    const auto decoded = decode_ccvs_speed_mps(encode_ccvs(0, v, 1));
    ASSERT_TRUE(decoded) << v;
    EXPECT_NEAR(*decoded, v, resolution_mps / 2 + 1e-12) << v;
  }
}

TEST(J1939, CcvsClampsAndTakesMagnitude) {
  EXPECT_NEAR(*decode_ccvs_speed_mps(encode_ccvs(0, -2.0, 1)), 2.0, 1e-3);
  EXPECT_NEAR(*decode_ccvs_speed_mps(encode_ccvs(0, 1000.0, 1)), 64255.0 / 256.0 / 3.6, 1e-12);
  EXPECT_FALSE(decode_ccvs_speed_mps(encode_ccvs(0, std::nan(""), 1)));
}

TEST(J1939, CcvsNotAvailableErrorAndWrongFrames) {
  CanFrame frame = encode_ccvs(0, 1.0, 1);
  frame.data[1] = 0xFF;
  frame.data[2] = 0xFF;
  EXPECT_FALSE(decode_ccvs_speed_mps(frame)) << "0xFFFF is not available";
  frame.data[2] = 0xFE;
  EXPECT_FALSE(decode_ccvs_speed_mps(frame)) << "0xFExx is an error indicator";
  frame.data[1] = 0xFF;
  frame.data[2] = 0xFA;
  EXPECT_NEAR(*decode_ccvs_speed_mps(frame), 0xFAFF / 256.0 / 3.6, 1e-12) << "0xFAFF is the largest value";

  CanFrame other = encode_ccvs(0, 1.0, 1);
  other.id = make_id(kPgnVdc2, 1);
  EXPECT_FALSE(decode_ccvs_speed_mps(other));
  CanFrame standard = encode_ccvs(0, 1.0, 1);
  standard.extended = false;
  EXPECT_FALSE(decode_ccvs_speed_mps(standard));
  CanFrame short_frame = encode_ccvs(0, 1.0, 1);
  short_frame.length = 2;
  EXPECT_FALSE(decode_ccvs_speed_mps(short_frame));
}

TEST(J1939, Vdc2LayoutRoundTripAndRange) {
  const CanFrame frame = encode_vdc2(7, 0.0, 0x0B);
  EXPECT_EQ(pgn_of(frame.id), kPgnVdc2);
  EXPECT_EQ(frame.data[0], 0xFF);
  EXPECT_EQ(frame.data[5], 0xFF);
  // 0 rad/s is raw round(3.92 * 8192) = 32113 = 0x7D71.
  EXPECT_EQ(frame.data[3], 0x71);
  EXPECT_EQ(frame.data[4], 0x7D);
  const double resolution = 1.0 / 8192.0;
  for (double w = -3.9; w < 3.9; w += 0.0731) {
    const auto decoded = decode_vdc2_yaw_rate(encode_vdc2(0, w, 0x0B));
    ASSERT_TRUE(decoded);
    EXPECT_NEAR(*decoded, w, resolution / 2 + 1e-12) << w;
  }
  EXPECT_NEAR(*decode_vdc2_yaw_rate(encode_vdc2(0, -10, 1)), -3.92, 1e-12);
  EXPECT_NEAR(*decode_vdc2_yaw_rate(encode_vdc2(0, 10, 1)), 64255.0 / 8192.0 - 3.92, 1e-12);
  CanFrame missing = encode_vdc2(0, 0.1, 1);
  missing.data[3] = 0xFF;
  missing.data[4] = 0xFF;
  EXPECT_FALSE(decode_vdc2_yaw_rate(missing));
  EXPECT_FALSE(decode_vdc2_yaw_rate(encode_ccvs(0, 1.0, 1)));
}

}  // namespace
}  // namespace retrace::drivers::j1939
