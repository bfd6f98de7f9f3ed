# The load generator (client/load/): the library blindspot_load and
# build/bin/blindspot-load. It flies the scenario's flights in-process
# ahead of the run (core/sim) and sends them with the gRPC callback API.
if(TARGET blindspot_client AND TARGET blindspot_convert AND TARGET blindspot_sim)
  add_library(blindspot_load
    ${CMAKE_CURRENT_SOURCE_DIR}/load/latency_stats.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/load/schedule.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/load/target.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/load/recorded_flight.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/load/grpc_fleet.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/load/load_generator.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/load/load_report.cc)
  target_include_directories(blindspot_load PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(blindspot_load
    PUBLIC blindspot_client blindspot_health_proto blindspot_api_proto
           blindspot_sim blindspot_session gRPC::grpc++ absl::status
           absl::statusor absl::synchronization absl::time
    PRIVATE blindspot_convert absl::strings absl::str_format)
  # The default --scenario is found from the source tree when the working
  # directory is elsewhere.
  target_compile_definitions(blindspot_load PRIVATE
    BLINDSPOT_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

  add_executable(blindspot-load ${CMAKE_CURRENT_SOURCE_DIR}/load/load_main.cc)
  target_link_libraries(blindspot-load PRIVATE blindspot_load absl::flags
    absl::flags_parse absl::flags_usage absl::strings)
endif()
