# build/bin/blindspot-plan: the Quick start's main job for now; plans through
# a scenario world whose map is known and prints the trajectory.
add_executable(blindspot-plan plan_demo.cc)
target_link_libraries(blindspot-plan PRIVATE
  blindspot_sim blindspot_initial absl::flags absl::flags_parse)

# build/bin/blindspot-sim: the closed-loop simulator (docs/SCENARIOS.md).
add_executable(blindspot-sim sim_main.cc)
target_link_libraries(blindspot-sim PRIVATE blindspot_sim absl::flags
  absl::flags_parse absl::strings)
# --server flies through a blindspot server (client/sim_backend.h) when the
# client side is built.
if(TARGET blindspot_sim_remote)
  target_link_libraries(blindspot-sim PRIVATE blindspot_sim_remote)
  target_compile_definitions(blindspot-sim PRIVATE BLINDSPOT_HAVE_SIM_REMOTE=1)
endif()
