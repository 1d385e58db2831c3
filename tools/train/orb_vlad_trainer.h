// `retrace train baseline orb-vlad`: learns the ORB-VLAD vocabulary (models/orb_vlad/) from the
// images of a mined dataset. No network and no libtorch: k-means over ORB descriptors.
#pragma once

#include <cstdint>
#include <string>

#include "models/orb_vlad/orb_vlad.h"
#include "platform/result.h"

namespace retrace::tools::train {

struct OrbVladTrainOptions {
  std::string data;  // mined dataset folder (retrace mine): every image of its pairs and triplets
  std::string out;   // model file to write
  models::orb_vlad::OrbVladOptions vlad;
  int max_images = 1000;          // evenly spaced over the dataset's images (ORB on each is the cost)
  int max_descriptors = 200000;  // k-means sample drawn from all the images' ORB descriptors
  std::uint64_t seed = 1;
  std::string command_line;  // recorded in the model's provenance
};

platform::Status train_orb_vlad(const OrbVladTrainOptions& options);

}  // namespace retrace::tools::train
