add_library(blindspot_initial
  astar.cc
  bspline_optimizer.cc
  ego_planner.cc
  guide_speed_profile.cc
  initial_planner.cc
  plan_error.cc
)
target_include_directories(blindspot_initial PUBLIC ${PROJECT_SOURCE_DIR})
target_include_directories(blindspot_initial SYSTEM PRIVATE ${LBFGSPP_INCLUDE_DIR})
target_link_libraries(blindspot_initial
  PUBLIC blindspot_map blindspot_trajectory absl::status absl::statusor
         absl::strings absl::cord)
