# Generated protobuf code. Includes read "blindspot/sim/v1/scenario.pb.h".
add_library(blindspot_sim_proto blindspot/sim/v1/scenario.proto)
protobuf_generate(TARGET blindspot_sim_proto LANGUAGE cpp
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
target_include_directories(blindspot_sim_proto PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
target_link_libraries(blindspot_sim_proto PUBLIC protobuf::libprotobuf)

# The public API (package blindspot.v1): messages and the gRPC service.
# Includes read "blindspot/v1/planner.grpc.pb.h".
add_library(blindspot_api_proto
  blindspot/v1/types.proto
  blindspot/v1/planner.proto)
protobuf_generate(TARGET blindspot_api_proto LANGUAGE cpp
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
protobuf_generate(TARGET blindspot_api_proto LANGUAGE grpc
  GENERATE_EXTENSIONS .grpc.pb.h .grpc.pb.cc
  PLUGIN "protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>"
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
target_include_directories(blindspot_api_proto PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
target_link_libraries(blindspot_api_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
