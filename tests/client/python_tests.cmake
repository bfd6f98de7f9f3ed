# The Python client (client/python): pytest suites run by ctest with
# Debian's /usr/bin/python3 (python3-grpcio, python3-protobuf,
# python3-pytest; the python3 first on PATH cannot import grpc).
#   python_client_unit_test: sample_trajectory() on hand-made
#     trajectories and PlannerClient on fake stubs (header, timeout,
#     retries); needs only the generated stubs.
#   python_client_test: the whole suite, including the real server process
#     (BLINDSPOT_SERVER) and the example script.
# No .pytest_cache or __pycache__ is written into the source tree.
set(_blindspot_py_env
  "PYTHONPATH=${CMAKE_BINARY_DIR}/python:${PROJECT_SOURCE_DIR}/client/python"
  "PYTHONDONTWRITEBYTECODE=1")

if(TARGET blindspot_python_stubs)
  add_test(NAME python_client_unit_test
    COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
            ${PROJECT_SOURCE_DIR}/client/python/tests/test_trajectory.py
            ${PROJECT_SOURCE_DIR}/client/python/tests/test_client_unit.py
    WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
  set_tests_properties(python_client_unit_test PROPERTIES
    ENVIRONMENT "${_blindspot_py_env}"
    TIMEOUT 60)
endif()

if(TARGET blindspot-server AND TARGET blindspot_python_stubs)
  add_test(NAME python_client_test
    COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
            ${PROJECT_SOURCE_DIR}/client/python/tests
    WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
  set_tests_properties(python_client_test PROPERTIES
    ENVIRONMENT "${_blindspot_py_env};BLINDSPOT_SERVER=$<TARGET_FILE:blindspot-server>"
    TIMEOUT 120)
endif()
