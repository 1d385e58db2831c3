// retrace_random_model: writes a randomly initialised model file for a network preset or a
// description in JSON. Independent of the `retrace` program so training scripts and tests can
// make model files without the rest of the system.
#include <cstdio>
#include <ctime>
#include <string>

#include <CLI/CLI.hpp>

#include "models/random_model.h"
#include "platform/clock.h"
#include "platform/text.h"

int main(int argc, char** argv) {
  using namespace retrace;
  CLI::App app{"Write a randomly initialised Retrace model file (safetensors, see docs/model-format.md)"};
  std::string preset;
  std::string network_json;
  std::string out;
  std::uint64_t seed = 1;
  bool random_biases = false;
  app.add_option("--network", preset,
                 "network preset <head>:<backbone>, e.g. netvlad:vgg16, fcnorm:vgg16-w1/4, "
                 "pose_regressor:vgg16-w1/4@112");
  app.add_option("--network-json", network_json,
                 "file holding a network description (JSON) instead of a preset");
  app.add_option("--seed", seed, "random seed")->capture_default_str();
  app.add_flag("--random-biases", random_biases, "small random biases instead of zeros");
  app.add_option("--out", out, "model file to write")->required();
  CLI11_PARSE(app, argc, argv);

  platform::Result<models::NetworkDescription> network =
      platform::make_error("give --network or --network-json");
  if (!network_json.empty()) {
    const auto text = platform::read_file(network_json);
    if (!text) {
      std::fprintf(stderr, "error: %s: cannot read\n", network_json.c_str());
      return 1;
    }
    network = models::network_from_json(*text);
  } else if (!preset.empty()) {
    network = models::network_preset(preset);
  }
  if (!network) {
    std::fprintf(stderr, "error: %s\n", network.message().c_str());
    return 1;
  }
  models::Provenance provenance;
  std::string command;
  for (int i = 0; i < argc; ++i) command += (i > 0 ? " " : "") + std::string(argv[i]);
  provenance.command_line = command;
  provenance.date = platform::utc_timestamp();
  models::RandomInitOptions options;
  options.seed = seed;
  options.random_biases = random_biases;
  if (auto s = models::write_random_model(out, *network, options, provenance); !s) {
    std::fprintf(stderr, "error: %s\n", s.message().c_str());
    return 1;
  }
  std::printf("wrote %s (%s, %lld outputs)\n", out.c_str(), network->name.c_str(),
              static_cast<long long>(network->output_size()));
  return 0;
}
