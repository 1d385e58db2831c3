// `retrace synth` as a library call: generates the world, drives the route, renders the stereo pair
// at every frame time and writes a Recording v1 (images, frames.csv, can.log, groundtruth.tum,
// recording.yaml). Rendering runs on the calling thread (which owns the GL context); a writer thread
// converts and encodes the images and writes every file, in frame order, so the output does not
// depend on thread timing.
#pragma once

#include <cstdint>
#include <string>

#include "drivers/recording/recording.h"
#include "platform/result.h"
#include "tools/synth/world_params.h"

namespace retrace::tools::synth {

struct SynthOptions {
  WorldParams world;
  std::uint64_t seed = 1;
  std::string out_dir;
  int max_frames = 0;  // 0: camera.max_frames of the world, or the whole route if that is 0 too
  int first_frame = 0;  // start here (frame k is at t = k / fps): a preview of a later part of the route
  drivers::recording::ImageEncoding encoding = drivers::recording::ImageEncoding::kPng;
  int jpeg_quality = 92;
  bool render_only = false;  // benchmark: render and read back, write nothing
  std::string created_by;    // the command line, for recording.yaml
};

struct SynthReport {
  int frames = 0;             // stereo frames
  double route_length_m = 0;  // the whole route (even if max_frames cut it short)
  double route_duration_s = 0;
  int passes = 0;
  double setup_seconds = 0;   // world, meshes, textures, upload
  double render_seconds = 0;  // the frame loop (rendering, and waiting for the writer)
  double total_seconds = 0;
  double frames_per_second() const { return render_seconds > 0 ? frames / render_seconds : 0.0; }
  double triangles_per_view = 0;  // mean
  std::string renderer;       // GL_RENDERER | GL_VERSION
};

platform::Result<SynthReport> run_synth(const SynthOptions& options);

}  // namespace retrace::tools::synth
