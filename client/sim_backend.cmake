# The simulator's remote backend (client/sim_backend.h): blindspot-sim
# --server flies its trials through a server with it.
if(TARGET blindspot_client AND TARGET blindspot_convert)
  add_library(blindspot_sim_remote ${CMAKE_CURRENT_SOURCE_DIR}/sim_backend.cc)
  target_include_directories(blindspot_sim_remote PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(blindspot_sim_remote
    PUBLIC blindspot_sim blindspot_client blindspot_convert absl::status
           absl::statusor absl::time
    PRIVATE absl::strings)
endif()
