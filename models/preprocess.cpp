#include "models/preprocess.h"

#include <opencv2/imgproc.hpp>

namespace retrace::models {

platform::Result<FeatureMap> preprocess(const cv::Mat& image, const Preprocessing& p) {
  if (image.empty() || image.depth() != CV_8U || image.channels() == 2 || image.channels() > 4) {
    return platform::make_error(
        "preprocess: expected an 8-bit gray, BGR or BGRA image, found type {} ({}x{})", image.type(),
        image.cols, image.rows);
  }
  const int channels = p.colour_order == ColourOrder::kGray ? 1 : 3;
  if (p.mean.size() != static_cast<std::size_t>(channels) || p.std.size() != p.mean.size()) {
    return platform::make_error("preprocess: {} needs {} mean/std values, found {}/{}",
                                to_string(p.colour_order), channels, p.mean.size(), p.std.size());
  }
  cv::Mat converted;
  switch (p.colour_order) {
    case ColourOrder::kGray:
      if (image.channels() == 1) {
        converted = image;
      } else {
        cv::cvtColor(image, converted, image.channels() == 3 ? cv::COLOR_BGR2GRAY : cv::COLOR_BGRA2GRAY);
      }
      break;
    case ColourOrder::kRgb:
      cv::cvtColor(image, converted,
                   image.channels() == 1 ? cv::COLOR_GRAY2RGB
                                         : (image.channels() == 3 ? cv::COLOR_BGR2RGB : cv::COLOR_BGRA2RGB));
      break;
    case ColourOrder::kBgr:
      if (image.channels() == 3) {
        converted = image;
      } else {
        cv::cvtColor(image, converted, image.channels() == 1 ? cv::COLOR_GRAY2BGR : cv::COLOR_BGRA2BGR);
      }
      break;
  }
  cv::Mat resized;
  if (converted.cols == p.input_width && converted.rows == p.input_height) {
    resized = converted;
  } else {
    cv::resize(converted, resized, cv::Size(p.input_width, p.input_height), 0, 0, cv::INTER_LINEAR);
  }
  FeatureMap out(channels, p.input_height, p.input_width);
  for (int y = 0; y < out.height; ++y) {
    const std::uint8_t* row = resized.ptr<std::uint8_t>(y);
    for (int x = 0; x < out.width; ++x) {
      for (int c = 0; c < channels; ++c) {
        const float v = static_cast<float>(row[x * channels + c]) * p.pixel_scale;
        out.at(c, y, x) = (v - p.mean[c]) / p.std[c];
      }
    }
  }
  return out;
}

}  // namespace retrace::models
