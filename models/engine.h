// InferenceEngine: the one interface the pipeline, `retrace eval`, `retrace quantize` and
// `retrace bench` use to run a model, whatever computes it (fp32 reference, int8 reference, oneDNN
// fp32 / int8). Engines are made by make_engine() from a loaded ModelFile and EngineOptions.
//
// Thread safety: an engine instance is used by one thread at a time (the oneDNN engines own their
// primitives and scratch buffers for that reason); make one per worker thread.
//
// Allocation: the oneDNN engines reuse their intermediate tensors from call to call, the reference
// engines allocate them per call, and every call of every engine returns its result in a new
// std::vector (a descriptor, a branch vector), so each keyframe costs at least one allocation.
#pragma once

#include <array>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "models/feature_map.h"
#include "models/model_file.h"
#include "models/network.h"
#include "platform/result.h"

namespace retrace::models {

class InferenceEngine {
 public:
  virtual ~InferenceEngine() = default;

  virtual const NetworkDescription& network() const = 0;
  // Which engine and, for fast engines, which kernel path it took (e.g.
  // "int8-onednn (brgconv:avx512_core_vnni)"); logged at start and written in benchmarks.
  virtual std::string describe() const = 0;

  // Place descriptor of a netvlad / fc / fcnorm network, `input` from models::preprocess().
  virtual platform::Result<std::vector<float>> encode(const FeatureMap& input) = 0;
  // Pose regressor: one branch's vector (computed once per keyframe), then the pair's 7 scaled
  // outputs (tx ty tz qx qy qz qw); PoseScaling restores metres and a unit quaternion.
  virtual platform::Result<std::vector<float>> branch_vector(const FeatureMap& input) = 0;
  virtual platform::Result<std::array<float, 7>> regress(const std::vector<float>& branch_a,
                                                         const std::vector<float>& branch_b) = 0;
};

struct EngineOptions {
  // "auto" (the fastest this model file and CPU allow), "reference" (fp32 reference), and whatever
  // other kinds are registered in engine.cpp (engine_kinds() lists them).
  std::string kind = "auto";
  int threads = 0;  // 0: the machine's core count
};

std::vector<std::string> engine_kinds();

// The checks an engine makes before it runs, so every engine refuses a wrong call with the same
// message (prefixed by `engine`, its kind): encode() on a pose regressor, branch_vector() or
// regress() on a place network, an input of the wrong size, branch vectors of the wrong length.
enum class EngineCall { kEncode, kBranchVector, kRegress };
platform::Status check_call(std::string_view engine, const NetworkDescription& network, EngineCall call);
platform::Status check_input(std::string_view engine, const NetworkDescription& network, const FeatureMap& input);
platform::Status check_branches(std::string_view engine, const NetworkDescription& network,
                                const std::vector<float>& branch_a, const std::vector<float>& branch_b);

// Makes an engine for `model`. The model must outlive the engine (weights may be viewed in place).
// Fails with a message naming the kind and why (an int8 kind on an fp32 model, a CPU without the
// instructions the kernels need, ...).
platform::Result<std::unique_ptr<InferenceEngine>> make_engine(const ModelFile& model,
                                                               const EngineOptions& options);

}  // namespace retrace::models
