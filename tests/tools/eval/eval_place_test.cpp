// `retrace eval place` end to end on the synthetic forest-small run (same recording as database and
// queries) with a random NetVLAD model: the outputs exist and every case has metrics in [0, 1].
// A random model says nothing about accuracy; this checks the plumbing and the ground truth.
#include <filesystem>
#include <fstream>
#include <iostream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <opencv2/imgcodecs.hpp>

#include "models/network.h"
#include "models/orb_vlad/orb_vlad.h"
#include "models/random_model.h"
#include "tests/support/test_support.h"
#include "tools/eval/place_eval.h"

namespace retrace::tools::eval {
namespace {

void check_run(const std::string& binary, const std::string& model, const std::string& db,
               const std::string& query, const std::string& out, bool same_recording) {
  SCOPED_TRACE(same_recording ? "same recording" : "separate recordings");
  std::string output;
  ASSERT_EQ(testing::run_command(binary + " eval place --db '" + db + "' --query '" + query + "' --model '" +
                                     model + "' --out '" + out + "'",
                                 &output),
            0)
      << output;
  std::cout << output;  // the table, for the test log
  EXPECT_EQ(output.find("within 30 s of the query are excluded") != std::string::npos, same_recording)
      << output;
  EXPECT_NE(output.find("within 5 m"), std::string::npos) << output;
  EXPECT_TRUE(std::filesystem::exists(out + "/place_eval.csv"));
  EXPECT_TRUE(std::filesystem::exists(out + "/pr.png")) << output;

  std::ifstream f(out + "/place_eval.json");
  ASSERT_TRUE(f) << out << "/place_eval.json";
  const auto j = nlohmann::json::parse(f);
  EXPECT_EQ(j["options"]["same_recording"].get<bool>(), same_recording);
  ASSERT_EQ(j["models"].size(), 1U);
  const auto& cases = j["models"][0]["cases"];
  ASSERT_EQ(cases.size(), 3U);
  const char* names[] = {"forward", "backward", "all"};
  for (std::size_t i = 0; i < 3; ++i) {
    const auto& c = cases[i];
    EXPECT_EQ(c["case"], names[i]);
    for (const char* key : {"recall_at_1", "recall_at_5", "recall_at_10", "auc", "recall_at_100_precision"}) {
      const double v = c[key].get<double>();
      EXPECT_GE(v, 0.0) << names[i] << " " << key;
      EXPECT_LE(v, 1.0) << names[i] << " " << key;
    }
    EXPECT_LE(c["recall_at_1"].get<double>(), c["recall_at_5"].get<double>());
    EXPECT_LE(c["recall_at_5"].get<double>(), c["recall_at_10"].get<double>());
    EXPECT_EQ(c["pr_curve_recall_precision_threshold"].empty(), c["queries"].get<int>() == 0) << names[i];
  }
  EXPECT_GT(cases[2]["queries"].get<int>(), 0);
  EXPECT_GT(cases[same_recording ? 1 : 0]["queries"].get<int>(), 0);
}

TEST(EvalPlaceCommand, ForestSmallWithARandomModel) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set (run through ctest)";
  testing::ScratchDir scratch("eval_place");
  auto network = models::network_preset("netvlad:vgg16-w1/8@32");
  ASSERT_TRUE(network.ok()) << network.message();
  const std::string model = scratch.file("random.safetensors");
  ASSERT_TRUE(models::write_random_model(model, *network).ok());

