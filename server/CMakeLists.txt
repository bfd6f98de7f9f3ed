# The gRPC service, the vehicle registry, persistence and the server binary
# (the wire <-> core conversions are convert/).
include(${CMAKE_CURRENT_SOURCE_DIR}/persistence.cmake OPTIONAL)
include(${CMAKE_CURRENT_SOURCE_DIR}/service.cmake OPTIONAL)
