add_library(retrace_synth synth_command.cpp)
target_link_libraries(retrace_synth PUBLIC retrace_drivers retrace_platform CLI11::CLI11)
