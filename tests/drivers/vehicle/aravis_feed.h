// Images for Aravis' in-process fake camera: its fill-pattern callback copies them, in turn, into
// the buffers it streams, so a test knows what each delivered frame must show.
#pragma once

#include <atomic>
#include <cstdint>
#include <cstring>
#include <vector>

#include <arv.h>
#include <opencv2/core/mat.hpp>

namespace retrace::testing {

struct AravisFeed {
  std::vector<cv::Mat> images;  // 8-bit grey, the camera's region
  std::atomic<std::size_t> next{0};
};

inline void fill_from_feed(ArvBuffer* buffer, void* data, guint32, guint32, ArvPixelFormat) {
  auto* feed = static_cast<AravisFeed*>(data);
  const cv::Mat& image = feed->images[feed->next++ % feed->images.size()];
  // The callback gets the camera's region; the buffer was allocated with the payload the driver read
  // for that region (Aravis reports no received size to a fill pattern).
  std::size_t size = 0;
  auto* pixels = static_cast<std::uint8_t*>(const_cast<void*>(arv_buffer_get_image_data(buffer, &size)));
  if (arv_buffer_get_image_width(buffer) == image.cols && arv_buffer_get_image_height(buffer) == image.rows) {
    std::memcpy(pixels, image.data, image.total());
  }
}

// Makes the fake camera behind `camera` show `feed`'s images (an AravisOptions::on_open hook).
inline void feed_fake_camera(ArvCamera* camera, AravisFeed* feed) {
  auto* fake = arv_fake_device_get_fake_camera(ARV_FAKE_DEVICE(arv_camera_get_device(camera)));
  arv_fake_camera_set_fill_pattern(fake, fill_from_feed, feed);
}

}  // namespace retrace::testing
