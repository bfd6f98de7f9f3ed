// Built maps for the initial planner's tests: every cell in the bounds known
// (free), boxes occupied, window centred on `center`.
#ifndef BLINDSPOT_TESTS_INITIAL_TEST_WORLDS_H_
#define BLINDSPOT_TESTS_INITIAL_TEST_WORLDS_H_

#include <Eigen/Geometry>
#include <vector>

#include "core/map/occupancy_map.h"

namespace blindspot::testing {

inline map::OccupancyMap MakeKnownWorld(
    const Eigen::AlignedBox3d& bounds,
    const std::vector<Eigen::AlignedBox3d>& boxes,
    const Eigen::Vector3d& center, double inflation_m = 0.25) {
  map::OccupancyMapConfig config;
  config.bounds_m = bounds;
  config.inflation_radius_m = inflation_m;
  map::OccupancyMap m(config);
  m.MoveWindowTo(center, /*force=*/true);
  m.SetRegion(bounds, map::CellState::kFree);
  for (const auto& b : boxes) m.SetRegion(b, map::CellState::kOccupied);
  return m;
}

// An L-shaped corridor 2 m wide: east along y in [-1, 1] for x in [-1, 6],
// then north along x in [4, 6] up to y = 6. Walls 0.2 m thick, 3 m high.
inline std::vector<Eigen::AlignedBox3d> CornerCorridorWalls() {
  using B = Eigen::AlignedBox3d;
  using V = Eigen::Vector3d;
  return {
      B(V(-1.5, -1.2, 0), V(6.2, -1.0, 3)),  // south wall
      B(V(-1.5, 1.0, 0), V(4.0, 1.2, 3)),    // north wall up to the corner
      B(V(3.8, 1.0, 0), V(4.0, 6.0, 3)),     // west wall of the second leg
      B(V(6.0, -1.2, 0), V(6.2, 6.0, 3)),    // east wall
      B(V(-1.5, -1.2, 0), V(-1.2, 1.2, 3)),  // back wall
  };
}

// A known wall wider than the default 12 x 12 m window across the line from
// (0, 0) to a goal at x = 15: with the window centred on the start, no way
// round the wall lies inside the window (its ends are at y = +-8; the
// window reaches y = +-6).
inline Eigen::AlignedBox3d WideWallWorldBounds() {
  return Eigen::AlignedBox3d(Eigen::Vector3d(-10, -12, 0),
                             Eigen::Vector3d(20, 12, 3));
}
inline Eigen::AlignedBox3d WideWall() {
  return Eigen::AlignedBox3d(Eigen::Vector3d(3.0, -8.0, 0),
                             Eigen::Vector3d(3.3, 8.0, 3));
}

}  // namespace blindspot::testing

#endif  // BLINDSPOT_TESTS_INITIAL_TEST_WORLDS_H_
