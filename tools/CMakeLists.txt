add_subdirectory(synth)
add_subdirectory(retrace)
