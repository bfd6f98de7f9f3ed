# The C++ client side: grpc.health.v1 stubs (blindspot_health_proto), the
# client library (blindspot_client), the point cloud readers
# (blindspot_point_cloud_io) and build/bin/blindspot-cli. None of them
# depends on core/ or server/.

# grpc.health.v1 from the grpc-proto package, generated into its own folder
# of the build tree. Includes read "grpc/health/v1/health.grpc.pb.h";
# /usr/include/grpc has no health/ folder, so <grpc/...> system headers
# still resolve to /usr/include. protobuf_generate() of CMake 3.25 cannot
# place outputs of a .proto outside the source tree, hence the command.
find_path(BLINDSPOT_GRPC_PROTO_DIR grpc/health/v1/health.proto
  PATHS /usr/share/grpc-proto REQUIRED)
set(BLINDSPOT_HEALTH_PROTO_OUT ${CMAKE_BINARY_DIR}/health_proto)
set(_blindspot_health_gen
  ${BLINDSPOT_HEALTH_PROTO_OUT}/grpc/health/v1/health.pb.h
  ${BLINDSPOT_HEALTH_PROTO_OUT}/grpc/health/v1/health.pb.cc
  ${BLINDSPOT_HEALTH_PROTO_OUT}/grpc/health/v1/health.grpc.pb.h
  ${BLINDSPOT_HEALTH_PROTO_OUT}/grpc/health/v1/health.grpc.pb.cc)
add_custom_command(
  OUTPUT ${_blindspot_health_gen}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${BLINDSPOT_HEALTH_PROTO_OUT}
  COMMAND protobuf::protoc
    --cpp_out=${BLINDSPOT_HEALTH_PROTO_OUT}
    --grpc_out=${BLINDSPOT_HEALTH_PROTO_OUT}
    --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>
    -I ${BLINDSPOT_GRPC_PROTO_DIR}
    ${BLINDSPOT_GRPC_PROTO_DIR}/grpc/health/v1/health.proto
  DEPENDS ${BLINDSPOT_GRPC_PROTO_DIR}/grpc/health/v1/health.proto
    protobuf::protoc gRPC::grpc_cpp_plugin
  COMMENT "Generating grpc.health.v1 stubs"
  VERBATIM)
add_library(blindspot_health_proto ${_blindspot_health_gen})
target_include_directories(blindspot_health_proto PUBLIC
  ${BLINDSPOT_HEALTH_PROTO_OUT})
target_link_libraries(blindspot_health_proto PUBLIC
  protobuf::libprotobuf gRPC::grpc++)

# The client library (client/client.h).
add_library(blindspot_client ${CMAKE_CURRENT_SOURCE_DIR}/client.cc)
target_include_directories(blindspot_client PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_client
  PUBLIC blindspot_api_proto gRPC::grpc++ absl::status absl::statusor
         absl::time
  PRIVATE blindspot_health_proto absl::strings)

# PLY and xyz point cloud readers (client/point_cloud_io.h).
add_library(blindspot_point_cloud_io
  ${CMAKE_CURRENT_SOURCE_DIR}/point_cloud_io.cc)
target_include_directories(blindspot_point_cloud_io PUBLIC
  ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_point_cloud_io
  PUBLIC absl::status absl::statusor absl::strings)

# build/bin/blindspot-cli.
add_executable(blindspot-cli ${CMAKE_CURRENT_SOURCE_DIR}/cli_main.cc)
target_link_libraries(blindspot-cli PRIVATE
  blindspot_client blindspot_point_cloud_io absl::flags absl::strings
  absl::str_format)
