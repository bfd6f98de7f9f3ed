# The gRPC service and server (server/service.cmake), over a real
# in-process server on 127.0.0.1:0. Included from tests/CMakeLists.txt.
# The health check test uses the client's grpc.health.v1 stubs
# (blindspot_health_proto, client/client.cmake).
if(TARGET blindspot_server)
  set(_blindspot_server_test_sources
    server/server_test.cc
    server/server_concurrency_test.cc)
  set(_blindspot_server_test_libs blindspot_server absl::strings
    absl::synchronization absl::time)
  if(TARGET blindspot_health_proto)
    list(APPEND _blindspot_server_test_sources server/server_infra_test.cc)
    list(APPEND _blindspot_server_test_libs blindspot_health_proto
      gRPC::grpc++_reflection protobuf::libprotobuf)
  endif()
  blindspot_add_test(server_test
    SOURCES ${_blindspot_server_test_sources}
    LIBS ${_blindspot_server_test_libs})
endif()
