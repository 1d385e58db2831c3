// The SE(2) pose graph of `retrace eval drift`, optimised with Ceres when the build has it; see
// drift.h. Without Ceres the functions say so and the command reports odometry alone.
#include <array>
#include <cmath>
#include <vector>

#include "tools/eval/drift/drift.h"

#ifdef RETRACE_HAVE_CERES
#include <ceres/ceres.h>
#endif

namespace retrace::tools::eval::drift {

#ifdef RETRACE_HAVE_CERES
namespace {

// Residual of one relative-pose measurement between nodes a and b (each x, y, yaw), whitened by its
// standard deviations: the measured pose of b in a's frame against the current one.
struct RelativePoseCost {
  Pose2 measured;
  double sigma_m = 1;
  double sigma_yaw = 1;

  template <typename T>
  bool operator()(const T* a, const T* b, T* residual) const {
    using std::atan2, std::cos, std::sin;
    const T c = cos(a[2]);
    const T s = sin(a[2]);
    const T dx = b[0] - a[0];
    const T dy = b[1] - a[1];
    residual[0] = (c * dx + s * dy - measured.x) / sigma_m;
    residual[1] = (-s * dx + c * dy - measured.y) / sigma_m;
    const T dyaw = b[2] - a[2] - measured.yaw;
    residual[2] = atan2(sin(dyaw), cos(dyaw)) / sigma_yaw;  // wrapped, so a full turn costs nothing
    return true;
  }

  static ceres::CostFunction* create(const Pose2& measured, double sigma_m, double sigma_yaw) {
    return new ceres::AutoDiffCostFunction<RelativePoseCost, 3, 3, 3>(
        new RelativePoseCost{measured, sigma_m, sigma_yaw});
  }
};

}  // namespace

bool pose_graph_available() { return true; }

platform::Result<PoseGraphResult> optimise_pose_graph(const std::vector<Pose2>& odometry,
                                                      const std::vector<LoopConstraint>& loops,
                                                      const PoseGraphOptions& options) {
  if (odometry.size() < 2) return platform::make_error("pose graph: expected >= 2 nodes, got {}", odometry.size());
  for (std::size_t k = 0; k < loops.size(); ++k) {
    const LoopConstraint& l = loops[k];
    if (l.from >= odometry.size() || l.to >= odometry.size() || l.from == l.to) {
      return platform::make_error("pose graph: loop {} joins nodes {} and {}; expected two distinct nodes below {}",
                                  k, l.from, l.to, odometry.size());
    }
  }
  ceres::Solver::Options solver;
  solver.max_num_iterations = options.max_iterations;
  if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::SUITE_SPARSE)) {
    solver.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    solver.sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
  } else if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::EIGEN_SPARSE)) {
    solver.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    solver.sparse_linear_algebra_library_type = ceres::EIGEN_SPARSE;
  } else {
    solver.linear_solver_type = ceres::DENSE_QR;  // a chain of a few hundred nodes is still small
  }
  solver.logging_type = ceres::SILENT;

  PoseGraphResult out;
  // Solves the graph from the odometry with the loop edges marked active. Robust: graduated
  // robustness, least squares first, then the Cauchy loss at 10x, 3x and 1x its scale, each stage
  // starting from the last. A true loop closure after long drift has a residual of many standard
  // deviations at the odometry estimate, so a robust loss applied from the start would throw it
  // away with the outliers; after the least-squares stage the true closures agree with each other
  // and the wrong ones stand out.
  auto solve = [&](const std::vector<bool>& active,
                   std::vector<std::array<double, 3>>& nodes) -> platform::Result<std::string> {
    nodes.clear();
    for (const Pose2& p : odometry) nodes.push_back({p.x, p.y, p.yaw});
    std::string report;
    const std::vector<double> plain = {0.0};
    const std::vector<double> graduated = {0.0, 10.0, 3.0, 1.0};
    for (double factor : options.robust ? graduated : plain) {
      ceres::Problem problem;  // owns the cost and loss functions
      for (std::size_t i = 0; i + 1 < odometry.size(); ++i) {
        const Pose2 step = between(odometry[i], odometry[i + 1]);
        const double length = std::hypot(step.x, step.y);
        problem.AddResidualBlock(
            RelativePoseCost::create(
                step, options.odometry_sigma_m + options.odometry_sigma_per_m * length,
                options.odometry_sigma_yaw_rad + options.odometry_sigma_yaw_per_m * length),
            nullptr, nodes[i].data(), nodes[i + 1].data());
      }
      for (std::size_t k = 0; k < loops.size(); ++k) {
        if (!active[k]) continue;
        const LoopConstraint& l = loops[k];
        ceres::LossFunction* loss =
            factor > 0 ? new ceres::CauchyLoss(factor * options.loop_robust_scale) : nullptr;
        problem.AddResidualBlock(
            RelativePoseCost::create(l.relative, options.loop_sigma_m, options.loop_sigma_yaw_rad), loss,
            nodes[l.from].data(), nodes[l.to].data());
      }
      problem.SetParameterBlockConstant(nodes[0].data());  // the gauge: odometry's start stays put
      ceres::Solver::Summary summary;
      ceres::Solve(solver, &problem, &summary);
      ++out.solves;
      if (!summary.IsSolutionUsable()) {
        return platform::make_error("pose graph: Ceres found no usable solution: {}", summary.BriefReport());
      }
      report = summary.BriefReport();
    }
    return report;
  };
  // Whitened squared residual of loop edge k at `nodes` (no loss applied): chi-square with 3 dof.
  auto chi2 = [&](std::size_t k, const std::vector<std::array<double, 3>>& nodes) {
    const LoopConstraint& l = loops[k];
    const RelativePoseCost cost{l.relative, options.loop_sigma_m, options.loop_sigma_yaw_rad};
    double r[3];
    cost(nodes[l.from].data(), nodes[l.to].data(), r);
    return r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
  };

  std::vector<bool> active(loops.size(), true);
  std::vector<std::array<double, 3>> nodes;
  while (true) {
    auto report = solve(active, nodes);
    if (!report) return report.error();
    out.summary = *report;
    if (!options.robust) break;
    // Drop the worst edge only: a false closure bends the graph near it, so true edges there can
    // sit above the gate until it is gone.
    std::size_t worst = loops.size();
    double worst_chi2 = options.chi2_gate;
    for (std::size_t k = 0; k < loops.size(); ++k) {
      if (!active[k]) continue;
      const double c = chi2(k, nodes);
      if (c > worst_chi2) {
        worst = k;
        worst_chi2 = c;
      }
    }
    if (worst == loops.size()) break;
    active[worst] = false;
    out.rejected.push_back(worst);
  }
  for (std::size_t k = 0; k < loops.size(); ++k) out.loop_chi2.push_back(chi2(k, nodes));
  for (const auto& n : nodes) out.nodes.push_back({n[0], n[1], wrap_angle(n[2])});
  return out;
}

#else

bool pose_graph_available() { return false; }

platform::Result<PoseGraphResult> optimise_pose_graph(const std::vector<Pose2>&, const std::vector<LoopConstraint>&,
                                                      const PoseGraphOptions&) {
  return platform::make_error("pose graph: this build has no Ceres (apt-get install libceres-dev and reconfigure)");
}

#endif

}  // namespace retrace::tools::eval::drift
