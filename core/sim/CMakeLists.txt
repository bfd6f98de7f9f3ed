add_library(blindspot_sim
  depth_camera.cc
  flight.cc
  map_truth.cc
  planner_backend.cc
  report.cc
  scenario.cc
  session_backend.cc
  svg_plot.cc
  vehicle_model.cc
  world.cc
)
target_include_directories(blindspot_sim PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_sim
  PUBLIC blindspot_sim_proto blindspot_session blindspot_map
         blindspot_trajectory blindspot_octomap Eigen3::Eigen absl::status
         absl::statusor absl::strings absl::str_format)
