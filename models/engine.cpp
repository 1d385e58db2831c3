#include "models/engine.h"

#include <utility>

#include "models/int8/int8_engine.h"
#include "models/reference/reference_engine.h"
#include "platform/log.h"
#if RETRACE_DNNL_ENABLED
#include "models/onednn/onednn_fp32_engine.h"
#include "models/onednn/onednn_int8_engine.h"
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

platform::Status check_call(std::string_view engine, const NetworkDescription& network, EngineCall call) {
  const bool pose = network.head_kind == HeadKind::pose_regressor;
  if (call == EngineCall::encode && pose) {
    return platform::make_error("{}: encode() needs a place-recognition network, this is a pose regressor", engine);
  }
  if (call != EngineCall::encode && !pose) {
    return platform::make_error("{}: {}() needs a pose regressor, this is a {} network", engine,
                                call == EngineCall::regress ? "regress" : "branch_vector", to_string(network.head_kind));
  }
  return {};
}

platform::Status check_input(std::string_view engine, const NetworkDescription& network, const FeatureMap& input) {
  const BackboneSpec& bb = network.backbone;
  if (input.channels != bb.input_channels || input.height != bb.input_height || input.width != bb.input_width ||
      input.data.size() != static_cast<std::size_t>(input.channels) * input.plane()) {
    return platform::make_error("{}: input is {}x{}x{} (CxHxW) with {} values, the network expects {}x{}x{}", engine,
                                input.channels, input.height, input.width, input.data.size(), bb.input_channels,
                                bb.input_height, bb.input_width);
  }
  return {};
}

platform::Status check_branches(std::string_view engine, const NetworkDescription& network,
                                const std::vector<float>& branch_a, const std::vector<float>& branch_b) {
  if (auto s = check_call(engine, network, EngineCall::regress); !s) return s;
  const auto expected = static_cast<std::size_t>(network.branch_vector_size());
  if (branch_a.size() != expected || branch_b.size() != expected) {
    return platform::make_error("{}: branch vectors have {} and {} values, expected {}", engine, branch_a.size(),
                                branch_b.size(), expected);
  }
  return {};
}

std::vector<std::string> engine_kinds() {
  std::vector<std::string> kinds = {"auto", "reference", "int8-reference"};
#if RETRACE_DNNL_ENABLED
  kinds.emplace_back(onednn::kFp32Kind);
  kinds.emplace_back(onednn::kInt8Kind);
#endif
  return kinds;
}

platform::Result<std::unique_ptr<InferenceEngine>> make_engine(const ModelFile& model,
                                                               const EngineOptions& options) {
  // An int8 model file runs on an int8 engine; "auto" picks it from the file: oneDNN's when its
  // kernels on this CPU match the reference for the file's weight bits, else the reference, which
  // is tens of times slower, so auto says why.
  const bool auto_int8 = options.kind == "auto" && model.metadata().is_int8();
#if RETRACE_DNNL_ENABLED
  if (options.kind == onednn::kInt8Kind) return onednn::make_int8_engine(model, options.threads);
  if (auto_int8) {
    const std::string why = onednn::int8_unsupported_reason(model);
    if (why.empty()) return onednn::make_int8_engine(model, options.threads);
    platform::logger("engine")->warn("{}: engine auto runs int8-reference, far slower than int8-onednn: {}",
                                     model.label(), why);
  }
#else
  if (auto_int8) {
    platform::logger("engine")->warn("{}: engine auto runs int8-reference: this build has no oneDNN",
                                     model.label());
  }
#endif
  if (options.kind == "int8-reference" || auto_int8) return make_int8_reference(model);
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
