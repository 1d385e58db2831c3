#include "models/engine.h"

#include <utility>

#include "models/int8/int8_engine.h"
#include "models/reference/reference_engine.h"
#if RETRACE_DNNL_ENABLED
#include "models/onednn/onednn_fp32_engine.h"
#endif

namespace retrace::models {
namespace {

// The fp32 reference behind the common interface.
class ReferenceAdapter final : public InferenceEngine {
 public:
  explicit ReferenceAdapter(reference::ReferenceEngine engine) : engine_(std::move(engine)) {}
  const NetworkDescription& network() const override { return engine_.network(); }
  std::string describe() const override { return "reference (fp32, portable C++)"; }
  platform::Result<std::vector<float>> encode(const FeatureMap& input) override { return engine_.encode(input); }
  platform::Result<std::vector<float>> branch_vector(const FeatureMap& input) override {
    return engine_.branch_vector(input);
  }
  platform::Result<std::array<float, 7>> regress(const std::vector<float>& branch_a,
                                                 const std::vector<float>& branch_b) override {
    return engine_.regress(branch_a, branch_b);
  }

 private:
  reference::ReferenceEngine engine_;
};

platform::Result<std::unique_ptr<InferenceEngine>> make_reference(const ModelFile& model) {
  auto engine = reference::ReferenceEngine::create(model);
  if (!engine) return platform::make_error("{}", engine.message());
  return std::unique_ptr<InferenceEngine>(std::make_unique<ReferenceAdapter>(std::move(*engine)));
}

platform::Result<std::unique_ptr<InferenceEngine>> make_int8_reference(const ModelFile& model) {
  auto engine = int8::Int8ReferenceEngine::create(model);
  if (!engine) return platform::make_error("{}", engine.message());
  return std::unique_ptr<InferenceEngine>(std::make_unique<int8::Int8ReferenceEngine>(std::move(*engine)));
}

}  // namespace

std::vector<std::string> engine_kinds() {
  std::vector<std::string> kinds = {"auto", "reference", "int8-reference"};
#if RETRACE_DNNL_ENABLED
  kinds.emplace_back(onednn::kFp32Kind);
#endif
  return kinds;
}

platform::Result<std::unique_ptr<InferenceEngine>> make_engine(const ModelFile& model,
                                                               const EngineOptions& options) {
  // An int8 model file runs on an int8 engine; "auto" picks it from the file.
  if (options.kind == "int8-reference" || (options.kind == "auto" && model.metadata().is_int8()))
    return make_int8_reference(model);
#if RETRACE_DNNL_ENABLED
  // fp32 files: oneDNN when built with it (parity with the reference is tested to 1e-4 relative).
  if (options.kind == onednn::kFp32Kind || options.kind == "auto") {
    return onednn::make_fp32_engine(model, options.threads);
  }
#endif
  if (options.kind == "reference" || options.kind == "auto") return make_reference(model);
  std::string known;
  for (const auto& kind : engine_kinds()) known += (known.empty() ? "" : ", ") + kind;
  return platform::make_error("engine '{}' is not known (known: {})", options.kind, known);
}

}  // namespace retrace::models
