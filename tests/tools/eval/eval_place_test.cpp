// `retrace eval place` end to end on the synthetic forest-small run (same recording as database and
// queries) with a random NetVLAD model: the outputs exist and every case has metrics in [0, 1].
// A random model says nothing about accuracy; this checks the plumbing and the ground truth.
#include <filesystem>
#include <fstream>
#include <iostream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "models/network.h"
#include "models/random_model.h"
#include "tests/support/test_support.h"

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

}  // namespace
}  // namespace retrace::tools::eval
