# Client side: the C++ client library, the CLI, the simulator's remote
# backend and (later) the load generator.
include(${CMAKE_CURRENT_SOURCE_DIR}/client.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/sim_backend.cmake OPTIONAL)
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/python/CMakeLists.txt)
  add_subdirectory(python)
endif()
include(${CMAKE_CURRENT_SOURCE_DIR}/load.cmake OPTIONAL)
