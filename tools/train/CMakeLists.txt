# Training (libtorch). A separate binary, retrace-train, so the vehicle binary never links libtorch.
# dataset.cpp is built once, torch-free, as retrace_mined_dataset (tools/eval/CMakeLists.txt).
# augment.cpp needs no libtorch: its test links OpenCV only, not the trainer.
add_library(retrace_train_augment augment.cpp)
target_link_libraries(retrace_train_augment PUBLIC retrace_platform opencv_core PRIVATE opencv_imgproc)
add_library(retrace_train_lib torch_network.cpp trainer.cpp orb_vlad_trainer.cpp window_sweep.cpp)
target_link_libraries(retrace_train_lib PUBLIC retrace_models retrace_mined_dataset retrace_mine retrace_platform torch
  retrace_train_augment
  PRIVATE nlohmann_json::nlohmann_json opencv_imgcodecs)
execute_process(COMMAND git rev-parse --short HEAD WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}
  OUTPUT_VARIABLE RETRACE_GIT_COMMIT OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
if(NOT RETRACE_GIT_COMMIT)
  set(RETRACE_GIT_COMMIT "unknown")
endif()
target_compile_definitions(retrace_train_lib PRIVATE RETRACE_GIT_COMMIT="${RETRACE_GIT_COMMIT}"
  RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

add_executable(retrace-train train_main.cpp)
target_link_libraries(retrace-train PRIVATE retrace_train_lib CLI11::CLI11)
