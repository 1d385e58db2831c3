// Training-image augmentation (tools/train/augment.h): reproducible per seed, a no-op when off,
// photometric changes that move no pixel, and a crop and rotation that move them only as far as
// the stated ranges allow.
#include "tools/train/augment.h"

#include <cmath>
#include <set>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "tests/support/test_support.h"

namespace retrace::tools::train {
namespace {

AugmentOptions mode(const std::string& name) {
  auto o = augment_options(name);
  EXPECT_TRUE(o.ok()) << o.message();
  return o.ok() ? *o : AugmentOptions{};
}

// A smooth colour texture, like a camera image at network size.
cv::Mat texture(int width, int height, int type, std::uint64_t seed) {
  auto rng = testing::seeded_rng(seed);
  cv::Mat small(6, 8, type);
  std::uniform_int_distribution<int> v(0, 255);
  for (std::size_t i = 0; i < small.total() * small.elemSize(); ++i)
    small.data[i] = static_cast<unsigned char>(v(rng));
  cv::Mat big;
  cv::resize(small, big, cv::Size(width, height), 0, 0, cv::INTER_CUBIC);
  return big;
}

bool identical(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() && cv::norm(a, b, cv::NORM_INF) == 0;
}

TEST(Augment, ModesParseAndOthersAreRefusedByName) {
  EXPECT_FALSE(mode("none").enabled());
  EXPECT_TRUE(mode("photometric").photometric);
  EXPECT_FALSE(mode("photometric").geometric);
  EXPECT_TRUE(mode("full").photometric && mode("full").geometric);
  auto bad = augment_options("flip");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.message().find("flip"), std::string::npos) << bad.message();
}

TEST(Augment, OffReturnsTheImageUnchanged) {
  const cv::Mat image = texture(40, 30, CV_8UC3, 1);
  for (std::uint64_t seed : {0ULL, 1ULL, 12345ULL})
    EXPECT_TRUE(identical(augment(image, mode("none"), seed), image));
}

TEST(Augment, TheSameSeedGivesTheSameImageAndOtherSeedsOthers) {
  const cv::Mat image = texture(48, 36, CV_8UC3, 2);
  for (const char* name : {"photometric", "full"}) {
    SCOPED_TRACE(name);
    const AugmentOptions o = mode(name);
    const cv::Mat a = augment(image, o, 77);
    EXPECT_TRUE(identical(a, augment(image, o, 77)));
    EXPECT_FALSE(identical(a, image));
    EXPECT_FALSE(identical(a, augment(image, o, 78)));
  }
}

TEST(Augment, SeedsDifferInEveryComponent) {
  std::set<std::uint64_t> seeds;
  for (std::uint64_t s = 0; s < 3; ++s)
    for (std::uint64_t e = 0; e < 3; ++e)
      for (std::uint64_t i = 0; i < 3; ++i)
        for (std::uint64_t k = 0; k < 3; ++k) seeds.insert(augment_seed(s, e, i, k));
  EXPECT_EQ(seeds.size(), 81u);
  EXPECT_EQ(augment_seed(5, 2, 9, 1), augment_seed(5, 2, 9, 1));
}

TEST(Augment, KeepsTheSizeAndTypeOfItsInput) {
  for (int type : {CV_8UC1, CV_8UC3}) {
    const cv::Mat image = texture(37, 23, type, 3);
    for (const char* name : {"photometric", "full"}) {
      for (std::uint64_t seed = 0; seed < 10; ++seed) {
        const cv::Mat out = augment(image, mode(name), seed);
        EXPECT_EQ(out.size(), image.size()) << name;
        EXPECT_EQ(out.type(), image.type()) << name;
      }
    }
  }
}

// A 3×3 square of `value` centred on `at` on black.
cv::Mat dot(cv::Size size, cv::Point at, int type, double value = 255) {
  cv::Mat image = cv::Mat::zeros(size, type);
  cv::rectangle(image, at - cv::Point(1, 1), at + cv::Point(1, 1), cv::Scalar::all(value), cv::FILLED);
  return image;
}

cv::Mat gray_of(const cv::Mat& image) {
  if (image.channels() == 1) return image;
  cv::Mat gray;
  cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
  return gray;
}

// The brightest 3×3 neighbourhood: the 3×3 dot, through noise (one pixel off covers 6 of its 9).
cv::Point peak(const cv::Mat& image) {
  cv::Mat smooth;
  gray_of(image).convertTo(smooth, CV_32F);
  cv::boxFilter(smooth, smooth, -1, cv::Size(3, 3), cv::Point(-1, -1), true, cv::BORDER_CONSTANT);
  cv::Point at;
  cv::minMaxLoc(smooth, nullptr, nullptr, nullptr, &at);
  return at;
}

// The intensity-weighted centre: precise where the background stays black (no photometric change).
cv::Point2d centroid(const cv::Mat& image) {
  const cv::Moments m = cv::moments(gray_of(image));
  return {m.m10 / m.m00, m.m01 / m.m00};
}

TEST(Augment, PhotometricChangesMoveNoPixel) {
  const cv::Point at(30, 20);
  for (int type : {CV_8UC1, CV_8UC3}) {
    // Mid-gray, so that no gain saturates the blurred dot into a plateau whose top noise decides.
    const cv::Mat image = dot(cv::Size(64, 48), at, type, 120);
    AugmentOptions o = mode("photometric");
    o.blur_probability = 1.0;  // the blur, too, must leave the dot where it is
    for (std::uint64_t seed = 0; seed < 40; ++seed) {
      const cv::Mat out = augment(image, o, seed);
      EXPECT_EQ(peak(out), at) << "seed " << seed;
    }
    // Without blur and noise every pixel's value is a function of that pixel alone: the black
    // background comes out as one value everywhere, the dot as another.
    o.blur_probability = 0.0;
    o.max_noise_sigma = 0.0;
    cv::Mat background(image.size(), CV_8U, cv::Scalar(255));
    cv::rectangle(background, at - cv::Point(1, 1), at + cv::Point(1, 1), cv::Scalar(0), cv::FILLED);
    for (std::uint64_t seed = 0; seed < 10; ++seed) {
      const cv::Mat out = augment(image, o, seed);
      cv::Mat channel;
      for (int c = 0; c < out.channels(); ++c) {
        cv::extractChannel(out, channel, c);
        for (const cv::Mat& where : {background, cv::Mat(~background)}) {
          double lo = 0, hi = 0;
          cv::minMaxLoc(channel, &lo, &hi, nullptr, nullptr, where);
          EXPECT_EQ(lo, hi) << "seed " << seed << ", channel " << c;
        }
      }
    }
  }
}

// Where a crop of scale s (its centre offset by t) turned by θ can take a point q from the image
// centre: |(1/s)·R(−θ)·(q − t) − q| ≤ (1/s − 1 + 2·sin(θ/2)/s)·|q| + |t|/s, with
// |t| ≤ (1 − s)/2 · (the image's diagonal).
double largest_move(const AugmentOptions& o, cv::Size size, cv::Point2d q) {
  const double s = o.min_crop_scale;
  const double theta = o.max_rotation_deg * M_PI / 180.0;
  const double t = (1.0 - s) / 2.0 * std::hypot(size.width, size.height);
  return (1.0 / s - 1.0 + 2.0 * std::sin(theta / 2.0) / s) * std::hypot(q.x, q.y) + t / s;
}

TEST(Augment, TheCropAndRotationMoveAPointNoFurtherThanTheirRanges) {
  const cv::Size size(96, 72);
  const cv::Point at(30, 24);
  const cv::Mat image = dot(size, at, CV_8UC3);
  AugmentOptions o = mode("full");
  o.photometric = false;  // a black background stays black: the centroid is the dot's
  const cv::Point2d from_centre(at.x - (size.width - 1) / 2.0, at.y - (size.height - 1) / 2.0);
  const double bound = largest_move(o, size, from_centre) + 0.5;  // interpolation
  double furthest = 0;
  for (std::uint64_t seed = 0; seed < 60; ++seed) {
    const cv::Point2d c = centroid(augment(image, o, seed));
    const double moved = std::hypot(c.x - at.x, c.y - at.y);
    EXPECT_LE(moved, bound) << "seed " << seed;
    furthest = std::max(furthest, moved);
  }
  EXPECT_GT(furthest, 2.0);  // it does move
  // A tighter range moves it less: the bound follows the options.
  o.min_crop_scale = 0.99;
  o.max_rotation_deg = 0.5;
  const double tight = largest_move(o, size, from_centre) + 0.5;
  for (std::uint64_t seed = 0; seed < 20; ++seed) {
    const cv::Point2d c = centroid(augment(image, o, seed));
    EXPECT_LE(std::hypot(c.x - at.x, c.y - at.y), tight) << "seed " << seed;
  }
}

}  // namespace
}  // namespace retrace::tools::train
