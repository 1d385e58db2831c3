# tests of tools
add_subdirectory(mine)
add_subdirectory(synth)
if(RETRACE_TORCH_ENABLED)
  add_subdirectory(train)
endif()
