# tests of tools
add_subdirectory(mine)
add_subdirectory(synth)
add_subdirectory(eval)
if(RETRACE_TORCH_ENABLED)
  add_subdirectory(train)
endif()
