// The synthetic vehicle's sensors: a calibrated front stereo pair (ideal pinhole or fisheye lenses) on a
// mount that vibrates, and wheel odometry on CAN as a J1939 machine sends it: CCVS wheel-based speed
// with noise, occasional wheel slip and a scale error, VDC2 yaw rate with gyro noise and bias.
#pragma once

#include <vector>

#include "drivers/can/can_bus.h"
#include "drivers/recording/recording.h"
#include "platform/clock.h"
#include "platform/geometry.h"
#include "tools/synth/random.h"
#include "tools/synth/renderer.h"
#include "tools/synth/route.h"
#include "tools/synth/world_params.h"

namespace retrace::tools::synth {

// A camera of the rig besides the stereo pair (ExtraCameraParams), fixed to the same mount: the
// mount's vibration moves the whole rig, so T_world_cam = T_world_left * T_left_cam exactly and the
// ground truth of the left camera gives every camera's.
struct RigCamera {
  std::string name;
  PinholeCamera intrinsics;  // of a fisheye: its K (equidistant, r = fx * theta)
  bool fisheye = false;
  platform::Pose T_vehicle_cam;
  platform::Pose T_left_cam;
};

struct StereoRig {
  PinholeCamera intrinsics;           // the same for both cameras (rectified pair); a fisheye's K
  bool fisheye = false;               // equidistant lenses, rendered through a cube map (fisheye.h)
  platform::Pose T_vehicle_left;      // camera frame: x right, y down, z forward (OpenCV)
  platform::Pose T_vehicle_right;
  platform::Pose T_left_right;        // the right camera in the left camera's frame: +baseline along x
  double baseline_m = 0;
  std::vector<RigCamera> extra;  // recorded as cameras 2, 3, ... in this order
};

StereoRig make_rig(const CameraParams& params, const std::vector<ExtraCameraParams>& extra = {});
// The rig as the recording format describes it: cameras "left" and "right", one stereo pair, then
// the extra cameras.
std::vector<drivers::recording::CameraCalibration> calibrations(const StereoRig& rig);

// Vibration of the camera mount: a small rotation and translation, band-limited (sums of sinusoids
// between about 1 and 8 Hz with random phases), stronger when driving faster. A pure function of time.
class Jitter {
 public:
  Jitter(const CameraParams& params, Rng rng);
  // The perturbation in the left camera's frame: T_world_left = T_world_vehicle * T_vehicle_left * at(t).
  platform::Pose at(double t_s, double speed_mps) const;

 private:
  struct Wave {
    double frequency_hz, phase, amplitude;
  };
  std::vector<Wave> waves_[6];  // rx, ry, rz, tx, ty, tz
  double rotation_rad_ = 0, translation_m_ = 0;
};

// The [sensor] effects on one recorded image, in the order a camera applies them: blur growing with
// speed (isotropic, a stand-in for motion blur), Gaussian noise, then JPEG compression. The noise is
// a pure function of (seed, frame, camera), so the output stays byte-identical per seed. With
// every effect off the image is untouched.
void apply_sensor_effects(const SensorParams& sensor, double speed_mps, std::uint64_t seed, int frame,
                          int camera, cv::Mat& bgr);

// CCVS and VDC2 frames at odometry.rate_hz each (VDC2 offset by half a period), time-ordered,
// for t in [0, duration_s].
std::vector<drivers::CanFrame> simulate_odometry(const Route& route, const OdometryParams& params, double duration_s,
                                                 Rng rng);

}  // namespace retrace::tools::synth
