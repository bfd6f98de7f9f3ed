add_library(blindspot_map
  occupancy_map.cc
  projective_integration.cc
  ray_casting.cc
  window_sync.cc
)
# The projective row kernels vectorize std::sqrt only without errno (no
# caller of this file reads errno).
set_source_files_properties(projective_integration.cc
  PROPERTIES COMPILE_OPTIONS -fno-math-errno)
target_include_directories(blindspot_map PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_map
  PUBLIC Eigen3::Eigen absl::status absl::statusor
         blindspot_octomap
  PRIVATE absl::strings)
