// retrace-bench-torch: the libtorch fp32 peer of `retrace bench encode`. libtorch (eval, no_grad,
// channels_last weights and input) runs a network preset (VGG16-NetVLAD at 224x224 by default,
// batch 1) side by side with the int8-onednn engine in one process, on the same random weights
// (the int8 engine on them quantized by the library) and input, and prints the same table. A
// separate binary, built only when libtorch is found (as retrace-train), because `retrace` is the
// vehicle binary and never links libtorch.
#include <cmath>

#include <CLI/CLI.hpp>
#include <fmt/format.h>
#include <omp.h>
#include <torch/torch.h>

#include "models/engine.h"
#include "models/random_model.h"
#include "platform/file_io.h"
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
  // The training-step study instead (docs/training.md, "How wide a network the CPU trains"): these
  // networks, each taking Adam steps of the triplet loss on `batch` triplets.
  std::vector<std::string> train_step;
  int batch = 8;
};

// One Adam step of the triplet loss (train::triplet_loss, as `retrace train place` takes it) on
// 3 x batch seeded random images, per network and thread count; the ratio is to the first network
// at the same thread count. Data loading and augmentation are not in it: they are the same for
// every network at one input size.
platform::Status run_train_step(const TorchBenchOptions& o) {
  struct Row {
    std::string network;
    int input = 0;
    double million_parameters = 0;
    int threads = 0;
    bench::Timing timing;
  };
  std::vector<Row> rows;
  for (const std::string& spec : o.train_step) {
    auto network = models::network_preset(spec);
    if (!network) return network.error();
    if (network->head_kind == models::HeadKind::kPoseRegressor) {
      return platform::make_error("--train-step {}: a place network (netvlad, fc, fcnorm) was expected",
                                  spec);
    }
    torch::manual_seed(1);
    train::TorchNetwork net(*network);
    net->train();
    torch::optim::Adam adam(net->parameters(), torch::optim::AdamOptions(1e-5));
    const models::BackboneSpec& bb = network->backbone;
    const torch::Tensor x = torch::randn({3 * o.batch, bb.input_channels, bb.input_height, bb.input_width});
    double parameters = 0;
    for (const torch::Tensor& p : net->parameters()) parameters += static_cast<double>(p.numel());
    for (const int threads : o.threads) {
      torch::set_num_threads(threads);
      omp_set_num_threads(threads);
      const bench::Timing t = bench::measure(
          [&] {
            const train::TripletLoss loss = train::triplet_loss(net->encode(x), 0.3);
            adam.zero_grad();
            loss.loss.backward();
            adam.step();
            return std::isfinite(loss.loss.item<double>());
          },
          o.warmup, o.iterations);
      rows.push_back({spec, bb.input_width, parameters / 1e6, threads, t});
    }
  }
  fmt::print(
      "retrace-bench-torch --train-step: one Adam step of the triplet loss on {} triplets ({} images), "
      "libtorch {} fp32, {} iterations after {} warm-up\n",
      o.batch, 3 * o.batch, TORCH_VERSION, o.iterations, o.warmup);
  fmt::print("{:<36} {:>5} {:>9} {:>7} {:>12} {:>10} {:>11} {:>9}\n", "network", "input", "params M",
             "threads", "step ms", "p99 ms", "triplets/s", "vs first");
  nlohmann::json json = {{"batch", o.batch}, {"iterations", o.iterations}, {"warmup", o.warmup}};
  for (const Row& r : rows) {
    double first = r.timing.median_ms;
    for (const Row& f : rows) {
      if (f.threads == r.threads) {
        first = f.timing.median_ms;
        break;
      }
    }
    const double ratio = r.timing.median_ms / first;
    fmt::print("{:<36} {:>5} {:>9.2f} {:>7} {:>12.1f} {:>10.1f} {:>11.2f} {:>8.2f}x\n", r.network, r.input,
               r.million_parameters, r.threads, r.timing.median_ms, r.timing.p99_ms,
               1000.0 * o.batch / r.timing.median_ms, ratio);
    json["results"].push_back({{"network", r.network},
                               {"input", r.input},
                               {"million_parameters", r.million_parameters},
                               {"threads", r.threads},
                               {"iterations", r.timing.iterations},
                               {"median_ms", r.timing.median_ms},
                               {"p99_ms", r.timing.p99_ms},
                               {"ratio_to_first", ratio}});
  }
  if (o.json.empty()) return {};
  return platform::write_file_atomically(o.json, json.dump(2) + "\n");
}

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
  app.add_option("--train-step", o.train_step,
                 "instead: time one training step of each of these place networks, e.g. "
                 "netvlad-p0:mobilenetv2@160,netvlad-p0:mobilenetv2@224")
      ->delimiter(',');
  app.add_option("--batch", o.batch, "triplets per training step (--train-step)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  const auto status = o.train_step.empty() ? retrace::tools::run(o) : retrace::tools::run_train_step(o);
  if (auto s = status; !s) {
    fmt::print(stderr, "retrace-bench-torch: {}\n", s.message());
    return 1;
  }
  return 0;
}
