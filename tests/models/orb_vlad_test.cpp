// ORB-VLAD baseline (models/orb_vlad/): the aggregation on hand-made descriptors with a known
// answer, the model file round trip and its refusals, and behaviour on real images
// (tests/data/rtabmap_loop_samples, BSD-3, see its PROVENANCE.md).
#include "models/orb_vlad/orb_vlad.h"

#include <cmath>
#include <numeric>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "tests/support/test_support.h"

namespace retrace::models::orb_vlad {
namespace {

constexpr int kBits = kDescriptorBits;

std::vector<float> word(float value) { return std::vector<float>(kBits, value); }

double squared_distance(const std::vector<float>& a, const std::vector<float>& b) {
  double sum = 0;
  for (std::size_t i = 0; i < a.size(); ++i) sum += (a[i] - b[i]) * (a[i] - b[i]);
  return sum;
}

cv::Mat rtabmap_image(int number) {
  const std::string path = testing::test_data_dir() + "/rtabmap_loop_samples/images/" + std::to_string(number) + ".jpg";
  cv::Mat image = cv::imread(path, cv::IMREAD_COLOR);
  EXPECT_FALSE(image.empty()) << path;
  return image;
}

TEST(OrbVlad, ResidualsOfAHandMadeCaseAreKnown) {
  // Two words: all zeros and all ones. Descriptor x has bits 0..2 set (3 from word 0, 253 from
  // word 1); descriptor y has every bit but 0 set (255 from word 0, 1 from word 1).
  std::vector<float> vocabulary = word(0.0F);
  const std::vector<float> ones = word(1.0F);
  vocabulary.insert(vocabulary.end(), ones.begin(), ones.end());
  std::vector<float> x = word(0.0F);
  x[0] = x[1] = x[2] = 1.0F;
  std::vector<float> y = word(1.0F);
  y[0] = 0.0F;
  std::vector<float> both = x;
  both.insert(both.end(), y.begin(), y.end());

  // Power 1: plain VLAD. Word 0 gets x - 0 (three ones), word 1 gets y - 1 (a -1 at bit 0); L2 of
  // four unit entries is 2.
  const std::vector<float> v = vlad(both, vocabulary, 1.0F);
  ASSERT_EQ(v.size(), 2U * kBits);
  for (int i = 0; i < 2 * kBits; ++i) {
    const float expected = (i < 3) ? 0.5F : (i == kBits) ? -0.5F : 0.0F;
    EXPECT_FLOAT_EQ(v[i], expected) << "element " << i;
  }

  // Two copies of x into word 0: residual 2 per bit; the signed square root makes it sqrt(2), and
  // the sign of a negative residual survives.
  std::vector<float> xx = x;
  xx.insert(xx.end(), x.begin(), x.end());
  xx.insert(xx.end(), y.begin(), y.end());
  const std::vector<float> p = vlad(xx, vocabulary, 0.5F);
  const float norm = std::sqrt(3.0F * 2.0F + 1.0F);
  EXPECT_NEAR(p[0], std::sqrt(2.0F) / norm, 1e-6);
  EXPECT_NEAR(p[kBits], -1.0F / norm, 1e-6);
  EXPECT_FLOAT_EQ(p[3], 0.0F);
}

TEST(OrbVlad, NoDescriptorsGiveTheZeroVector) {
  const std::vector<float> v = vlad({}, word(0.5F), 0.5F);
  ASSERT_EQ(v.size(), static_cast<std::size_t>(kBits));
  EXPECT_TRUE(std::all_of(v.begin(), v.end(), [](float f) { return f == 0.0F; }));
  // A flat image has no ORB keypoints.
  auto model = OrbVladModel::from_vocabulary(word(0.5F), {.clusters = 1});
  ASSERT_TRUE(model.ok()) << model.message();
  auto d = model->describe(cv::Mat(240, 320, CV_8UC3, cv::Scalar(90, 90, 90)));
  ASSERT_TRUE(d.ok()) << d.message();
  EXPECT_DOUBLE_EQ(std::accumulate(d->begin(), d->end(), 0.0), 0.0);
}

TEST(OrbVlad, TrainedOnRealImagesARevisitIsCloserThanAnotherPlace) {
  // Vocabulary from the first pass (images 1-40), then: 41 revisits 1-3 (ground truth), while 20 is
  // another corridor. Different frames of one place must be nearer than different places.
  std::vector<cv::Mat> first_pass;
  for (int i = 1; i <= 40; ++i) first_pass.push_back(rtabmap_image(i));
  auto model = OrbVladModel::train(first_pass, {.clusters = 16}, 20000, 7);
  ASSERT_TRUE(model.ok()) << model.message();
  auto query = model->describe(rtabmap_image(41));
  auto revisit = model->describe(rtabmap_image(2));
  auto elsewhere = model->describe(rtabmap_image(20));
  ASSERT_TRUE(query.ok() && revisit.ok() && elsewhere.ok());
  double norm2 = 0;
  for (float f : *query) norm2 += f * f;
  EXPECT_NEAR(norm2, 1.0, 1e-5);
  EXPECT_LT(squared_distance(*query, *revisit), squared_distance(*query, *elsewhere));
  // Describing is deterministic.
  auto again = model->describe(rtabmap_image(41));
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(*again, *query);
}

TEST(OrbVlad, TrainingNeedsMoreDescriptorsThanWords) {
  auto model = OrbVladModel::train({cv::Mat(64, 64, CV_8UC1, cv::Scalar(0))}, {.clusters = 8}, 1000, 1);
  ASSERT_FALSE(model.ok());
  EXPECT_NE(model.message().find("fewer than the 8 clusters"), std::string::npos) << model.message();
}

TEST(OrbVlad, ModelFileRoundTripsAndBrokenFilesAreRefused) {
  testing::ScratchDir scratch("orb_vlad");
  std::vector<float> vocabulary(2 * kBits);
  for (std::size_t i = 0; i < vocabulary.size(); ++i) vocabulary[i] = static_cast<float>(i % 7) / 7.0F;
  const OrbVladOptions options{.clusters = 2, .max_features = 300, .image_width = 320, .power = 0.5F};
  auto model = OrbVladModel::from_vocabulary(vocabulary, options);
  ASSERT_TRUE(model.ok()) << model.message();
  const std::string path = scratch.file("orb.safetensors");
  Provenance provenance;
  provenance.training_data = "test";
  ASSERT_TRUE(model->write(path, provenance).ok());
  auto back = OrbVladModel::open(path);
  ASSERT_TRUE(back.ok()) << back.message();
  EXPECT_EQ(back->options(), options);
  EXPECT_EQ(std::vector<float>(back->vocabulary().begin(), back->vocabulary().end()), vocabulary);
  EXPECT_EQ(back->provenance().training_data, "test");

  // The network loader names what the file holds instead of "network missing".
  auto as_network = ModelFile::open(path);
  ASSERT_FALSE(as_network.ok());
  EXPECT_NE(as_network.message().find("\"orb_vlad\" model, not a network"), std::string::npos)
      << as_network.message();

  // A vocabulary whose shape disagrees with the clusters option, and an option out of range.
  const auto write_raw = [&](const std::string& name, const std::string& options_json, std::vector<std::int64_t> shape,
                             std::size_t values) {
    const std::vector<float> data(values, 0.5F);
    auto image = serialise_safetensors({TensorData::from_f32("orb_vlad.vocabulary", std::move(shape), data)},
                                       {{"retrace_model_format", "1"},
                                        {"retrace_model_kind", "orb_vlad"},
                                        {"orb_vlad", options_json}});
    EXPECT_TRUE(image.ok()) << image.message();
    const std::string file = scratch.file(name);
    EXPECT_TRUE(write_file_atomically(file, *image).ok());
    return file;
  };
  const std::string good_options = R"({"clusters":2,"max_features":300,"image_width":320,"power":0.5})";
  auto wrong_shape = OrbVladModel::open(write_raw("shape.safetensors", good_options, {3, kBits}, 3 * kBits));
  ASSERT_FALSE(wrong_shape.ok());
  EXPECT_NE(wrong_shape.message().find("tensor \"orb_vlad.vocabulary\": expected F32 [2, 256], found F32 [3, 256]"),
            std::string::npos)
      << wrong_shape.message();
  auto bad_power = OrbVladModel::open(write_raw(
      "power.safetensors", R"({"clusters":2,"max_features":300,"image_width":320,"power":2})", {2, kBits}, 2 * kBits));
  ASSERT_FALSE(bad_power.ok());
  EXPECT_NE(bad_power.message().find("orb_vlad.power"), std::string::npos) << bad_power.message();
  auto unknown_field = OrbVladModel::open(write_raw(
      "field.safetensors", R"({"clusters":2,"max_features":300,"image_width":320,"power":0.5,"x":1})", {2, kBits},
      2 * kBits));
  ASSERT_FALSE(unknown_field.ok());
  EXPECT_NE(unknown_field.message().find("orb_vlad.x: unknown field"), std::string::npos) << unknown_field.message();
}

}  // namespace
}  // namespace retrace::models::orb_vlad
