// retrace-train: the libtorch half of `retrace train`, a separate binary so that the vehicle's
// `retrace` never links libtorch (`retrace train ...` runs this program).
#include <cstdlib>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "platform/log.h"
#include "tools/train/orb_vlad_trainer.h"
#include "tools/train/trainer.h"
#include "tools/train/window_sweep.h"

namespace {

void add_common(CLI::App* cmd, retrace::tools::train::TrainOptions& o) {
  cmd->add_option("--data", o.data, "Training dataset folder (from `retrace mine`)")->required();
  // Required by every network trainer; `baseline orb-vlad` has no validation and checks it itself.
  cmd->add_option("--val", o.val, "Validation dataset folder, mined from other recordings");
  cmd->add_option("--out", o.out, "Model file to write (.safetensors)")->required();
  cmd->add_option("--init", o.init, "Model file whose backbone initialises the network (e.g. imported VGG16)");
  cmd->add_flag("--freeze-backbone", o.freeze_backbone,
                "Train the head only: the backbone keeps its initialisation (--init, or random)");
  cmd->add_option("--metrics", o.metrics, "Per-epoch metrics CSV (default: OUT.metrics.csv)");
  cmd->add_option("--epochs", o.epochs, "Maximum epochs")->capture_default_str();
  cmd->add_option("--batch", o.batch, "Triplets or pairs per step")->capture_default_str();
  cmd->add_option("--lr", o.lr, "Adam learning rate")->capture_default_str();
  cmd->add_option("--lr-decay", o.lr_decay, "Factor applied to the learning rate after each epoch")->capture_default_str();
  cmd->add_option("--patience", o.patience, "Early stopping: epochs without a better validation loss")
      ->capture_default_str();
  cmd->add_option("--max-steps", o.max_steps_per_epoch, "Cap on steps per epoch (0: whole set)")->capture_default_str();
  cmd->add_option("--kmeans-images", o.kmeans_images,
                  "Training images whose local features NetVLAD's k-means start fits (netvlad networks)")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  cmd->add_option("--max-minutes", o.max_minutes, "Stop after this many minutes, keeping the best (0: no limit)")
      ->capture_default_str();
  cmd->add_option("--threads", o.threads, "CPU threads for libtorch")->capture_default_str();
  cmd->add_option("--seed", o.seed, "Seed for initialisation and sampling")->capture_default_str();
  cmd->add_option(
         "--augment", o.augment,
         "Training-image augmentation: none, photometric (light, colour, noise, blur) or full (and a small "
         "crop and rotation; place networks only). Validation images are never augmented")
      ->capture_default_str()
      ->check(CLI::IsMember({"none", "photometric", "full"}));
  cmd->add_option("--checkpoint", o.checkpoint, "Where each epoch's state goes (default: OUT.checkpoint)");
  cmd->add_flag(
      "--resume", o.resume,
      "Continue from the checkpoint where an earlier run stopped, to --epochs in all (same data, network and "
      "options)");
}

retrace::platform::Status run_sweep(retrace::tools::train::WindowSweepOptions sweep,
                                    const std::vector<std::string>& windows, const std::string& mine_config) {
  for (const std::string& text : windows) {
    auto w = retrace::tools::train::parse_window(text);
    if (!w) return w.error();
    sweep.windows.push_back(*w);
  }
  if (!mine_config.empty()) {
    auto config = retrace::platform::Config::load_file(mine_config);
    if (!config) return config.error();
    auto table = config->root().table("mine");
    if (!table) return table.error();
    if (auto s = retrace::tools::mine::load_options(*table, sweep.mine); !s) return s;
  }
  sweep.mine.seed = sweep.train.seed;
  auto results = retrace::tools::train::sweep_windows(sweep);
  if (!results) return results.error();
  fmt::print("{:>10} {:>10} {:>10} {:>6} {:>11} {:>9} {:>8}\n", "window", "bwd pairs", "val pairs", "epoch",
             "train loss", "val loss", "gap");
  for (const auto& r : *results) {
    fmt::print("{:>10} {:>10} {:>10} {:>6} {:>11.4f} {:>9.4f} {:>8.4f}\n",
               fmt::format("{:g}-{:g} m", r.window.min_m, r.window.max_m), r.train_backward_pairs,
               r.val_backward_pairs, r.best_epoch, r.train_loss, r.val_loss, r.gap());
  }
  fmt::print("{0}/window_sweep.csv, {0}/window_sweep.png\n", sweep.out);
  return {};
}

}  // namespace

