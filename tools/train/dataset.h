// Reads a mined dataset (docs/mining.md, format v1) for training: pairs with their relative poses,
// triplets, and the images, preprocessed once and kept in memory (a CPU-sized network at 112² is
// 150 KB an image, so tens of thousands fit).
#pragma once

#include <array>
#include <map>
#include <string>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "models/feature_map.h"
#include "models/model_file.h"
#include "platform/geometry.h"
#include "platform/result.h"

namespace retrace::tools::train {

struct ImageRef {
  int recording = 0;
  std::string file;  // relative to the recording
  bool operator<(const ImageRef& o) const { return std::tie(recording, file) < std::tie(o.recording, o.file); }
};

struct DatasetPair {
  bool backward = false;
  ImageRef query;
  ImageRef positive;
  platform::Pose T_query_positive;
};

struct DatasetTriplet {
  std::size_t pair = 0;
  ImageRef negative;
};

struct Dataset {
  std::string directory;
  std::vector<std::string> recordings;  // absolute paths
  std::vector<DatasetPair> pairs;
  std::vector<DatasetTriplet> triplets;
};

// Parses manifest.json, pairs.csv and triplets.csv; errors name the file and line.
platform::Result<Dataset> read_dataset(const std::string& directory);

// Loads and preprocesses images on first use, then serves them from memory.
class ImageCache {
 public:
  explicit ImageCache(models::Preprocessing preprocessing) : preprocessing_(std::move(preprocessing)) {}
  // Errors name the image file.
  platform::Result<const models::FeatureMap*> get(const Dataset& dataset, const ImageRef& ref);
  // The 8-bit BGR image resized to the network's input size (bilinear, as preprocess() resizes),
  // kept for --augment, which changes it anew at every use before preprocess() (tools/train/augment.h).
  platform::Result<const cv::Mat*> image(const Dataset& dataset, const ImageRef& ref);
  const models::Preprocessing& preprocessing() const { return preprocessing_; }
  std::size_t size() const { return images_.size() + resized_.size(); }

 private:
  models::Preprocessing preprocessing_;
  std::map<std::pair<std::string, std::string>, models::FeatureMap> images_;
  std::map<std::pair<std::string, std::string>, cv::Mat> resized_;
};

}  // namespace retrace::tools::train
