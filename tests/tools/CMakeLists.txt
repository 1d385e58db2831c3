# tests of tools
add_subdirectory(mine)
add_subdirectory(synth)
add_subdirectory(eval)
add_subdirectory(vehicle)
add_subdirectory(bench)
if(RETRACE_TORCH_ENABLED)
  add_subdirectory(train)
endif()
