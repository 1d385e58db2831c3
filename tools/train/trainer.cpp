#include "tools/train/trainer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <ctime>
#include <fstream>
#include <numeric>
#include <random>
#include <sstream>

#include <fmt/format.h>

#include "models/model_file.h"
#include "models/pose_scaling.h"
#include "models/preprocess.h"
#include "models/random_model.h"
#include "platform/clock.h"
#include "platform/file_io.h"
#include "platform/log.h"
#include "tools/train/augment.h"
#include "tools/train/dataset.h"
#include "tools/train/torch_network.h"

namespace retrace::tools::train {
namespace {

using platform::make_error;
using Clock = std::chrono::steady_clock;

double minutes_since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count() / 60.0;
}

void progress(int epoch, std::size_t step, std::size_t steps, double loss) {
  constexpr int kWidth = 30;
  const int filled = steps == 0 ? kWidth : static_cast<int>(kWidth * step / steps);
  fmt::print(stderr, "\repoch {:2d} [{:<{}}] {:5d}/{:<5d} loss {:.4f}", epoch, std::string(filled, '#'), kWidth,
             step, steps, loss);
  if (step == steps) fmt::print(stderr, "\n");
}

models::Preprocessing preprocessing_for(const models::NetworkDescription& network) {
  models::Preprocessing p;
  p.input_width = network.backbone.input_width;
  p.input_height = network.backbone.input_height;
  return p;
}

struct Prepared {
  Dataset train;
  Dataset val;
  models::NetworkDescription network;
  TorchNetwork net{nullptr};
  // The network's own (ImageNet mean/std), or the --init model's: pretrained weights only work on
  // inputs scaled as they were trained on (docs/pretrained.md).
  models::Preprocessing preprocessing;
  std::unique_ptr<ImageCache> cache;
  AugmentOptions augment;  // applied to training images only; validation sees them as recorded
};

// With a frozen backbone only the head learns (the backbone keeps its initialisation: imported
// weights, or the random convolutions, whose features already separate places), which is what a
// small dataset can support; frozen tensors get no gradient at all.
std::vector<torch::Tensor> trainable_parameters(TorchNetwork& net, bool freeze_backbone) {
  std::vector<torch::Tensor> trainable;
  for (auto& item : net->named_parameters()) {
    const bool frozen = freeze_backbone && item.key().rfind("backbone_", 0) == 0;  // registered with "_" for "."
    item.value().set_requires_grad(!frozen);
    if (!frozen) trainable.push_back(item.value());
  }
  return trainable;
}

platform::Result<Prepared> prepare(const TrainOptions& options) {
  Prepared p;
  auto train = read_dataset(options.data);
  if (!train) return train.error();
  auto val = read_dataset(options.val);
  if (!val) return val.error();
  p.train = std::move(*train);
  p.val = std::move(*val);
  auto augmentation = augment_options(options.augment);
  if (!augmentation) return augmentation.error();
  p.augment = *augmentation;
  auto network = models::network_preset(options.network);
  if (!network) return network.error();
  p.network = *network;
  torch::manual_seed(options.seed);
  torch::set_num_threads(options.threads);
  p.net = TorchNetwork(p.network);
  // torchvision's VGG initialisation (Kaiming-normal convs, zero biases), the same weights
  // retrace_random_model writes for this seed. libtorch's default (Kaiming-uniform with a = sqrt(5)
  // and uniform biases) leaves deep features dominated by the biases: every image then gets nearly
  // the same descriptor and training starts from nothing.
  {
    models::RandomInitOptions init;
    init.seed = options.seed;
    auto image = models::serialise_safetensors(
        models::to_tensor_data(p.network, models::random_weights(p.network, init)),
        models::metadata_to_strings(models::default_metadata(p.network)));
    if (!image) return image.error();
    auto random = models::ModelFile::from_bytes(std::move(*image), "random initialisation");
    if (!random) return random.error();
    auto copied = p.net->load_from(*random, /*backbone_only=*/false);
    if (!copied) return copied.error();
  }
  p.preprocessing = preprocessing_for(p.network);
  if (!options.init.empty()) {
    auto init = models::ModelFile::open(options.init);
    if (!init) return init.error();
    auto copied = p.net->load_from(*init, /*backbone_only=*/true);
    if (!copied) return copied.error();
    const models::Preprocessing& theirs = init->metadata().preprocessing;
    p.preprocessing.colour_order = theirs.colour_order;
    p.preprocessing.pixel_scale = theirs.pixel_scale;
    p.preprocessing.mean = theirs.mean;
    p.preprocessing.std = theirs.std;
    platform::logger("train")->info("initialised {} backbone tensors and the input scaling from {}", *copied,
                                    options.init);
  }
  p.cache = std::make_unique<ImageCache>(p.preprocessing);
  return p;
}

// Without `seeds` the images as cached; with them (one per ref) each image augmented with its own
// seed and preprocessed anew.
platform::Result<torch::Tensor> load_batch(ImageCache& cache, const Dataset& dataset,
                                           const std::vector<ImageRef>& refs,
                                           const AugmentOptions& augmentation = {},
                                           const std::vector<std::uint64_t>& seeds = {}) {
  std::vector<const models::FeatureMap*> images;
  std::vector<models::FeatureMap> augmented;
  augmented.reserve(seeds.empty() ? 0 : refs.size());  // no reallocation: `images` points into it
  for (std::size_t i = 0; i < refs.size(); ++i) {
    if (seeds.empty()) {
      auto image = cache.get(dataset, refs[i]);
      if (!image) return image.error();
      images.push_back(*image);
      continue;
    }
    auto image = cache.image(dataset, refs[i]);
    if (!image) return image.error();
    auto input = models::preprocess(augment(**image, augmentation, seeds[i]), cache.preprocessing());
    if (!input) return make_error("{}: {}", refs[i].file, input.message());
    augmented.push_back(std::move(*input));
    images.push_back(&augmented.back());
  }
  return to_batch(images);
}

// One seed per image of a training step, `slots` images per sample, in the order the step lists
// them (all first images, then all second ones, ...); empty without augmentation, so that run
// takes the cached path unchanged. A function of (seed, epoch, sample) only, hence the same after
// --resume with no state in the checkpoint.
std::vector<std::uint64_t> augment_seeds(const TrainOptions& options, const AugmentOptions& augmentation,
                                         int epoch, std::size_t first_sample, std::size_t samples,
                                         int slots) {
  std::vector<std::uint64_t> seeds;
  if (!augmentation.enabled()) return seeds;
  for (int slot = 0; slot < slots; ++slot) {
    for (std::size_t i = first_sample; i < first_sample + samples; ++i) {
      seeds.push_back(
          augment_seed(options.seed, static_cast<std::uint64_t>(epoch), i, static_cast<std::uint64_t>(slot)));
    }
  }
  return seeds;
}

platform::Status save(const TrainOptions& options, Prepared& p, std::optional<models::PoseScaling> scaling,
                      const std::map<std::string, torch::Tensor>& best) {
  models::ModelMetadata metadata;
  metadata.network = p.network;
  metadata.preprocessing = p.preprocessing;
  metadata.pose_scaling = scaling;
  metadata.provenance.training_data = options.data + " (validation: " + options.val + ")";
  metadata.provenance.command_line = options.command_line;
  metadata.provenance.git_commit = RETRACE_GIT_COMMIT;
  // The command line names --augment when it was given; this says it for runs started otherwise
  // (sweep-window, tests). Absent without augmentation, so those files are as before.
  if (options.augment != "none") metadata.provenance.extra["augment"] = options.augment;
  metadata.provenance.date = platform::utc_timestamp();
  {
    torch::NoGradGuard no_grad;
    for (const auto& [name, tensor] : best) p.net->parameter(name).copy_(tensor);
  }
  return models::write_model_file(options.out, metadata, p.net->to_tensor_data());
}

std::map<std::string, torch::Tensor> snapshot(const TorchNetwork& net) {
  std::map<std::string, torch::Tensor> copy;
  for (const auto& [name, tensor] : net->named_tensors()) copy[name] = tensor.detach().clone();
  return copy;
}

// Local backbone features of `images` sampled training images, for NetVLAD's k-means initialisation.
platform::Result<torch::Tensor> sample_local_features(Prepared& p, int images, std::mt19937_64& rng) {
  torch::NoGradGuard no_grad;
  std::vector<ImageRef> refs;
  for (const auto& pair : p.train.pairs) refs.push_back(pair.query);
  std::shuffle(refs.begin(), refs.end(), rng);
  refs.resize(std::min<std::size_t>(refs.size(), static_cast<std::size_t>(images)));
  std::vector<torch::Tensor> features;
  for (std::size_t i = 0; i < refs.size(); i += 16) {
    std::vector<ImageRef> chunk(refs.begin() + i, refs.begin() + std::min(refs.size(), i + 16));
    auto batch = load_batch(*p.cache, p.train, chunk);
    if (!batch) return batch.error();
    torch::Tensor f = p.net->backbone(*batch);  // [B, D, H, W]
    features.push_back(f.permute({0, 2, 3, 1}).reshape({-1, f.size(1)}));
  }
  torch::Tensor all = torch::cat(features);
  const int64_t keep = std::min<int64_t>(all.size(0), 200000);  // 1000 images at 224 (14 x 14 each)
  return all.index_select(0, torch::randperm(all.size(0)).slice(0, 0, keep));
}

struct TripletScore {
  double loss = 0;
  double accuracy = 0;
};

// `seeds`: one per image (anchors, positives, negatives) to augment them, or none.
platform::Result<TripletScore> triplet_step(Prepared& p, const Dataset& dataset,
                                            const std::vector<const DatasetTriplet*>& batch, double margin,
                                            torch::optim::Optimizer* optimizer,
                                            const std::vector<std::uint64_t>& seeds = {}) {
  std::vector<ImageRef> refs;
  for (const DatasetTriplet* t : batch) refs.push_back(dataset.pairs[t->pair].query);
  for (const DatasetTriplet* t : batch) refs.push_back(dataset.pairs[t->pair].positive);
  for (const DatasetTriplet* t : batch) refs.push_back(t->negative);
  auto images = load_batch(*p.cache, dataset, refs, p.augment, seeds);
  if (!images) return images.error();
  const TripletLoss t = triplet_loss(p.net->encode(*images), margin);
  if (optimizer != nullptr) {
    optimizer->zero_grad();
    t.loss.backward();
    optimizer->step();
  }
  return TripletScore{t.loss.item<double>(), t.accuracy.item<double>()};
}

// Steps per epoch, learning-rate decay, early stopping on the validation loss and the time budget:
// the schedule both training loops follow.
class EpochSchedule {
 public:
  EpochSchedule(const TrainOptions& options, TorchNetwork& net, torch::optim::Adam& optimizer)
      : options_(options), net_(net), optimizer_(optimizer), lr_(options.lr), best_(snapshot(net)) {}

