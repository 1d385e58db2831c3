#include "models/onednn/onednn_common.h"

#include <algorithm>

#include <fmt/format.h>

#include "models/reference/ops.h"

namespace retrace::models::onednn::detail {

ConvWeights conv_weights(const BackboneLayer& l) {
  const dnnl::memory::dim k = l.kernel;
  const dnnl::memory::dim out = l.out.channels;
  const dnnl::memory::dim in = l.in.channels;
  if (l.groups == 1) return {{out, in, k, k}, dnnl::memory::format_tag::oihw};
  const dnnl::memory::dim g = l.groups;
  return {{g, out / g, in / g, k, k}, dnnl::memory::format_tag::goihw};
}

void append_activation(dnnl::post_ops& ops, Activation activation, float upper) {
  if (activation == Activation::kRelu) ops.append_eltwise(1.0F, dnnl::algorithm::eltwise_relu, 0.0F, 0.0F);
  if (activation == Activation::kRelu6) ops.append_eltwise(1.0F, dnnl::algorithm::eltwise_clip, 0.0F, upper);
}

void run(dnnl::stream& stream, const std::vector<Step>& steps) {
  for (const Step& step : steps) step.primitive.execute(stream, step.args);
  stream.wait();
}

void KernelLog::note(std::string_view what, const char* impl) {
  std::string entry = fmt::format("{}: {}", what, impl);
  if (std::find(entries_.begin(), entries_.end(), entry) == entries_.end()) entries_.push_back(std::move(entry));
}

std::string KernelLog::text() const {
  std::string text;
  for (const std::string& entry : entries_) text += "; " + entry;
  return text;
}

dnnl::memory to_layout(const dnnl::engine& engine, std::vector<Step>& steps, const dnnl::memory& current,
                       const dnnl::memory::desc& wanted, KernelLog& log) {
  if (current.get_desc() == wanted) return current;
  dnnl::memory out(wanted, engine);
  const dnnl::reorder::primitive_desc pd(current, out);
  log.note("reorder", pd.impl_info_str());
  steps.push_back({dnnl::reorder(pd), {{DNNL_ARG_FROM, current}, {DNNL_ARG_TO, out}}});
  return out;
}

void finish_vlad(std::span<float> v, std::span<const float> mass, std::span<const float> centroids, int dim) {
  const auto d = static_cast<std::size_t>(dim);
  for (std::size_t k = 0; k < mass.size(); ++k) {
    for (std::size_t j = 0; j < d; ++j) v[k * d + j] -= mass[k] * centroids[k * d + j];
    reference::l2_normalize(v.subspan(k * d, d));
  }
  reference::l2_normalize(v);
}

}  // namespace retrace::models::onednn::detail
