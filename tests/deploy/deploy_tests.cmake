# Deployment tests (deploy/): included by tests/CMakeLists.txt.
#
#   haproxy_balancer_test: deploy/haproxy/haproxy.cfg on loopback, three
#     blindspot-server replicas behind one HAProxy (tests/deploy/
#     test_haproxy.py): vehicles stick to one replica, header-less planning
#     calls are refused, the gRPC health check needs SERVING, a killed
#     replica is marked down and new vehicles still work.
#
#   deploy_manifests_test: deploy/k8s and deploy/envoy parse as YAML and
#     hold what the deployment relies on, and deploy/Dockerfile's runtime
#     packages hold every shared library of the built server and CLI
#     (tests/deploy/test_manifests.py; skipped without python3-yaml). No
#     cluster, Envoy or container engine is involved.
#
# haproxy_balancer_test is registered only when HAProxy is installed
# (scripts/install-deps.sh installs the `haproxy` package) and the server
# and the Python stubs are built here. Both run with Debian's
# /usr/bin/python3 (python3-grpcio, python3-pytest, python3-yaml), like the
# Python client's tests. deploy/envoy, deploy/Dockerfile and deploy/k8s are
# checked as files only: no Envoy, container engine or cluster runs on the
# build machines.

add_test(NAME deploy_manifests_test
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
          ${PROJECT_SOURCE_DIR}/tests/deploy/test_manifests.py
  WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
set(_blindspot_manifests_env
  "PYTHONDONTWRITEBYTECODE=1;BLINDSPOT_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
if(TARGET blindspot-server AND TARGET blindspot-cli)
  # deploy/Dockerfile's runtime packages are checked against the binaries'
  # shared libraries (ldd, dpkg -S, apt-cache depends).
  string(APPEND _blindspot_manifests_env
    ";BLINDSPOT_SERVER=$<TARGET_FILE:blindspot-server>"
    ";BLINDSPOT_CLI=$<TARGET_FILE:blindspot-cli>")
endif()
set_tests_properties(deploy_manifests_test PROPERTIES
  ENVIRONMENT "${_blindspot_manifests_env}"
  TIMEOUT 120)

find_program(BLINDSPOT_HAPROXY haproxy PATHS /usr/sbin /usr/local/sbin)

if(NOT BLINDSPOT_HAPROXY)
  message(STATUS "blindspot: haproxy not found: haproxy_balancer_test is "
                 "not registered (apt-get install haproxy)")
elseif(TARGET blindspot-server AND TARGET blindspot_python_stubs)
  add_test(NAME haproxy_balancer_test
    COMMAND /usr/bin/python3 -m pytest -q -s -p no:cacheprovider
            ${PROJECT_SOURCE_DIR}/tests/deploy/test_haproxy.py
    WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
  set_tests_properties(haproxy_balancer_test PROPERTIES
    ENVIRONMENT "PYTHONPATH=${CMAKE_BINARY_DIR}/python:${PROJECT_SOURCE_DIR}/client/python;PYTHONDONTWRITEBYTECODE=1;BLINDSPOT_SERVER=$<TARGET_FILE:blindspot-server>;BLINDSPOT_HAPROXY=${BLINDSPOT_HAPROXY};BLINDSPOT_HAPROXY_CFG=${PROJECT_SOURCE_DIR}/deploy/haproxy/haproxy.cfg"
    # Loopback ports, processes and HAProxy's stats page are its own, but
    # it starts four servers' worth of threads: keep it off parallel runs.
    RUN_SERIAL TRUE
    TIMEOUT 240)
  # haproxy_failover_test (tests/deploy/test_failover.py): three replicas on
  # ONE data dir behind HAProxy; one SIGKILLed mid-run, its vehicles load on
  # the others with every acknowledged UpdateMap; then a whole-set restart.
  add_test(NAME haproxy_failover_test
    COMMAND /usr/bin/python3 -m pytest -q -s -p no:cacheprovider
            ${PROJECT_SOURCE_DIR}/tests/deploy/test_failover.py
    WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
  set_tests_properties(haproxy_failover_test PROPERTIES
    ENVIRONMENT "PYTHONPATH=${CMAKE_BINARY_DIR}/python:${PROJECT_SOURCE_DIR}/client/python;PYTHONDONTWRITEBYTECODE=1;BLINDSPOT_SERVER=$<TARGET_FILE:blindspot-server>;BLINDSPOT_HAPROXY=${BLINDSPOT_HAPROXY};BLINDSPOT_HAPROXY_CFG=${PROJECT_SOURCE_DIR}/deploy/haproxy/haproxy.cfg"
    RUN_SERIAL TRUE
    TIMEOUT 180)
endif()

# ServerSigkillDurability_test (tests/deploy/test_durability.py): a replica with
# --data_dir SIGKILLed mid-run comes back with every acknowledged UpdateMap
# (ExportMap bytes against a reference server fed the acknowledged
# updates), for --durability=every_call and batched. No HAProxy needed.
if(TARGET blindspot-server AND TARGET blindspot_python_stubs)
  add_test(NAME ServerSigkillDurability_test
    COMMAND /usr/bin/python3 -m pytest -q -s -p no:cacheprovider
            ${PROJECT_SOURCE_DIR}/tests/deploy/test_durability.py
    WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
  set_tests_properties(ServerSigkillDurability_test PROPERTIES
    ENVIRONMENT "PYTHONPATH=${CMAKE_BINARY_DIR}/python:${PROJECT_SOURCE_DIR}/client/python;PYTHONDONTWRITEBYTECODE=1;BLINDSPOT_SERVER=$<TARGET_FILE:blindspot-server>"
    RUN_SERIAL TRUE
    TIMEOUT 120)
endif()
