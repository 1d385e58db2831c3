// Drift reduction (`retrace eval drift`): dead-reckoned planar odometry at keyframe times, the
// loop-closure constraints from a replay's accepted events, a pose graph over both, and the
// absolute trajectory error (ATE) of each estimate against ground truth. The paper claims loop
// closures reduce long-term odometry drift; this measures it. Definitions in docs/evaluation.md.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "drivers/recording/recording.h"
#include "platform/clock.h"
#include "platform/geometry.h"
#include "platform/result.h"

namespace retrace::tools::eval::drift {

// A planar pose of the vehicle: position on the ground plane and yaw (counter-clockwise from x).
struct Pose2 {
  double x = 0;
  double y = 0;
  double yaw = 0;
};
// a * b (b expressed in a's frame), and a⁻¹ * b.
Pose2 compose(const Pose2& a, const Pose2& b);
Pose2 between(const Pose2& a, const Pose2& b);
double wrap_angle(double radians);  // to (-pi, pi]

// --- Absolute trajectory error -------------------------------------------------------------------

struct AteResult {
  double rmse_m = 0;
  double mean_m = 0;
  double max_m = 0;
  std::vector<Eigen::Vector3d> aligned;  // the estimate after alignment (z = 0 for planar)
};
// Rigid alignment of `estimate` onto `truth` (same length, >= 2 points; Umeyama/Horn least
// squares, no scale), then the RMSE of the residual distances. `planar`: align and measure on the
// ground plane only (x, y; SE(2)), for the 2-D odometry; otherwise SE(3).
platform::Result<AteResult> absolute_trajectory_error(const std::vector<Eigen::Vector3d>& estimate,
                                                      const std::vector<Eigen::Vector3d>& truth, bool planar);

// --- Dead reckoning -------------------------------------------------------------------------------

// The vehicle's planar pose at each of `times` (ascending) by integrating the recording's CAN
// wheel speed and yaw rate (drivers/can/odometry): x += ds cos(yaw), y += ds sin(yaw) with the
// mid-step yaw, in steps of at most `step_ns`. Starts at (0, 0, yaw 0) at the first speed frame.
// Fails without a yaw-rate signal or with a time outside the odometry's span.
platform::Result<std::vector<Pose2>> dead_reckon(const drivers::recording::Recording& recording,
                                                 const std::vector<platform::TimeNs>& times,
                                                 platform::TimeNs step_ns = 20 * platform::kNsPerMs);

// Where the ground-truth camera (recording.info().groundtruth_frame) sits on the vehicle.
platform::Result<platform::Pose> groundtruth_camera_on_vehicle(const drivers::recording::RecordingInfo& info);

// The camera centre on the ground plane (z = 0) for a vehicle pose, given T_vehicle_cam.
Eigen::Vector3d camera_position(const Pose2& vehicle, const platform::Pose& T_vehicle_cam);

// A loop closure's regressed T_match_query (camera frames, x right, y down, z forward) as the planar
// relative pose of the query vehicle in the match vehicle's frame: T_vehicle_cam · T_match_query ·
// T_vehicle_cam⁻¹, projected on the ground plane (yaw about vehicle z).
Pose2 vehicle_relative_pose(const platform::Pose& T_match_query, const platform::Pose& T_vehicle_cam);
// The same between two cameras of a rig (a rear view now, a front view then): T_vehicle_match_cam ·
// T_match_query · T_vehicle_query_cam⁻¹.
Pose2 vehicle_relative_pose(const platform::Pose& T_match_query, const platform::Pose& T_vehicle_query_cam,
                            const platform::Pose& T_vehicle_match_cam);

// --- Pose graph -----------------------------------------------------------------------------------

struct LoopConstraint {
  std::size_t from = 0;  // node of the match keyframe
  std::size_t to = 0;    // node of the query keyframe
  Pose2 relative;        // between(node[from], node[to]) as the loop closure measured it
};

struct PoseGraphOptions {
  // Odometry edge standard deviations grow with the step's length (wheel slip, yaw-rate bias):
  // sigma = base + per_m * step length.
  double odometry_sigma_m = 0.02;
  double odometry_sigma_per_m = 0.02;
  double odometry_sigma_yaw_rad = 0.002;
  double odometry_sigma_yaw_per_m = 0.002;
  // Loop closure (regressed pose) standard deviations; the robust loss takes care of wrong ones.
  double loop_sigma_m = 1.0;
  double loop_sigma_yaw_rad = 0.1;
  // Cauchy loss scale on each loop edge's whitened residual (1 = one standard deviation) in the
  // final stage; optimise_pose_graph() starts with least squares and tightens through 10x and 3x.
  double loop_robust_scale = 1.0;
  int max_iterations = 200;
  // The robust back end: the graduated Cauchy loss on loop edges, then chi-square gating — the loop
  // edge with the largest whitened squared residual above `chi2_gate` is dropped and the graph
  // re-solved from the odometry without it, until none is above. A loss alone only down-weights a
  // false closure; on a long drifted chain it still pulls, and one false closure joining two
  // distant places bends everything between them. Off: plain least squares over every loop edge.
  bool robust = true;
  double chi2_gate = 11.345;  // chi-square with 3 degrees of freedom (x, y, yaw) at 99 %
};

struct PoseGraphResult {
  std::vector<Pose2> nodes;
  std::string summary;                // Ceres' brief report (of the last solve)
  std::vector<std::size_t> rejected;  // robust: loop edges (indices into `loops`) the gate dropped, in order
  std::vector<double> loop_chi2;      // each loop edge's whitened squared residual at the solution
  int solves = 0;                     // Ceres solves it took
};

// Whether this build has the pose-graph optimiser (Ceres was found).
bool pose_graph_available();

// Optimises `odometry` (one node per keyframe; consecutive nodes joined by their odometry relative
// pose) plus `loops`, with the first node fixed; robustly (options.robust) or by plain least
// squares. Fails without Ceres or on bad node indices.
platform::Result<PoseGraphResult> optimise_pose_graph(const std::vector<Pose2>& odometry,
                                                      const std::vector<LoopConstraint>& loops,
                                                      const PoseGraphOptions& options);

}  // namespace retrace::tools::eval::drift
