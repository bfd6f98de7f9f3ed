add_library(blindspot_map
  occupancy_map.cc
  projective_integration.cc
  ray_casting.cc
  window_sync.cc
)
target_include_directories(blindspot_map PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_map
  PUBLIC Eigen3::Eigen absl::status absl::statusor absl::flat_hash_map
         blindspot_octomap
  PRIVATE absl::strings)
