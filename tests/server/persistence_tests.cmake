# VehicleStore (server/persistence.h). Included from tests/CMakeLists.txt.
blindspot_add_test(persistence_test
  SOURCES server/persistence_test.cc
  LIBS blindspot_persistence blindspot_convert)