  std::size_t steps(std::size_t items) const {
    std::size_t n = (items + options_.batch - 1) / options_.batch;
    if (options_.max_steps_per_epoch > 0) n = std::min<std::size_t>(n, options_.max_steps_per_epoch);
    return n;
  }
  double lr() const { return lr_; }
  double best_loss() const { return best_loss_; }
  const std::map<std::string, torch::Tensor>& best() const { return best_; }

  // After an epoch's validation: keeps the best weights, decays the learning rate; false = stop.
  bool end_epoch(double val_loss) {
    auto log = platform::logger("train");
    if (val_loss < best_loss_) {
      best_loss_ = val_loss;
      best_ = snapshot(net_);
      stale_ = 0;
    } else if (++stale_ >= options_.patience) {
      log->info("early stop: no better validation loss for {} epochs", stale_);
      return false;
    }
    lr_ *= options_.lr_decay;
    for (auto& group : optimizer_.param_groups()) static_cast<torch::optim::AdamOptions&>(group.options()).lr(lr_);
    if (out_of_time()) {
      log->info("time budget of {} minutes reached", options_.max_minutes);
      return false;
    }
    return true;
  }
  // What a checkpoint keeps of the schedule, and restores.
  int stale() const { return stale_; }
  void restore(double lr, double best_loss, int stale, std::map<std::string, torch::Tensor> best) {
    lr_ = lr;
    best_loss_ = best_loss;
    stale_ = stale;
    best_ = std::move(best);
    for (auto& group : optimizer_.param_groups())
      static_cast<torch::optim::AdamOptions&>(group.options()).lr(lr_);
  }
  // Checked between steps too, so an epoch longer than the budget ends (and is validated) in time.
  bool out_of_time() const { return options_.max_minutes > 0 && minutes_since(start_) > options_.max_minutes; }
  double minutes() const { return minutes_since(start_); }

