#include "models/orb_vlad/orb_vlad.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <numeric>
#include <random>

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

#include "models/json_util.h"

namespace retrace::models::orb_vlad {

namespace {

using platform::make_error;

constexpr std::string_view kVocabularyTensor = "orb_vlad.vocabulary";
constexpr std::string_view kOptionsKey = "orb_vlad";

std::string options_to_json(const OrbVladOptions& o) {
  nlohmann::json j = {{"clusters", o.clusters},
                      {"max_features", o.max_features},
                      {"image_width", o.image_width},
                      {"power", detail::float_for_json(o.power)}};
  return detail::dump_json(j);
}

platform::Result<OrbVladOptions> options_from_json(std::string_view text) {
  auto parsed = detail::parse_json(text, 2, "orb_vlad");
  if (!parsed) return parsed.error();
  detail::FieldReader r(*parsed, "orb_vlad");
  r.allow_only({"clusters", "max_features", "image_width", "power"});
  OrbVladOptions o;
  o.clusters = static_cast<int>(r.integer("clusters", 1, 4096));
  o.max_features = static_cast<int>(r.integer("max_features", 1, 100000));
  o.image_width = static_cast<int>(r.integer("image_width", 0, 16384));
  o.power = static_cast<float>(r.number("power"));
  if (r.ok() && !(o.power > 0.0F && o.power <= 1.0F)) {
    r.fail_field("power", fmt::format("expected 0 < power <= 1, found {}", o.power));
  }
  if (auto s = r.status(); !s) return s.error();
  return o;
}

platform::Status check_options(const OrbVladOptions& o) {
  if (o.clusters < 1) return make_error("orb_vlad.clusters: expected >= 1, got {}", o.clusters);
  if (o.max_features < 1) return make_error("orb_vlad.max_features: expected >= 1, got {}", o.max_features);
  if (o.image_width < 0) return make_error("orb_vlad.image_width: expected >= 0, got {}", o.image_width);
  if (!(o.power > 0.0F && o.power <= 1.0F)) return make_error("orb_vlad.power: expected 0 < power <= 1, got {}", o.power);
  return {};
}

cv::Mat prepare(const cv::Mat& image, int width) {
  cv::Mat gray;
  if (image.channels() == 3) {
    cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
  } else if (image.channels() == 4) {
    cv::cvtColor(image, gray, cv::COLOR_BGRA2GRAY);
  } else {
    gray = image;
  }
  if (width > 0 && gray.cols != width) {
    const int height = std::max(1, static_cast<int>(std::lround(static_cast<double>(gray.rows) * width / gray.cols)));
    cv::Mat resized;
    cv::resize(gray, resized, cv::Size(width, height), 0, 0, cv::INTER_AREA);
    return resized;
  }
  return gray;
}

std::size_t nearest_word(const float* x, std::span<const float> vocabulary) {
  std::size_t best = 0;
  float best_d = std::numeric_limits<float>::max();
  for (std::size_t k = 0; k * kDescriptorBits < vocabulary.size(); ++k) {
    const float* c = vocabulary.data() + k * kDescriptorBits;
    float d = 0.0F;
    for (int i = 0; i < kDescriptorBits; ++i) d += (x[i] - c[i]) * (x[i] - c[i]);
    if (d < best_d) {
      best_d = d;
      best = k;
    }
  }
  return best;
}

}  // namespace

bool is_orb_vlad(const SafetensorsHeader& header) {
  const auto it = header.metadata.find(std::string(kModelKindKey));
  return it != header.metadata.end() && it->second == kKind;
}

std::vector<float> orb_bit_vectors(const cv::Mat& image, const OrbVladOptions& options) {
  const cv::Mat gray = prepare(image, options.image_width);
  cv::Ptr<cv::ORB> orb = cv::ORB::create(options.max_features);
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;
  orb->detectAndCompute(gray, cv::noArray(), keypoints, descriptors);
  std::vector<float> bits(static_cast<std::size_t>(descriptors.rows) * kDescriptorBits);
  for (int r = 0; r < descriptors.rows; ++r) {
    const std::uint8_t* row = descriptors.ptr<std::uint8_t>(r);
    for (int i = 0; i < kDescriptorBits; ++i) {
      bits[static_cast<std::size_t>(r) * kDescriptorBits + i] = static_cast<float>((row[i / 8] >> (7 - i % 8)) & 1);
    }
  }
  return bits;
}

std::vector<float> vlad(std::span<const float> bit_vectors, std::span<const float> vocabulary, float power) {
  std::vector<float> v(vocabulary.size(), 0.0F);
  for (std::size_t n = 0; n * kDescriptorBits < bit_vectors.size(); ++n) {
    const float* x = bit_vectors.data() + n * kDescriptorBits;
    const std::size_t k = nearest_word(x, vocabulary);
    float* out = v.data() + k * kDescriptorBits;
    const float* c = vocabulary.data() + k * kDescriptorBits;
    for (int i = 0; i < kDescriptorBits; ++i) out[i] += x[i] - c[i];
  }
  double norm2 = 0.0;
  for (float& value : v) {
    value = std::copysign(std::pow(std::abs(value), power), value);
    norm2 += static_cast<double>(value) * value;
  }
  if (norm2 > 0.0) {
    const float inv = static_cast<float>(1.0 / std::sqrt(norm2));
    for (float& value : v) value *= inv;
  }
  return v;
}

platform::Result<OrbVladModel> OrbVladModel::from_vocabulary(std::vector<float> vocabulary, OrbVladOptions options) {
  if (auto s = check_options(options); !s) return s.error();
  const std::size_t expected = static_cast<std::size_t>(options.clusters) * kDescriptorBits;
  if (vocabulary.size() != expected) {
    return make_error("orb_vlad vocabulary: {} values, expected clusters x 256 = {}", vocabulary.size(), expected);
  }
  if (!std::all_of(vocabulary.begin(), vocabulary.end(), [](float x) { return std::isfinite(x); })) {
    return make_error("orb_vlad vocabulary: holds a value that is not finite");
  }
  return OrbVladModel(std::move(vocabulary), options);
}

platform::Result<OrbVladModel> OrbVladModel::train(const std::vector<cv::Mat>& images, const OrbVladOptions& options,
                                                   int max_training_descriptors, std::uint64_t seed) {
  if (auto s = check_options(options); !s) return s.error();
  std::vector<float> all;
  for (const cv::Mat& image : images) {
    const std::vector<float> bits = orb_bit_vectors(image, options);
    all.insert(all.end(), bits.begin(), bits.end());
  }
  std::size_t n = all.size() / kDescriptorBits;
  if (n < static_cast<std::size_t>(options.clusters)) {
    return make_error("ORB-VLAD training: {} ORB descriptors in {} images, fewer than the {} clusters", n,
                      images.size(), options.clusters);
  }
  std::mt19937_64 rng(seed);
  if (max_training_descriptors > 0 && n > static_cast<std::size_t>(max_training_descriptors)) {
    std::vector<std::size_t> order(n);
    std::iota(order.begin(), order.end(), 0);
    std::shuffle(order.begin(), order.end(), rng);
    order.resize(static_cast<std::size_t>(max_training_descriptors));
    std::vector<float> sample;
    sample.reserve(order.size() * kDescriptorBits);
    for (std::size_t i : order) {
      sample.insert(sample.end(), all.begin() + static_cast<std::ptrdiff_t>(i * kDescriptorBits),
                    all.begin() + static_cast<std::ptrdiff_t>((i + 1) * kDescriptorBits));
    }
    all = std::move(sample);
    n = order.size();
  }
  cv::Mat data(static_cast<int>(n), kDescriptorBits, CV_32F, all.data());
  cv::Mat labels;
  cv::Mat centres;
  cv::theRNG().state = seed == 0 ? 1 : seed;  // cv::kmeans seeds k-means++ from OpenCV's global RNG
  cv::kmeans(data, options.clusters, labels, cv::TermCriteria(cv::TermCriteria::EPS | cv::TermCriteria::COUNT, 50, 1e-3),
             3, cv::KMEANS_PP_CENTERS, centres);
  std::vector<float> vocabulary(centres.begin<float>(), centres.end<float>());
  return from_vocabulary(std::move(vocabulary), options);
}

platform::Result<OrbVladModel> OrbVladModel::parse(std::span<const std::byte> file, std::string_view label) {
  auto header = parse_safetensors(file, label);
  if (!header) return header.error();
  const auto field = [&](std::string_view key) -> const std::string* {
    const auto it = header->metadata.find(std::string(key));
    return it == header->metadata.end() ? nullptr : &it->second;
  };
  const std::string* version = field(kFormatKey);
  if (version == nullptr || *version != kFormatVersion) {
    return make_error("{}: metadata \"{}\": expected \"{}\", found {}", label, kFormatKey, kFormatVersion,
                      version == nullptr ? "nothing" : fmt::format("\"{}\"", *version));
  }
  if (!is_orb_vlad(*header)) {
    return make_error("{}: metadata \"{}\": expected \"{}\" (an ORB-VLAD vocabulary)", label, kModelKindKey, kKind);
  }
  const std::string* options_text = field(kOptionsKey);
  if (options_text == nullptr) return make_error("{}: metadata \"{}\" missing", label, kOptionsKey);
  auto options = options_from_json(*options_text);
  if (!options) return make_error("{}: metadata: {}", label, options.message());
  Provenance provenance;
  if (const std::string* prov = field("provenance")) {
    auto parsed = provenance_from_json(*prov);
    if (!parsed) return make_error("{}: metadata \"provenance\": {}", label, parsed.message());
    provenance = std::move(*parsed);
  }
  if (header->tensors.size() != 1 || header->tensors[0].name != kVocabularyTensor) {
    return make_error("{}: expected exactly one tensor \"{}\", found {}", label, kVocabularyTensor,
                      header->tensors.size() == 1 ? fmt::format("\"{}\"", header->tensors[0].name)
                                                  : fmt::format("{} tensors", header->tensors.size()));
  }
  const TensorEntry& t = header->tensors[0];
  const std::vector<std::int64_t> shape = {options->clusters, kDescriptorBits};
  if (t.dtype != DType::kF32 || t.shape != shape) {
    return make_error("{}: tensor \"{}\": expected F32 [{}, {}], found {} [{}]", label, kVocabularyTensor,
                      options->clusters, kDescriptorBits, to_string(t.dtype), fmt::join(t.shape, ", "));
  }
  std::vector<float> vocabulary(static_cast<std::size_t>(t.element_count()));
  std::memcpy(vocabulary.data(), file.data() + header->data_offset + t.begin, vocabulary.size() * sizeof(float));
  auto model = from_vocabulary(std::move(vocabulary), *options);
  if (!model) return make_error("{}: {}", label, model.message());
  model->provenance_ = std::move(provenance);
  return model;
}

platform::Result<OrbVladModel> OrbVladModel::open(const std::string& path) {
  auto bytes = read_file_bytes(path);
  if (!bytes) return bytes.error();
  return parse(*bytes, path);
}

platform::Status OrbVladModel::write(const std::string& path, const Provenance& provenance) const {
  const std::map<std::string, std::string> metadata = {{std::string(kFormatKey), std::string(kFormatVersion)},
                                                       {std::string(kModelKindKey), std::string(kKind)},
                                                       {std::string(kOptionsKey), options_to_json(options_)},
                                                       {"provenance", provenance_to_json(provenance)}};
  auto image = serialise_safetensors(
      {TensorData::from_f32(std::string(kVocabularyTensor), {options_.clusters, kDescriptorBits}, vocabulary_)},
      metadata);
  if (!image) return make_error("{}: {}", path, image.message());
  return write_file_atomically(path, *image);
}

platform::Result<std::vector<float>> OrbVladModel::describe(const cv::Mat& image) const {
  if (image.empty() || image.depth() != CV_8U) {
    return make_error("ORB-VLAD: expected an 8-bit image, got {}", image.empty() ? "an empty one" : "another depth");
  }
  return vlad(orb_bit_vectors(image, options_), vocabulary_, options_.power);
}

}  // namespace retrace::models::orb_vlad
