// The libtorch networks against the fp32 reference engine on the same weights and input (VGG and
// MobileNetV2 backbones), and short training runs that must lower the loss or move the weights.
#include "tools/train/torch_network.h"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <map>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "models/random_model.h"
#include "models/reference/reference_engine.h"
#include "platform/text.h"
#include "tests/models/tiny_networks.h"
#include "tests/support/test_support.h"
#include "tools/train/trainer.h"

namespace retrace::tools::train {
namespace {

models::FeatureMap random_input(const models::NetworkDescription& n, std::mt19937_64& rng) {
  models::FeatureMap m(n.backbone.input_channels, n.backbone.input_height, n.backbone.input_width);
  std::normal_distribution<float> d(0.0f, 1.0f);
  for (float& v : m.data) v = d(rng);
  return m;
}

std::map<std::string, std::vector<float>> weights_of(const TorchNetwork& net) {
  std::map<std::string, std::vector<float>> out;
  for (const auto& t : net->to_tensor_data()) {
    std::vector<float> v(t.bytes.size() / sizeof(float));
    std::memcpy(v.data(), t.bytes.data(), t.bytes.size());
    out[t.name] = std::move(v);
  }
  return out;
}

double relative_max_error(const torch::Tensor& got, const std::vector<float>& expected) {
  const torch::Tensor e = torch::from_blob(const_cast<float*>(expected.data()), {static_cast<int64_t>(expected.size())});
  const torch::Tensor g = got.flatten();
  return ((g - e).abs().max() / e.abs().max().clamp_min(1e-12)).item<double>();
}

class Parity : public ::testing::TestWithParam<std::string> {};

TEST_P(Parity, TorchNetworkMatchesTheReferenceEngine) {
  auto rng = testing::seeded_rng(41);
  torch::manual_seed(41);
  auto description = models::network_preset(GetParam());
  ASSERT_TRUE(description.ok()) << description.message();
  TorchNetwork net(*description);
  net->eval();
  torch::NoGradGuard no_grad;
  auto engine = models::reference::ReferenceEngine::create(*description, weights_of(net));
  ASSERT_TRUE(engine.ok()) << engine.message();
  const models::FeatureMap a = random_input(*description, rng);
  const models::FeatureMap b = random_input(*description, rng);
  if (description->head_kind == models::HeadKind::kPoseRegressor) {
    auto expected = engine->regress_images(a, b);
    ASSERT_TRUE(expected.ok()) << expected.message();
    const torch::Tensor got = net->regress(net->branch(to_batch({&a})), net->branch(to_batch({&b})));
    EXPECT_LE(relative_max_error(got, std::vector<float>(expected->begin(), expected->end())), 1e-4);
  } else {
    auto expected = engine->encode(a);
    ASSERT_TRUE(expected.ok()) << expected.message();
    EXPECT_LE(relative_max_error(net->encode(to_batch({&a})), *expected), 1e-4);
  }
}

INSTANTIATE_TEST_SUITE_P(Networks, Parity,
                         ::testing::Values("netvlad:vgg16-w1/8@32", "fc:vgg16-w1/8@32", "fcnorm:vgg16-w1/8@32",
                                           "pose_regressor:vgg16-w1/8@32"),
                         [](const ::testing::TestParamInfo<std::string>& param) {
                           return param.param.substr(0, param.param.find(':'));
                         });

// Every tiny network, with the seeded weights retrace_random_model would write, so the backbone's
// features are not dominated by biases: strided, depthwise and asymmetrically padded convs, ReLU6
// and shortcut adds (MobileNetV2) as well as VGG's convs and pools.
TEST(TinyParity, TorchNetworkMatchesTheReferenceEngineOnEveryTinyNetwork) {
  auto rng = testing::seeded_rng(42);
  for (const models::testing::NamedNetwork& named : models::testing::tiny_networks_of_every_kind()) {
    SCOPED_TRACE(named.label);
    const models::NetworkDescription& n = named.network;
    models::RandomInitOptions init;
    init.seed = rng();
    init.random_biases = true;  // so a bias bug shows
    const auto weights = models::random_weights(n, init);
    TorchNetwork net(n);
    net->eval();
    torch::NoGradGuard no_grad;
    for (const auto& [name, values] : weights) {
      torch::Tensor& t = net->parameter(name);
      ASSERT_EQ(t.numel(), static_cast<int64_t>(values.size())) << name;
      t.copy_(torch::from_blob(const_cast<float*>(values.data()), t.sizes(), torch::kFloat32));
    }
    auto engine = models::reference::ReferenceEngine::create(n, weights);
    ASSERT_TRUE(engine.ok()) << engine.message();
    const models::FeatureMap a = random_input(n, rng);
    const models::FeatureMap b = random_input(n, rng);
    auto features = engine->backbone(a);
    ASSERT_TRUE(features.ok()) << features.message();
    const torch::Tensor got = net->backbone(to_batch({&a}));
    EXPECT_EQ(got.sizes().vec(),
              (std::vector<int64_t>{1, features->channels, features->height, features->width}));
    EXPECT_LE(relative_max_error(got, features->data), 1e-5);
    if (n.head_kind == models::HeadKind::kPoseRegressor) {
      auto expected = engine->regress_images(a, b);
      ASSERT_TRUE(expected.ok()) << expected.message();
      const torch::Tensor pose = net->regress(net->branch(to_batch({&a})), net->branch(to_batch({&b})));
      EXPECT_LE(relative_max_error(pose, std::vector<float>(expected->begin(), expected->end())), 1e-4);
    } else {
      auto expected = engine->encode(a);
      ASSERT_TRUE(expected.ok()) << expected.message();
      EXPECT_LE(relative_max_error(net->encode(to_batch({&a})), *expected), 1e-4);
    }
  }
}

// A tiny dataset of textures: a positive is a shifted, brightened copy of its query, a negative
// another texture. Enough signal for a few steps of training to show.
void write_texture_dataset(const std::filesystem::path& dir, std::mt19937_64& rng, int textures) {
  std::filesystem::create_directories(dir / "rec" / "left");
  std::uniform_int_distribution<int> v(0, 255);
  std::vector<std::string> files;
  for (int t = 0; t < textures; ++t) {
    cv::Mat small(8, 8, CV_8UC3);
    for (int i = 0; i < 64 * 3; ++i) small.data[i] = static_cast<unsigned char>(v(rng));
    cv::Mat big;
    cv::resize(small, big, cv::Size(32, 32), 0, 0, cv::INTER_CUBIC);
    for (int k = 0; k < 2; ++k) {
      cv::Mat shifted;
      const cv::Mat m = (cv::Mat_<double>(2, 3) << 1, 0, 2.0 * k, 0, 1, 1.0 * k);
      cv::warpAffine(big, shifted, m, big.size(), cv::INTER_LINEAR, cv::BORDER_REFLECT);
      shifted.convertTo(shifted, -1, 1.0, 10.0 * k);
      const std::string file = fmt::format("left/{:03d}_{}.png", t, k);
      cv::imwrite((dir / "rec" / file).string(), shifted);
    }
  }
  std::ofstream(dir / "manifest.json") << fmt::format(
      R"({{"format":"retrace-dataset","version":1,"recordings":[{{"path":"{}","name":"textures"}}]}})",
      (dir / "rec").string());
  std::ofstream pairs(dir / "pairs.csv");
  std::ofstream triplets(dir / "triplets.csv");
  pairs << "pair,recording,case,query_file,positive_file,query_t_ns,positive_t_ns,tx,ty,tz,qw,qx,qy,qz,"
           "reprojection_px2,tracked_points\n";
  triplets << "pair,negative_file,negative_t_ns\n";
  std::uniform_int_distribution<int> other(1, textures - 1);
  for (int t = 0; t < textures; ++t) {
    pairs << fmt::format("{},0,forward,left/{:03d}_0.png,left/{:03d}_1.png,0,0,{},0,1,1,0,0,0,1,50\n", t, t, t,
                         0.1 * t);
    for (int k = 0; k < 3; ++k) triplets << fmt::format("{},left/{:03d}_0.png,0\n", t, (t + other(rng)) % textures);
  }
}

// Options for a short place run on texture datasets written into `dir`.
TrainOptions texture_run(const testing::ScratchDir& dir, std::uint64_t seed, int train_textures, int val_textures) {
  auto rng = testing::seeded_rng(seed);
  write_texture_dataset(dir.path() / "train", rng, train_textures);
  write_texture_dataset(dir.path() / "val", rng, val_textures);
  TrainOptions options;
  options.data = (dir.path() / "train").string();
  options.val = (dir.path() / "val").string();
  options.network = "netvlad:vgg16-w1/8@32";
  options.out = dir.file("place.safetensors");
  options.seed = testing::test_seed(seed);
  return options;
}

// The weights retrace_random_model writes for `seed`, by tensor name.
std::map<std::string, std::vector<float>> initial_weights(const models::ModelFile& model, std::uint64_t seed) {
  models::RandomInitOptions init;
  init.seed = seed;
  return models::random_weights(model.network(), init);
}

// Paper Eq. 4 by hand: triplet 0 is in order by more than the margin (no loss), triplet 1 is the
// wrong way round (loss = margin + d(a,p) - d(a,n) = 0.3 + 2 - 1).
TEST(TripletLoss, IsTheHingeOnEuclideanDistancesAveragedOverTheBatch) {
  // Rows: anchors 0-1, positives 2-3, negatives 4-5; 2-d descriptors.
  const torch::Tensor d = torch::tensor({0.0F, 0.0F, 0.0F, 0.0F,   // anchors
                                         0.0F, 0.1F, 2.0F, 0.0F,   // positives: 0.1 and 2 away
                                         3.0F, 0.0F, 0.0F, 1.0F})  // negatives: 3 and 1 away
                              .reshape({6, 2})
                              .requires_grad_(true);
  const train::TripletLoss t = train::triplet_loss(d, 0.3);
  EXPECT_NEAR(t.loss.item<double>(), (0.0 + (0.3 + 2.0 - 1.0)) / 2, 1e-5);
  EXPECT_DOUBLE_EQ(t.accuracy.item<double>(), 0.5);
  t.loss.backward();
  // Only triplet 1 has a gradient: its positive is pulled in, its negative pushed out.
  EXPECT_FLOAT_EQ(d.grad()[2][0].item<float>(), 0.0F);
  EXPECT_GT(d.grad()[3][0].item<float>(), 0.0F);
  EXPECT_LT(d.grad()[5][1].item<float>(), 0.0F);
}

TEST(Training, AShortPlaceRunLowersTheLoss) {
  testing::ScratchDir dir("train");
  TrainOptions options = texture_run(dir, 42, 16, 8);
  options.epochs = 4;
  options.batch = 8;
  options.lr = 1e-3;
  options.lr_decay = 1.0;
  options.patience = 10;
  ASSERT_TRUE(train_place(options).ok());
  auto metrics = platform::read_file(options.out + ".metrics.csv");
  ASSERT_TRUE(metrics.has_value());
  platform::LineReader lines(*metrics);
  std::string_view line;
  std::vector<double> train_loss;
  lines.next(line);  // header
  while (lines.next(line)) train_loss.push_back(*platform::parse_double(platform::split(line, ',')[1]));
  ASSERT_EQ(train_loss.size(), 4u);
  EXPECT_LT(train_loss.back(), train_loss.front());
  // The written model loads and runs in the reference engine.
  auto model = models::ModelFile::open(options.out);
  ASSERT_TRUE(model.ok()) << model.message();
  EXPECT_TRUE(models::reference::ReferenceEngine::create(*model).ok());
}

// Metrics rows without their last column (minutes, which differs between runs).
std::vector<std::string> metrics_rows(const std::string& path) {
  auto text = platform::read_file(path);
  EXPECT_TRUE(text.has_value()) << path;
  std::vector<std::string> rows;
  if (!text) return rows;
  platform::LineReader lines(*text);
  std::string_view line;
  while (lines.next(line)) rows.emplace_back(line.substr(0, line.rfind(',')));
  return rows;
}

// Trains `options` for three epochs, then again for two and resumed to three from the checkpoint:
// the same three epochs, to the last digit (weights, Adam's moments, learning rate, sample order
// and generator all came back). `whole` gets the uninterrupted run's metrics rows.
void expect_resume_is_exact(const testing::ScratchDir& dir, TrainOptions options,
                            std::vector<std::string>& whole) {
  options.batch = 4;
  options.lr = 1e-3;
  options.lr_decay = 0.5;
  options.patience = 10;
  options.threads = 1;  // one thread: libtorch's reductions are then deterministic
  options.epochs = 3;
  ASSERT_TRUE(train_place(options).ok());
  whole = metrics_rows(options.out + ".metrics.csv");
  ASSERT_EQ(whole.size(), 4u);  // header and three epochs

  TrainOptions first = options;
  first.out = dir.file("interrupted.safetensors");
  first.epochs = 2;
  ASSERT_TRUE(train_place(first).ok());
  TrainOptions rest = first;
  rest.epochs = 3;
  rest.resume = true;
  ASSERT_TRUE(train_place(rest).ok());
  EXPECT_EQ(metrics_rows(first.out + ".metrics.csv"), whole);
  auto a = models::ModelFile::open(options.out);
  auto b = models::ModelFile::open(first.out);
  ASSERT_TRUE(a.ok() && b.ok());
  ASSERT_EQ(a->tensors().size(), b->tensors().size());
  for (const auto& entry : a->tensors()) {
    const auto* other = b->find(entry.name);
    ASSERT_NE(other, nullptr) << entry.name;
    const auto x = a->data(entry);
    const auto y = b->data(*other);
    EXPECT_TRUE(std::equal(x.begin(), x.end(), y.begin(), y.end())) << entry.name;
  }
}

TEST(Training, AResumedRunContinuesExactlyWhereItsCheckpointLeftIt) {
  testing::ScratchDir dir("train_resume");
  const TrainOptions options = texture_run(dir, 44, 16, 8);
  std::vector<std::string> whole;
  expect_resume_is_exact(dir, options, whole);
  if (HasFatalFailure()) return;
  auto model = models::ModelFile::open(options.out);
  ASSERT_TRUE(model.ok()) << model.message();
  EXPECT_EQ(model->metadata().provenance.extra.count("augment"), 0u);  // none: nothing recorded

  // A checkpoint of another network is refused, naming both.
  TrainOptions other = options;
  other.out = dir.file("interrupted.safetensors");
  other.resume = true;
  other.network = "netvlad:vgg16-w1/4@32";
  const auto refused = train_place(other);
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.message().find("vgg16-w1/8@32"), std::string::npos) << refused.message();
}

// Augmentation draws from (seed, epoch, sample, slot) only, so a resumed augmented run is the
// uninterrupted one too; and it does change what the network sees.
TEST(Training, AResumedRunWithAugmentationContinuesExactly) {
  testing::ScratchDir dir("train_resume_augment");
  TrainOptions options = texture_run(dir, 44, 16, 8);
  options.augment = "full";
  std::vector<std::string> whole;
  expect_resume_is_exact(dir, options, whole);
  if (HasFatalFailure()) return;
  auto model = models::ModelFile::open(options.out);
  ASSERT_TRUE(model.ok()) << model.message();
  EXPECT_EQ(model->metadata().provenance.extra.at("augment"), "full");

  TrainOptions plain = options;
  plain.augment = "none";
  plain.out = dir.file("plain.safetensors");
  plain.batch = 4;
  plain.lr = 1e-3;
  plain.threads = 1;
  plain.epochs = 1;
  ASSERT_TRUE(train_place(plain).ok());
  const std::vector<std::string> unaugmented = metrics_rows(plain.out + ".metrics.csv");
  ASSERT_EQ(unaugmented.size(), 2u);
  // The first epoch's training loss differs; its validation (never augmented) starts from other
  // weights, so it differs as well: the whole row.
  EXPECT_NE(unaugmented[1], whole[1]);
}

TEST(Training, AnUnknownAugmentationIsRefusedByName) {
  testing::ScratchDir dir("train_augment_mode");
  TrainOptions options = texture_run(dir, 46, 4, 4);
  options.augment = "strong";
  const auto refused = train_place(options);
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.message().find("strong"), std::string::npos) << refused.message();
}