 private:
  const TrainOptions& options_;
  TorchNetwork& net_;
  torch::optim::Adam& optimizer_;
  double lr_;
  double best_loss_ = std::numeric_limits<double>::infinity();
  std::map<std::string, torch::Tensor> best_;
  int stale_ = 0;
  Clock::time_point start_ = Clock::now();
};

// A run's state after an epoch (docs/training.md, "Checkpoints and --resume"): the weights, Adam's
// moments, the schedule (learning rate, best loss and weights, epochs without improvement), the
// sampling generator and the sample order, so the next epoch is the one the uninterrupted run would
// have had. Written atomically; a torch archive.
std::string checkpoint_path(const TrainOptions& options) {
  return options.checkpoint.empty() ? options.out + ".checkpoint" : options.checkpoint;
}

platform::Status write_checkpoint(const TrainOptions& options, TorchNetwork& net,
                                  torch::optim::Adam& optimizer, const EpochSchedule& schedule, int epoch,
                                  const std::mt19937_64& rng, const std::vector<std::int64_t>& order) {
  torch::serialize::OutputArchive archive;
  torch::serialize::OutputArchive weights;
  for (const auto& [name, tensor] : net->named_tensors()) weights.write(name, tensor.detach());
  archive.write("weights", weights);
  torch::serialize::OutputArchive best;
  for (const auto& [name, tensor] : schedule.best()) best.write(name, tensor);
  archive.write("best", best);
  torch::serialize::OutputArchive adam;
  optimizer.save(adam);
  archive.write("adam", adam);
  std::ostringstream generator;
  generator << rng;
  archive.write("generator", c10::IValue(generator.str()));
  archive.write("order", torch::tensor(order, torch::kInt64));
  archive.write("epoch", c10::IValue(static_cast<int64_t>(epoch)));
  archive.write("lr", c10::IValue(schedule.lr()));
  archive.write("best_loss", c10::IValue(schedule.best_loss()));
  archive.write("stale", c10::IValue(static_cast<int64_t>(schedule.stale())));
  archive.write("network", c10::IValue(options.network));
  std::ostringstream bytes;
  archive.save_to(bytes);
  return platform::write_file_atomically(checkpoint_path(options), bytes.str());
}

// Restores what write_checkpoint() wrote into a freshly prepared run; returns the epochs it had done.
platform::Result<int> read_checkpoint(const TrainOptions& options, TorchNetwork& net,
                                      torch::optim::Adam& optimizer, EpochSchedule& schedule,
                                      std::mt19937_64& rng, std::vector<std::int64_t>& order) {
  const std::string path = checkpoint_path(options);
  try {
    torch::serialize::InputArchive archive;
    archive.load_from(path);
    c10::IValue value;
    archive.read("network", value);
    if (value.toStringRef() != options.network) {
      return make_error("{}: a checkpoint of network {}, not --network {}", path, value.toStringRef(),
                        options.network);
    }
    torch::serialize::InputArchive weights;
    archive.read("weights", weights);
    {
      torch::NoGradGuard no_grad;
      for (const auto& [name, tensor] : net->named_tensors()) {
        torch::Tensor stored;
        weights.read(name, stored);
        torch::Tensor target = tensor;  // a handle on the network's own storage
        target.copy_(stored);
      }
    }
    torch::serialize::InputArchive best_archive;
    archive.read("best", best_archive);
    std::map<std::string, torch::Tensor> best;
    for (const auto& [name, tensor] : net->named_tensors()) {
      torch::Tensor stored;
      best_archive.read(name, stored);
      best[name] = stored;
    }
    torch::serialize::InputArchive adam;
    archive.read("adam", adam);
    optimizer.load(adam);
    archive.read("generator", value);
    std::istringstream generator(value.toStringRef());
    generator >> rng;
    torch::Tensor stored_order;
    archive.read("order", stored_order);
    if (stored_order.numel() != static_cast<int64_t>(order.size())) {
      return make_error("{}: a checkpoint of {} training samples, the dataset has {}", path,
                        stored_order.numel(), order.size());
    }
    for (std::size_t i = 0; i < order.size(); ++i)
      order[i] = stored_order[static_cast<int64_t>(i)].item<int64_t>();
    archive.read("epoch", value);
    const int epoch = static_cast<int>(value.toInt());
    c10::IValue lr, best_loss, stale;
    archive.read("lr", lr);
    archive.read("best_loss", best_loss);
    archive.read("stale", stale);
    schedule.restore(lr.toDouble(), best_loss.toDouble(), static_cast<int>(stale.toInt()), std::move(best));
    return epoch;
  } catch (const c10::Error& e) {
    return make_error("{}: not a readable training checkpoint: {}", path, e.what_without_backtrace());
  }
}

// 1, or with --resume the epoch after the checkpoint's (the run's state restored from it).
platform::Result<int> first_epoch(const TrainOptions& options, TorchNetwork& net,
                                  torch::optim::Adam& optimizer, EpochSchedule& schedule,
                                  std::mt19937_64& rng, std::vector<std::int64_t>& order) {
  if (!options.resume) return 1;
  auto done = read_checkpoint(options, net, optimizer, schedule, rng, order);
  if (!done) return done.error();
  platform::logger("train")->info("resumed from {} after epoch {}", checkpoint_path(options), *done);
  return *done + 1;
}

}  // namespace

