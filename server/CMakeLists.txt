# The gRPC adapter: wire <-> core conversions, the service, the vehicle
# registry, persistence and the server binary.
add_library(blindspot_convert convert.cc)
target_include_directories(blindspot_convert PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_convert PUBLIC blindspot_api_proto blindspot_session)
include(${CMAKE_CURRENT_SOURCE_DIR}/persistence.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/service.cmake OPTIONAL)
