# The wire adapter: blindspot.v1 <-> core conversions, shared by the server
# and every client program (the simulator's remote backend, the load
# generator, the benchmarks), so that no client depends on server/.
add_library(blindspot_convert convert.cc)
target_include_directories(blindspot_convert PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(blindspot_convert PUBLIC blindspot_api_proto blindspot_session)
