# Debian packages of blindspot (issue 17, README "Install as a service"):
#   cmake --build build --target package     (or: cd build && cpack)
# gives build/packages/
#   blindspot_<version>_<arch>.deb               the binaries, the systemd
#       unit blindspot-server.service and /etc/default/blindspot (a
#       conffile); dependencies computed from the binaries (dpkg-shlibdeps)
#   python3-blindspot-client_<version>_all.deb   the Python client module
#       and the generated blindspot.v1 stubs, for Debian's python3-grpcio
#       and python3-protobuf
# tests/packaging/test_packages.sh checks both (contents, dependencies, the
# unit, and the unpacked server, CLI and Python client working together).

include(GNUInstallDirs)

# ---------------------------------------------------------------- blindspot
foreach(_program blindspot-server blindspot-cli blindspot-sim blindspot-load
                 blindspot-plan)
  if(TARGET ${_program})
    install(TARGETS ${_program} RUNTIME DESTINATION bin COMPONENT blindspot)
  endif()
endforeach()
# Absolute, as Debian 12's packages place units (/lib, merged into /usr).
install(FILES ${PROJECT_SOURCE_DIR}/packaging/blindspot-server.service
        DESTINATION /lib/systemd/system COMPONENT blindspot)
# /etc, not ${prefix}/etc: a package's conffile lives at the root's /etc.
install(FILES ${PROJECT_SOURCE_DIR}/packaging/blindspot.default
        DESTINATION /etc/default RENAME blindspot COMPONENT blindspot)
install(FILES ${PROJECT_SOURCE_DIR}/README.md
              ${PROJECT_SOURCE_DIR}/docs/DEPLOY.md
              ${PROJECT_SOURCE_DIR}/docs/API.md
        DESTINATION share/doc/blindspot COMPONENT blindspot)

# --------------------------------------------------- python3-blindspot-client
set(_py_dest lib/python3/dist-packages)
install(DIRECTORY ${PROJECT_SOURCE_DIR}/client/python/blindspot_client
        DESTINATION ${_py_dest} COMPONENT python
        FILES_MATCHING PATTERN "*.py" PATTERN "__pycache__" EXCLUDE)
install(DIRECTORY ${CMAKE_BINARY_DIR}/python/blindspot
                  ${CMAKE_BINARY_DIR}/python/_health
        DESTINATION ${_py_dest} COMPONENT python OPTIONAL
        FILES_MATCHING PATTERN "*.py" PATTERN "*.pyi"
        PATTERN "__pycache__" EXCLUDE)

# -------------------------------------------------------------------- CPack
set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
set(CPACK_OUTPUT_FILE_PREFIX ${CMAKE_BINARY_DIR}/packages)
set(CPACK_PACKAGE_VERSION ${PROJECT_VERSION})
set(CPACK_PACKAGE_CONTACT "blindspot developers <blindspot@localhost>")
set(CPACK_DEBIAN_PACKAGE_MAINTAINER "blindspot developers <blindspot@localhost>")
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_DEB_COMPONENT_INSTALL ON)
set(CPACK_COMPONENTS_ALL blindspot python)
set(CPACK_DEBIAN_PACKAGE_SECTION net)
set(CPACK_DEBIAN_PACKAGE_PRIORITY optional)

set(CPACK_DEBIAN_BLINDSPOT_PACKAGE_NAME blindspot)
set(CPACK_DEBIAN_BLINDSPOT_PACKAGE_SHLIBDEPS ON)
set(CPACK_DEBIAN_BLINDSPOT_PACKAGE_RECOMMENDS "systemd")
set(CPACK_COMPONENT_BLINDSPOT_DESCRIPTION
    "occlusion-aware trajectory planning service for drones\n\
blindspot-server holds an occupancy map and a planning state per vehicle\n\
and plans around what walls hide (gRPC: UpdateMap, PlanInitial,\n\
ClassifyOcclusion, GetBestCandidate, Step). With blindspot-cli, the\n\
simulator blindspot-sim, the load generator blindspot-load and a systemd\n\
unit (blindspot-server.service, flags in /etc/default/blindspot).")
set(CPACK_DEBIAN_BLINDSPOT_PACKAGE_CONTROL_EXTRA
    ${PROJECT_SOURCE_DIR}/packaging/conffiles)

set(CPACK_DEBIAN_PYTHON_PACKAGE_NAME python3-blindspot-client)
set(CPACK_DEBIAN_PYTHON_PACKAGE_ARCHITECTURE all)
set(CPACK_DEBIAN_PYTHON_PACKAGE_DEPENDS "python3, python3-grpcio, python3-protobuf")
set(CPACK_DEBIAN_PYTHON_PACKAGE_SECTION python)
set(CPACK_COMPONENT_PYTHON_DESCRIPTION
    "Python client of the blindspot planning service\n\
The blindspot_client module and the generated blindspot.v1 stubs, for\n\
Debian's python3-grpcio and python3-protobuf.")

include(CPack)
