add_library(blindspot_occlusion
  blind_motion.cc
  candidates.cc
  detection.cc
  occlusion_config.cc
  switching.cc
)
target_include_directories(blindspot_occlusion PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_occlusion
  PUBLIC blindspot_map blindspot_trajectory blindspot_initial absl::status
         absl::statusor absl::strings)
