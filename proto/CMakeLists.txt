# Generated protobuf code. Includes read "blindspot/sim/v1/scenario.pb.h".
add_library(blindspot_sim_proto blindspot/sim/v1/scenario.proto)
protobuf_generate(TARGET blindspot_sim_proto LANGUAGE cpp
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
target_include_directories(blindspot_sim_proto PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
target_link_libraries(blindspot_sim_proto PUBLIC protobuf::libprotobuf)
