# VehicleStore (persistence.h): per-vehicle durable state in a data
# directory. Included from server/CMakeLists.txt.

# The internal on-disk format (persist.proto, package blindspot.server.persist);
# it imports "blindspot/v1/types.proto" from proto/. Includes read
# "server/persist.pb.h".
file(MAKE_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/persist_gen/server)
add_library(blindspot_persist_proto persist.proto)
protobuf_generate(TARGET blindspot_persist_proto LANGUAGE cpp
  IMPORT_DIRS ${PROJECT_SOURCE_DIR}/proto
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR}/persist_gen/server)
target_include_directories(blindspot_persist_proto
  PUBLIC ${CMAKE_CURRENT_BINARY_DIR}/persist_gen
  PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/persist_gen/server)
target_link_libraries(blindspot_persist_proto PUBLIC blindspot_api_proto protobuf::libprotobuf)

add_library(blindspot_persistence persistence.cc)
target_include_directories(blindspot_persistence PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_persistence
  PUBLIC blindspot_persist_proto blindspot_api_proto blindspot_session
         absl::status absl::statusor absl::synchronization absl::flat_hash_map
  PRIVATE blindspot_convert absl::strings protobuf::libprotobuf)
