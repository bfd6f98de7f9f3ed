# The gRPC service (planner_service.h), its registry and worker pool, the
# server (server.h), its metrics (metrics.h, metrics_http.h) and the
# blindspot-server binary. Included from server/CMakeLists.txt (after
# persistence.cmake, if present).
#
# cpp-httplib (libcpp-httplib-dev) ships its implementation compiled as
# libcpp-httplib.so with a pkg-config file whose Cflags carry the feature
# macros (CPPHTTPLIB_OPENSSL_SUPPORT, ...) the library was built with; the
# header's classes change layout with them, so they must come from there.
find_package(PkgConfig REQUIRED)
pkg_check_modules(CPP_HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)

add_library(blindspot_server
  server.cc
  planner_service.cc
  vehicle_registry.cc
  worker_pool.cc
  status_convert.cc
  metrics.cc
  metrics_http.cc)
target_include_directories(blindspot_server PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_server
  PUBLIC blindspot_convert blindspot_session blindspot_api_proto
         gRPC::grpc++ gRPC::grpc++_reflection
         absl::status absl::statusor absl::synchronization absl::flat_hash_map
         absl::time
  PRIVATE blindspot_octomap absl::strings absl::str_format
          protobuf::libprotobuf PkgConfig::CPP_HTTPLIB)
if(TARGET blindspot_persistence)
  target_link_libraries(blindspot_server PRIVATE blindspot_persistence)
  target_compile_definitions(blindspot_server PRIVATE BLINDSPOT_HAVE_PERSISTENCE=1)
else()
  target_compile_definitions(blindspot_server PRIVATE BLINDSPOT_HAVE_PERSISTENCE=0)
endif()

add_executable(blindspot-server main.cc)
target_link_libraries(blindspot-server PRIVATE blindspot_server
  absl::flags absl::flags_parse absl::flags_usage absl::time)
# gperftools' TCMalloc (Debian libgoogle-perftools-dev) as the server's
# allocator: the octree allocates a node per cell written back and frees
# whole trees on DeleteVehicle; 4% less server CPU at 30 vehicles
# (docs/BENCHMARKS.md). Not with the sanitizers, which bring their own.
find_library(BLINDSPOT_TCMALLOC_LIB NAMES tcmalloc_minimal)
if(BLINDSPOT_TCMALLOC_LIB AND NOT BLINDSPOT_SANITIZE)
  target_link_libraries(blindspot-server PRIVATE ${BLINDSPOT_TCMALLOC_LIB})
else()
  message(STATUS "blindspot-server: glibc malloc (tcmalloc_minimal not used)")
endif()
