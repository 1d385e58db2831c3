// Training loops of `retrace train` (paper III-A, III-B): the place network (and the VGG-FC /
// VGG-FCnorm baselines, trained the same way) with the triplet loss, and the siamese pose
// regressor on min-max scaled targets with a plain MSE.
#pragma once

#include <cstdint>
#include <string>

#include "platform/result.h"

namespace retrace::tools::train {

struct TrainOptions {
  std::string data;                 // dataset folder (retrace mine)
  std::string val;                  // validation dataset folder: other recordings, whole sequences
  std::string network = "netvlad:vgg16-w1/4";
  std::string init;                 // model file whose backbone initialises this one (e.g. imported VGG16)
  bool freeze_backbone = false;     // train the head only; the backbone keeps its initialisation
  std::string out;                  // model file to write
  std::string metrics;              // per-epoch CSV (default: <out>.metrics.csv)
  int epochs = 10;
  int batch = 8;                    // triplets (place) or pairs (pose) per step
  double lr = 1e-4;
  double lr_decay = 0.1;            // multiplied into the learning rate after every epoch (paper: ×0.1)
  double margin = 0.3;              // triplet margin m (paper Eq. 4, on Euclidean distances)
  int patience = 2;                 // early stopping: epochs without a better validation loss
  int max_steps_per_epoch = 0;      // 0 = the whole training set
  int kmeans_images = 64;           // training images whose local features NetVLAD's k-means fits
  double max_minutes = 0;           // 0 = no time limit; otherwise stop (keeping the best) after this
  int threads = 2;
  std::uint64_t seed = 1;
  // none, photometric or full (photometric plus crop and rotation; place training only), drawn per
  // image from (seed, epoch, sample, slot): tools/train/augment.h, docs/training.md.
  std::string augment = "none";
  std::string command_line;         // recorded in the model's provenance
  // After every epoch the run's state goes to `checkpoint` (default: <out>.checkpoint); `resume`
  // starts from it instead of from the initialisation, appending to the metrics file, and trains on
  // to `epochs` (docs/training.md).
  std::string checkpoint;
  bool resume = false;
};

platform::Status train_place(const TrainOptions& options);
platform::Status train_pose(const TrainOptions& options);

}  // namespace retrace::tools::train
