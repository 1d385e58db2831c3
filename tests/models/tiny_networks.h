// Small networks of every family, so model-file and engine tests run in milliseconds.
#pragma once

#include <string>
#include <vector>

#include "models/network.h"

namespace retrace::models::testing {

inline BackboneSpec tiny_backbone(bool last_relu, bool last_pool) {
  BackboneSpec b;
  b.input_channels = 3;
  b.input_height = 12;
  b.input_width = 10;
  b.blocks = {{1, 4}, {2, 6}};
  b.relu_after_last_conv = last_relu;
  b.pool_after_last_block = last_pool;
  return b;
}

// MobileNetV2 at width 0.35, blocks 0-2 (block_2 has a shortcut add) on a 20x18 input: the odd
// 9-wide map before block_1's stride-2 depthwise conv pads on both sides, the even ones only after.
inline BackboneSpec tiny_mobilenet_backbone() {
  BackboneSpec b;
  b.family = "mobilenetv2";
  b.input_channels = 3;
  b.input_height = 20;
  b.input_width = 18;
  b.width_multiplier = 0.35;
  b.depth = 3;
  return b;
}

inline NetworkDescription tiny_netvlad(int output_dim = 5) {
  NetworkDescription n;
  n.name = "tiny-netvlad";
  n.head_kind = HeadKind::kNetvlad;
  n.backbone = tiny_backbone(false, false);
  NetVladHead h;
  h.clusters = 3;
  h.dim = 6;
  h.output_dim = output_dim;
  n.head = h;
  return n;
}

inline NetworkDescription tiny_fc(bool norm) {
  NetworkDescription n;
  n.name = norm ? "tiny-fcnorm" : "tiny-fc";
  n.head_kind = norm ? HeadKind::kFcnorm : HeadKind::kFc;
  n.backbone = tiny_backbone(true, true);
  FcHead h;
  h.layers = {{8, Activation::kRelu, 0.01F, 0.5F}, {5, Activation::kRelu, 0.01F, 0.5F}};
  n.head = h;
  return n;
}

// NetVLAD on the tiny MobileNetV2 (8 channels at 5x5).
inline NetworkDescription tiny_mobilenet_netvlad() {
  NetworkDescription n = tiny_netvlad(5);
  n.name = "tiny-mobilenet-netvlad";
  n.backbone = tiny_mobilenet_backbone();
  std::get<NetVladHead>(n.head).dim = 8;
  return n;
}

inline NetworkDescription tiny_pose(Vectorisation v = Vectorisation::kFlatten) {
  NetworkDescription n;
  n.name = "tiny-pose";
  n.head_kind = HeadKind::kPoseRegressor;
  n.backbone = tiny_backbone(true, true);
  PoseRegressorHead h;
  h.vectorisation = v;
  h.layers = {{9, Activation::kLeakyRelu, 0.1F, 0.5F},
              {6, Activation::kLeakyRelu, 0.1F, 0.5F},
              {7, Activation::kNone, 0.01F, 0.0F}};
  n.head = h;
  return n;
}

// A network with the label a test prints for it.
struct NamedNetwork {
  std::string label;
  NetworkDescription network;
};

// One tiny network of each head kind and variant an engine must handle: NetVLAD with and without
// projection or input normalisation, fc, fcnorm, the pose regressor with both vectorisations, and
// NetVLAD and the regressor on a MobileNetV2 backbone (strides, depthwise convs, ReLU6, adds).
inline std::vector<NamedNetwork> tiny_networks_of_every_kind() {
  NetworkDescription unnormalised = tiny_netvlad(5);
  std::get<NetVladHead>(unnormalised.head).normalize_input = false;
  NetworkDescription mobilenet_pose = tiny_pose(Vectorisation::kFlatten);
  mobilenet_pose.name = "tiny-mobilenet-pose";
  mobilenet_pose.backbone = tiny_mobilenet_backbone();
  return {{"tiny-netvlad", tiny_netvlad(5)},
          {"tiny-mobilenet-netvlad", tiny_mobilenet_netvlad()},
          {"tiny-mobilenet-pose", mobilenet_pose},
          {"tiny-netvlad-raw", tiny_netvlad(0)},
          {"tiny-netvlad-unnormalised", unnormalised},
          {"tiny-fc", tiny_fc(false)},
          {"tiny-fcnorm", tiny_fc(true)},
          {"tiny-pose-flatten", tiny_pose(Vectorisation::kFlatten)},
          {"tiny-pose-mean", tiny_pose(Vectorisation::kGlobalAverage)}};
}

}  // namespace retrace::models::testing
