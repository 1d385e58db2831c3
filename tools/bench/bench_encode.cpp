// `retrace bench encode`: the full encode of one network (VGG16-NetVLAD at 224x224 by default,
// any preset with --network, e.g. netvlad:mobilenetv2; batch 1) by every engine and peer present
// in this build (one that cannot run the network says why and is left out), in one process, on
// the same seeded random weights and input, for each thread count: median and p99 over the
// iterations after warm-up, and ratios to the int8 engine (or the fastest subject when there is
// none) and to the bare oneDNN int8 floor (the same backbone graph). Preprocessing (camera image
// -> float CHW) is timed on its own. For a pose regressor, "branch" is one image's branch vector
// and "both" two branches plus the head.
//
// The int8 engines run the same weights quantized by the library (calibrated on a few random
// inputs, as `retrace quantize` does on frames). The slow portable references (fp32 and int8) run
// fewer iterations, stated in the output.
//
// Peers: OpenCV DNN on this network exported to ONNX (models/onnx), the oneDNN int8 floor. The
// libtorch peer is not in this program: `retrace` is the vehicle binary and never links libtorch.
#include <omp.h>
#include <unistd.h>

#include <filesystem>
#include <functional>
#include <random>

#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "models/engine.h"
#include "models/preprocess.h"
#include "models/random_model.h"
#include "platform/log.h"
#include "tools/bench/bench_command.h"
#include "tools/bench/encode_timing.h"
#if RETRACE_ONNX_ENABLED
#include <opencv2/dnn.hpp>

#include "models/onnx/onnx_model.h"
#endif
#if RETRACE_DNNL_ENABLED
#include "tools/bench/onednn_int8_floor.h"
#endif

