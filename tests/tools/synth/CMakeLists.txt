retrace_test(synth_world_test SOURCES synth_world_test.cpp LIBS retrace_synth)
target_compile_definitions(synth_world_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
retrace_test(synth_render_test SOURCES synth_render_test.cpp LIBS retrace_synth opencv_imgproc)
retrace_test(synth_cli_test SOURCES synth_cli_test.cpp LIBS retrace_synth opencv_imgproc opencv_calib3d)
