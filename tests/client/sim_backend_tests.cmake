# The simulator through a server (client/sim_backend.h): in-process and
# remote flights of the same trial give the same report.
if(TARGET blindspot_sim_remote AND TARGET blindspot_server)
  blindspot_add_test(sim_backend_test
    SOURCES client/sim_backend_test.cc
    LIBS blindspot_sim_remote blindspot_server)
endif()
