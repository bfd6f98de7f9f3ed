// The large-wall world shared by the session tests and the framework
// benchmarks: a wall 6 m wide across the line from (0, 0, 1) to the goal
// (8, 0, 1), the space in front of it known free, everything behind and
// beside it unknown (docs/METHOD.md section 2's full branch).
#ifndef BLINDSPOT_TESTS_SESSION_WALL_WORLD_H_
#define BLINDSPOT_TESTS_SESSION_WALL_WORLD_H_

#include <Eigen/Geometry>

#include "core/map/occupancy_map.h"
#include "core/session/vehicle_session.h"

namespace blindspot::testing {

// The tests and benchmarks of this world pin the session's mechanics
// (candidates, switching, persistence) with the guided initial planner; the
// EGO planner's behaviour here is its own test's (ego_planner_test).
inline session::SessionConfig WallWorldConfig(session::PlannerMode mode) {
  session::SessionConfig c;
  c.mode = mode;
  c.initial_planner = session::InitialPlannerKind::kGuided;
  c.map.bounds_m = Eigen::AlignedBox3d(Eigen::Vector3d(-2, -8, 0),
                                       Eigen::Vector3d(12, 8, 3));
  return c;
}

inline void SeedWallWorld(map::OccupancyMap* m) {
  using Eigen::AlignedBox3d;
  using Eigen::Vector3d;
  m->MoveWindowTo(Vector3d(0, 0, 1), /*force=*/true);
  m->SetRegion(AlignedBox3d(Vector3d(-1.5, -3.4, 0.2), Vector3d(2.9, 3.4, 2.5)),
               map::CellState::kFree);
  m->SetRegion(AlignedBox3d(Vector3d(3.0, -3.0, 0), Vector3d(3.2, 3.0, 3)),
               map::CellState::kOccupied);
}

}  // namespace blindspot::testing

#endif  // BLINDSPOT_TESTS_SESSION_WALL_WORLD_H_
