add_library(blindspot_map
  occupancy_map.cc
  projective_integration.cc
  ray_casting.cc
  window_sync.cc
)
# The projective row kernels vectorize std::sqrt only without errno (no
# caller of this file reads errno), and RowFootprintsRaw's selects on floats
# only without trapping math (nothing here reads the floating-point
# exception flags; the values are IEEE's either way).
set_source_files_properties(projective_integration.cc
  PROPERTIES COMPILE_OPTIONS "-fno-math-errno;-fno-trapping-math")
target_include_directories(blindspot_map PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_map
  PUBLIC Eigen3::Eigen absl::status absl::statusor
         blindspot_octomap
  PRIVATE absl::strings)
