// Camera image -> network input, as the model file's Preprocessing says. Kept apart from the
// engines so they take a plain float CHW tensor and never depend on OpenCV.
#pragma once

#include <opencv2/core/mat.hpp>

#include "models/feature_map.h"
#include "models/model_file.h"
#include "platform/result.h"

namespace retrace::models {

// `image` is 8-bit: CV_8UC1 (gray), CV_8UC3 (OpenCV's BGR order) or CV_8UC4 (BGRA, alpha
// dropped). Gray input is replicated for an RGB/BGR network and colour is converted to gray for a
// GRAY one. Resize is bilinear to the network size, aspect ratio not kept.
platform::Result<FeatureMap> preprocess(const cv::Mat& image, const Preprocessing& preprocessing);

}  // namespace retrace::models
