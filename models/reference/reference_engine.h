// The fp32 reference engine: runs any valid NetworkDescription on a preprocessed float CHW image
// (models/preprocess.h makes one from a camera image). Its outputs define correct results for the
// int8 and any other engine; it is single-threaded and allocates freely, which is fine for
// tests, calibration and offline tools, not for the on-vehicle hot path.
//
// Thread safety: immutable after create(); every method is const and may be called from several
// threads at once.
#pragma once

#include <array>
#include <map>
#include <string>
#include <vector>

#include "models/feature_map.h"
#include "models/model_file.h"
#include "models/network.h"
#include "platform/result.h"

namespace retrace::models::reference {

class ReferenceEngine {
 public:
  // Copies the F32 weights out of a loaded model file (which already checked names and shapes).
  static platform::Result<ReferenceEngine> create(const ModelFile& model);
  // From weights in memory (training tools, tests); names and sizes are checked against
  // expected_tensors(network), the error naming the tensor.
  static platform::Result<ReferenceEngine> create(const NetworkDescription& network,
                                                  std::map<std::string, std::vector<float>> weights);

  const NetworkDescription& network() const { return network_; }

  // The backbone's feature map (conv5_3, pooled or not as described). `intermediates`, when
  // given, receives "input", "backbone.conv1_1", ..., "backbone.pool1", ...
  platform::Result<FeatureMap> backbone(const FeatureMap& input,
                                        Intermediates* intermediates = nullptr) const;

  // Place-recognition descriptor of a netvlad / fc / fcnorm network (output_size() floats).
  // Intermediates add "netvlad.soft_assign" [K, H, W], "netvlad.vlad" [K*D], "projection"
  // (before the final L2), "fc.fc1", ..., and "descriptor".
  platform::Result<std::vector<float>> encode(const FeatureMap& input,
                                              Intermediates* intermediates = nullptr) const;

  // Pose regressor, in two steps so a keyframe's branch can be computed once when it enters the
  // database: branch_vector() of each image, then regress() on the pair. regress() returns the 7
  // raw, still scaled outputs (tx ty tz qx qy qz qw); pose_from_outputs() restores the pose.
  platform::Result<std::vector<float>> branch_vector(const FeatureMap& input,
                                                     Intermediates* intermediates = nullptr) const;
  platform::Result<std::array<float, 7>> regress(const std::vector<float>& branch_a,
                                                 const std::vector<float>& branch_b,
                                                 Intermediates* intermediates = nullptr) const;
  platform::Result<std::array<float, 7>> regress_images(const FeatureMap& image_a,
                                                        const FeatureMap& image_b) const;

 private:
  ReferenceEngine(NetworkDescription network, std::map<std::string, std::vector<float>> weights);
  const std::vector<float>& w(const std::string& name) const { return weights_.at(name); }
  std::vector<float> run_dense(std::vector<float> x, const std::vector<DenseLayer>& layers,
                               std::string_view prefix, Intermediates* intermediates) const;

  NetworkDescription network_;
  std::map<std::string, std::vector<float>> weights_;
};

}  // namespace retrace::models::reference
