include(GoogleTest)

# blindspot_add_test(NAME SOURCES ... LIBS ...): one gtest binary, its tests
# registered with ctest one by one.
function(blindspot_add_test name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gtest_main GTest::gmock)
  target_compile_definitions(${name} PRIVATE
    BLINDSPOT_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    BLINDSPOT_MAPS_DIR="${PROJECT_SOURCE_DIR}/data/maps")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)
endfunction()

blindspot_add_test(map_test
  SOURCES map/occupancy_map_test.cc map/pending_write_backs_test.cc
          map/octree_leaf_writer_test.cc
  LIBS blindspot_map)

blindspot_add_test(trajectory_test
  SOURCES trajectory/uniform_bspline_test.cc trajectory/polynomial7_test.cc
          trajectory/piecewise_trajectory_test.cc trajectory/analysis_test.cc
  LIBS blindspot_trajectory)

blindspot_add_test(initial_test
  SOURCES initial/astar_test.cc initial/guide_speed_profile_test.cc
          initial/initial_planner_test.cc
  LIBS blindspot_initial)

blindspot_add_test(detection_test
  SOURCES occlusion/detection_test.cc
  LIBS blindspot_occlusion)

blindspot_add_test(blind_motion_test
  SOURCES occlusion/blind_motion_test.cc
  LIBS blindspot_occlusion)

blindspot_add_test(candidates_test
  SOURCES occlusion/candidates_test.cc
  LIBS blindspot_occlusion)

blindspot_add_test(switching_test
  SOURCES occlusion/switching_test.cc
  LIBS blindspot_occlusion)

blindspot_add_test(session_test
  SOURCES session/vehicle_session_test.cc
  LIBS blindspot_session)

blindspot_add_test(sim_test
  SOURCES sim/world_test.cc sim/depth_camera_test.cc sim/svg_plot_test.cc
          sim/map_truth_test.cc
          sim/vehicle_model_test.cc
  LIBS blindspot_sim)

blindspot_add_test(flight_test
  SOURCES sim/flight_test.cc sim/flight_loop_test.cc
  LIBS blindspot_sim)

# Service-side suites, one file per area (each owned by its module).
include(${CMAKE_CURRENT_SOURCE_DIR}/convert/convert_tests.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/server/server_tests.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/server/persistence_tests.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/server/metrics_tests.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/server/tls_tests.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/client/client_tests.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/client/sim_backend_tests.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/client/python_tests.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/deploy/deploy_tests.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/client/load_tests.cmake OPTIONAL)

blindspot_add_test(ego_planner_test
  SOURCES initial/ego_planner_test.cc
  LIBS blindspot_initial)

blindspot_add_test(ego_fsm_test
  SOURCES session/ego_fsm_test.cc
  LIBS blindspot_session)

# The Debian packages (cmake/Packaging.cmake): cpack into a temporary
# directory, contents and dependencies, the systemd unit, and the unpacked
# server, CLI and Python client together. Needs the whole build (the
# packages hold every program) and the Python stubs.
if(TARGET blindspot-server AND TARGET blindspot_python_stubs)
  add_test(NAME debian_packages_test
    COMMAND ${PROJECT_SOURCE_DIR}/tests/packaging/test_packages.sh
            ${CMAKE_BINARY_DIR})
  set_tests_properties(debian_packages_test PROPERTIES TIMEOUT 300)
endif()
