#include "tools/train/dataset.h"

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "models/preprocess.h"
#include "platform/text.h"

namespace retrace::tools::train {
namespace {

using platform::make_error;

platform::Result<std::vector<std::vector<std::string>>> read_csv(const std::string& path, std::size_t columns) {
  auto text = platform::read_file(path);
  if (!text) return make_error("{}: cannot open", path);
  platform::LineReader lines(*text);
  std::string_view line;
  std::vector<std::vector<std::string>> rows;
  if (!lines.next(line)) return make_error("{}:1: empty file, expected a header", path);
  while (lines.next(line)) {
    if (platform::trim(line).empty()) continue;
    auto fields = platform::split(line, ',');
    if (fields.size() != columns) {
      return make_error("{}:{}: expected {} columns, found {}", path, lines.line_number(), columns, fields.size());
    }
    rows.emplace_back(fields.begin(), fields.end());
  }
  return rows;
}

}  // namespace

platform::Result<Dataset> read_dataset(const std::string& directory) {
  Dataset dataset;
  dataset.directory = directory;
  const std::string manifest_path = directory + "/manifest.json";
  auto manifest_text = platform::read_file(manifest_path);
  if (!manifest_text) return make_error("{}: cannot open (is this a folder written by `retrace mine`?)", manifest_path);
  nlohmann::json manifest = nlohmann::json::parse(*manifest_text, nullptr, /*allow_exceptions=*/false);
  if (manifest.is_discarded() || !manifest.is_object()) return make_error("{}: not valid JSON", manifest_path);
  if (manifest.value("format", "") != "retrace-dataset" || manifest.value("version", 0) != 1) {
    return make_error("{}: field 'format'/'version': expected retrace-dataset version 1", manifest_path);
  }
  if (!manifest.contains("recordings") || !manifest["recordings"].is_array()) {
    return make_error("{}: field 'recordings': expected an array", manifest_path);
  }
  for (const auto& r : manifest["recordings"]) {
    if (!r.is_object() || !r.contains("path") || !r["path"].is_string()) {
      return make_error("{}: field 'recordings[].path': expected a string", manifest_path);
    }
    dataset.recordings.push_back(r["path"].get<std::string>());
  }

  const std::string pairs_path = directory + "/pairs.csv";
  auto pairs = read_csv(pairs_path, 16);
  if (!pairs) return pairs.error();
  for (std::size_t i = 0; i < pairs->size(); ++i) {
    const auto& f = (*pairs)[i];
    auto recording = platform::parse_int64(f[1]);
    std::array<std::optional<double>, 7> v;
    for (int k = 0; k < 7; ++k) v[k] = platform::parse_double(f[7 + k]);
    const bool numbers_ok = std::all_of(v.begin(), v.end(), [](const auto& x) { return x.has_value(); });
    if (!recording || *recording < 0 || *recording >= static_cast<std::int64_t>(dataset.recordings.size()) ||
        !numbers_ok || (f[2] != "forward" && f[2] != "backward")) {
      return make_error("{}:{}: expected a recording index, forward|backward and 7 pose numbers", pairs_path, i + 2);
    }
    DatasetPair pair;
    pair.backward = f[2] == "backward";
    pair.query = {static_cast<int>(*recording), f[3]};
    pair.positive = {static_cast<int>(*recording), f[4]};
    pair.T_query_positive.t = Eigen::Vector3d(*v[0], *v[1], *v[2]);
    pair.T_query_positive.q = Eigen::Quaterniond(*v[3], *v[4], *v[5], *v[6]).normalized();
    dataset.pairs.push_back(std::move(pair));
  }

  const std::string triplets_path = directory + "/triplets.csv";
  auto triplets = read_csv(triplets_path, 3);
  if (!triplets) return triplets.error();
  for (std::size_t i = 0; i < triplets->size(); ++i) {
    const auto& f = (*triplets)[i];
    auto pair = platform::parse_uint64(f[0]);
    if (!pair || *pair >= dataset.pairs.size()) {
      return make_error("{}:{}: field 'pair': expected an index below {}", triplets_path, i + 2, dataset.pairs.size());
    }
    dataset.triplets.push_back({*pair, {dataset.pairs[*pair].query.recording, f[1]}});
  }
  return dataset;
}

platform::Result<const models::FeatureMap*> ImageCache::get(const Dataset& dataset, const ImageRef& ref) {
  auto key = std::make_pair(dataset.recordings[ref.recording], ref.file);
  if (auto it = images_.find(key); it != images_.end()) return &it->second;
  const std::string path = key.first + "/" + ref.file;
  cv::Mat image = cv::imread(path, cv::IMREAD_COLOR);
  if (image.empty()) return make_error("{}: cannot read image", path);
  auto input = models::preprocess(image, preprocessing_);
  if (!input) return make_error("{}: {}", path, input.message());
  return &images_.emplace(std::move(key), std::move(*input)).first->second;
}

platform::Result<const cv::Mat*> ImageCache::image(const Dataset& dataset, const ImageRef& ref) {
  auto key = std::make_pair(dataset.recordings[ref.recording], ref.file);
  if (auto it = resized_.find(key); it != resized_.end()) return &it->second;
  const std::string path = key.first + "/" + ref.file;
  cv::Mat image = cv::imread(path, cv::IMREAD_COLOR);
  if (image.empty()) return make_error("{}: cannot read image", path);
  const cv::Size size(preprocessing_.input_width, preprocessing_.input_height);
  cv::Mat resized;
  if (image.size() == size) {
    resized = image;
  } else {
    cv::resize(image, resized, size, 0, 0, cv::INTER_LINEAR);
  }
  return &resized_.emplace(std::move(key), std::move(resized)).first->second;
}

}  // namespace retrace::tools::train
