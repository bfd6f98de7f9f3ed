// SeedMapWithWorld (the simulator's --known_world) against the world's
// geometry, cell by cell.
#include "core/sim/map_truth.h"

#include <gtest/gtest.h>

#include "core/map/occupancy_map.h"
#include "core/sim/world.h"

namespace blindspot::sim {
namespace {

using Box = Eigen::AlignedBox3d;
using V3 = Eigen::Vector3d;
using map::CellState;

const Box kWorldBounds(V3(-1, -1, 0), V3(3, 2, 2));
// The map's 0.1 m cells are [j r, (j + 1) r); the box's faces at x = 1.03
// and z = 0.47 cut cells, its faces at x = 1.2 and y = 0, 1 lie on cell
// faces.
const Box kBox(V3(1.03, 0.0, 0.47), V3(1.2, 1.0, 2.0));

// A 0.1 m map with `bounds` (none when empty), its window centred on
// `window_centre`, seeded with `world`.
map::OccupancyMap SeededMap(const World& world, const Box& bounds,
                            const V3& window_centre) {
  map::OccupancyMapConfig c;
  c.resolution_m = 0.1;
  c.bounds_m = bounds;
  map::OccupancyMap map(c);
  map.MoveWindowTo(window_centre, /*force=*/true);
  SeedMapWithWorld(world, &map);
  return map;
}

class SeedMapWithWorldTest : public ::testing::Test {
 protected:
  SeedMapWithWorldTest()
      : world_(World::FromBoxes(kWorldBounds, {kBox})),
        map_(SeededMap(world_, Box(V3(-2, -2, 0), V3(4, 3, 2)), V3(0, 0, 1))) {}
  CellState At(double x, double y, double z) { return map_.State(V3(x, y, z)); }
  World world_;
  map::OccupancyMap map_;
};

TEST_F(SeedMapWithWorldTest, CellsOverlappingTheBoxAreOccupiedTheRestFree) {
  // Along x at y = 0.55, z = 1.05: the cell [1.0, 1.1) overlaps the box from
  // 1.03; [1.2, 1.3) only touches its face.
  EXPECT_EQ(At(0.95, 0.55, 1.05), CellState::kFree);
  EXPECT_EQ(At(1.05, 0.55, 1.05), CellState::kOccupied);
  EXPECT_EQ(At(1.15, 0.55, 1.05), CellState::kOccupied);
  EXPECT_EQ(At(1.25, 0.55, 1.05), CellState::kFree);
  // Along y at x = 1.15: the faces at y = 0 and y = 1 are cell faces.
  EXPECT_EQ(At(1.15, -0.05, 1.05), CellState::kFree);
  EXPECT_EQ(At(1.15, 0.05, 1.05), CellState::kOccupied);
  EXPECT_EQ(At(1.15, 0.95, 1.05), CellState::kOccupied);
  EXPECT_EQ(At(1.15, 1.05, 1.05), CellState::kFree);
  // Along z: the cell [0.4, 0.5) overlaps the box from 0.47.
  EXPECT_EQ(At(1.15, 0.55, 0.35), CellState::kFree);
  EXPECT_EQ(At(1.15, 0.55, 0.45), CellState::kOccupied);
}

TEST_F(SeedMapWithWorldTest, OutsideTheWorldsBoundsStaysUnknown) {
  EXPECT_EQ(At(-1.05, 0.55, 1.05), CellState::kUnknown);
  EXPECT_EQ(At(-0.95, 0.55, 1.05), CellState::kFree);
  EXPECT_EQ(At(3.05, 0.55, 1.05), CellState::kUnknown);
  EXPECT_EQ(At(2.95, 0.55, 1.05), CellState::kFree);
  EXPECT_EQ(At(0.55, 2.05, 1.05), CellState::kUnknown);
}

TEST_F(SeedMapWithWorldTest, AgreesWithTheTruthEverywhereItIsUnambiguous) {
  const MapTruth t = CompareMapWithWorld(&map_, world_);
  // Every cell of the world's 4 x 3 x 2 m is known: 40 x 30 x 20 cells.
  EXPECT_EQ(t.known_cells, 40 * 30 * 20);
  EXPECT_EQ(t.unambiguous_free_occupied, 0);
  EXPECT_EQ(t.unambiguous_occupied_free, 0);
  // Cells whose centre lies inside the box are occupied: x 1.05, 1.15; y
  // 0.05-0.95; z 0.55-1.95.
  EXPECT_EQ(t.near_inside_free, 0);
  EXPECT_EQ(t.OccupiedFound(), 2 * 10 * 15);
  // And the one layer whose centres lie outside it but whose cubes overlap
  // it (z 0.45), nothing else.
  EXPECT_EQ(t.near_outside_occupied, 2 * 10);
}

// Map bounds that cut the world, and a window elsewhere: the cells go to the
// octree, only those inside both bounds are written.
TEST(SeedMapWithWorld, ClipsToTheMapsBoundsAndWritesOutsideTheWindow) {
  const World world = World::FromBoxes(kWorldBounds, {kBox});
  map::OccupancyMap map =
      SeededMap(world, Box(V3(0, -5, 0), V3(2, 5, 2)), V3(20, 20, 1));
  EXPECT_EQ(map.State(V3(1.05, 0.55, 1.05)), CellState::kOccupied);
  EXPECT_EQ(map.State(V3(0.95, 0.55, 1.05)), CellState::kFree);
  EXPECT_EQ(map.State(V3(1.95, 0.55, 1.05)), CellState::kFree);
  // Outside the map's bounds (x > 2), inside the world's: not written.
  EXPECT_EQ(map.State(V3(2.05, 0.55, 1.05)), CellState::kUnknown);
  // Outside the world's bounds (y < -1), inside the map's: not written.
  EXPECT_EQ(map.State(V3(0.55, -1.05, 1.05)), CellState::kUnknown);
}

// A map without bounds takes the world's; a box of zero thickness (a plane
// on a cell face, which the world still collides with) occupies both cells
// it touches.
TEST(SeedMapWithWorld, UnboundedMapAndAPlaneObstacle) {
  const World world = World::FromBoxes(
      kWorldBounds, {Box(V3(1.0, 0.0, 0.0), V3(1.0, 1.0, 2.0))});
  map::OccupancyMap map = SeededMap(world, Box(), V3(0, 0, 1));
  EXPECT_EQ(map.State(V3(0.95, 0.55, 1.05)), CellState::kOccupied);
  EXPECT_EQ(map.State(V3(1.05, 0.55, 1.05)), CellState::kOccupied);
  EXPECT_EQ(map.State(V3(0.85, 0.55, 1.05)), CellState::kFree);
  EXPECT_EQ(map.State(V3(1.15, 0.55, 1.05)), CellState::kFree);
  EXPECT_EQ(map.State(V3(2.95, 0.55, 1.05)), CellState::kFree);
  EXPECT_EQ(map.State(V3(3.05, 0.55, 1.05)), CellState::kUnknown);
}

}  // namespace
}  // namespace blindspot::sim
