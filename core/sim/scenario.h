// Scenario files (docs/SCENARIOS.md): JSON parsed as
// blindspot.sim.v1.Scenario, with every field that was left out set to its
// documented default (docs/METHOD.md section 0), and checked.
//
// Usage:
//   absl::StatusOr<sim::v1::Scenario> s = LoadScenarioFile("route_1.json");
//   if (!s.ok()) { std::cerr << s.status(); return 2; }
#ifndef BLINDSPOT_CORE_SIM_SCENARIO_H_
#define BLINDSPOT_CORE_SIM_SCENARIO_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>

#include "absl/status/statusor.h"
#include "blindspot/sim/v1/scenario.pb.h"
#include "core/map/occupancy_map.h"

namespace blindspot::sim {

// Parses JSON text; InvalidArgument naming the field on a parse or
// validation error. `origin` names the source in messages.
absl::StatusOr<v1::Scenario> ParseScenarioJson(const std::string& json,
                                               const std::string& origin);
// Reads and parses a file; NotFound naming the path when unreadable.
absl::StatusOr<v1::Scenario> LoadScenarioFile(const std::string& path);

// Sets every optional field that is absent to its default.
void ApplyScenarioDefaults(v1::Scenario* scenario);
// InvalidArgument naming the first offending field.
absl::Status ValidateScenario(const v1::Scenario& scenario);

// A fully known map of a box world (demos, benchmarks): every cell of
// `free_region` free, then every box of the scenario occupied. The
// scenario's .bt ground truth, if any, is not used.
void SeedKnownMap(const v1::Scenario& scenario,
                  const Eigen::AlignedBox3d& free_region,
                  map::OccupancyMap* map);

inline Eigen::Vector3d ToEigen(const v1::Vec3& v) {
  return {v.x(), v.y(), v.z()};
}
inline Eigen::AlignedBox3d ToEigen(const v1::Box& b) {
  return Eigen::AlignedBox3d(ToEigen(b.min()), ToEigen(b.max()));
}

}  // namespace blindspot::sim

#endif  // BLINDSPOT_CORE_SIM_SCENARIO_H_
