#include "tools/train/augment.h"

#include <cmath>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

namespace retrace::tools::train {
namespace {

// SplitMix64's finaliser: a bijective mix in which every input bit reaches every output bit.
std::uint64_t mix(std::uint64_t z) {
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

// A SplitMix64 stream. Spelled out rather than std::uniform_real_distribution, whose output the
// standard leaves to the library: the same seed then gives the same image with any toolchain.
class Draws {
 public:
  Draws(std::uint64_t seed, std::uint64_t stream) : state_(mix(seed ^ mix(stream))) {}
  std::uint64_t next() {
    state_ += 0x9e3779b97f4a7c15ULL;
    return mix(state_);
  }
  double uniform(double lo, double hi) {
    return lo + (hi - lo) * static_cast<double>(next() >> 11) * 0x1p-53;
  }
  double symmetric(double half_width) { return uniform(-half_width, half_width); }

 private:
  std::uint64_t state_ = 0;
};

// Geometric and photometric parameters come from separate streams, so an image's photometric
// change is the same with and without the geometric one.
constexpr std::uint64_t kGeometricStream = 1;
constexpr std::uint64_t kPhotometricStream = 2;

// Crop-and-resize and rotation in one warp. An output pixel d samples the input at
// c + t + s·R(θ)·(d − c): a crop of scale s about c + t (inside the image), enlarged to the whole
// image and turned by θ. Corners that the rotation brings in from outside are mirrored.
void geometric(cv::Mat& f, const AugmentOptions& o, Draws& draws) {
  const double s = draws.uniform(o.min_crop_scale, 1.0);
  const double tx = draws.symmetric((1.0 - s) * f.cols / 2.0);
  const double ty = draws.symmetric((1.0 - s) * f.rows / 2.0);
  const double theta = draws.symmetric(o.max_rotation_deg) * M_PI / 180.0;
  const double cx = (f.cols - 1) / 2.0;
  const double cy = (f.rows - 1) / 2.0;
  const double a = s * std::cos(theta);
  const double b = s * std::sin(theta);
  const cv::Matx23d dst_to_src(a, -b, cx + tx - (a * cx - b * cy),  //
                               b, a, cy + ty - (b * cx + a * cy));
  cv::Mat warped;
  cv::warpAffine(f, warped, dst_to_src, f.size(), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP,
                 cv::BORDER_REFLECT_101);
  f = warped;
}

// Pixel values only: every output pixel depends on its own input pixel (and, with the blur, on its
// neighbours symmetrically), so nothing moves.
void photometric(cv::Mat& f, const AugmentOptions& o, Draws& draws) {
  // Every parameter is drawn whether or not it is used, so one change never shifts the others.
  const double blur_draw = draws.uniform(0.0, 1.0);
  const double blur_sigma = draws.uniform(0.3, o.max_blur_sigma);
  const double cast_b = 1.0 + draws.symmetric(o.max_colour_cast);
  const double cast_g = 1.0 + draws.symmetric(o.max_colour_cast);
  const double cast_r = 1.0 + draws.symmetric(o.max_colour_cast);
  const double saturation = 1.0 + draws.symmetric(o.max_saturation);
  const double gain = 1.0 + draws.symmetric(o.max_gain);
  const double offset = draws.symmetric(o.max_offset);
  const double gamma = std::exp(draws.symmetric(o.max_log_gamma));
  const double noise_sigma = draws.uniform(0.0, o.max_noise_sigma);
  const std::uint64_t noise_seed = draws.next();

  if (blur_draw < o.blur_probability && blur_sigma > 0) {
    cv::GaussianBlur(f, f, cv::Size(0, 0), blur_sigma, blur_sigma, cv::BORDER_REFLECT_101);
  }
  if (f.channels() == 3) {
    cv::multiply(f, cv::Scalar(cast_b, cast_g, cast_r), f);
    cv::Mat gray;
    cv::Mat gray3;
    cv::cvtColor(f, gray, cv::COLOR_BGR2GRAY);
    cv::cvtColor(gray, gray3, cv::COLOR_GRAY2BGR);
    cv::addWeighted(f, saturation, gray3, 1.0 - saturation, 0.0, f);
  }
  f.convertTo(f, -1, gain, offset);
  cv::max(f, 0.0, f);
  cv::min(f, 1.0, f);
  cv::pow(f, gamma, f);
  if (noise_sigma > 0) {
    cv::Mat noise(f.size(), f.type());
    cv::RNG rng(noise_seed);
    rng.fill(noise, cv::RNG::NORMAL, cv::Scalar::all(0.0), cv::Scalar::all(noise_sigma));
    f += noise;
  }
}

}  // namespace

platform::Result<AugmentOptions> augment_options(const std::string& mode) {
  AugmentOptions o;
  if (mode == "none") return o;
  if (mode == "photometric" || mode == "full") {
    o.photometric = true;
    o.geometric = mode == "full";
    return o;
  }
  return platform::make_error("--augment {}: expected none, photometric or full", mode);
}

std::uint64_t augment_seed(std::uint64_t seed, std::uint64_t epoch, std::uint64_t sample,
                           std::uint64_t slot) {
  return mix(mix(mix(mix(seed) ^ epoch) ^ sample) ^ slot);
}

cv::Mat augment(const cv::Mat& image, const AugmentOptions& options, std::uint64_t seed) {
  if (!options.enabled() || image.empty()) return image;
  CV_Assert(image.depth() == CV_8U && (image.channels() == 1 || image.channels() == 3));
  // One conversion to float and one back, so the steps do not each round to 8 bits.
  cv::Mat f;
  image.convertTo(f, CV_32F, 1.0 / 255.0);
  if (options.geometric) {
    Draws draws(seed, kGeometricStream);
    geometric(f, options, draws);
  }
  if (options.photometric) {
    Draws draws(seed, kPhotometricStream);
    photometric(f, options, draws);
  }
  cv::Mat out;
  f.convertTo(out, image.type(), 255.0);  // rounds and saturates to [0, 255]
  return out;
}

}  // namespace retrace::tools::train
