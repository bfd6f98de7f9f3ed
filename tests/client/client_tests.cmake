# Client-side suites: the point cloud readers, the client library and the
# CLI (client/client.cmake).
blindspot_add_test(point_cloud_io_test
  SOURCES client/point_cloud_io_test.cc
  LIBS blindspot_point_cloud_io)

# The client and CLI tests run against the real in-process server.
if(TARGET blindspot_server)
  blindspot_add_test(client_test
    SOURCES client/client_test.cc client/cli_test.cc
    LIBS blindspot_client blindspot_server blindspot_health_proto
         absl::strings absl::synchronization)
  target_compile_definitions(client_test PRIVATE
    BLINDSPOT_CLI_PATH="$<TARGET_FILE:blindspot-cli>")
  add_dependencies(client_test blindspot-cli)
endif()
