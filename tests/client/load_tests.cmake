# The load generator (client/load/): percentiles, the schedule and its
# open-loop accounting on a fake clock, the report, the target rules, and
# short runs against an in-process server (a few vehicles, a few seconds).
if(TARGET blindspot_load AND TARGET blindspot_server)
  blindspot_add_test(load_test
    SOURCES client/load_test.cc
    LIBS blindspot_load blindspot_server protobuf::libprotobuf)
endif()

# The depth paths against the ground truth of recorded flights (issue 16).
if(TARGET blindspot_load AND TARGET blindspot_convert)
  blindspot_add_test(map_truth_test
    SOURCES client/map_truth_test.cc
    LIBS blindspot_load blindspot_convert blindspot_sim)
endif()
