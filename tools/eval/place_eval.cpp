// Ground truth, descriptors and retrieval for `retrace eval place`; see place_eval.h.
#include "tools/eval/place_eval.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include <fmt/format.h>

#include "models/preprocess.h"
#include "models/reference/reference_engine.h"
#include "tools/mine/mining.h"

namespace retrace::tools::eval {

namespace {

constexpr double kDegToRad = M_PI / 180.0;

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

std::string describe(const PlaceEvalOptions& o, bool same_recording) {
  return fmt::format(
      "eval place: every {}th left frame; positive = database frame within {} m of the query camera "
      "and facing within {} deg of the same (forward) or opposite (backward) direction; {}",
      o.every, o.positive_radius_m, o.heading_tol_deg,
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

double heading_difference(const platform::Pose& T_world_a, const platform::Pose& T_world_b) {
  auto heading = [](const platform::Pose& T_world_cam) {
    const Eigen::Vector3d forward = T_world_cam.q * Eigen::Vector3d::UnitZ();  // optical axis
    return Eigen::Vector2d(forward.x(), forward.y()).normalized();
  };
  return std::acos(std::clamp(heading(T_world_a).dot(heading(T_world_b)), -1.0, 1.0));
}

std::vector<std::vector<Relation>> ground_truth(const std::vector<EvalSample>& queries,
                                                const std::vector<EvalSample>& database, bool same_recording,
                                                const PlaceEvalOptions& options) {
  const double radius2 = options.positive_radius_m * options.positive_radius_m;
  const double tol = options.heading_tol_deg * kDegToRad;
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
      if ((queries[q].T_world_cam.t - database[d].T_world_cam.t).squaredNorm() > radius2) continue;
      const double heading = heading_difference(queries[q].T_world_cam, database[d].T_world_cam);
      if (heading < M_PI / 2) {
        if (heading <= tol) relations[q][d] = Relation::kForward;
      } else if (M_PI - heading <= tol) {
        relations[q][d] = Relation::kBackward;
      }
    }
  }
  return relations;
}

platform::Result<std::vector<std::vector<float>>> compute_descriptors(
    const models::ModelFile& model, const drivers::recording::Recording& recording,
    const std::vector<EvalSample>& samples) {
  auto engine = models::reference::ReferenceEngine::create(model);
  if (!engine) return engine.error();
  std::vector<std::vector<float>> descriptors;
  descriptors.reserve(samples.size());
  for (const EvalSample& s : samples) {
    const auto& entry = recording.frames()[s.frame];
    auto image = recording.load_image(entry);
    if (!image) return image.error();
    auto input = models::preprocess(*image, model.metadata().preprocessing);
    if (!input) return platform::make_error("{}/{}: {}", recording.directory(), entry.file, input.message());
    auto descriptor = engine->encode(*input);
    if (!descriptor) {
      return platform::make_error("{}: encoding {}/{}: {}", model.label(), recording.directory(), entry.file,
                                  descriptor.message());
    }
    descriptors.push_back(std::move(*descriptor));
  }
  return descriptors;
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
      int rank = -1;
      for (std::size_t i = 0; i < r.order.size(); ++i) {
        if (matches(c, rel[r.order[i]])) {
          rank = static_cast<int>(i);
          break;
        }
      }
      first_rank.push_back(rank);
    }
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
