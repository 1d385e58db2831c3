// Ground truth, descriptors and retrieval for `retrace eval place`; see place_eval.h.
#include "tools/eval/place_eval.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <numeric>
#include <optional>

#include <fmt/format.h>

#include "models/preprocess.h"
#include "models/engine.h"
#include "models/orb_vlad/orb_vlad.h"
#include "tools/mine/mining.h"

namespace retrace::tools::eval {

namespace {

double squared_distance(const std::vector<float>& a, const std::vector<float>& b) {
  double sum = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    const double d = static_cast<double>(a[i]) - static_cast<double>(b[i]);
    sum += d * d;
  }
  return sum;
}

bool matches(EvalCase c, Relation r) {
  switch (c) {
    case EvalCase::kForward:
      return r == Relation::kForward;
    case EvalCase::kBackward:
      return r == Relation::kBackward;
    case EvalCase::kAll:
      return r == Relation::kForward || r == Relation::kBackward;
  }
  return false;
}

}  // namespace

ClosureTruthOptions view_overlap_options(const PlaceEvalOptions& o) {
  ClosureTruthOptions rules;
  rules.radius_m = o.positive_radius_m;
  rules.view.heading_tol_deg = o.heading_tol_deg;
  return rules;
}

std::string describe(const PlaceEvalOptions& o, bool same_recording) {
  return fmt::format(
      "eval place: every {}th left frame; positive = database frame that overlaps the query by the {} "
      "(forward: same direction, backward: opposite); {}",
      o.every, describe_view_overlap_rule(view_overlap_options(o), o.hfov_rad > 0),
      same_recording ? fmt::format("database = query recording: database frames within {} s of the query "
                                   "are excluded",
                                   o.same_recording_exclusion_s)
                     : std::string("separate database and query recordings: nothing excluded"));
}

std::string_view to_string(EvalCase c) {
  switch (c) {
    case EvalCase::kForward:
      return "forward";
    case EvalCase::kBackward:
      return "backward";
    case EvalCase::kAll:
      return "all";
  }
  return "?";
}

platform::Result<std::vector<EvalSample>> select_samples(const drivers::recording::Recording& recording,
                                                         int every) {
  if (every < 1) return platform::make_error("--every: expected >= 1, got {}", every);
  auto samples = mine::collect_samples(recording);
  if (!samples) return samples.error();
  std::vector<EvalSample> out;
  for (std::size_t i = 0; i < samples->size(); i += static_cast<std::size_t>(every)) {
    const auto& s = (*samples)[i];
    out.push_back({s.frame, s.t_ns, s.T_world_cam});
  }
  if (out.empty())
    return platform::make_error("{}: no left-camera frames with ground truth", recording.directory());
  return out;
}

std::vector<std::vector<Relation>> ground_truth(const std::vector<EvalSample>& queries,
                                                const std::vector<EvalSample>& database, bool same_recording,
                                                const PlaceEvalOptions& options) {
  const ClosureTruthOptions rules = view_overlap_options(options);
  const double exclusion_ns = options.same_recording_exclusion_s * 1e9;
  std::vector<std::vector<Relation>> relations(queries.size(),
                                               std::vector<Relation>(database.size(), Relation::kNegative));
  for (std::size_t q = 0; q < queries.size(); ++q) {
    for (std::size_t d = 0; d < database.size(); ++d) {
      if (same_recording &&
          std::abs(static_cast<double>(queries[q].t_ns - database[d].t_ns)) < exclusion_ns) {
        relations[q][d] = Relation::kExcluded;
        continue;
      }
      switch (view_overlap(queries[q].T_world_cam, database[d].T_world_cam, options.hfov_rad, rules)) {
        case ViewOverlap::kSame:
          relations[q][d] = Relation::kForward;
          break;
        case ViewOverlap::kOpposite:
          relations[q][d] = Relation::kBackward;
          break;
        case ViewOverlap::kNone:
          break;
      }
    }
  }
  return relations;
}

struct PlaceDescriber::Impl {
  std::string kind;
  std::optional<models::orb_vlad::OrbVladModel> orb_vlad;
  std::optional<models::ModelFile> model;  // outlives the engine, which may view its weights
  std::unique_ptr<models::InferenceEngine> engine;
};