int main(int argc, char** argv) {
  // libgomp spins while waiting by default, which starves other processes on a 2-core machine
  // and slows training itself when anything else runs. Must be set before OpenMP starts.
  ::setenv("OMP_WAIT_POLICY", "passive", /*overwrite=*/0);
  CLI::App app{"retrace-train: train Retrace's place and pose networks (libtorch, CPU)"};
  app.require_subcommand(1);
  std::string command_line = "retrace train";
  for (int i = 1; i < argc; ++i) command_line += std::string(" ") + argv[i];

  retrace::tools::train::TrainOptions place;
  place.command_line = command_line;
  auto* place_cmd = app.add_subcommand("place", "Train the place network (NetVLAD head) with the triplet loss");
  add_common(place_cmd, place);
  place_cmd->add_option("--network", place.network, "Network preset <head>:<backbone>")->capture_default_str();
  place_cmd->add_option("--margin", place.margin, "Triplet margin m")->capture_default_str();

  retrace::tools::train::TrainOptions baseline = place;
  std::string baseline_kind;
  std::string baseline_backbone = "vgg16-w1/4";
  retrace::tools::train::OrbVladTrainOptions orb_vlad;
  orb_vlad.command_line = command_line;
  auto* baseline_cmd = app.add_subcommand(
      "baseline", "Train a VGG-FC or VGG-FCnorm baseline the same way, or learn the ORB-VLAD vocabulary");
  baseline_cmd->add_option("kind", baseline_kind, "fc, fcnorm or orb-vlad")
      ->required()
      ->check(CLI::IsMember({"fc", "fcnorm", "orb-vlad"}));
  add_common(baseline_cmd, baseline);
  baseline_cmd->add_option("--clusters", orb_vlad.vlad.clusters, "orb-vlad: visual words K")->capture_default_str();
  baseline_cmd->add_option("--max-features", orb_vlad.vlad.max_features, "orb-vlad: ORB keypoints per image")
      ->capture_default_str();
  baseline_cmd->add_option("--image-width", orb_vlad.vlad.image_width,
                           "orb-vlad: images resized to this width before ORB (0: as recorded)")
      ->capture_default_str();
  baseline_cmd->add_option("--max-images", orb_vlad.max_images, "orb-vlad: images used, evenly spaced")
      ->capture_default_str();
  baseline_cmd->add_option("--max-descriptors", orb_vlad.max_descriptors, "orb-vlad: k-means sample size")
      ->capture_default_str();
  baseline_cmd->add_option("--backbone", baseline_backbone, "Backbone preset")->capture_default_str();
  baseline_cmd->add_option("--margin", baseline.margin, "Triplet margin m")->capture_default_str();

  retrace::tools::train::TrainOptions pose;
  pose.command_line = command_line;
  pose.network = "pose_regressor:vgg16-w1/4";
  pose.lr_decay = 0.5;
  auto* pose_cmd = app.add_subcommand("pose", "Train the siamese pose regressor on min-max scaled targets");
  add_common(pose_cmd, pose);
  pose_cmd->add_option("--network", pose.network, "Network preset <head>:<backbone>")->capture_default_str();

  retrace::tools::train::WindowSweepOptions sweep;
  sweep.train = place;
  sweep.train.epochs = 2;
  std::vector<std::string> sweep_windows = {"0:5", "2:11", "5:15", "10:20"};
  std::string sweep_mine_config;
  auto* sweep_cmd = app.add_subcommand(
      "sweep-window", "Paper Fig. 4: mine and briefly train the place network per backward window; "
                      "report training/validation loss and their gap");
  sweep_cmd->add_option("--train", sweep.train_recordings, "Training recordings (with ground truth)")->required();
  sweep_cmd->add_option("--val", sweep.val_recordings, "Validation recordings, others than the training ones")
      ->required();
  sweep_cmd->add_option("--windows", sweep_windows, "Backward windows MIN:MAX in metres")->capture_default_str();
  sweep_cmd->add_option("--mine-config", sweep_mine_config, "TOML with a [mine] table (as `retrace mine --config`)");
  sweep_cmd->add_option("--out", sweep.out, "Output folder")->required();
  sweep_cmd->add_option("--network", sweep.train.network, "Network preset <head>:<backbone>")->capture_default_str();
  sweep_cmd->add_option("--epochs", sweep.train.epochs, "Epochs per window")->capture_default_str();
  sweep_cmd->add_option("--max-steps", sweep.train.max_steps_per_epoch, "Cap on steps per epoch (0: whole set)")
      ->capture_default_str();
  sweep_cmd->add_option("--max-minutes", sweep.train.max_minutes, "Minutes per window (0: no limit)")
      ->capture_default_str();
  sweep_cmd->add_option("--lr", sweep.train.lr, "Adam learning rate")->capture_default_str();
  sweep_cmd->add_option("--threads", sweep.train.threads, "CPU threads for libtorch")->capture_default_str();
  sweep_cmd->add_option("--seed", sweep.train.seed, "Seed for mining, initialisation and sampling")
      ->capture_default_str();
  sweep_cmd
      ->add_option("--augment", sweep.train.augment, "Training-image augmentation: none, photometric or full")
      ->capture_default_str()
      ->check(CLI::IsMember({"none", "photometric", "full"}));

  CLI11_PARSE(app, argc, argv);
  retrace::platform::Status status;
  // The network trainers validate on whole other sequences; the ORB-VLAD vocabulary has nothing to validate.
  const bool trains_network = *place_cmd || *pose_cmd || (*baseline_cmd && baseline_kind != "orb-vlad");
  const std::string& val = *place_cmd ? place.val : *pose_cmd ? pose.val : baseline.val;
  if (trains_network && val.empty()) {
    retrace::platform::logger("train")->error("--val is required: a dataset mined from other recordings");
    return 2;
  }
  if (*place_cmd) status = retrace::tools::train::train_place(place);
  if (*baseline_cmd && baseline_kind == "orb-vlad") {
    orb_vlad.data = baseline.data;
    orb_vlad.out = baseline.out;
    orb_vlad.seed = baseline.seed;
    status = retrace::tools::train::train_orb_vlad(orb_vlad);
  } else if (*baseline_cmd) {
    baseline.network = baseline_kind + ":" + baseline_backbone;
    status = retrace::tools::train::train_place(baseline);
  }
  if (*sweep_cmd) status = run_sweep(sweep, sweep_windows, sweep_mine_config);
  if (*pose_cmd) status = retrace::tools::train::train_pose(pose);
  if (!status) {
    retrace::platform::logger("train")->error("{}", status.message());
    return 1;
  }
  return 0;
}
