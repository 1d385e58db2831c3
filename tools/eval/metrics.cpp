// Metric maths of `retrace eval place`; definitions in metrics.h and docs/evaluation.md.
#include "tools/eval/metrics.h"

#include <algorithm>
#include <numeric>

namespace retrace::tools::eval {

std::vector<PrPoint> pr_curve(std::span<const TopMatch> queries) {
  const auto with_positive =
      std::count_if(queries.begin(), queries.end(), [](const TopMatch& q) { return q.has_positive; });
  if (with_positive == 0) return {};
  std::vector<std::size_t> order(queries.size());
  std::iota(order.begin(), order.end(), std::size_t{0});
  std::stable_sort(order.begin(), order.end(),
                   [&](std::size_t a, std::size_t b) { return queries[a].score > queries[b].score; });
  std::vector<PrPoint> curve;
  std::size_t accepted = 0;
  std::size_t true_positives = 0;
  for (std::size_t i = 0; i < order.size(); ++i) {
    const TopMatch& q = queries[order[i]];
    ++accepted;
    // Only a query that has a positive can be a true positive: a "correct" flag on one without
    // positives would be a caller bug, and counting it would push recall above 1.
    if (q.correct && q.has_positive) ++true_positives;
    const bool last_of_tie = i + 1 == order.size() || queries[order[i + 1]].score != q.score;
    if (!last_of_tie) continue;
    curve.push_back({q.score, static_cast<double>(true_positives) / static_cast<double>(accepted),
                     static_cast<double>(true_positives) / static_cast<double>(with_positive)});
  }
  return curve;
}

double pr_auc(std::span<const PrPoint> curve) {
  if (curve.empty()) return 0;
  double area = 0;
  double recall = 0;
  double precision = curve.front().precision;
  for (const PrPoint& p : curve) {
    area += (p.recall - recall) * (p.precision + precision) / 2;
    recall = p.recall;
    precision = p.precision;
  }
  return area;
}

double recall_at_full_precision(std::span<const PrPoint> curve) {
  double best = 0;
  for (const PrPoint& p : curve) {
    if (p.precision >= 1.0) best = std::max(best, p.recall);
  }
  return best;
}

double recall_at_k(std::span<const int> first_correct_rank, int k) {
  if (first_correct_rank.empty()) return 0;
  const auto hits = std::count_if(first_correct_rank.begin(), first_correct_rank.end(),
                                  [k](int rank) { return rank >= 0 && rank < k; });
  return static_cast<double>(hits) / static_cast<double>(first_correct_rank.size());
}

}  // namespace retrace::tools::eval
