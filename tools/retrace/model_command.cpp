// `retrace model export-onnx MODEL --out FILE.onnx` and `retrace model import-onnx FILE.onnx --out
// MODEL [--layout pytorch-netvlad|torchvision] [--network PRESET]`: ONNX interchange of fp32 models
// (models/onnx/onnx_model.h, docs/model-format.md). Built without ONNX, both say how to get it.
// `retrace model import-tfjs MODEL.JSON --network PRESET --out MODEL`: pretrained MobileNetV2
// weights from a TF.js layers model (models/tfjs/tfjs_model.h, docs/pretrained.md).
#include <memory>

#include <fmt/format.h>

#include "models/model_file.h"
#include "models/random_model.h"
#include "models/tfjs/tfjs_model.h"
#include "tools/retrace/commands.h"
#if RETRACE_ONNX_ENABLED
#include "models/onnx/onnx_model.h"
#endif

namespace retrace::tools {
namespace {

struct ModelOptions {
  std::string input;
  std::string out;
  std::string layout = "pytorch-netvlad";
  std::string network;
  std::string pose_part = "both";
  int input_size = 0;
  std::uint64_t seed = 1;
};

// The backbone from the TF.js file, the head initialised as `retrace_random_model` does (training
// re-initialises NetVLAD's centroids by k-means, docs/training.md). Keras' MobileNetV2 takes RGB
// scaled to [0, 1]: with its ImageNet mean/std or [-1, 1] the features of these weights collapse
// (docs/pretrained.md), so that is the preprocessing written.
platform::Status import_tfjs(const ModelOptions& o) {
  auto network = models::network_preset(o.network.empty() ? "netvlad:mobilenetv2" : o.network);
  if (!network) return network.error();
  auto imported = models::tfjs::import_mobilenetv2(o.input, network->backbone);
  if (!imported) return imported.error();
  std::map<std::string, std::vector<float>> weights = models::random_weights(*network, {o.seed, false});
  for (auto& [name, values] : imported->weights) weights[name] = std::move(values);
  models::ModelMetadata metadata = models::default_metadata(*network);
  metadata.preprocessing.mean.assign(metadata.preprocessing.mean.size(), 0.0F);
  metadata.preprocessing.std.assign(metadata.preprocessing.std.size(), 1.0F);
  metadata.provenance.training_data =
      fmt::format("backbone: TF.js layers model {} (Keras {}); head: random, seed {}", o.input,
                  imported->keras_version, o.seed);
  if (auto s = models::write_model_file(o.out, metadata, models::to_tensor_data(*network, weights)); !s)
    return s;
  fmt::print("{}: {} with {} backbone tensors from {} ({} weight files), head random (seed {})\n", o.out,
             network->name, imported->weights.size(), o.input, imported->weight_files, o.seed);
  return {};
}

platform::Status export_onnx(const ModelOptions& o) {
#if RETRACE_ONNX_ENABLED
  auto model = models::ModelFile::open(o.input);
  if (!model) return model.error();
  models::onnx::ExportOptions options;
  if (o.pose_part == "branch")
    options.pose_part = models::onnx::PosePart::kBranch;
  else if (o.pose_part == "head")
    options.pose_part = models::onnx::PosePart::kHead;
  else if (o.pose_part != "both") return platform::make_error("--pose-part: expected both, branch or head, found {}", o.pose_part);
  if (auto s = models::onnx::export_onnx_file(*model, o.out, options); !s) return s;
  fmt::print("{}: {} exported to ONNX (opset {})\n", o.out, model->network().name, models::onnx::kOpset);
  return {};
#else
  (void)o;
  return platform::make_error("built without ONNX (apt-get install libonnx-dev libprotobuf-dev, then rebuild)");
#endif
}

platform::Status import_onnx(const ModelOptions& o) {
#if RETRACE_ONNX_ENABLED
  models::onnx::ImportOptions options;
  if (o.layout == "torchvision")
    options.layout = models::TorchLayout::kTorchvision;
  else if (o.layout != "pytorch-netvlad") return platform::make_error("--layout: expected pytorch-netvlad or torchvision, found {}", o.layout);
  if (!o.network.empty()) {
    auto network = models::network_preset(o.network);
    if (!network) return network.error();
    options.network = *network;
  }
  options.input_size = o.input_size;
  auto imported = models::onnx::import_onnx_file(o.input, options);
  if (!imported) return imported.error();
  const models::NetworkDescription& network = imported->metadata.network;
  if (auto s = models::write_model_file(o.out, imported->metadata, models::to_tensor_data(network, imported->weights)); !s) {
    return s;
  }
  fmt::print("{}: {} imported from {} ({} tensors", o.out, network.name, o.input, imported->weights.size());
  if (!imported->initialised_randomly.empty()) {
    fmt::print(", {} not in the file and initialised randomly", imported->initialised_randomly.size());
  }
  fmt::print(")\n");
  return {};
#else
  (void)o;
  return platform::make_error("built without ONNX (apt-get install libonnx-dev libprotobuf-dev, then rebuild)");
#endif
}

}  // namespace

void add_model_command(CLI::App& app, int& exit_code) {
  auto* cmd = app.add_subcommand("model", "Model files: ONNX export and import, pretrained TF.js import");
  cmd->require_subcommand(1);
  auto options = std::make_shared<ModelOptions>();
  const auto report = [&exit_code](const platform::Status& s, const char* what) {
    if (!s) {
      fmt::print(stderr, "retrace model {}: {}\n", what, s.message());
      exit_code = 1;
    }
  };
  auto* ex = cmd->add_subcommand("export-onnx", "Export an fp32 Retrace model to ONNX (opens in Netron, runs in OpenCV DNN)");
  ex->add_option("model", options->input, "Retrace model file (.safetensors)")->required();
  ex->add_option("--out", options->out, "ONNX file to write")->required();
  ex->add_option("--pose-part", options->pose_part,
                 "pose regressors: both (two image inputs), branch or head")->capture_default_str();
  ex->callback([options, report] { report(export_onnx(*options), "export-onnx"); });

  auto* im = cmd->add_subcommand("import-onnx", "Import an ONNX file's weights into a Retrace model file");
  im->add_option("onnx", options->input, "ONNX file")->required();
  im->add_option("--out", options->out, "Retrace model file to write")->required();
  im->add_option("--layout", options->layout,
                 "names when the file has no Retrace metadata: pytorch-netvlad or torchvision")->capture_default_str();
  im->add_option("--network", options->network,
                 "network preset to initialise (torchvision layout), e.g. netvlad:vgg16");
  im->add_option("--input-size", options->input_size, "square input size when the graph's is not fixed (default 224)");
  im->callback([options, report] { report(import_onnx(*options), "import-onnx"); });

  auto* tf = cmd->add_subcommand(
      "import-tfjs", "Import pretrained Keras MobileNetV2 weights from a TF.js layers model (model.json)");
  tf->add_option("model_json", options->input, "model.json (its weight files beside it)")->required();
  tf->add_option("--out", options->out, "Retrace model file to write")->required();
  tf->add_option("--network", options->network,
                 "network preset with a mobilenetv2 backbone (default netvlad:mobilenetv2)");
  tf->add_option("--seed", options->seed, "seed of the head's random initialisation")->capture_default_str();
  tf->callback([options, report] { report(import_tfjs(*options), "import-tfjs"); });
}

}  // namespace retrace::tools
