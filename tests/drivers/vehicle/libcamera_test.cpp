// libcamera: the camera manager starts and enumerates (no camera here), opening then fails with a
// message saying so, and the options table. Streaming cannot be exercised on this machine (no
// camera libcamera supports), so LibcameraCamera::read() is untested here.
#include <gtest/gtest.h>

#include "drivers/camera/libcamera/libcamera_camera.h"

namespace retrace::drivers::libcam {
namespace {

TEST(Libcamera, TheCameraManagerStartsAndListsNoCamera) {
  auto cameras = list_cameras();
  ASSERT_TRUE(cameras) << cameras.message();
  if (!cameras->empty()) GTEST_SKIP() << "this machine has " << cameras->size() << " libcamera camera(s)";
  EXPECT_TRUE(cameras->empty());
  auto camera = LibcameraCamera::open(LibcameraOptions{});
  ASSERT_FALSE(camera);
  EXPECT_NE(camera.message().find("libcamera finds no camera"), std::string::npos) << camera.message();
}

TEST(Libcamera, LoadsOptionsAndNamesBadKeys) {
  auto config = platform::Config::parse(
      "[camera]\nkind = \"libcamera\"\npixel_format = \"R8\"\nwidth = 1456\n"
      "height = 1088\nfps = 30\nexposure_us = 3000\noutput = \"gray8\"\n",
      "rig.toml");
  ASSERT_TRUE(config) << config.message();
  LibcameraOptions options;
  const auto status = load_options(*config->root().table("camera"), options);
  ASSERT_TRUE(status) << status.message();
  EXPECT_EQ(options.pixel_format, "R8");
  EXPECT_EQ(options.width, 1456);
  EXPECT_EQ(options.exposure_us, 3000);
  EXPECT_EQ(options.live.output, PixelFormat::kGray8);
  auto bad = platform::Config::parse("[camera]\npixel_format = \"NV12\"\n", "rig.toml");
  ASSERT_TRUE(bad);
  LibcameraOptions ignored;
  const auto s = load_options(*bad->root().table("camera"), ignored);
  ASSERT_FALSE(s);
  EXPECT_NE(s.message().find("rig.toml:2: key 'camera.pixel_format'"), std::string::npos) << s.message();
}

}  // namespace
}  // namespace retrace::drivers::libcam
