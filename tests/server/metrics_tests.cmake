# Server metrics (server/metrics.h, server/metrics_http.h): the histogram,
# GetServerStats, the Prometheus text over HTTP and the replica header,
# over a real in-process server on 127.0.0.1:0. Included from
# tests/CMakeLists.txt. Scrapes with cpp-httplib's client and calls health
# through the client's grpc.health.v1 stubs (blindspot_health_proto).
if(TARGET blindspot_server AND TARGET blindspot_health_proto)
  if(NOT TARGET PkgConfig::CPP_HTTPLIB)
    find_package(PkgConfig REQUIRED)
    pkg_check_modules(CPP_HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)
  endif()
  blindspot_add_test(metrics_test
    SOURCES server/metrics_test.cc
    LIBS blindspot_server blindspot_health_proto blindspot_octomap
         PkgConfig::CPP_HTTPLIB gRPC::grpc++_reflection protobuf::libprotobuf
         absl::strings absl::synchronization absl::time)
endif()