// The pose regressor's target is the relative pose of its two images: a crop or rotation would
// falsify it, so pose training refuses --augment full and trains with photometric changes.
TEST(Training, PoseTrainingTakesPhotometricAugmentationOnly) {
  testing::ScratchDir dir("train_pose_augment");
  TrainOptions options = texture_run(dir, 47, 4, 4);
  options.network = "pose_regressor:vgg16-w1/8@32";
  options.out = dir.file("pose.safetensors");
  options.epochs = 1;
  options.max_steps_per_epoch = 1;
  options.batch = 2;
  options.augment = "full";
  const auto refused = train_pose(options);
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.message().find("--augment photometric"), std::string::npos) << refused.message();
  options.augment = "photometric";
  const auto trained = train_pose(options);
  ASSERT_TRUE(trained.ok()) << trained.message();
  auto model = models::ModelFile::open(options.out);
  ASSERT_TRUE(model.ok()) << model.message();
  EXPECT_EQ(model->metadata().provenance.extra.at("augment"), "photometric");
}

TEST(Training, StartsFromTorchvisionsVggInitialisation) {
  // libtorch's default initialisation leaves deep features dominated by the biases (every image
  // gets almost the same descriptor); training must start from Kaiming-normal convs with zero
  // biases, exactly the weights retrace_random_model writes for the same seed. With a learning
  // rate of 0 the saved backbone is that initialisation.
  testing::ScratchDir dir("train_init");
  TrainOptions options = texture_run(dir, 43, 4, 4);
  options.epochs = 1;
  options.max_steps_per_epoch = 1;
  options.lr = 0.0;
  ASSERT_TRUE(train_place(options).ok());
  auto model = models::ModelFile::open(options.out);
  ASSERT_TRUE(model.ok()) << model.message();
  const auto expected = initial_weights(*model, options.seed);
  for (const char* name : {"backbone.conv1_1.weight", "backbone.conv5_3.weight", "backbone.conv3_2.bias"}) {
    auto got = model->read_f32(name);
    ASSERT_TRUE(got.ok()) << got.message();
    EXPECT_EQ(*got, expected.at(name)) << name;
  }
  auto bias = model->read_f32("backbone.conv2_1.bias");
  ASSERT_TRUE(bias.ok());
  EXPECT_TRUE(std::all_of(bias->begin(), bias->end(), [](float b) { return b == 0.0F; }));
}

