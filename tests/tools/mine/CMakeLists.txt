retrace_test(mine_test SOURCES mining_test.cpp LIBS retrace_mine opencv_imgproc)
retrace_test(mine_recording_test SOURCES mine_recording_test.cpp LIBS retrace_mine FOREST_SMALL)
