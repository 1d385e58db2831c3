retrace_test(mine_test SOURCES mining_test.cpp LIBS retrace_mine opencv_imgproc)
