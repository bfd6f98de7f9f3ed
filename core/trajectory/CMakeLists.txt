add_library(blindspot_trajectory
  analysis.cc
  piecewise_trajectory.cc
  polynomial7.cc
  uniform_bspline.cc
)
target_include_directories(blindspot_trajectory PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_trajectory
  PUBLIC Eigen3::Eigen absl::status absl::statusor absl::strings)
