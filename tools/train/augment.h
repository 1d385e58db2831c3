// Training-time image augmentation for `retrace train --augment` (docs/training.md,
// "Augmentation"): photometric changes (exposure, gamma, colour, noise, blur) that a revisit under
// other light shows, and for place triplets a small crop-and-resize and in-plane rotation. Pure
// functions of the image, the options and a 64-bit seed, without libtorch, so a run with the same
// --seed is reproducible and --resume continues exactly without any augmentation state in the
// checkpoint: the trainer derives each image's seed from (seed, epoch, sample, slot).
#pragma once

#include <cstdint>
#include <string>

#include <opencv2/core/mat.hpp>

#include "platform/result.h"

namespace retrace::tools::train {

struct AugmentOptions {
  bool photometric = false;
  // Crop-and-resize and rotation. Never for the pose regressor: its target is the relative pose of
  // the two images, which moving one image's pixels would change.
  bool geometric = false;

  // Photometric, each drawn uniformly per image (fractions of the full 8-bit scale).
  double max_gain = 0.25;          // exposure/contrast: pixel × gain, gain in [1 - g, 1 + g]
  double max_offset = 0.08;        // brightness: + offset in [-o, o]
  double max_log_gamma = 0.25;     // pixel^γ, ln γ in [-l, l] (γ in about [0.78, 1.28])
  double max_saturation = 0.3;     // colour mixed with its gray: saturation in [1 - s, 1 + s]
  double max_colour_cast = 0.06;   // white balance: each of B, G, R × [1 - c, 1 + c]
  double max_noise_sigma = 0.02;   // sensor noise: Gaussian, σ in [0, n], per pixel and channel
  double blur_probability = 0.25;  // defocus / motion: a Gaussian blur on this share of images,
  double max_blur_sigma = 1.0;     // σ in [0.3, max] pixels

  // Geometric: a crop of scale in [min_crop_scale, 1] of each side, placed anywhere inside the
  // image, resized back to the image size, and turned about its centre by up to ±max_rotation_deg.
  double min_crop_scale = 0.85;
  double max_rotation_deg = 4.0;

  bool enabled() const { return photometric || geometric; }
};

// "none", "photometric" or "full" (photometric and geometric), with the default ranges above.
platform::Result<AugmentOptions> augment_options(const std::string& mode);

// The seed of one image's augmentation: a counter-based hash of the run's seed, the epoch, the
// sample's position in the epoch and the image's slot within the sample (anchor, positive,
// negative), so every draw is a function of where the image is used and nothing else.
std::uint64_t augment_seed(std::uint64_t seed, std::uint64_t epoch, std::uint64_t sample, std::uint64_t slot);

// `image` is 8-bit with 1 or 3 channels (colour changes need 3, in OpenCV's BGR order); the result
// has its size and type. With nothing enabled the image comes back unchanged. The same seed gives
// the same result, bit for bit.
cv::Mat augment(const cv::Mat& image, const AugmentOptions& options, std::uint64_t seed);

}  // namespace retrace::tools::train
