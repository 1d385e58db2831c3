# The mined-dataset reader (docs/mining.md) without libtorch, so `retrace eval pose` can read pairs
# with the same code as retrace-train (which links this library too).
add_library(retrace_mined_dataset ${PROJECT_SOURCE_DIR}/tools/train/dataset.cpp)
target_link_libraries(retrace_mined_dataset PUBLIC retrace_models retrace_platform
  PRIVATE nlohmann_json::nlohmann_json opencv_imgcodecs opencv_imgproc)

add_subdirectory(drift)

# The one definition of a correct loop closure (closure_truth.h): `retrace replay`'s summary,
# `eval loop` and `eval place` link it. pipeline/events.h is used for its types only, header-only.
add_library(retrace_closure_truth closure_truth.cpp)
target_link_libraries(retrace_closure_truth PUBLIC retrace_mine retrace_drivers retrace_platform)

add_library(retrace_eval metrics.cpp place_eval.cpp eval_command.cpp
  eval_output.cpp pose_eval.cpp pose_command.cpp loop_eval.cpp loop_command.cpp drift_command.cpp
  report.cpp report_command.cpp)
target_link_libraries(retrace_eval PUBLIC retrace_closure_truth retrace_mine retrace_pipeline retrace_models retrace_drivers retrace_platform CLI11::CLI11
  retrace_mined_dataset retrace_drift  # pipeline/events.h is used for its types only, header-only
  PRIVATE nlohmann_json::nlohmann_json)
target_compile_definitions(retrace_eval PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
