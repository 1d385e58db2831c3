# Models: network descriptions, the model file, inference engines. No libtorch here.
# Dependencies point down: models -> platform. OpenCV only for preprocessing (camera image ->
# float CHW); the engines take float tensors.
add_library(retrace_models
  json_util.cpp
  network.cpp
  pose_scaling.cpp
  model_file.cpp
  random_model.cpp
  preprocess.cpp
  reference/ops.cpp
  reference/reference_engine.cpp
)
target_link_libraries(retrace_models
  PUBLIC retrace_platform Eigen3::Eigen nlohmann_json::nlohmann_json opencv_core
  PRIVATE opencv_imgproc)

# Standalone (not a `retrace` subcommand) so training scripts can make a model file alone.
add_executable(retrace_random_model random_model_main.cpp)
target_link_libraries(retrace_random_model PRIVATE retrace_models CLI11::CLI11)