platform::Status train_place(const TrainOptions& options) {
  auto log = platform::logger("train");
  auto prepared = prepare(options);
  if (!prepared) return prepared.error();
  Prepared& p = *prepared;
  if (p.network.head_kind == models::HeadKind::kPoseRegressor) {
    return make_error("--network {}: place training needs a netvlad, fc or fcnorm network", options.network);
  }
  if (p.train.triplets.empty() || p.val.triplets.empty()) {
    return make_error("{}: no triplets to train or validate on", p.train.triplets.empty() ? options.data : options.val);
  }
  std::mt19937_64 rng(options.seed);
  if (p.network.netvlad() != nullptr && !options.resume) {
    auto features = sample_local_features(p, options.kmeans_images, rng);
    if (!features) return features.error();
    p.net->init_netvlad_from_features(*features, options.seed);
    log->info("NetVLAD centroids initialised by k-means over {} local features", features->size(0));
  }
  torch::optim::Adam optimizer(trainable_parameters(p.net, options.freeze_backbone), torch::optim::AdamOptions(options.lr));
  std::vector<std::int64_t> order(p.train.triplets.size());
  std::iota(order.begin(), order.end(), 0);
  EpochSchedule schedule(options, p.net, optimizer);
  auto first = first_epoch(options, p.net, optimizer, schedule, rng, order);
  if (!first) return first.error();
  const int first_epoch = *first;
  const std::string metrics_path = options.metrics.empty() ? options.out + ".metrics.csv" : options.metrics;
  std::ofstream metrics(metrics_path, options.resume ? std::ios::app : std::ios::trunc);
  if (!options.resume) metrics << "epoch,train_loss,val_loss,val_triplet_accuracy,lr,minutes\n";

  for (int epoch = first_epoch; epoch <= options.epochs; ++epoch) {
    std::shuffle(order.begin(), order.end(), rng);
    const std::size_t steps = schedule.steps(order.size());
    p.net->train();
    double sum = 0;
    std::size_t done = 0;  // steps taken: fewer than `steps` when the time budget ends the epoch early
    for (std::size_t s = 0; s < steps && !schedule.out_of_time(); ++s, ++done) {
      std::vector<const DatasetTriplet*> batch;
      for (std::size_t i = s * options.batch; i < std::min(order.size(), (s + 1) * options.batch); ++i) {
        batch.push_back(&p.train.triplets[static_cast<std::size_t>(order[i])]);
      }
      // Anchor, positive and negative each get their own draw: a revisit is seen in other light.
      const auto seeds = augment_seeds(options, p.augment, epoch, s * options.batch, batch.size(), 3);
      auto score = triplet_step(p, p.train, batch, options.margin, &optimizer, seeds);
      if (!score) return score.error();
      sum += score->loss;
      if (s % 5 == 0 || s + 1 == steps) progress(epoch, s + 1, steps, sum / (s + 1));
    }
    p.net->eval();
    torch::NoGradGuard no_grad;
    TripletScore val;
    std::size_t counted = 0;
    for (std::size_t i = 0; i < p.val.triplets.size(); i += 16) {
      std::vector<const DatasetTriplet*> batch;
      for (std::size_t j = i; j < std::min(p.val.triplets.size(), i + 16); ++j) batch.push_back(&p.val.triplets[j]);
      auto score = triplet_step(p, p.val, batch, options.margin, nullptr);
      if (!score) return score.error();
      val.loss += score->loss * batch.size();
      val.accuracy += score->accuracy * batch.size();
      counted += batch.size();
    }
    val.loss /= counted;
    val.accuracy /= counted;
    const double train_loss = sum / std::max<std::size_t>(done, 1);
    log->info("epoch {}: train loss {:.4f}, validation loss {:.4f}, triplet accuracy {:.3f}, lr {:.2e}", epoch,
              train_loss, val.loss, val.accuracy, schedule.lr());
    metrics << fmt::format("{},{:.6f},{:.6f},{:.4f},{:.3e},{:.2f}\n", epoch, train_loss, val.loss, val.accuracy,
                           schedule.lr(), schedule.minutes());
    metrics.flush();
    const bool go_on = schedule.end_epoch(val.loss);
    if (auto s = write_checkpoint(options, p.net, optimizer, schedule, epoch, rng, order); !s) return s;
    if (!go_on) break;
  }
  if (auto s = save(options, p, std::nullopt, schedule.best()); !s) return s;
  log->info("wrote {} (best validation loss {:.4f}); metrics in {}", options.out, schedule.best_loss(), metrics_path);
  return {};
}

