cmake_minimum_required(VERSION 3.25)
project(blindspot VERSION 0.1.0 LANGUAGES CXX)

# One build, one option set. Debian 12 packages only (scripts/install-deps.sh).
option(BLINDSPOT_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(BLINDSPOT_BUILD_TESTS "Build the GoogleTest suite" ON)
option(BLINDSPOT_BUILD_BENCHMARKS "Build build/bin/blindspot-bench (Google Benchmark)" ON)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

add_compile_options(-Wall -Wextra)
if(BLINDSPOT_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(octomap CONFIG REQUIRED)
find_package(absl CONFIG REQUIRED)
find_package(Protobuf REQUIRED)
# "Could NOT find c-ares" at configure time is harmless (docs/BUILD-NOTES.md).
find_package(gRPC CONFIG REQUIRED)
find_path(LBFGSPP_INCLUDE_DIR LBFGS.h REQUIRED)

# OctoMap's config exports include dirs as a variable, not on the target.
add_library(blindspot_octomap INTERFACE)
target_include_directories(blindspot_octomap SYSTEM INTERFACE ${OCTOMAP_INCLUDE_DIRS})
target_link_libraries(blindspot_octomap INTERFACE ${OCTOMAP_LIBRARIES})

add_subdirectory(proto)
add_subdirectory(core)
add_subdirectory(convert)
add_subdirectory(server)
add_subdirectory(client)
add_subdirectory(tools)
include(cmake/Packaging.cmake)

if(BLINDSPOT_BUILD_TESTS)
  find_package(GTest REQUIRED)
  enable_testing()
  add_subdirectory(tests)
endif()
if(BLINDSPOT_BUILD_BENCHMARKS)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()