namespace retrace::tools {
namespace {

using bench::measure;
using bench::random_input;
using bench::Timing;
using platform::make_error;

struct EncodeOptions {
  std::string network = "netvlad:vgg16";
  std::vector<int> threads = {1, 2};
  int iterations = 50;
  int warmup = 5;
  int reference_iterations = 5;  // the portable references take seconds per frame at 224x224
  int calibration_frames = 2;    // random inputs the int8 model is calibrated on
  std::string json;
};

bool slow_reference(const std::string& kind) { return kind == "reference" || kind == "int8-reference"; }

platform::Status run_encode(const EncodeOptions& o) {
  auto network = models::network_preset(o.network);
  if (!network) return network.error();
  const bool pose = network->head_kind == models::HeadKind::kPoseRegressor;
  const std::string dir = (std::filesystem::temp_directory_path() / fmt::format("retrace-bench-{}", ::getpid())).string();
  std::filesystem::create_directories(dir);
  const std::string model_path = dir + "/model.safetensors";
  if (auto s = models::write_random_model(model_path, *network, {1, true}); !s) return s;
  auto model = models::ModelFile::open(model_path);
  if (!model) return model.error();
  std::mt19937_64 rng(1);
  platform::logger("bench")->info("encode: quantizing the model on {} random inputs", o.calibration_frames);
  auto int8_model = bench::quantize_for_bench(*model, o.calibration_frames, rng);
  if (!int8_model) return int8_model.error();
  const models::FeatureMap a = random_input(rng, network->backbone);
  const models::FeatureMap b = random_input(rng, network->backbone);
  std::vector<Timing> results;

  // Preprocessing of a 640x480 camera image, on its own (the same for every engine).
  cv::Mat image(480, 640, CV_8UC3);
  cv::randu(image, 0, 255);
  Timing pre = measure([&] { return static_cast<bool>(models::preprocess(image, model->metadata().preprocessing)); },
                       o.warmup, o.iterations);
  pre.subject = "preprocess (640x480 BGR)";
  pre.part = "preprocess";
  pre.threads = 1;
  results.push_back(pre);

#if RETRACE_ONNX_ENABLED
  std::map<std::string, std::vector<float>> weights;
  for (const auto& spec : models::expected_tensors(*network)) weights[spec.name] = *model->read_f32(spec.name);
#endif

  for (const int threads : o.threads) {
    omp_set_num_threads(threads);
    cv::setNumThreads(threads);
    const auto add = [&](Timing t, std::string subject, std::string part, std::string detail) {
      t.subject = std::move(subject);
      t.part = std::move(part);
      t.detail = std::move(detail);
      t.threads = threads;
      platform::logger("bench")->info("encode: {} {} ({} threads): median {:.2f} ms", t.subject, t.part, threads, t.median_ms);
      results.push_back(std::move(t));
    };
    for (const std::string& kind : models::engine_kinds()) {
      if (kind == "auto") continue;
      auto engine = models::make_engine(kind.starts_with("int8") ? *int8_model : *model, {kind, threads});
      if (!engine) {
        fmt::print("bench encode: engine {} not measured: {}\n", kind, engine.message());
        continue;
      }
      models::InferenceEngine& e = **engine;
      // An engine that builds but cannot run this backbone yet fails its first call: say so rather
      // than time nothing.
      if (auto probe = pose ? e.branch_vector(a) : e.encode(a); !probe) {
        fmt::print("bench encode: engine {} not measured: {}\n", kind, probe.message());
        continue;
      }
      const int n = slow_reference(kind) ? o.reference_iterations : o.iterations;
      const int warm = slow_reference(kind) ? 1 : o.warmup;
      if (!pose) {
        add(measure([&] { return static_cast<bool>(e.encode(a)); }, warm, n), kind, "encode", e.describe());
        continue;
      }
      add(measure([&] { return static_cast<bool>(e.branch_vector(a)); }, warm, n), kind, "branch", e.describe());
      add(measure(
              [&] {
                auto va = e.branch_vector(a);
                auto vb = e.branch_vector(b);
                return va && vb && e.regress(*va, *vb);
              },
              warm, n),
          kind, "both", e.describe());
    }
#if RETRACE_ONNX_ENABLED
    const auto opencv = [&](models::onnx::PosePart part, const std::string& label) -> platform::Status {
      auto bytes = models::onnx::export_onnx(model->metadata(), weights, {part, /*opencv_4_6_clip=*/true});
      if (!bytes) return bytes.error();
      cv::dnn::Net net = cv::dnn::readNetFromONNX(bytes->data(), bytes->size());
      const int dims[] = {1, a.channels, a.height, a.width};
      const cv::Mat ba(4, dims, CV_32F, const_cast<float*>(a.data.data()));
      const cv::Mat bb(4, dims, CV_32F, const_cast<float*>(b.data.data()));
      add(measure(
              [&] {
                if (!pose) net.setInput(ba, "input");
                if (pose && part == models::onnx::PosePart::kBranch) net.setInput(ba, "image");
                if (pose && part == models::onnx::PosePart::kBoth) {
                  net.setInput(ba, "image_a");
                  net.setInput(bb, "image_b");
                }
                return !net.forward().empty();
              },
              o.warmup, o.iterations),
          "opencv-dnn-fp32 (onnx)", label, "OpenCV " CV_VERSION " DNN, OpenCV backend, CPU");
      return {};
    };
    // A network the exporter or OpenCV cannot handle leaves the peer out, with the reason.
    const auto opencv_or_say = [&](models::onnx::PosePart part, const std::string& label) {
      platform::Status s;
      try {
        s = opencv(part, label);
      } catch (const cv::Exception& e) {
        s = make_error("OpenCV: {}", e.what());
      }
      if (!s)
        fmt::print("bench encode: peer opencv-dnn-fp32 (onnx) {} not measured: {}\n", label, s.message());
      return static_cast<bool>(s);
    };
    if (!pose) {
      opencv_or_say({}, "encode");
    } else if (opencv_or_say(models::onnx::PosePart::kBranch, "branch")) {
      opencv_or_say(models::onnx::PosePart::kBoth, "both");
    }
#endif
#if RETRACE_DNNL_ENABLED
    auto floor = tools::bench::make_int8_floor(*network);
    if (!floor) return floor.error();
    tools::bench::Int8Floor& f = **floor;
    add(measure([&] { f.run_backbone(); f.run_projection(); return true; }, o.warmup, o.iterations),
        "onednn-int8-floor", pose ? "branch" : "encode", f.describe());
#endif
  }
  std::filesystem::remove_all(dir);

  nlohmann::json j = {{"network", o.network}, {"iterations", o.iterations}, {"warmup", o.warmup},
                      {"reference_iterations", o.reference_iterations}};
  return bench::report_encode(
      fmt::format("retrace bench encode --network {} ({} iterations after {} warm-up; the references {} after 1)",
                  o.network, o.iterations, o.warmup, o.reference_iterations),
      results, o.threads.front(), std::move(j), o.json);
}

}  // namespace

void add_bench_encode_command(CLI::App& bench, int& exit_code) {
  auto options = std::make_shared<EncodeOptions>();
  auto* cmd = bench.add_subcommand("encode",
                                   "Full encode (or pose branch / pair) latency of every engine and peer, "
                                   "with ratios to the int8 engine and the bare oneDNN int8 floor");
  cmd->add_option("--network", options->network, "network preset, e.g. netvlad:vgg16, pose_regressor:vgg16")
      ->capture_default_str();
  cmd->add_option("--threads", options->threads, "thread counts to measure, e.g. 1,2")->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--iterations", options->iterations, "timed iterations per subject (>= 50 for the table)")
      ->check(CLI::PositiveNumber)->capture_default_str();
  cmd->add_option("--warmup", options->warmup, "untimed iterations first")->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  cmd->add_option("--reference-iterations", options->reference_iterations,
                  "timed iterations of the slow fp32 and int8 references (stated in the output)")
      ->check(CLI::PositiveNumber)->capture_default_str();
  cmd->add_option("--calibration-frames", options->calibration_frames,
                  "random inputs the int8 engines' model is calibrated on")
      ->check(CLI::PositiveNumber)->capture_default_str();
  cmd->add_option("--json", options->json, "also write the results as JSON");
  cmd->callback([options, &exit_code] {
    if (auto s = run_encode(*options); !s) {
      fmt::print(stderr, "retrace bench encode: {}\n", s.message());
      exit_code = 1;
    }
  });
}

}  // namespace retrace::tools
