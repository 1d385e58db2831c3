#include "models/engine.h"

#include <algorithm>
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

platform::Result<std::unique_ptr<InferenceEngine>> make_reference(const ModelFile& model,
                                                                  const EngineOptions& /*options*/) {
  auto engine = reference::ReferenceEngine::create(model);
  if (!engine) return platform::make_error("{}", engine.message());
  return std::unique_ptr<InferenceEngine>(std::make_unique<ReferenceAdapter>(std::move(*engine)));
}

platform::Result<std::unique_ptr<InferenceEngine>> make_int8_reference(const ModelFile& model,
                                                                       const EngineOptions& /*options*/) {
  auto engine = int8::Int8ReferenceEngine::create(model);
  if (!engine) return platform::make_error("{}", engine.message());
  return std::unique_ptr<InferenceEngine>(std::make_unique<int8::Int8ReferenceEngine>(std::move(*engine)));
}

#if RETRACE_DNNL_ENABLED
platform::Result<std::unique_ptr<InferenceEngine>> make_onednn_fp32(const ModelFile& model,
                                                                    const EngineOptions& options) {
  return onednn::make_fp32_engine(model, options.threads);
}

platform::Result<std::unique_ptr<InferenceEngine>> make_onednn_int8(const ModelFile& model,
                                                                    const EngineOptions& options) {
  return onednn::make_int8_engine(model, options.threads);
}

std::string onednn_int8_unsupported(const ModelFile& model) { return onednn::int8_unsupported_reason(model); }
#endif

// Which model files an engine kind runs: fp32 ones (F32 weights) or int8 ones (`retrace quantize`).
enum class ModelDtype { kFp32, kInt8 };

// One engine kind of the registry. The engine itself still refuses a file of the other dtype, with
// its own message ("expected dtype F32, found I8", "this is an fp32 model ..."); `takes` is what
// "auto" chooses by.
struct EngineKind {
  std::string_view kind;
  ModelDtype takes;
  platform::Result<std::unique_ptr<InferenceEngine>> (*make)(const ModelFile& model,
                                                             const EngineOptions& options);
  // "auto" runs a file on the kind of highest rank among those that take the file's dtype and can
  // run it here (`unsupported` says nothing); 0: never chosen by "auto".
  int auto_rank = 0;
  // Why this kind cannot run `model` on this machine (CPU, weight bits), empty when it can;
  // nullptr: it runs every file of its dtype. "auto" logs the reason when it takes the next kind.
  std::string (*unsupported)(const ModelFile& model) = nullptr;
  // A warning "auto" logs when it runs this kind as its first choice (a slow engine the build has
  // nothing faster than).
  std::string_view auto_note = {};
};

// The registry, in the order engine_kinds() lists it. A new engine is one entry here (and its
// folder under models/).
const std::vector<EngineKind>& engine_table() {
  static const std::vector<EngineKind> table = {
    {.kind = "reference", .takes = ModelDtype::kFp32, .make = make_reference, .auto_rank = 1},
    // Tens of times slower than int8-onednn, so auto says why it runs it.
    {.kind = "int8-reference",
     .takes = ModelDtype::kInt8,
     .make = make_int8_reference,
     .auto_rank = 1,
     .auto_note = "this build has no oneDNN"},
#if RETRACE_DNNL_ENABLED
    // fp32 parity with the reference is tested to 1e-4 relative.
    {.kind = onednn::kFp32Kind, .takes = ModelDtype::kFp32, .make = make_onednn_fp32, .auto_rank = 2},
    // Only where its kernels on this CPU match the reference for the file's weight bits.
    {.kind = onednn::kInt8Kind,
     .takes = ModelDtype::kInt8,
     .make = make_onednn_int8,
     .auto_rank = 2,
     .unsupported = onednn_int8_unsupported},
#endif
  };
  return table;
}

// "auto": the fastest kind that takes this model file and runs it on this machine.
platform::Result<std::unique_ptr<InferenceEngine>> make_auto(const ModelFile& model,
                                                             const EngineOptions& options) {
  const ModelDtype dtype = model.metadata().is_int8() ? ModelDtype::kInt8 : ModelDtype::kFp32;
  std::vector<const EngineKind*> candidates;
  for (const EngineKind& kind : engine_table()) {
    if (kind.takes == dtype && kind.auto_rank > 0) candidates.push_back(&kind);
  }
  std::stable_sort(candidates.begin(), candidates.end(),
                   [](const EngineKind* a, const EngineKind* b) { return a->auto_rank > b->auto_rank; });
  const EngineKind* skipped = nullptr;
  std::string why;
  for (const EngineKind* kind : candidates) {
    if (std::string reason = kind->unsupported != nullptr ? kind->unsupported(model) : std::string();
        !reason.empty()) {
      if (skipped == nullptr) {
        skipped = kind;
        why = std::move(reason);
      }
      continue;
    }
    if (skipped != nullptr) {
      platform::logger("engine")->warn("{}: engine auto runs {}, far slower than {}: {}", model.label(),
                                       kind->kind, skipped->kind, why);
    } else if (!kind->auto_note.empty()) {
      platform::logger("engine")->warn("{}: engine auto runs {}: {}", model.label(), kind->kind,
                                       kind->auto_note);
    }
    return kind->make(model, options);
  }
  // Not reached while every dtype has a reference kind that runs everywhere.
  return platform::make_error("{}: engine auto: no engine kind runs this {} model", model.label(),
                              dtype == ModelDtype::kInt8 ? "int8" : "fp32");
}

}  // namespace

platform::Status check_call(std::string_view engine, const NetworkDescription& network, EngineCall call) {
  const bool pose = network.head_kind == HeadKind::kPoseRegressor;
  if (call == EngineCall::kEncode && pose) {
    return platform::make_error("{}: encode() needs a place-recognition network, this is a pose regressor", engine);
  }
  if (call != EngineCall::kEncode && !pose) {
    return platform::make_error("{}: {}() needs a pose regressor, this is a {} network", engine,
                                call == EngineCall::kRegress ? "regress" : "branch_vector",
                                to_string(network.head_kind));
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
  if (auto s = check_call(engine, network, EngineCall::kRegress); !s) return s;
  const auto expected = static_cast<std::size_t>(network.branch_vector_size());
  if (branch_a.size() != expected || branch_b.size() != expected) {
    return platform::make_error("{}: branch vectors have {} and {} values, expected {}", engine, branch_a.size(),
                                branch_b.size(), expected);
  }
  return {};
}

std::vector<std::string> engine_kinds() {
  std::vector<std::string> kinds = {"auto"};
  for (const EngineKind& kind : engine_table()) kinds.emplace_back(kind.kind);
  return kinds;
}

platform::Result<std::unique_ptr<InferenceEngine>> make_engine(const ModelFile& model,
                                                               const EngineOptions& options) {
  if (options.kind == "auto") return make_auto(model, options);
  for (const EngineKind& kind : engine_table()) {
    if (kind.kind == options.kind) return kind.make(model, options);
  }
  std::string known;
  for (const auto& kind : engine_kinds()) known += (known.empty() ? "" : ", ") + kind;
  return platform::make_error("engine '{}' is not known (known: {})", options.kind, known);
}

}  // namespace retrace::models
