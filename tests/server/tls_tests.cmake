# TLS and mutual TLS of the gRPC port (ServerOptions::tls_*, client.h's
# TlsChannelCredentials / ConfigureTls, blindspot-cli --tls_*), over a real
# in-process server on 127.0.0.1:0 with certificates made at test time by
# /usr/bin/openssl (skipped without it). Included from tests/CMakeLists.txt.
if(TARGET blindspot_server AND TARGET blindspot_client)
  blindspot_add_test(tls_test
    SOURCES server/tls_test.cc
    LIBS blindspot_server blindspot_client absl::status absl::statusor
         absl::strings absl::time)
  if(TARGET blindspot-cli)
    target_compile_definitions(tls_test PRIVATE
      BLINDSPOT_CLI_PATH="$<TARGET_FILE:blindspot-cli>")
    add_dependencies(tls_test blindspot-cli)
  endif()
endif()
