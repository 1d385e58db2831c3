// The backward-window sweep (paper Fig. 4): window parsing, the metrics reader, and a two-window
// sweep on the forest-small run whose pair counts follow the windows.
#include "tools/train/window_sweep.h"

#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>

#include "tests/support/test_support.h"

namespace retrace::tools::train {
namespace {

TEST(WindowSweep, ParsesWindowsAndRefusesBadOnes) {
  auto w = parse_window("2:11");
  ASSERT_TRUE(w.ok()) << w.message();
  EXPECT_DOUBLE_EQ(w->min_m, 2.0);
  EXPECT_DOUBLE_EQ(w->max_m, 11.0);
  for (const char* bad : {"2-11", "11:2", "-1:4", "a:3", "3:3"}) {
    auto r = parse_window(bad);
    ASSERT_FALSE(r.ok()) << bad;
    EXPECT_NE(r.message().find(std::string("\"") + bad + "\""), std::string::npos) << r.message();
  }
}

TEST(WindowSweep, TheBestEpochIsTheOneWithTheLowestValidationLoss) {
  testing::ScratchDir dir("window_sweep_metrics");
  const std::string csv = dir.file("m.csv");
  testing::write_text(csv,
                      "epoch,train_loss,val_loss,val_triplet_accuracy,lr,minutes\n"
                      "1,0.30,0.28,0.6,1e-4,1\n"
                      "2,0.20,0.25,0.7,5e-5,2\n"
                      "3,0.10,0.27,0.7,2.5e-5,3\n");
  auto best = read_best_epoch(csv);
  ASSERT_TRUE(best.ok()) << best.message();
  EXPECT_EQ(best->best_epoch, 2);
  EXPECT_DOUBLE_EQ(best->train_loss, 0.20);
  EXPECT_DOUBLE_EQ(best->val_loss, 0.25);
  EXPECT_NEAR(best->gap(), 0.05, 1e-12);

  testing::write_text(csv, "epoch,train_loss,val_loss\n1,0.3,0.2\n2,x,0.1\n");
  auto bad = read_best_epoch(csv);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.message().find("m.csv:3: expected numbers"), std::string::npos) << bad.message();
  testing::write_text(csv, "epoch,loss\n1,0.3\n");
  bad = read_best_epoch(csv);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.message().find("m.csv:1: expected columns"), std::string::npos) << bad.message();
}

TEST(WindowSweep, TwoWindowsOnForestSmall) {
  testing::ScratchDir dir("window_sweep");
  WindowSweepOptions options;
  options.train_recordings = {testing::forest_small_dir()};
  options.val_recordings = {testing::forest_small_dir()};  // plumbing only: no generalisation claim
  options.windows = {{0.0, 4.0}, {2.0, 11.0}};
  options.mine.negative_min_m = 15.0;  // forest-small's road is 34 m long
  options.mine.query_spacing_m = 8.0;
  options.train.network = "netvlad:vgg16-w1/8@32";
  options.train.epochs = 1;
  options.train.max_steps_per_epoch = 2;
  options.train.threads = 1;
  options.out = dir.file("sweep");
  auto results = sweep_windows(options);
  ASSERT_TRUE(results.ok()) << results.message();
  ASSERT_EQ(results->size(), 2U);
  // A 4 m window admits fewer opposite-direction positives than a 9 m one on the same run.
  EXPECT_LT((*results)[0].train_backward_pairs, (*results)[1].train_backward_pairs);
  for (const WindowResult& r : *results) {
    EXPECT_EQ(r.best_epoch, 1);
    EXPECT_GE(r.train_loss, 0.0);
    EXPECT_GE(r.val_loss, 0.0);
  }
  std::ifstream csv(options.out + "/window_sweep.csv");
  std::string line;
  int lines = 0;
  while (std::getline(csv, line)) ++lines;
  EXPECT_EQ(lines, 3);  // header + two windows
  EXPECT_TRUE(std::filesystem::exists(options.out + "/window-2-11m/place.safetensors"));
}

}  // namespace
}  // namespace retrace::tools::train