TEST(Training, AFrozenBackboneKeepsItsWeightsWhileTheHeadLearns) {
  testing::ScratchDir dir("train_freeze");
  TrainOptions options = texture_run(dir, 44, 8, 4);
  options.epochs = 1;
  options.max_steps_per_epoch = 2;
  options.lr = 1e-2;
  options.freeze_backbone = true;
  ASSERT_TRUE(train_place(options).ok());
  auto model = models::ModelFile::open(options.out);
  ASSERT_TRUE(model.ok()) << model.message();
  const auto initial = initial_weights(*model, options.seed);
  auto conv = model->read_f32("backbone.conv4_1.weight");
  ASSERT_TRUE(conv.ok());
  EXPECT_EQ(*conv, initial.at("backbone.conv4_1.weight"));
  auto projection = model->read_f32("projection.weight");
  ASSERT_TRUE(projection.ok()) << projection.message();
  EXPECT_NE(*projection, initial.at("projection.weight"));
}

// The MobileNetV2 network trains: a step's gradients reach the stem, the depthwise and the
// project convs (through the shortcut adds), and the saved model runs in the reference engine.
TEST(Training, AStepOnAMobileNetV2ChangesItsWeights) {
  testing::ScratchDir dir("train_mobilenet");
  TrainOptions options = texture_run(dir, 45, 8, 4);
  options.network = "netvlad:mobilenetv2-w0.35-b4@64";
  options.epochs = 1;
  options.max_steps_per_epoch = 1;
  options.batch = 4;
  options.lr = 1e-2;
  const platform::Status trained = train_place(options);
  ASSERT_TRUE(trained.ok()) << trained.message();
  auto model = models::ModelFile::open(options.out);
  ASSERT_TRUE(model.ok()) << model.message();
  EXPECT_TRUE(model->network().backbone.is_mobilenetv2());
  const auto initial = initial_weights(*model, options.seed);
  for (const char* name : {"backbone.conv1.weight", "backbone.block_0_depthwise.weight",
                           "backbone.block_2_project.weight", "backbone.block_3_expand.bias"}) {
    auto got = model->read_f32(name);
    ASSERT_TRUE(got.ok()) << got.message();
    EXPECT_NE(*got, initial.at(name)) << name;
  }
  EXPECT_TRUE(models::reference::ReferenceEngine::create(*model).ok());
}

