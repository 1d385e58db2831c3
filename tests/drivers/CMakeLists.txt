# tests of drivers
retrace_test(drivers_test
  SOURCES candump_test.cpp j1939_test.cpp odometry_test.cpp recording_test.cpp replay_test.cpp
  LIBS retrace_drivers)