platform::Status train_pose(const TrainOptions& options) {
  auto log = platform::logger("train");
  // Photometric only: the target is the relative pose of the two images, which a crop or a
  // rotation of either would change without the target changing with it.
  if (auto augmentation = augment_options(options.augment); augmentation && augmentation->geometric) {
    return make_error(
        "--augment {}: a cropped or rotated image no longer matches the pose regressor's target; "
        "use --augment photometric",
        options.augment);
  }
  auto prepared = prepare(options);
  if (!prepared) return prepared.error();
  Prepared& p = *prepared;
  if (p.network.head_kind != models::HeadKind::kPoseRegressor) {
    return make_error("--network {}: pose training needs a pose_regressor network", options.network);
  }
  if (p.train.pairs.empty() || p.val.pairs.empty()) {
    return make_error("{}: no pairs to train or validate on", p.train.pairs.empty() ? options.data : options.val);
  }
  // Min-max ranges of the training targets (paper Eq. 6), stored in the model and inverted at inference.
  models::PoseScaling scaling;
  scaling.min.fill(std::numeric_limits<double>::infinity());
  scaling.max.fill(-std::numeric_limits<double>::infinity());
  for (const auto& pair : p.train.pairs) {
    const models::PoseVector v = models::pose_to_vector(pair.T_query_positive);
    for (int k = 0; k < 7; ++k) {
      scaling.min[k] = std::min(scaling.min[k], v[k]);
      scaling.max[k] = std::max(scaling.max[k], v[k]);
    }
  }
  for (int k = 0; k < 7; ++k) {
    if (scaling.max[k] - scaling.min[k] < 1e-6) scaling.max[k] = scaling.min[k] + 1e-6;  // a constant component
  }
  auto targets = [&](const Dataset& d, const std::vector<std::size_t>& idx) {
    torch::Tensor t = torch::empty({static_cast<int64_t>(idx.size()), 7});
    for (std::size_t i = 0; i < idx.size(); ++i) {
      const models::PoseVector s = models::scale_pose(scaling, models::pose_to_vector(d.pairs[idx[i]].T_query_positive));
      for (int k = 0; k < 7; ++k) t[static_cast<int64_t>(i)][k] = s[k];
    }
    return t;
  };
  auto forward = [&](const Dataset& d, const std::vector<std::size_t>& idx,
                     const std::vector<std::uint64_t>& seeds = {}) -> platform::Result<torch::Tensor> {
    std::vector<ImageRef> refs;
    for (std::size_t i : idx) refs.push_back(d.pairs[i].query);
    for (std::size_t i : idx) refs.push_back(d.pairs[i].positive);
    auto images = load_batch(*p.cache, d, refs, p.augment, seeds);
    if (!images) return images.error();
    const int64_t b = static_cast<int64_t>(idx.size());
    torch::Tensor branches = p.net->branch(*images);
    return p.net->regress(branches.slice(0, 0, b), branches.slice(0, b, 2 * b));
  };

  std::mt19937_64 rng(options.seed);
  torch::optim::Adam optimizer(trainable_parameters(p.net, options.freeze_backbone), torch::optim::AdamOptions(options.lr));
  const std::string metrics_path = options.metrics.empty() ? options.out + ".metrics.csv" : options.metrics;
  std::vector<std::int64_t> order(p.train.pairs.size());
  std::iota(order.begin(), order.end(), 0);
  EpochSchedule schedule(options, p.net, optimizer);
  auto first = first_epoch(options, p.net, optimizer, schedule, rng, order);
  if (!first) return first.error();
  const int first_epoch = *first;
  std::ofstream metrics(metrics_path, options.resume ? std::ios::app : std::ios::trunc);
  if (!options.resume) metrics << "epoch,train_mse,val_mse,val_translation_m,val_rotation_deg,lr,minutes\n";
  for (int epoch = first_epoch; epoch <= options.epochs; ++epoch) {
    std::shuffle(order.begin(), order.end(), rng);
    const std::size_t steps = schedule.steps(order.size());
    p.net->train();
    double sum = 0;
    std::size_t done = 0;  // steps taken: fewer than `steps` when the time budget ends the epoch early
    for (std::size_t s = 0; s < steps && !schedule.out_of_time(); ++s, ++done) {
      std::vector<std::size_t> idx;
      for (std::size_t i = s * options.batch; i < std::min(order.size(), (s + 1) * options.batch); ++i) {
        idx.push_back(static_cast<std::size_t>(order[i]));
      }
      // Query and positive each get their own photometric draw.
      auto predicted =
          forward(p.train, idx, augment_seeds(options, p.augment, epoch, s * options.batch, idx.size(), 2));
      if (!predicted) return predicted.error();
      torch::Tensor loss = torch::mse_loss(*predicted, targets(p.train, idx));  // paper Eq. 7
      optimizer.zero_grad();
      loss.backward();
      optimizer.step();
      sum += loss.item<double>();
      if (s % 5 == 0 || s + 1 == steps) progress(epoch, s + 1, steps, sum / (s + 1));
    }
    p.net->eval();
    torch::NoGradGuard no_grad;
    double val_mse = 0;
    double t_err = 0;
    double r_err = 0;
    for (std::size_t i = 0; i < p.val.pairs.size(); i += 16) {
      std::vector<std::size_t> idx;
      for (std::size_t j = i; j < std::min(p.val.pairs.size(), i + 16); ++j) idx.push_back(j);
      auto predicted = forward(p.val, idx);
      if (!predicted) return predicted.error();
      val_mse += torch::mse_loss(*predicted, targets(p.val, idx)).item<double>() * idx.size();
      for (std::size_t k = 0; k < idx.size(); ++k) {
        std::array<float, 7> out{};
        for (int c = 0; c < 7; ++c) out[c] = (*predicted)[static_cast<int64_t>(k)][c].item<float>();
        auto pose = models::pose_from_outputs(scaling, out);
        const platform::Pose& truth = p.val.pairs[idx[k]].T_query_positive;
        if (!pose) continue;
        t_err += (pose->t - truth.t).norm();
        r_err += platform::rotation_angle(pose->q, truth.q) * 180.0 / M_PI;
      }
    }
    const double n = static_cast<double>(p.val.pairs.size());
    val_mse /= n;
    const double train_mse = sum / std::max<std::size_t>(done, 1);
    log->info("epoch {}: train MSE {:.5f}, validation MSE {:.5f}, error {:.2f} m {:.2f}°, lr {:.2e}", epoch, train_mse,
              val_mse, t_err / n, r_err / n, schedule.lr());
    metrics << fmt::format("{},{:.6f},{:.6f},{:.4f},{:.4f},{:.3e},{:.2f}\n", epoch, train_mse, val_mse, t_err / n,
                           r_err / n, schedule.lr(), schedule.minutes());
    metrics.flush();
    const bool go_on = schedule.end_epoch(val_mse);
    if (auto s = write_checkpoint(options, p.net, optimizer, schedule, epoch, rng, order); !s) return s;
    if (!go_on) break;
  }
  if (auto s = save(options, p, scaling, schedule.best()); !s) return s;
  log->info("wrote {} (best validation MSE {:.5f}); metrics in {}", options.out, schedule.best_loss(), metrics_path);
  return {};
}

}  // namespace retrace::tools::train