  const std::string recording = testing::forest_small_dir();
  // forest-small drives out, round the turning loop and back, so against itself (30 s excluded) it
  // has backward queries and, being a single out-and-back, few or no forward ones. A copy as a
  // separate query recording has a forward positive for every query (the same frames, 0 m away).
  const std::string copy = scratch.file("query-copy");
  ASSERT_EQ(testing::run_command("cp -r '" + recording + "' '" + copy + "'"), 0);
  check_run(binary, model, recording, recording, scratch.file("same"), /*same_recording=*/true);
  check_run(binary, model, recording, copy, scratch.file("separate"), /*same_recording=*/false);
}

// --- Image folders with ground-truth pairs (real images, no poses) ----------------------------

std::string rtabmap_dir() { return testing::test_data_dir() + "/rtabmap_loop_samples"; }

TEST(ImageSet, LoadsTheRealSampleInSequenceOrder) {
  auto set = load_image_set(rtabmap_dir() + "/images", rtabmap_dir() + "/gt_loop_pairs.csv");
  ASSERT_TRUE(set.ok()) << set.message();
  ASSERT_EQ(set->files.size(), 84U);
  EXPECT_EQ(set->files[0], "1.jpg");
  EXPECT_EQ(set->files[9], "10.jpg");  // numeric, not lexical, order
  EXPECT_EQ(set->files[83], "84.jpg");
  ASSERT_EQ(set->pairs.size(), 228U);
  EXPECT_EQ(set->pairs[0], std::make_pair(std::size_t{40}, std::size_t{0}));  // 41.jpg,1.jpg
}

TEST(ImageSet, GroundTruthIsCausalAndExcludesTheRecentImages) {
  ImageSet set;
  set.files = {"1.jpg", "2.jpg", "3.jpg", "4.jpg", "5.jpg"};
  set.pairs = {{4, 0}, {3, 2}};
  const auto r = image_set_ground_truth(set, 1);
  // Image 5 (index 4) sees 1..3 (4 is the excluded recent one); 1 is its positive.
  EXPECT_EQ(r[4][0], Relation::kForward);
  EXPECT_EQ(r[4][1], Relation::kNegative);
  EXPECT_EQ(r[4][3], Relation::kExcluded);
  EXPECT_EQ(r[4][4], Relation::kExcluded);
  // The pair (4, 3) is inside the excluded window: not scored.
  EXPECT_EQ(r[3][2], Relation::kExcluded);
  EXPECT_EQ(r[3][1], Relation::kNegative);
  // Nothing before image 1 and 2.
  for (std::size_t d = 0; d < 5; ++d) EXPECT_EQ(r[0][d], Relation::kExcluded);
  for (std::size_t d = 0; d < 5; ++d) EXPECT_EQ(r[1][d], Relation::kExcluded);
}

TEST(ImageSet, BrokenPairFilesNameTheLine) {
  testing::ScratchDir scratch("image_set");
  const std::string images = rtabmap_dir() + "/images";
  const auto error_of = [&](const std::string& name, const std::string& text) {
    testing::write_text(scratch.path() / name, text);
    auto set = load_image_set(images, scratch.file(name));
    EXPECT_FALSE(set.ok()) << name;
    return set.ok() ? std::string() : set.message();
  };
  EXPECT_NE(error_of("header.csv", "a,b\n41.jpg,1.jpg\n").find("header.csv:1: expected the header"), std::string::npos);
  EXPECT_NE(error_of("unknown.csv", "query_image,matching_image\n41.jpg,1.jpg\n41.jpg,99.jpg\n")
                .find("unknown.csv:3: no image \"99.jpg\""),
            std::string::npos);
  EXPECT_NE(error_of("order.csv", "query_image,matching_image\n1.jpg,41.jpg\n").find("order.csv:2: the match 41.jpg is not earlier"),
            std::string::npos);
  EXPECT_NE(error_of("fields.csv", "query_image,matching_image\n41.jpg,1.jpg,2.jpg\n").find("fields.csv:2: expected"),
            std::string::npos);
  EXPECT_NE(error_of("empty.csv", "query_image,matching_image\n").find("no pairs"), std::string::npos);
}

TEST(EvalPlaceCommand, RealImagesWithOrbVladBeatChance) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set (run through ctest)";
  testing::ScratchDir scratch("eval_place_images");
  // The vocabulary from the first pass only (1-40), so the revisits (41-84) are unseen images.
  std::vector<cv::Mat> first_pass;
  for (int i = 1; i <= 40; ++i) {
    first_pass.push_back(cv::imread(rtabmap_dir() + "/images/" + std::to_string(i) + ".jpg", cv::IMREAD_GRAYSCALE));
  }
  auto orb = models::orb_vlad::OrbVladModel::train(first_pass, {.clusters = 16}, 20000, 3);
  ASSERT_TRUE(orb.ok()) << orb.message();
  const std::string model = scratch.file("orb.safetensors");
  ASSERT_TRUE(orb->write(model, {}).ok());

  const std::string out = scratch.file("out");
  std::string output;
  ASSERT_EQ(testing::run_command(binary + " eval place --images '" + rtabmap_dir() + "/images' --pairs '" +
                                     rtabmap_dir() + "/gt_loop_pairs.csv' --model '" + model + "' --out '" + out + "'",
                                 &output),
            0)
      << output;
  std::cout << output;
  std::ifstream f(out + "/place_eval.json");
  ASSERT_TRUE(f);
  const auto j = nlohmann::json::parse(f);
  EXPECT_EQ(j["options"]["exclude_recent"].get<int>(), 10);
  const auto& forward = j["models"][0]["cases"][0];
  ASSERT_EQ(forward["case"], "forward");
  // Images 12-84 have a database (the 10 before each are excluded); 41-84 have positives.
  EXPECT_EQ(forward["queries"].get<int>(), 44);
  EXPECT_EQ(forward["negatives"].get<int>(), 29);

  // Chance recall@1: a query's share of positives among the images it is compared with.
  auto set = load_image_set(rtabmap_dir() + "/images", rtabmap_dir() + "/gt_loop_pairs.csv");
  ASSERT_TRUE(set.ok());
  const auto relations = image_set_ground_truth(*set, 10);
  double chance = 0;
  int queries = 0;
  for (const auto& row : relations) {
    const auto positives = std::count(row.begin(), row.end(), Relation::kForward);
    const auto negatives = std::count(row.begin(), row.end(), Relation::kNegative);
    if (positives == 0) continue;
    chance += static_cast<double>(positives) / static_cast<double>(positives + negatives);
    ++queries;
  }
  chance /= queries;
  EXPECT_GT(forward["recall_at_1"].get<double>(), 2.0 * chance) << "chance recall@1 " << chance;
  EXPECT_TRUE(std::filesystem::exists(out + "/pr.png")) << output;
}

}  // namespace
}  // namespace retrace::tools::eval
