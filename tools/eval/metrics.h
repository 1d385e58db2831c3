// Retrieval metrics of `retrace eval place` (docs/evaluation.md): recall@K, the precision-recall
// curve over a threshold on each query's top-1 score, its area and the recall at 100% precision.
// Pure functions on plain data, so they can be checked on hand-made cases without any model.
#pragma once

#include <cstddef>
#include <span>
#include <vector>

namespace retrace::tools::eval {

// What the PR curve needs of one query: the score of its best database match (higher = more
// similar; the evaluation uses minus the squared descriptor distance), whether that match is a
// ground-truth positive, and whether the query has any positive at all (queries without one can
// only produce false positives).
struct TopMatch {
  double score = 0;
  bool correct = false;
  bool has_positive = false;
};

// One operating point: every query whose top-1 score is >= threshold is accepted as a loop
// closure. precision = TP / accepted, recall = TP / (queries with a positive).
struct PrPoint {
  double threshold = 0;
  double precision = 0;
  double recall = 0;
};

// The curve from the strictest threshold to the loosest: one point per distinct score, in
// descending score order, so ties are accepted together (no order-dependent half-steps). Empty if
// there are no queries or none has a positive (recall would be undefined).
std::vector<PrPoint> pr_curve(std::span<const TopMatch> queries);

// Trapezoid area under precision over recall, starting from (recall 0, precision of the first
// point) so that a perfect ranking scores exactly 1. 0 for an empty curve.
double pr_auc(std::span<const PrPoint> curve);

// The largest recall among points with precision 1 (0 if the first accepted match is wrong).
double recall_at_full_precision(std::span<const PrPoint> curve);

// first_correct_rank[i]: 0-based rank of query i's best-ranked positive in its retrieval list, or
// a negative value if none was retrieved. Returns the fraction with a rank < k (0 if empty).
double recall_at_k(std::span<const int> first_correct_rank, int k);

}  // namespace retrace::tools::eval