PlaceDescriber::PlaceDescriber(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
PlaceDescriber::PlaceDescriber(PlaceDescriber&&) noexcept = default;
PlaceDescriber& PlaceDescriber::operator=(PlaceDescriber&&) noexcept = default;
PlaceDescriber::~PlaceDescriber() = default;

platform::Result<PlaceDescriber> PlaceDescriber::open(const std::string& path, const std::string& engine) {
  auto impl = std::make_unique<Impl>();
  auto bytes = models::read_file_bytes(path);
  if (!bytes) return bytes.error();
  if (auto header = models::parse_safetensors(*bytes, path); header && models::orb_vlad::is_orb_vlad(*header)) {
    auto orb = models::orb_vlad::OrbVladModel::parse(*bytes, path);
    if (!orb) return orb.error();
    impl->kind = std::string(models::orb_vlad::kKind);
    impl->orb_vlad = std::move(*orb);
    return PlaceDescriber(std::move(impl));
  }
  auto model = models::ModelFile::from_bytes(std::move(*bytes), path);
  if (!model) return model.error();
  const models::HeadKind head = model->network().head_kind;
  if (head == models::HeadKind::kPoseRegressor) {
    return platform::make_error("{}: a pose regressor, not a place model (netvlad, fc, fcnorm or orb_vlad)", path);
  }
  impl->kind = std::string(models::to_string(head));
  impl->model = std::move(*model);
  auto made = models::make_engine(*impl->model, {.kind = engine});
  if (!made) return platform::make_error("{}: {}", path, made.message());
  impl->engine = std::move(*made);
  return PlaceDescriber(std::move(impl));
}

const std::string& PlaceDescriber::kind() const { return impl_->kind; }

platform::Result<std::vector<float>> PlaceDescriber::describe(const cv::Mat& image) {
  if (impl_->orb_vlad) return impl_->orb_vlad->describe(image);
  auto input = models::preprocess(image, impl_->model->metadata().preprocessing);
  if (!input) return input.error();
  auto descriptor = impl_->engine->encode(*input);
  if (!descriptor) return platform::make_error("{}: {}", impl_->model->label(), descriptor.message());
  return descriptor;
}

platform::Result<std::vector<std::vector<float>>> compute_descriptors(
    PlaceDescriber& describer, const drivers::recording::Recording& recording,
    const std::vector<EvalSample>& samples, const drivers::Undistorter* undistort) {
  std::vector<std::vector<float>> descriptors;
  descriptors.reserve(samples.size());
  cv::Mat undistorted;
  for (const EvalSample& s : samples) {
    const auto& entry = recording.frames()[s.frame];
    auto image = recording.load_image(entry);
    if (!image) return image.error();
    if (undistort != nullptr) undistort->apply(*image, undistorted);
    auto descriptor = describer.describe(undistort != nullptr ? undistorted : *image);
    if (!descriptor) return platform::make_error("{}/{}: {}", recording.directory(), entry.file, descriptor.message());
    descriptors.push_back(std::move(*descriptor));
  }
  return descriptors;
}

platform::Result<ImageSet> load_image_set(const std::string& directory, const std::string& pairs_csv) {
  namespace fs = std::filesystem;
  ImageSet set;
  set.directory = directory;
  std::error_code ec;
  std::vector<std::pair<long, std::string>> numbered;
  for (const auto& entry : fs::directory_iterator(directory, ec)) {
    const std::string name = entry.path().filename().string();
    const std::string stem = entry.path().stem().string();
    const std::string ext = entry.path().extension().string();
    if (ext != ".jpg" && ext != ".jpeg" && ext != ".png") continue;
    char* end = nullptr;
    const long number = std::strtol(stem.c_str(), &end, 10);
    if (stem.empty() || end != stem.c_str() + stem.size()) {
      return platform::make_error("{}/{}: expected images named by their sequence number (1.jpg, 2.jpg, ...)",
                                  directory, name);
    }
    numbered.emplace_back(number, name);
  }
  if (ec) return platform::make_error("{}: cannot list: {}", directory, ec.message());
  if (numbered.empty()) return platform::make_error("{}: no .jpg or .png images", directory);
  std::sort(numbered.begin(), numbered.end());
  std::map<std::string, std::size_t> index;
  for (const auto& [number, name] : numbered) {
    index[name] = set.files.size();
    set.files.push_back(name);
  }

  std::ifstream in(pairs_csv);
  if (!in) return platform::make_error("{}: cannot open", pairs_csv);
  std::string line;
  int line_number = 0;
  while (std::getline(in, line)) {
    ++line_number;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line_number == 1) {
      if (line != "query_image,matching_image") {
        return platform::make_error("{}:1: expected the header \"query_image,matching_image\", found \"{}\"",
                                    pairs_csv, line);
      }
      continue;
    }
    if (line.empty()) continue;
    const std::size_t comma = line.find(',');
    if (comma == std::string::npos || line.find(',', comma + 1) != std::string::npos) {
      return platform::make_error("{}:{}: expected \"query_image,matching_image\", found \"{}\"", pairs_csv,
                                  line_number, line);
    }
    const std::string query = line.substr(0, comma);
    const std::string match = line.substr(comma + 1);
    const auto q = index.find(query);
    const auto m = index.find(match);
    if (q == index.end() || m == index.end()) {
      return platform::make_error("{}:{}: no image \"{}\" in {}", pairs_csv, line_number,
                                  q == index.end() ? query : match, directory);
    }
    if (m->second >= q->second) {
      return platform::make_error("{}:{}: the match {} is not earlier than the query {}", pairs_csv, line_number,
                                  match, query);
    }
    set.pairs.emplace_back(q->second, m->second);
  }
  if (set.pairs.empty()) return platform::make_error("{}: no pairs", pairs_csv);
  return set;
}

