// MapTruth: how right an occupancy map is, judged against the world it was
// built in (not against another map). Every known cell of the map (free or
// occupied, after a sync of the window into the octree) is classified by
// the world's geometry at its centre:
//  - unambiguous free: the centre is outside every obstacle and at least
//    one resolution from every surface;
//  - unambiguous occupied: the centre and the 26 points one resolution away
//    along each axis combination are inside obstacles (so the centre is at
//    least about a resolution inside);
//  - near a surface: every other cell, split by whether the centre is inside
//    an obstacle.
// Cells outside the world's bounds are not counted.
//
// Usage:
//   absl::StatusOr<MapTruth> t = CompareMapWithWorld(&map, world);
//   t->unambiguous_occupied_free  // must be 0
//
// Cost: one World::Distance per known cell (27 for cells inside obstacles).
#ifndef BLINDSPOT_CORE_SIM_MAP_TRUTH_H_
#define BLINDSPOT_CORE_SIM_MAP_TRUTH_H_

#include <cstdint>
#include <string>

#include "core/map/occupancy_map.h"
#include "core/sim/world.h"

namespace blindspot::sim {

struct MapTruth {
  int64_t known_cells = 0;  // inside the world's bounds
  // Unambiguous free cells the map has as FREE / OCCUPIED.
  int64_t unambiguous_free_free = 0;
  int64_t unambiguous_free_occupied = 0;
  // Unambiguous occupied cells the map has as FREE (an obstacle erased) /
  // OCCUPIED.
  int64_t unambiguous_occupied_free = 0;
  int64_t unambiguous_occupied_occupied = 0;
  // Cells within a resolution of a surface, centre outside / inside an
  // obstacle, by the map's state.
  int64_t near_outside_free = 0;
  int64_t near_outside_occupied = 0;
  int64_t near_inside_free = 0;
  int64_t near_inside_occupied = 0;
  // Cells the map has as OCCUPIED whose centre is inside an obstacle (near
  // or not): the obstacles found.
  int64_t OccupiedFound() const {
    return unambiguous_occupied_occupied + near_inside_occupied;
  }
  std::string DebugString() const;
};

// Compares `map` (synced first, hence non-const) with `world`.
MapTruth CompareMapWithWorld(map::OccupancyMap* map, const World& world);

// Writes the world's truth into `map` (the simulator's --known_world): every
// cell inside both the world's and the map's bounds (the world's alone when
// the map has none) becomes FREE, then every one of those cells whose cube
// overlaps an obstacle (a box or a ground-truth voxel) by more than 1e-4 of
// a cell along each axis becomes OCCUPIED (an obstacle thinner than that,
// a plane, occupies the cells it touches), both at the clamped log-odds
// (OccupancyMap::SetRegion). Other cells stay as they are. Cost: one
// SetRegion over the bounds plus one per obstacle box and per occupied
// voxel.
void SeedMapWithWorld(const World& world, map::OccupancyMap* map);

}  // namespace blindspot::sim

#endif  // BLINDSPOT_CORE_SIM_MAP_TRUTH_H_
