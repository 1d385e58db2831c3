// Shared by the whole-pipeline tests: an in-memory event sink and small random models, enough to
// exercise every stage on real frames in seconds without depending on training.
#pragma once

#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include <gtest/gtest.h>

#include "models/random_model.h"
#include "pipeline/events.h"
#include "tests/support/test_support.h"

namespace retrace::pipeline {

// Keeps every line a run emits.
class MemorySink final : public EventSink {
 public:
  explicit MemorySink(std::vector<std::string>& lines) : lines_(lines) {}
  void write(std::string_view line) override { lines_.emplace_back(line); }

 private:
  std::vector<std::string>& lines_;
};

struct Models {
  std::string place;
  std::string pose;
};

// Small random networks: enough to exercise every stage on real frames in seconds.
inline Models write_models(const testing::ScratchDir& dir) {
  Models m{dir.file("place.safetensors"), dir.file("pose.safetensors")};
  for (const auto& [spec, path] : {std::pair{"netvlad:vgg16-w1/16@64", m.place},
                                   std::pair{"pose_regressor:vgg16-w1/16@64", m.pose}}) {
    auto network = models::network_preset(spec);
    EXPECT_TRUE(network) << network.message();
    auto status = models::write_model_file(path, models::default_metadata(*network),
                                           models::to_tensor_data(*network, models::random_weights(*network)));
    EXPECT_TRUE(status) << status.message();
  }
  return m;
}

}  // namespace retrace::pipeline
