# Drift reduction of `retrace eval drift`: dead reckoning, ATE, and the pose graph. Ceres
# (libceres-dev) is optional: without it the command reports odometry alone and says so.
add_library(retrace_drift drift.cpp pose_graph.cpp)
target_link_libraries(retrace_drift PUBLIC retrace_drivers retrace_platform Eigen3::Eigen)
find_package(Ceres QUIET)
if(Ceres_FOUND)
  target_link_libraries(retrace_drift PRIVATE Ceres::ceres)
  target_compile_definitions(retrace_drift PRIVATE RETRACE_HAVE_CERES)
  message(STATUS "retrace: Ceres ${Ceres_VERSION} found, eval drift optimises the pose graph")
else()
  message(STATUS "retrace: Ceres not found, eval drift reports odometry only (apt-get install libceres-dev)")
endif()
