// The road-surface check of opposite-view candidates (docs/verification.md, "Opposite views: the
// road surface"). Two views that face opposite ways share no scene a feature detector can match
// from both sides, except the ground between them: a stretch of road seen from above looks the same
// from either end, turned by 180 degrees. Each keyframe camera's image is warped onto the ground
// plane (a bird's-eye view in metres), ORB features of that view are kept with their ground
// positions in the vehicle frame, and a candidate is verified by a rigid 2-D RANSAC between the two
// sets: a planar pose (x, y, yaw) between the two vehicle poses, metric, right in rotation.
//
// The vehicle frame's z = 0 is the ground (the calibration's convention, docs/hardware.md): a
// camera mounted 2.5 m up has T_vehicle_cam.t.z = 2.5. The check assumes the ground between the two
// vehicles is one plane, which a road over ten metres nearly is; hills bend it, and the inlier
// threshold absorbs a few centimetres of that.
//
// Thread-safety: a GroundProjector is immutable after construction (project() is const and may run
// on several threads); the functions are pure.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "platform/config.h"
#include "platform/geometry.h"
#include "platform/result.h"

namespace retrace::pipeline {

struct PinholeCamera;

struct GroundCheckOptions {
  // Off by default: the check needs a road surface that does not repeat. Synthetic worlds without
  // [terrain] ground_detail repeat their road texture every 8 m, and there it accepts false closures
  // one or more repeats away (docs/verification.md). config/replay-ground.toml turns it on.
  bool enabled = false;
  int features = 1500;        // ORB features of one bird's-eye view
  double cell_m = 0.03;       // ground-plane resolution of the bird's-eye view
  double near_m = 1.5;        // the view spans this far ahead of the camera's foot ...
  double far_m = 14.0;        // ... to this far, where a pixel covers a quarter metre of road
  double half_width_m = 5.0;  // and this far to either side of the camera's axis
  double ratio = 0.85;        // Lowe's ratio test on Hamming distances
  int candidates = 3;         // checks per keyframe at most (each costs a few milliseconds)
  int min_inliers = 25;       // rigid RANSAC inliers a verified candidate needs
  double max_error_m = 0.12;  // RANSAC inlier threshold on the ground
  double min_spread_m = 1.0;  // inliers' spread (RMS distance from their centroid)
  // Loop tracking: for this far of query travel after a verified closure, the database keyframes
  // that odometry predicts for the query (within track_tol_m of where the closure and the distance
  // travelled put them) are checked as well as the place model's nearest ones. Opposite views look
  // alike to no descriptor (docs/results.md), so the place model rarely ranks the right one first;
  // the road surface still tells. 0: off.
  double track_window_m = 12.0;
  double track_tol_m = 3.0;
};

platform::Status load_options(const platform::ConfigTable& table, GroundCheckOptions& options);
std::string describe(const GroundCheckOptions& options);

// One keyframe view's ground features: ORB descriptors of its bird's-eye view and their positions
// on the ground, metres in the vehicle frame (x forward, y left).
struct GroundFeatures {
  std::vector<cv::Point2f> points;
  cv::Mat descriptors;  // CV_8U, one 32-byte ORB row per point

  bool empty() const { return points.empty(); }
  std::size_t bytes() const;
};

// The bird's-eye view of one camera: a remap table from ground cells to image pixels, made once.
class GroundProjector {
 public:
  GroundProjector(const PinholeCamera& camera, const platform::Pose& T_vehicle_cam, int image_width,
                  int image_height, const GroundCheckOptions& options);

  // The image (gray or BGR, the calibrated size) on the ground plane: CV_8U, rows from far to near,
  // columns from left to right; 0 where the ground is out of view.
  cv::Mat bird_view(const cv::Mat& image) const;
  GroundFeatures extract(const cv::Mat& image) const;
  // False when the camera sees no ground in the span (it looks up, or its rows never reach it).
  bool sees_ground() const { return visible_cells_ > 0; }

  // The vehicle-frame ground position of a bird's-eye-view pixel (column x, row y).
  cv::Point2f to_vehicle(cv::Point2f pixel) const;

 private:
  GroundCheckOptions options_;
  cv::Mat map_x_, map_y_;  // CV_32F, the image pixel each cell samples
  cv::Mat mask_;           // CV_8U, cells whose feature patch lies wholly inside the view
  int visible_cells_ = 0;
  Eigen::Vector2d origin_;          // the camera's foot on the ground, vehicle frame
  Eigen::Vector2d forward_, left_;  // the camera's axis on the ground and its left normal
};

struct GroundResult {
  bool verified = false;
  int matches = 0;     // descriptor matches that passed the ratio test
  int inliers = 0;     // rigid RANSAC inliers
  double yaw_rad = 0;  // of the query vehicle in the match vehicle's frame
  // The query vehicle pose in the match vehicle's frame (planar: z, roll and pitch 0); valid when
  // verified.
  platform::Pose T_match_query_vehicle;
  std::string reason;  // why not verified
};

// Query ground features against the match keyframe's.
GroundResult register_ground(const GroundFeatures& query, const GroundFeatures& match,
                             const GroundCheckOptions& options);

}  // namespace retrace::pipeline
