// retrace-bench-torch: the libtorch fp32 peer of `retrace bench encode`. libtorch (eval, no_grad,
// channels_last weights and input) runs a network preset (VGG16-NetVLAD at 224x224 by default,
// batch 1) side by side with the int8-onednn engine in one process, on the same random weights
// (the int8 engine on them quantized by the library) and input, and prints the same table. A
// separate binary, built only when libtorch is found (as retrace-train), because `retrace` is the
// vehicle binary and never links libtorch.
#include <omp.h>

#include <CLI/CLI.hpp>
#include <fmt/format.h>
#include <torch/torch.h>

#include "models/engine.h"
#include "models/random_model.h"
#include "tools/bench/encode_timing.h"
#include "tools/train/torch_network.h"

namespace retrace::tools {
namespace {

struct TorchBenchOptions {
  std::string network = "netvlad:vgg16";
  std::vector<int> threads = {1, 2};
  int iterations = 50;
  int warmup = 5;
  int calibration_frames = 2;
  std::string json;
};

platform::Status run(const TorchBenchOptions& o) {
  auto network = models::network_preset(o.network);
  if (!network) return network.error();
  const bool pose = network->head_kind == models::HeadKind::kPoseRegressor;
  auto bytes = models::serialise_safetensors(models::to_tensor_data(*network, models::random_weights(*network, {1, true})),
                                             models::metadata_to_strings(models::default_metadata(*network)));
  if (!bytes) return bytes.error();
  auto model = models::ModelFile::from_bytes(std::move(*bytes), "random fp32 model (bench)");
  if (!model) return model.error();
  std::mt19937_64 rng(1);
  auto int8_model = bench::quantize_for_bench(*model, o.calibration_frames, rng);
  if (!int8_model) return int8_model.error();
  const models::FeatureMap a = bench::random_input(rng, network->backbone);
  const models::FeatureMap b = bench::random_input(rng, network->backbone);

  train::TorchNetwork net(*network);
  if (auto copied = net->load_from(*model, false); !copied) return copied.error();
  net->eval();
  torch::NoGradGuard no_grad;
  for (torch::Tensor& p : net->parameters()) {
    if (p.dim() == 4) p.set_data(p.contiguous(torch::MemoryFormat::ChannelsLast));
  }
  const auto image = [](const models::FeatureMap& m) {
    return torch::from_blob(const_cast<float*>(m.data.data()), {1, m.channels, m.height, m.width}, torch::kFloat32)
        .contiguous(torch::MemoryFormat::ChannelsLast);
  };
  const torch::Tensor xa = image(a);
  const torch::Tensor xb = image(b);
  const std::string torch_detail = fmt::format("libtorch {} fp32, eval, no_grad, channels_last", TORCH_VERSION);

  std::vector<bench::Timing> results;
  for (const int threads : o.threads) {
    torch::set_num_threads(threads);
    omp_set_num_threads(threads);
    const auto add = [&](bench::Timing t, std::string subject, std::string part, std::string detail) {
      t.subject = std::move(subject);
      t.part = std::move(part);
      t.detail = std::move(detail);
      t.threads = threads;
      results.push_back(std::move(t));
    };
    auto engine = models::make_engine(*int8_model, {"int8-onednn", threads});
    if (!engine) return engine.error();
    models::InferenceEngine& e = **engine;
    if (!pose) {
      add(bench::measure([&] { return static_cast<bool>(e.encode(a)); }, o.warmup, o.iterations), "int8-onednn",
          "encode", e.describe());
      add(bench::measure([&] { return net->encode(xa).numel() > 0; }, o.warmup, o.iterations), "libtorch-fp32",
          "encode", torch_detail);
      continue;
    }
    add(bench::measure([&] { return static_cast<bool>(e.branch_vector(a)); }, o.warmup, o.iterations),
        "int8-onednn", "branch", e.describe());
    add(bench::measure(
            [&] {
              auto va = e.branch_vector(a);
              auto vb = e.branch_vector(b);
              return va && vb && e.regress(*va, *vb);
            },
            o.warmup, o.iterations),
        "int8-onednn", "both", e.describe());
    add(bench::measure([&] { return net->branch(xa).numel() > 0; }, o.warmup, o.iterations), "libtorch-fp32",
        "branch", torch_detail);
    add(bench::measure([&] { return net->regress(net->branch(xa), net->branch(xb)).numel() > 0; }, o.warmup,
                       o.iterations),
        "libtorch-fp32", "both", torch_detail);
  }
  nlohmann::json header = {{"network", o.network}, {"iterations", o.iterations}, {"warmup", o.warmup}};
  return bench::report_encode(fmt::format("retrace-bench-torch --network {} ({} iterations after {} warm-up)",
                                          o.network, o.iterations, o.warmup),
                              results, o.threads.front(), std::move(header), o.json);
}

}  // namespace
}  // namespace retrace::tools

int main(int argc, char** argv) {
  retrace::tools::TorchBenchOptions o;
  CLI::App app{"libtorch fp32 (eval, no_grad, channels_last) side by side with the int8-onednn engine, in the "
               "table format of `retrace bench encode`"};
  app.add_option("--network", o.network, "network preset, e.g. netvlad:vgg16, pose_regressor:vgg16")->capture_default_str();
  app.add_option("--threads", o.threads, "thread counts to measure, e.g. 1,2")->delimiter(',')->capture_default_str();
  app.add_option("--iterations", o.iterations, "timed iterations per subject")->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--warmup", o.warmup, "untimed iterations first")->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_option("--calibration-frames", o.calibration_frames, "random inputs the int8 model is calibrated on")
      ->check(CLI::PositiveNumber)->capture_default_str();
  app.add_option("--json", o.json, "also write the results as JSON");
  CLI11_PARSE(app, argc, argv);
  if (auto s = retrace::tools::run(o); !s) {
    fmt::print(stderr, "retrace-bench-torch: {}\n", s.message());
    return 1;
  }
  return 0;
}