// --kmeans-images: NetVLAD's k-means start fits the features of that many training images; the same
// number and seed give the same centroids, another number others (--epochs 0: no step taken).
TEST(Training, TheKMeansStartFitsTheNumberOfImagesItIsGiven) {
  testing::ScratchDir dir("train_kmeans");
  TrainOptions options = texture_run(dir, 46, 16, 4);
  options.epochs = 0;
  const auto centroids = [&](int images, const std::string& name) {
    options.kmeans_images = images;
    options.out = dir.file(name);
    const platform::Status trained = train_place(options);
    EXPECT_TRUE(trained.ok()) << trained.message();
    auto model = models::ModelFile::open(options.out);
    EXPECT_TRUE(model.ok()) << model.message();
    auto c = model->read_f32("netvlad.centroids");
    EXPECT_TRUE(c.ok()) << c.message();
    return c.ok() ? *c : std::vector<float>{};
  };
  const std::vector<float> few = centroids(2, "few.safetensors");
  const std::vector<float> few_again = centroids(2, "few-again.safetensors");
  const std::vector<float> many = centroids(16, "many.safetensors");
  ASSERT_FALSE(few.empty());
  EXPECT_EQ(few, few_again);
  EXPECT_NE(few, many);
}

}  // namespace
}  // namespace retrace::tools::train