std::vector<std::vector<Relation>> image_set_ground_truth(const ImageSet& set, int exclude_recent) {
  const std::size_t n = set.files.size();
  std::vector<std::vector<Relation>> relations(n, std::vector<Relation>(n, Relation::kExcluded));
  for (std::size_t q = 0; q < n; ++q) {
    for (std::size_t d = 0; d + static_cast<std::size_t>(exclude_recent) < q; ++d) relations[q][d] = Relation::kNegative;
  }
  for (const auto& [q, d] : set.pairs) {
    if (relations[q][d] == Relation::kNegative) relations[q][d] = Relation::kForward;
  }
  return relations;
}

std::vector<CaseMetrics> evaluate(const std::vector<std::vector<float>>& query_descriptors,
                                  const std::vector<std::vector<float>>& database_descriptors,
                                  const std::vector<std::vector<Relation>>& relations) {
  // Per query: database indices by ascending distance (excluded ones dropped) and the distances.
  struct Ranked {
    std::vector<std::size_t> order;
    std::vector<double> distance2;
  };
  std::vector<Ranked> ranked(query_descriptors.size());
  for (std::size_t q = 0; q < query_descriptors.size(); ++q) {
    Ranked& r = ranked[q];
    r.distance2.resize(database_descriptors.size());
    for (std::size_t d = 0; d < database_descriptors.size(); ++d) {
      if (relations[q][d] == Relation::kExcluded) continue;
      r.order.push_back(d);
      r.distance2[d] = squared_distance(query_descriptors[q], database_descriptors[d]);
    }
    std::stable_sort(r.order.begin(), r.order.end(),
                     [&](std::size_t a, std::size_t b) { return r.distance2[a] < r.distance2[b]; });
  }

  std::vector<CaseMetrics> out;
  for (EvalCase c : kAllCases) {
    CaseMetrics m;
    m.kind = c;
    std::vector<int> first_rank;
    std::vector<TopMatch> top;
    double chance_sum = 0.0;
    for (std::size_t q = 0; q < ranked.size(); ++q) {
      const Ranked& r = ranked[q];
      if (r.order.empty()) continue;
      const auto& rel = relations[q];
      const bool has_case = std::any_of(rel.begin(), rel.end(), [c](Relation x) { return matches(c, x); });
      const bool has_any =
          std::any_of(rel.begin(), rel.end(), [](Relation x) { return matches(EvalCase::kAll, x); });
      // A query whose positives are all of the other case is neither a query nor a negative of
      // this case: its best match may rightly be a positive, just not one of this kind.
      if (!has_case && has_any) continue;
      const std::size_t best = r.order.front();
      top.push_back({-r.distance2[best], matches(c, rel[best]), has_case});
      if (!has_case) {
        ++m.negatives;
        continue;
      }
      ++m.queries;
      const auto positives =
          std::count_if(r.order.begin(), r.order.end(), [&](std::size_t d) { return matches(c, rel[d]); });
      chance_sum += static_cast<double>(positives) / static_cast<double>(r.order.size());
      int rank = -1;
      for (std::size_t i = 0; i < r.order.size(); ++i) {
        if (matches(c, rel[r.order[i]])) {
          rank = static_cast<int>(i);
          break;
        }
      }
      first_rank.push_back(rank);
    }
    m.chance_at_1 = m.queries > 0 ? chance_sum / m.queries : 0.0;
    m.recall_at_1 = recall_at_k(first_rank, 1);
    m.recall_at_5 = recall_at_k(first_rank, 5);
    m.recall_at_10 = recall_at_k(first_rank, 10);
    m.curve = pr_curve(top);
    m.auc = pr_auc(m.curve);
    m.recall_at_full_precision = recall_at_full_precision(m.curve);
    out.push_back(std::move(m));
  }
  return out;
}

}  // namespace retrace::tools::eval
