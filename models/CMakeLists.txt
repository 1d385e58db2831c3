# Models: network descriptions, the model file, inference engines. No libtorch here.
# Dependencies point down: models -> platform. OpenCV only for preprocessing (camera image ->
# float CHW) and the ORB-VLAD baseline (models/orb_vlad/); the engines take float tensors.
add_library(retrace_models
  json_util.cpp
  network.cpp
  backbone_graph.cpp
  pose_scaling.cpp
  model_file.cpp
  random_model.cpp
  engine.cpp
  preprocess.cpp
  reference/ops.cpp
  reference/reference_engine.cpp
  quantization.cpp
  int8/int8_engine.cpp
  int8/quantize.cpp
  orb_vlad/orb_vlad.cpp
  tfjs/tfjs_model.cpp
)
target_link_libraries(retrace_models
  PUBLIC retrace_platform Eigen3::Eigen nlohmann_json::nlohmann_json opencv_core
  PRIVATE opencv_imgproc opencv_features2d)

# The fast paths on oneDNN (models/onednn/), registered in engine.cpp as "onednn-fp32" and
# "int8-onednn".
if(RETRACE_DNNL_ENABLED)
  find_package(OpenMP REQUIRED)
  target_sources(retrace_models PRIVATE onednn/onednn_common.cpp onednn/onednn_fp32_engine.cpp
                                        onednn/onednn_int8_engine.cpp)
  target_link_libraries(retrace_models PRIVATE DNNL::dnnl OpenMP::OpenMP_CXX)
  target_compile_definitions(retrace_models PUBLIC RETRACE_DNNL_ENABLED=1)
endif()

# ONNX export/import (models/onnx/), a library of its own so only the tools that need it link protobuf.
if(RETRACE_ONNX_ENABLED)
  add_library(retrace_models_onnx onnx/onnx_model.cpp)
  target_link_libraries(retrace_models_onnx PUBLIC retrace_models PRIVATE onnx_proto protobuf::libprotobuf)
endif()

# Standalone (not a `retrace` subcommand) so training scripts can make a model file alone.
add_executable(retrace_random_model random_model_main.cpp)
target_link_libraries(retrace_random_model PRIVATE retrace_models CLI11::CLI11)
