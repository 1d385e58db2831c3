if(RETRACE_TOOLS)
  add_subdirectory(synth)
  add_subdirectory(mine)
  add_subdirectory(eval)
  add_subdirectory(quantize)
  add_subdirectory(bench)
else()
  # The vehicle build: `retrace replay` judges its loop closures against ground truth with
  # retrace_closure_truth (tools/eval, which needs retrace_mine); only what it links is built.
  add_subdirectory(mine EXCLUDE_FROM_ALL)
  add_subdirectory(eval EXCLUDE_FROM_ALL)
endif()
add_subdirectory(retrace)
if(RETRACE_TORCH_ENABLED)
  add_subdirectory(train)
endif()

# The plotting scripts are found through retrace_paths (tools/retrace/script_path.h): the installed
# share/retrace/plots, or the source tree for a binary run from its build folder.
target_link_libraries(retrace_mine PRIVATE retrace_paths)
target_link_libraries(retrace_eval PRIVATE retrace_paths)
if(RETRACE_TORCH_ENABLED)
  target_link_libraries(retrace_train_lib PRIVATE retrace_paths)
endif()
