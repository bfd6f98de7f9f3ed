# build/bin/blindspot-bench: run by hand, figures recorded in
# docs/BENCHMARKS.md (never timed inside tests).
add_executable(blindspot-bench
  map_bench.cc
  initial_bench.cc
  occlusion_bench.cc
)
target_link_libraries(blindspot-bench PRIVATE
  blindspot_map blindspot_initial blindspot_session blindspot_sim blindspot_octomap
  benchmark::benchmark_main)
target_compile_definitions(blindspot-bench PRIVATE
  BLINDSPOT_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# The flight replay needs the recorded flights of the load generator.
if(TARGET blindspot_load)
  target_sources(blindspot-bench PRIVATE flight_bench.cc)
  target_link_libraries(blindspot-bench PRIVATE blindspot_load blindspot_convert)
endif()
