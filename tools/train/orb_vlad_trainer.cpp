#include "tools/train/orb_vlad_trainer.h"

#include <set>

#include <fmt/format.h>
#include <opencv2/imgcodecs.hpp>

#include "platform/clock.h"
#include "platform/log.h"
#include "tools/train/dataset.h"

namespace retrace::tools::train {

platform::Status train_orb_vlad(const OrbVladTrainOptions& options) {
  auto log = platform::logger("train");
  auto dataset = read_dataset(options.data);
  if (!dataset) return dataset.error();
  // Every image the mined pairs and triplets use, once: the places the other baselines train on.
  std::set<ImageRef> refs;
  for (const DatasetPair& p : dataset->pairs) refs.insert({p.query, p.positive});
  for (const DatasetTriplet& t : dataset->triplets) refs.insert(t.negative);
  const std::vector<ImageRef> all(refs.begin(), refs.end());
  const std::size_t step = options.max_images > 0 && all.size() > static_cast<std::size_t>(options.max_images)
                               ? (all.size() + options.max_images - 1) / options.max_images
                               : 1;
  std::vector<cv::Mat> images;
  for (std::size_t i = 0; i < all.size(); i += step) {
    const ImageRef& ref = all[i];
    const std::string path = dataset->recordings[static_cast<std::size_t>(ref.recording)] + "/" + ref.file;
    cv::Mat image = cv::imread(path, cv::IMREAD_GRAYSCALE);
    if (image.empty()) return platform::make_error("{}: cannot read the image", path);
    images.push_back(std::move(image));
  }
  log->info("ORB-VLAD: learning {} words from the ORB descriptors of {} of the {} images of {}",
            options.vlad.clusters, images.size(), all.size(), options.data);
  auto model = models::orb_vlad::OrbVladModel::train(images, options.vlad, options.max_descriptors, options.seed);
  if (!model) return model.error();
  models::Provenance provenance;
  provenance.training_data = dataset->directory;
  provenance.command_line = options.command_line;
  provenance.git_commit = RETRACE_GIT_COMMIT;
  provenance.date = platform::utc_timestamp();
  if (auto s = model->write(options.out, provenance); !s) return s;
  log->info("wrote {} ({} words, descriptor of {} values)", options.out, options.vlad.clusters,
            model->descriptor_size());
  return {};
}

}  // namespace retrace::tools::train
