// Small networks of every family, so model-file and engine tests run in milliseconds.
#pragma once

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

inline NetworkDescription tiny_netvlad(int output_dim = 5) {
  NetworkDescription n;
  n.name = "tiny-netvlad";
  n.head_kind = HeadKind::netvlad;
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
  n.head_kind = norm ? HeadKind::fcnorm : HeadKind::fc;
  n.backbone = tiny_backbone(true, true);
  FcHead h;
  h.layers = {{8, Activation::relu, 0.01F, 0.5F}, {5, Activation::relu, 0.01F, 0.5F}};
  n.head = h;
  return n;
}

inline NetworkDescription tiny_pose(Vectorisation v = Vectorisation::flatten) {
  NetworkDescription n;
  n.name = "tiny-pose";
  n.head_kind = HeadKind::pose_regressor;
  n.backbone = tiny_backbone(true, true);
  PoseRegressorHead h;
  h.vectorisation = v;
  h.layers = {{9, Activation::leaky_relu, 0.1F, 0.5F},
              {6, Activation::leaky_relu, 0.1F, 0.5F},
              {7, Activation::none, 0.01F, 0.0F}};
  n.head = h;
  return n;
}

}  // namespace retrace::models::testing
