add_executable(retrace main.cpp replay_command.cpp train_command.cpp)
target_link_libraries(retrace PRIVATE retrace_synth retrace_mine retrace_eval retrace_drivers retrace_platform CLI11::CLI11)
