// ORB-VLAD: the hand-crafted place-recognition baseline of the paper's PR figure. OpenCV ORB
// keypoints and 256-bit descriptors, a vocabulary of K visual words learnt by k-means, and VLAD
// aggregation (Jégou et al. 2010): per word, the sum of the residuals of the descriptors assigned
// to it; then a signed power law and L2 normalisation (Arandjelović & Zisserman 2013), so that
// squared Euclidean distance ranks images just as it does for the learnt descriptors.
//
// Binary descriptors are treated as 256-d vectors of 0/1 so residuals and k-means centroids are
// ordinary real vectors; nearest word by squared Euclidean distance, which on 0/1 vectors and
// rounded centroids is Hamming distance.
//
// Stored in the model file container (safetensors, models/model_file.h) with metadata
// "retrace_model_kind": "orb_vlad", "orb_vlad": {options as JSON}, "provenance", and one tensor
// "orb_vlad.vocabulary" F32 [K, 256]. docs/model-format.md describes it.
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include <opencv2/core.hpp>

#include "models/model_file.h"
#include "platform/result.h"

namespace retrace::models::orb_vlad {

inline constexpr std::string_view kKind = "orb_vlad";
inline constexpr int kDescriptorBits = 256;  // ORB's rBRIEF: 32 bytes

struct OrbVladOptions {
  int clusters = 64;         // K visual words; the descriptor has K * 256 values
  int max_features = 1000;   // ORB keypoints per image
  int image_width = 640;     // images are resized to this width (aspect kept) before ORB; 0 = as is
  float power = 0.5F;        // signed power-law exponent (0.5: signed square root)

  bool operator==(const OrbVladOptions&) const = default;
};

class OrbVladModel {
 public:
  // Learns the vocabulary: ORB descriptors of `images` (BGR or gray), at most
  // `max_training_descriptors` drawn uniformly (seeded), k-means++ with 3 attempts.
  static platform::Result<OrbVladModel> train(const std::vector<cv::Mat>& images, const OrbVladOptions& options,
                                             int max_training_descriptors, std::uint64_t seed);
  static platform::Result<OrbVladModel> from_vocabulary(std::vector<float> vocabulary, OrbVladOptions options);

  // A safetensors file image / file. `open` refuses any other kind of file, a wrong shape, dtype or
  // option, naming the field.
  static platform::Result<OrbVladModel> parse(std::span<const std::byte> file, std::string_view label);
  static platform::Result<OrbVladModel> open(const std::string& path);
  platform::Status write(const std::string& path, const Provenance& provenance) const;

  // The L2-normalised VLAD descriptor of `image` (BGR or gray, 8-bit), clusters() * 256 values.
  // An image without ORB keypoints gets the zero vector (equally far from every unit descriptor).
  platform::Result<std::vector<float>> describe(const cv::Mat& image) const;

  const OrbVladOptions& options() const { return options_; }
  const Provenance& provenance() const { return provenance_; }
  std::span<const float> vocabulary() const { return vocabulary_; }
  std::size_t descriptor_size() const { return vocabulary_.size(); }

 private:
  OrbVladModel(std::vector<float> vocabulary, OrbVladOptions options)
      : vocabulary_(std::move(vocabulary)), options_(options) {}

  std::vector<float> vocabulary_;  // [clusters, 256] row-major
  OrbVladOptions options_;
  Provenance provenance_;
};

// Whether a parsed container holds an ORB-VLAD model (its kind key), without checking the rest.
bool is_orb_vlad(const SafetensorsHeader& header);

// ORB descriptors of an image under `options` as 0/1 floats, [n, 256] row-major.
std::vector<float> orb_bit_vectors(const cv::Mat& image, const OrbVladOptions& options);

// VLAD of bit vectors against a vocabulary, power law and L2 as above.
std::vector<float> vlad(std::span<const float> bit_vectors, std::span<const float> vocabulary, float power);

}  // namespace retrace::models::orb_vlad
