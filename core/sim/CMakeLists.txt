add_library(blindspot_sim
  scenario.cc
)
target_include_directories(blindspot_sim PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_sim
  PUBLIC blindspot_sim_proto blindspot_map blindspot_trajectory Eigen3::Eigen
         absl::status absl::statusor absl::strings)
