// retrace-train: the libtorch half of `retrace train`, a separate binary so that the vehicle's
// `retrace` never links libtorch (`retrace train ...` runs this program).
#include <cstdlib>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "platform/log.h"
#include "tools/train/trainer.h"

namespace {

void add_common(CLI::App* cmd, retrace::tools::train::TrainOptions& o) {
  cmd->add_option("--data", o.data, "Training dataset folder (from `retrace mine`)")->required();
  cmd->add_option("--val", o.val, "Validation dataset folder, mined from other recordings")->required();
  cmd->add_option("--out", o.out, "Model file to write (.safetensors)")->required();
  cmd->add_option("--init", o.init, "Model file whose backbone initialises the network (e.g. imported VGG16)");
  cmd->add_option("--metrics", o.metrics, "Per-epoch metrics CSV (default: OUT.metrics.csv)");
  cmd->add_option("--epochs", o.epochs, "Maximum epochs")->capture_default_str();
  cmd->add_option("--batch", o.batch, "Triplets or pairs per step")->capture_default_str();
  cmd->add_option("--lr", o.lr, "Adam learning rate")->capture_default_str();
  cmd->add_option("--lr-decay", o.lr_decay, "Factor applied to the learning rate after each epoch")->capture_default_str();
  cmd->add_option("--patience", o.patience, "Early stopping: epochs without a better validation loss")
      ->capture_default_str();
  cmd->add_option("--max-steps", o.max_steps_per_epoch, "Cap on steps per epoch (0: whole set)")->capture_default_str();
  cmd->add_option("--max-minutes", o.max_minutes, "Stop after this many minutes, keeping the best (0: no limit)")
      ->capture_default_str();
  cmd->add_option("--threads", o.threads, "CPU threads for libtorch")->capture_default_str();
  cmd->add_option("--seed", o.seed, "Seed for initialisation and sampling")->capture_default_str();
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
  auto* baseline_cmd = app.add_subcommand("baseline", "Train a VGG-FC or VGG-FCnorm baseline the same way");
  baseline_cmd->add_option("kind", baseline_kind, "fc or fcnorm")->required()->check(CLI::IsMember({"fc", "fcnorm"}));
  add_common(baseline_cmd, baseline);
  baseline_cmd->add_option("--backbone", baseline_backbone, "Backbone preset")->capture_default_str();
  baseline_cmd->add_option("--margin", baseline.margin, "Triplet margin m")->capture_default_str();

  retrace::tools::train::TrainOptions pose;
  pose.command_line = command_line;
  pose.network = "pose_regressor:vgg16-w1/4";
  pose.lr_decay = 0.5;
  auto* pose_cmd = app.add_subcommand("pose", "Train the siamese pose regressor on min-max scaled targets");
  add_common(pose_cmd, pose);
  pose_cmd->add_option("--network", pose.network, "Network preset <head>:<backbone>")->capture_default_str();

  CLI11_PARSE(app, argc, argv);
  retrace::platform::Status status;
  if (*place_cmd) status = retrace::tools::train::train_place(place);
  if (*baseline_cmd) {
    baseline.network = baseline_kind + ":" + baseline_backbone;
    status = retrace::tools::train::train_place(baseline);
  }
  if (*pose_cmd) status = retrace::tools::train::train_pose(pose);
  if (!status) {
    retrace::platform::logger("train")->error("{}", status.message());
    return 1;
  }
  return 0;
}
