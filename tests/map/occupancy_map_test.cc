// Tests for OccupancyMap: fusion semantics against analytic expectations and
// OctoMap, window/octree consistency across scrolls, inflation and queries
// against brute force, input validation, .bt persistence.
#include "core/map/occupancy_map.h"

#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <unordered_set>
#include <utility>
#include <vector>

#include "tests/map/corridor_scene.h"

namespace blindspot::map {
namespace {

using Eigen::Vector3d;
using Eigen::Vector3f;
namespace mt = ::blindspot::map::testing;

constexpr int kKeyOffset = 32768;

// Every cell of the window, by global index.
template <typename Fn>
void ForEachWindowCell(const OccupancyMap& map, Fn fn) {
  const Index3 o = map.window().origin();
  const Index3 n = map.window().size();
  for (int z = o.z(); z < o.z() + n.z(); ++z)
    for (int y = o.y(); y < o.y() + n.y(); ++y)
      for (int x = o.x(); x < o.x() + n.x(); ++x) fn(Index3(x, y, z));
}

CellState OctreeState(const octomap::OcTree& tree, const Index3& g) {
  const octomap::OcTreeKey key(g.x() + kKeyOffset, g.y() + kKeyOffset,
                               g.z() + kKeyOffset);
  const octomap::OcTreeNode* node = tree.search(key);
  if (node == nullptr) return CellState::kUnknown;
  return tree.isNodeOccupied(node) ? CellState::kOccupied : CellState::kFree;
}

// The occupied cells within the inflation radius of g, by brute force: in
// the window only (the value of g's counter), or anywhere (window, then the
// octree).
int BruteOccupiedWithin(const OccupancyMap& map, const Index3& g,
                        bool window_only) {
  const double r = map.config().inflation_radius_m;
  // (An offset beyond r / resolution on an axis is beyond r.)
  const int k = static_cast<int>(std::ceil(r / map.resolution()));
  int count = 0;
  for (int dz = -k; dz <= k; ++dz)
    for (int dy = -k; dy <= k; ++dy)
      for (int dx = -k; dx <= k; ++dx) {
        const Index3 q = g + Index3(dx, dy, dz);
        count += (map.CenterOf(q) - map.CenterOf(g)).norm() <= r &&
                 (!window_only || map.InWindow(q)) &&
                 map.State(q) == CellState::kOccupied;
      }
  return count;
}
bool BruteInflated(const OccupancyMap& map, const Index3& g) {
  return BruteOccupiedWithin(map, g, /*window_only=*/false) > 0;
}
int BruteInflationCount(const OccupancyMap& map, const Index3& g) {
  return BruteOccupiedWithin(map, g, /*window_only=*/true);
}

DepthImageView View(const mt::CorridorFrame& f) {
  DepthImageView v;
  v.intrinsics = f.intrinsics;
  v.depth_mm = f.depth_mm.data();
  return v;
}

// --- Grid
// ----------------------------------------------------------------------

TEST(MapGrid, IndexOfAndCenterOfAgreeWithOctomapKeys) {
  OccupancyMapConfig config;
  OccupancyMap map(config);
  octomap::OcTree tree(config.resolution_m);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-50.0, 50.0);
  for (int i = 0; i < 20000; ++i) {
    Vector3d p(u(rng), u(rng), u(rng));
    if (i % 4 == 0) p = (p * 10.0).array().round() / 10.0;  // on borders
    const Index3 g = map.IndexOf(p);
    const octomap::OcTreeKey key = tree.coordToKey(p.x(), p.y(), p.z());
    for (int a = 0; a < 3; ++a) {
      ASSERT_EQ(g[a] + kKeyOffset, int(key[a])) << p.transpose();
      ASSERT_DOUBLE_EQ(map.CenterOf(g)[a], tree.keyToCoord(key[a]));
    }
  }
  EXPECT_EQ(map.IndexOf(Vector3d(-0.05, 0.0, 0.15)), Index3(-1, 0, 1));
}

TEST(MapGrid, WindowStartsCentredAtOrigin) {
  OccupancyMap map(OccupancyMapConfig{});
  EXPECT_EQ(map.window().size(), Index3(120, 120, 40));
  EXPECT_EQ(map.window().origin(), Index3(-60, -60, -20));
  EXPECT_TRUE(map.WindowCenter().isZero(1e-12));
  EXPECT_EQ(map.window().inflation_cells(), 2);
}

// --- Inserts
// ----------------------------------------------------------------------

TEST(MapInsert, RayFreesCellsUpToHitWhichIsOccupied) {
  OccupancyMap map(OccupancyMapConfig{});
  const Vector3d origin(0.05, 0.05, 0.05);
  const auto stats =
      map.InsertPointCloud({Vector3f(2.05f, 0.05f, 0.05f)}, origin);
  ASSERT_TRUE(stats.ok()) << stats.status();
  EXPECT_EQ(stats->rays, 1);
  EXPECT_EQ(stats->occupied_updates, 1);
  EXPECT_EQ(stats->free_updates, 20);
  for (int x = 0; x < 20; ++x) {
    EXPECT_EQ(map.State(Index3(x, 0, 0)), CellState::kFree) << x;
  }
  EXPECT_EQ(map.State(Index3(20, 0, 0)), CellState::kOccupied);
  for (int x = 21; x < 40; ++x) {  // behind the hit
    EXPECT_EQ(map.State(Index3(x, 0, 0)), CellState::kUnknown) << x;
  }
  for (int x = -2; x < 22; ++x) {  // beside the ray
    EXPECT_EQ(map.State(Index3(x, 1, 0)), CellState::kUnknown);
    EXPECT_EQ(map.State(Index3(x, 0, -1)), CellState::kUnknown);
  }
  // Log-odds: one miss / one hit of OctoMap's model.
  const octomap::OcTree& tree = map.octree();
  const auto* hit = tree.search(tree.coordToKey(2.05, 0.05, 0.05));
  ASSERT_NE(hit, nullptr);
  EXPECT_FLOAT_EQ(hit->getLogOdds(), float(std::log(0.7 / 0.3)));
  const auto* miss = tree.search(tree.coordToKey(1.05, 0.05, 0.05));
  ASSERT_NE(miss, nullptr);
  EXPECT_FLOAT_EQ(miss->getLogOdds(), float(std::log(0.4 / 0.6)));
}

TEST(MapInsert, CellCrossedAndHitInOneScanGetsOnlyTheHit) {
  OccupancyMap map(OccupancyMapConfig{});
  const Vector3d origin(0.05, 0.05, 0.05);
  // The second ray crosses the first endpoint's cell.
  const auto stats = map.InsertPointCloud(
      {Vector3f(1.05f, 0.05f, 0.05f), Vector3f(2.05f, 0.05f, 0.05f),
       Vector3f(1.07f, 0.06f, 0.04f)},  // same voxel as the first: deduped
      origin);
  ASSERT_TRUE(stats.ok());
  EXPECT_EQ(stats->rays, 2);
  EXPECT_EQ(stats->occupied_updates, 2);
  EXPECT_EQ(stats->free_updates, 19);
  const octomap::OcTree& tree = map.octree();
  EXPECT_FLOAT_EQ(tree.search(tree.coordToKey(1.05, 0.05, 0.05))->getLogOdds(),
                  float(std::log(0.7 / 0.3)));
  EXPECT_EQ(map.State(Index3(10, 0, 0)), CellState::kOccupied);
}

TEST(MapInsert, MaxRangeMarksFreeUpToRangeAndNothingBeyond) {
  OccupancyMapConfig config;
  OccupancyMap map(config);
  const Vector3d origin(0.05, 0.05, 0.05);
  const auto stats =
      map.InsertPointCloud({Vector3f(10.05f, 0.05f, 0.05f)}, origin);
  ASSERT_TRUE(stats.ok());
  EXPECT_EQ(stats->no_return, 1);
  EXPECT_EQ(stats->occupied_updates, 0);
  // Cut at 4.0 m: cells up to x = 4.0 are free (the cut point's own cell,
  // like OctoMap's, is not), nothing beyond, nothing occupied.
  for (int x = 0; x < 40; ++x) {
    EXPECT_EQ(map.State(Index3(x, 0, 0)), CellState::kFree) << x;
  }
  for (int x = 40; x < 100; ++x) {
    EXPECT_EQ(map.State(Index3(x, 0, 0)), CellState::kUnknown) << x;
  }
}

TEST(MapInsert, NoReturnPixelsFreeUpToMaxRangeOnly) {
  OccupancyMapConfig config;
  OccupancyMap map(config);
  std::vector<float> depth(15 * 11, 0.0f);
  depth[5] = std::numeric_limits<float>::quiet_NaN();
  depth[6] = std::numeric_limits<float>::infinity();
  DepthImageView view;
  view.intrinsics = {15, 11, 10.0, 10.0, 7.0, 5.0};  // pixel (7, 5) on axis
  view.depth_m = depth.data();
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() << 0, 0, 1, -1, 0, 0, 0, -1, 0;  // optical z -> world x
  T.translation() = Vector3d(0.05, 0.05, 0.05);
  const auto stats = map.InsertDepthImage(view, T);
  ASSERT_TRUE(stats.ok()) << stats.status();
  EXPECT_EQ(stats->points_in, 15 * 11);
  EXPECT_EQ(stats->no_return, 15 * 11);
  EXPECT_EQ(stats->occupied_updates, 0);
  EXPECT_GT(stats->free_updates, 0);
  int free = 0;
  ForEachWindowCell(map, [&](const Index3& g) {
    const CellState s = map.State(g);
    ASSERT_NE(s, CellState::kOccupied);
    if (s == CellState::kFree) {
      ++free;
      // Within max range (plus the cell's half diagonal) of the sensor.
      ASSERT_LE((map.CenterOf(g) - T.translation()).norm(),
                config.max_range_m + std::sqrt(3.0) * 0.05 + 1e-9);
    }
  });
  EXPECT_EQ(free, stats->free_updates);
  EXPECT_EQ(map.State(Vector3d(3.85, 0.05, 0.05)), CellState::kFree);
  EXPECT_EQ(map.State(Vector3d(4.25, 0.05, 0.05)), CellState::kUnknown);
}

// --- Projective depth integration (DepthIntegration::kProjective) ---------

// A camera at (0.05, 0.05, 0.05) looking along world +x (optical z), width
// x height pixels with focal length f and the principal point at the centre
// pixel, every pixel at depth `depth_m`.
struct AxisCamera {
  AxisCamera(int width, int height, double f, float depth_m)
      : depth(static_cast<size_t>(width) * height, depth_m) {
    view.intrinsics = {
        width, height, f, f, 0.5 * (width - 1), 0.5 * (height - 1)};
    view.depth_m = depth.data();
    T.linear() << 0, 0, 1, -1, 0, 0, 0, -1, 0;  // optical z -> world x
    T.translation() = Vector3d(0.05, 0.05, 0.05);
  }
  float& At(int u, int v) {
    return depth[static_cast<size_t>(v) * view.intrinsics.width + u];
  }
  std::vector<float> depth;
  DepthImageView view;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
};

std::vector<CellState> AxisCells(const OccupancyMap& map, int n) {
  std::vector<CellState> out;
  for (int x = 0; x < n; ++x) out.push_back(map.State(Index3(x, 0, 0)));
  return out;
}

TEST(MapProjective, WallFreesTheCellsInFrontByTheBand) {
  // Wall at depth 1.96 m: world x = 2.01, the endpoints' cell is x = 20.
  // The band at 1.9 m is the half diagonal, 0.0866 m (3 sigma = 0.042 m):
  // cell 19's centre (depth 1.90) is within it, cell 18's (1.80) is not.
  OccupancyMapConfig config;
  config.depth_integration = DepthIntegration::kProjective;
  AxisCamera camera(15, 11, 10.0, 1.96f);
  OccupancyMap map(config);
  const auto stats = map.InsertDepthImage(camera.view, camera.T);
  ASSERT_TRUE(stats.ok()) << stats.status();
  EXPECT_EQ(stats->rays, 0);
  EXPECT_GT(stats->frustum_cells, 0);
  const std::vector<CellState> axis = AxisCells(map, 30);
  // The camera's own cell (its corners reach the camera plane) is left.
  EXPECT_EQ(axis[0], CellState::kUnknown);
  for (int x = 1; x <= 18; ++x) EXPECT_EQ(axis[x], CellState::kFree) << x;
  EXPECT_EQ(axis[19], CellState::kUnknown);
  EXPECT_EQ(axis[20], CellState::kOccupied);
  for (int x = 21; x < 30; ++x) EXPECT_EQ(axis[x], CellState::kUnknown) << x;

  // The ray-cast path frees cell 19 (the rays cross it) and the camera's.
  config.depth_integration = DepthIntegration::kRaycast;
  OccupancyMap raycast(config);
  ASSERT_TRUE(raycast.InsertDepthImage(camera.view, camera.T).ok());
  EXPECT_EQ(raycast.State(Index3(19, 0, 0)), CellState::kFree);
  EXPECT_EQ(raycast.State(Index3(0, 0, 0)), CellState::kFree);
  EXPECT_EQ(raycast.State(Index3(20, 0, 0)), CellState::kOccupied);
}

TEST(MapProjective, TheBandGrowsWithTheSquareOfDepth) {
  // sigma(z) = 0.005 + 0.02 z^2: 3 sigma is 0.188 m at 1.7 m (1.888 < 1.96,
  // freed) and 0.209 m at 1.8 m (2.009 > 1.96, not freed).
  OccupancyMapConfig config;
  config.depth_integration = DepthIntegration::kProjective;
  config.depth_noise_quadratic_per_m = 0.02;
  AxisCamera camera(15, 11, 10.0, 1.96f);
  OccupancyMap map(config);
  ASSERT_TRUE(map.InsertDepthImage(camera.view, camera.T).ok());
  const std::vector<CellState> axis = AxisCells(map, 21);
  for (int x = 1; x <= 17; ++x) EXPECT_EQ(axis[x], CellState::kFree) << x;
  EXPECT_EQ(axis[18], CellState::kUnknown);
  EXPECT_EQ(axis[19], CellState::kUnknown);
  EXPECT_EQ(axis[20], CellState::kOccupied);
}

TEST(MapProjective, AThinPoleBeforeAWallIsNotErased) {
  // Cell 20 (x in [2.0, 2.1]) holds the back of a thin pole whose front,
  // at depth 1.93 m, is seen by pixel column 30 only (its endpoints fall in
  // cell 19); the wall behind is at 3 m. Rays of columns 28-32 cross cell
  // 20, so ray casting erases it; its footprint holds column 30, so the
  // projective path keeps it.
  AxisCamera camera(61, 41, 80.0, 3.0f);
  for (int v = 0; v < 41; ++v) camera.At(30, v) = 1.93f;
  const Eigen::AlignedBox3d pole_cell(Vector3d(2.01, 0.01, 0.01),
                                      Vector3d(2.09, 0.09, 0.09));
  OccupancyMapConfig config;
  for (const DepthIntegration integration :
       {DepthIntegration::kProjective, DepthIntegration::kRaycast}) {
    config.depth_integration = integration;
    OccupancyMap map(config);
    map.SetRegion(pole_cell, CellState::kOccupied);
    for (int i = 0; i < 10; ++i) {
      ASSERT_TRUE(map.InsertDepthImage(camera.view, camera.T).ok());
    }
    EXPECT_EQ(map.State(Index3(20, 0, 0)),
              integration == DepthIntegration::kProjective
                  ? CellState::kOccupied
                  : CellState::kFree)
        << DepthIntegrationName(integration);
    EXPECT_EQ(map.State(Index3(19, 0, 0)), CellState::kOccupied);
  }
}

TEST(MapProjective, EveryInsertFindsItsEndpointsAgain) {
  // The per-scan marks are cleared after a projective insert, and after a
  // ray-cast insert (a point cloud) before the next projective one: each
  // insert of the same image gives the same hits.
  OccupancyMapConfig config;
  config.depth_integration = DepthIntegration::kProjective;
  OccupancyMap map(config);
  AxisCamera camera(15, 11, 10.0, 1.96f);
  const auto first = map.InsertDepthImage(camera.view, camera.T);
  ASSERT_TRUE(first.ok());
  ASSERT_GT(first->occupied_updates, 0);
  const auto second = map.InsertDepthImage(camera.view, camera.T);
  ASSERT_TRUE(second.ok());
  EXPECT_EQ(second->occupied_updates, first->occupied_updates);
  ASSERT_TRUE(map.InsertPointCloud({Vector3f(2.05f, 0.05f, 0.05f)},
                                   camera.T.translation())
                  .ok());
  const auto third = map.InsertDepthImage(camera.view, camera.T);
  ASSERT_TRUE(third.ok());
  EXPECT_EQ(third->occupied_updates, first->occupied_updates);
}

// The projective path gives the same cells their hits as ray casting (the
// same endpoint rules), though it skips most pixels before the per-scan
// marks (those whose cell equals a neighbour's: to the left, above, above
// right, two to the right above): on the corridor's slanted walls, floor
// and ceiling at two image sizes, one insert into an empty map occupies
// the same cells either way (a cell both hit and crossed in one scan gets
// only the hit on both paths; later inserts free cells differently).
TEST(MapProjective, HitsTheSameCellsAsRayCasting) {
  for (const auto& [width, height] : {std::pair{160, 120}, {320, 240}}) {
    for (int i = 0; i < 4; ++i) {
      const mt::CorridorFrame f = mt::MakeCorridorFrame(i, width, height);
      OccupancyMapConfig config;
      config.depth_integration = DepthIntegration::kRaycast;
      OccupancyMap raycast(config);
      config.depth_integration = DepthIntegration::kProjective;
      OccupancyMap projective(config);
      raycast.MoveWindowTo(f.T_world_camera.translation());
      projective.MoveWindowTo(f.T_world_camera.translation());
      const auto a = raycast.InsertDepthImage(View(f), f.T_world_camera);
      const auto b = projective.InsertDepthImage(View(f), f.T_world_camera);
      ASSERT_TRUE(a.ok() && b.ok());
      EXPECT_EQ(b->occupied_updates, a->occupied_updates) << width << " " << i;
      int occupied = 0;
      ForEachWindowCell(raycast, [&](const Index3& g) {
        const bool r = raycast.State(g) == CellState::kOccupied;
        ASSERT_EQ(projective.State(g) == CellState::kOccupied, r)
            << width << " frame " << i << ": " << g.transpose();
        occupied += r;
      });
      EXPECT_EQ(occupied, a->occupied_updates);
      EXPECT_GT(occupied, 500);
    }
  }
}

// The projective misses keep the window's cached bits (dirty, free clamp,
// occupied) and the inflation counters, written a word at a time: after
// every insert the bits match the cells; where the frames see through a
// block set occupied (and written back first, so its cells are clean), its
// cells turn free, their inflation goes, and the write-back brings the
// octree to the window's values.
TEST(MapProjective, MissesKeepTheCachedBitsAndInflation) {
  OccupancyMapConfig config;
  config.depth_integration = DepthIntegration::kProjective;
  config.inflation_radius_m = 0.25;
  OccupancyMap map(config);
  const mt::CorridorFrame f = mt::MakeCorridorFrame(0, 160, 120);
  const Vector3d ahead =
      f.T_world_camera * Vector3d(0.0, 0.0, 1.2);  // optical axis, 1.2 m
  const Eigen::AlignedBox3d block(ahead - Vector3d::Constant(0.2),
                                  ahead + Vector3d::Constant(0.2));
  map.MoveWindowTo(f.T_world_camera.translation(), true);
  map.SetRegion(block, CellState::kOccupied);
  map.SyncOctree();  // the block's cells clean
  const Index3 centre = map.IndexOf(ahead);
  ASSERT_EQ(map.State(centre), CellState::kOccupied);
  for (int i = 0; i < 12; ++i) {
    ASSERT_TRUE(map.InsertDepthImage(View(f), f.T_world_camera).ok());
    ASSERT_TRUE(map.VerifyWindowCaches().ok()) << i;
  }
  EXPECT_EQ(map.State(centre), CellState::kFree);
  // The counters around the block (every cell there is inside the window
  // by more than the radius), exactly.
  const Index3 lo = map.IndexOf(block.min()) - Index3::Constant(5);
  const Index3 hi = map.IndexOf(block.max()) + Index3::Constant(5);
  std::vector<Index3> cells;
  for (int z = lo.z(); z <= hi.z(); ++z)
    for (int y = lo.y(); y <= hi.y(); ++y)
      for (int x = lo.x(); x <= hi.x(); ++x) cells.emplace_back(x, y, z);
  for (const Index3& g : cells) {
    ASSERT_TRUE(map.window().ContainsWithMargin(g, 2));
    ASSERT_EQ(map.window().InflationCountAt(g), BruteInflationCount(map, g))
        << g.transpose();
  }
  // The write-back: the octree holds the window's states.
  std::vector<CellState> window_states;
  for (const Index3& g : cells) window_states.push_back(map.State(g));
  const octomap::OcTree& tree = map.octree();
  for (size_t i = 0; i < cells.size(); ++i) {
    ASSERT_EQ(OctreeState(tree, cells[i]), window_states[i])
        << cells[i].transpose();
  }
}

// Where the occupancy threshold lies at or below a miss's log-odds, one
// miss makes an unknown cell occupied: its inflation is added then, as for
// a hit (the counters around it exact).
TEST(MapProjective, AMissThatOccupiesAnUnknownCellInflatesIt) {
  OccupancyMapConfig config;
  config.depth_integration = DepthIntegration::kProjective;
  config.inflation_radius_m = 0.25;
  config.occupancy_threshold = 0.35;  // below prob_miss (0.4)
  OccupancyMap map(config);
  const mt::CorridorFrame f = mt::MakeCorridorFrame(0, 160, 120);
  map.MoveWindowTo(f.T_world_camera.translation(), true);
  ASSERT_TRUE(map.InsertDepthImage(View(f), f.T_world_camera).ok());
  ASSERT_TRUE(map.VerifyWindowCaches().ok());
  const Index3 ahead = map.IndexOf(f.T_world_camera * Vector3d(0, 0, 1.2));
  ASSERT_EQ(map.State(ahead), CellState::kOccupied);  // one miss
  for (int dz = -6; dz <= 6; ++dz)
    for (int dy = -6; dy <= 6; ++dy)
      for (int dx = -6; dx <= 6; ++dx) {
        const Index3 g = ahead + Index3(dx, dy, dz);
        ASSERT_EQ(map.window().InflationCountAt(g), BruteInflationCount(map, g))
            << g.transpose();
      }
}

TEST(MapProjective, FrustumCellsOutsideTheWindowAreFreedInTheOctree) {
  OccupancyMapConfig config;
  config.window_size_m = Vector3d(2.0, 2.0, 2.0);  // x in [-1, 1]
  AxisCamera camera(15, 11, 10.0, 3.0f);
  for (const DepthIntegration integration :
       {DepthIntegration::kProjective, DepthIntegration::kRaycast}) {
    config.depth_integration = integration;
    OccupancyMap map(config);
    ASSERT_FALSE(map.InWindow(Index3(25, 0, 0)));
    ASSERT_TRUE(map.InsertDepthImage(camera.view, camera.T).ok());
    for (int x = 5; x <= 28; ++x) {
      EXPECT_EQ(map.State(Index3(x, 0, 0)), CellState::kFree)
          << x << " " << DepthIntegrationName(integration);
    }
    EXPECT_EQ(map.State(Index3(30, 0, 0)), CellState::kOccupied);
    map.SyncOctree();
    EXPECT_EQ(map.State(Index3(25, 0, 0)), CellState::kFree);
  }
}

TEST(MapInsert, PointsOutsideBoundsAreNotOccupiedAndCellsOutsideUntouched) {
  OccupancyMapConfig config;
  config.bounds_m =
      Eigen::AlignedBox3d(Vector3d(-1, -1, -1), Vector3d(1, 1, 1));
  OccupancyMap map(config);
  const auto stats =
      map.InsertPointCloud({Vector3f(1.55f, 0.05f, 0.05f),   // outside
                            Vector3f(0.55f, 0.55f, 0.05f)},  // inside
                           Vector3d(0.05, 0.05, 0.05));
  ASSERT_TRUE(stats.ok());
  EXPECT_EQ(stats->outside_bounds, 1);
  EXPECT_EQ(stats->occupied_updates, 1);
  EXPECT_EQ(map.State(Vector3d(1.55, 0.05, 0.05)), CellState::kUnknown);
  EXPECT_EQ(map.State(Vector3d(0.55, 0.55, 0.05)), CellState::kOccupied);
  // The ray is clipped at the bounds: free inside, untouched outside.
  EXPECT_EQ(map.State(Vector3d(0.95, 0.05, 0.05)), CellState::kFree);
  for (double x = 1.05; x < 1.6; x += 0.1) {
    EXPECT_EQ(map.State(Vector3d(x, 0.05, 0.05)), CellState::kUnknown) << x;
  }
  EXPECT_FALSE(map.InBounds(map.IndexOf(Vector3d(1.05, 0, 0))));
  EXPECT_TRUE(map.InBounds(map.IndexOf(Vector3d(0.95, 0, 0))));
}

TEST(MapInsert, DepthImageEqualsEquivalentPointCloud) {
  OccupancyMapConfig config;
  // The ray-cast depth path is the one that equals OctoMap's rays.
  config.depth_integration = DepthIntegration::kRaycast;
  OccupancyMap from_depth(config), from_cloud(config);
  for (int i = 0; i < 3; ++i) {
    const mt::CorridorFrame f = mt::MakeCorridorFrame(i, 160, 120);
    const Vector3d o = f.T_world_camera.translation();
    from_depth.MoveWindowTo(o);
    from_cloud.MoveWindowTo(o);
    const auto a = from_depth.InsertDepthImage(View(f), f.T_world_camera);
    const auto b =
        from_cloud.InsertPointCloud(mt::FrameToCloud(f, config.max_range_m), o);
    ASSERT_TRUE(a.ok() && b.ok());
    // The depth image repeats the few cut rays whose far endpoint cell
    // its neighbouring pixels do not share (InsertStats::rays); the cells
    // and their updates are the same.
    EXPECT_GE(a->rays, b->rays);
    EXPECT_LE(a->rays - b->rays, b->rays / 100);
    EXPECT_EQ(a->no_return, b->no_return);
    EXPECT_EQ(a->occupied_updates, b->occupied_updates);
    EXPECT_EQ(a->free_updates, b->free_updates);
    EXPECT_GT(a->no_return, 0);
    EXPECT_GT(a->occupied_updates, 0);
  }
  int64_t touched = 0;
  ForEachWindowCell(from_depth, [&](const Index3& g) {
    ASSERT_EQ(from_depth.State(g), from_cloud.State(g)) << g.transpose();
    touched += from_depth.State(g) != CellState::kUnknown;
  });
  EXPECT_GT(touched, 1000);
  // Float depth in metres gives the same map as millimetres.
  OccupancyMap from_float(config);
  const mt::CorridorFrame f = mt::MakeCorridorFrame(0, 160, 120);
  std::vector<float> metres(f.depth_mm.size());
  for (size_t i = 0; i < metres.size(); ++i) {
    metres[i] = f.depth_mm[i] == 0 ? 0.0f : float(f.depth_mm[i] / 1000.0);
  }
  OccupancyMap from_mm(config);
  DepthImageView fv;
  fv.intrinsics = f.intrinsics;
  fv.depth_m = metres.data();
  from_float.MoveWindowTo(f.T_world_camera.translation());
  from_mm.MoveWindowTo(f.T_world_camera.translation());
  ASSERT_TRUE(from_float.InsertDepthImage(fv, f.T_world_camera).ok());
  ASSERT_TRUE(from_mm.InsertDepthImage(View(f), f.T_world_camera).ok());
  int64_t differ = 0, known = 0;
  ForEachWindowCell(from_mm, [&](const Index3& g) {
    differ += from_mm.State(g) != from_float.State(g);
    known += from_mm.State(g) != CellState::kUnknown;
  });
  // float(mm / 1000) differs from mm / 1000.0 by < 1e-7 m: a handful of
  // cells on voxel borders at most.
  EXPECT_LE(differ, known / 1000);
}

// The acceptance property of the benchmark: same frames into OctoMap's own
// insertPointCloud(discretize=true) give the same map on >= 99% of the cells
// either touched.
TEST(MapInsert, AgreesWithOctomapOnCorridorFrames) {
  OccupancyMapConfig config;
  // The ray-cast depth path is the one that equals OctoMap's rays.
  config.depth_integration = DepthIntegration::kRaycast;
  OccupancyMap map(config);
  auto peer = mt::MakePeerTree(config);
  map.MoveWindowTo(mt::MakeCorridorFrame(0).T_world_camera.translation(), true);
  for (int i = 0; i < 8; ++i) {
    const mt::CorridorFrame f = mt::MakeCorridorFrame(i);
    ASSERT_TRUE(map.InsertDepthImage(View(f), f.T_world_camera).ok());
    const Vector3d o = f.T_world_camera.translation();
    peer->insertPointCloud(
        mt::ToOctomapCloud(mt::FrameToCloud(f, config.max_range_m)),
        octomap::point3d(o.x(), o.y(), o.z()), config.max_range_m,
        /*lazy_eval=*/false, /*discretize=*/true);
  }
  const mt::Agreement a = mt::CompareWithPeer(map, *peer);
  EXPECT_GT(a.touched, 20000);
  EXPECT_GE(a.percent(), 99.0) << a.agree << " of " << a.touched;
}

// With the early ray stop off, where the window lies changes nothing: a
// map whose window is centred on each frame's sensor and one whose window is
// moved off it (origins that are not multiples of the size, so the ring
// buffer wraps inside the frustum and the storage-order fusion of the freed
// cells has to undo the wrap; rays leaving the window take the octree path)
// hold bit-identical log-odds in every cell after the same frames. Both
// agree with OctoMap's insertPointCloud(discretize=true) on >= 99.9% of the
// cells (the rest: max-range cuts OctoMap computes in float).
TEST(MapInsert, WithoutEarlyStopTheWindowPlacementChangesNoCell) {
  OccupancyMapConfig config;
  // The ray-cast depth path is the one that equals OctoMap's rays.
  config.depth_integration = DepthIntegration::kRaycast;
  config.free_ray_stop_after_seen_cells = 0;
  OccupancyMap centred(config), offset(config);
  auto peer = mt::MakePeerTree(config);
  int wrapped = 0;
  for (int i = 0; i < 8; ++i) {
    const mt::CorridorFrame f = mt::MakeCorridorFrame(i, 160, 120);
    const Vector3d o = f.T_world_camera.translation();
    centred.MoveWindowTo(o, true);
    offset.MoveWindowTo(o + Vector3d(3.3 + 0.1 * i, -0.2 * i - 3.0, 0.75),
                        true);
    const Index3 origin = offset.window().origin();
    const Index3 size = offset.window().size();
    for (int k = 0; k < 3; ++k) {
      wrapped += (origin[k] % size[k] + size[k]) % size[k] != 0;
    }
    ASSERT_TRUE(centred.InsertDepthImage(View(f), f.T_world_camera).ok());
    ASSERT_TRUE(offset.InsertDepthImage(View(f), f.T_world_camera).ok());
    peer->insertPointCloud(
        mt::ToOctomapCloud(mt::FrameToCloud(f, config.max_range_m)),
        octomap::point3d(o.x(), o.y(), o.z()), config.max_range_m,
        /*lazy_eval=*/false, /*discretize=*/true);
  }
  EXPECT_EQ(wrapped, 24);
  const octomap::OcTree& tree_a = centred.octree();  // synced
  const octomap::OcTree& tree_b = offset.octree();
  // Every finest cell either map holds (pruned leaves expanded).
  std::unordered_set<uint64_t> cells;
  mt::CollectCells(tree_a, &cells);
  mt::CollectCells(tree_b, &cells);
  for (const uint64_t packed : cells) {
    const octomap::OcTreeKey key(uint16_t(packed >> 32),
                                 uint16_t((packed >> 16) & 0xffff),
                                 uint16_t(packed & 0xffff));
    const octomap::OcTreeNode* a = tree_a.search(key);
    const octomap::OcTreeNode* b = tree_b.search(key);
    ASSERT_EQ(a == nullptr, b == nullptr) << packed;
    if (a != nullptr) {
      ASSERT_EQ(a->getLogOdds(), b->getLogOdds()) << packed;
    }
  }
  EXPECT_GT(cells.size(), 20000u);
  for (OccupancyMap* map : {&centred, &offset}) {
    const mt::Agreement a = mt::CompareWithPeer(*map, *peer);
    EXPECT_GE(a.percent(), 99.9) << a.agree << " of " << a.touched;
  }
}

// --- Window and octree
// -------------------------------------------------------------

// Deferred write-back (deferred_write_back_cells_per_insert) changes when
// cells that leave the window reach the octree, never what the map holds:
// a map writing them during each scroll and one deferring them (budget 1,
// so the pending set lives across many scrolls) stay equal cell by cell
// after every call, with inserts reaching beyond the window (their octree
// updates meet pending cells), scrolls back over pending cells and boxes
// set outside the window, and their full-probability trees end equal.
// 200 points within +-2.8 m (x, y) and +-0.8 m (z) of `vehicle`.
std::vector<Vector3f> PointsAround(const Vector3d& vehicle, std::mt19937* rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<Vector3f> points;
  for (int i = 0; i < 200; ++i) {
    points.push_back(
        (vehicle + Vector3d(2.8 * u(*rng), 2.8 * u(*rng), 0.8 * u(*rng)))
            .cast<float>());
  }
  return points;
}

// Same state in every cell of the 8 x 8 x 2.4 m box around the origin.
void ExpectSameCells(const OccupancyMap& a, const OccupancyMap& b, int step) {
  for (int z = -12; z < 12; ++z) {
    for (int y = -40; y < 40; ++y) {
      for (int x = -40; x < 40; ++x) {
        const Index3 g(x, y, z);
        ASSERT_EQ(a.State(g), b.State(g))
            << "step " << step << " cell " << g.transpose();
      }
    }
  }
}

TEST(MapWindow, DeferredWriteBackHoldsTheSameMapAsDirect) {
  OccupancyMapConfig config;
  config.window_size_m = Vector3d(4.0, 4.0, 2.0);  // small: many scrolls
  config.window_recenter_distance_m = 0.3;
  config.max_range_m = 3.0;  // rays leave the window
  OccupancyMapConfig deferred_config = config;
  config.deferred_write_back_cells_per_insert = 0;
  deferred_config.deferred_write_back_cells_per_insert = 1;
  OccupancyMap direct(config), deferred(deferred_config);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Vector3d vehicle(0.0, 0.0, 0.0);
  size_t max_pending = 0;
  for (int step = 0; step < 40; ++step) {
    // Back and forth along x, so the window scrolls back over cells that
    // left it a few steps earlier.
    vehicle.x() = 1.5 * std::sin(0.5 * step) + 0.2 * u(rng);
    vehicle.y() = 0.2 * u(rng);
    EXPECT_EQ(direct.MoveWindowTo(vehicle), deferred.MoveWindowTo(vehicle));
    max_pending = std::max(max_pending, deferred.PendingWriteBackCells());
    const std::vector<Vector3f> points = PointsAround(vehicle, &rng);
    ASSERT_TRUE(direct.InsertPointCloud(points, vehicle).ok());
    ASSERT_TRUE(deferred.InsertPointCloud(points, vehicle).ok());
    if (step % 10 == 5) {
      const Eigen::AlignedBox3d box(vehicle + Vector3d(2.5, -0.5, -0.3),
                                    vehicle + Vector3d(3.2, 0.5, 0.3));
      direct.SetRegion(box, CellState::kOccupied);
      deferred.SetRegion(box, CellState::kOccupied);
    }
    ExpectSameCells(direct, deferred, step);
  }
  EXPECT_GT(max_pending, 100u);  // the deferral was exercised
  EXPECT_EQ(direct.PendingWriteBackCells(), 0u);
  absl::StatusOr<std::string> a = direct.ToOtBytes();
  absl::StatusOr<std::string> b = deferred.ToOtBytes();
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(deferred.PendingWriteBackCells(), 0u);  // synced for the bytes
  EXPECT_EQ(*a, *b);
}

// Cells that leave the window, come back from the pending write-backs and
// leave again before any insert wrote them back (scrolls on several axes
// at once, both signs, rows that wrap the ring buffer): every query and
// the synced octree are the same as with the write-back done at once.
TEST(MapWindow, CellsPendingTwiceBeforeTheirWriteBackKeepTheSameMap) {
  OccupancyMapConfig config;
  config.window_size_m = Vector3d(3.0, 3.0, 1.6);
  config.max_range_m = 2.5;
  OccupancyMapConfig deferred_config = config;
  config.deferred_write_back_cells_per_insert = 0;
  deferred_config.deferred_write_back_cells_per_insert = 1;
  OccupancyMap direct(config), deferred(deferred_config);
  std::mt19937 rng(5);
  const std::vector<Vector3d> stops = {
      {0.0, 0.0, 0.0},    {0.75, 0.0, 0.0},     {0.0, 0.0, 0.0},
      {0.65, -0.45, 0.2}, {-0.35, 0.55, -0.25}, {0.65, -0.45, 0.2},
      {0.0, 0.0, 0.0},    {-0.85, -0.85, 0.3},  {0.0, 0.0, 0.0}};
  for (int lap = 0; lap < 3; ++lap) {
    const Vector3d at = stops[3 * lap];
    direct.MoveWindowTo(at, /*force=*/true);
    deferred.MoveWindowTo(at, /*force=*/true);
    const std::vector<Vector3f> points = PointsAround(at, &rng);
    ASSERT_TRUE(direct.InsertPointCloud(points, at).ok());
    ASSERT_TRUE(deferred.InsertPointCloud(points, at).ok());
    // Away and back and away with no insert between: nothing written back.
    for (size_t k = 0; k < stops.size(); ++k) {
      const size_t pending = deferred.PendingWriteBackCells();
      direct.MoveWindowTo(stops[k], /*force=*/true);
      deferred.MoveWindowTo(stops[k], /*force=*/true);
      EXPECT_EQ(direct.window().origin(), deferred.window().origin());
      ExpectSameCells(direct, deferred, 100 * lap + int(k));
      if (k == 1 && lap == 0) {
        EXPECT_GT(deferred.PendingWriteBackCells(), pending);
      }
    }
  }
  EXPECT_GT(deferred.PendingWriteBackCells(), 100u);
  absl::StatusOr<std::string> a = direct.ToOtBytes();
  absl::StatusOr<std::string> b = deferred.ToOtBytes();
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(*a, *b);
}

// With the write-back left to the caller, an insert only owes it: the
// caller's WriteBackOwedCells() runs one share, or the next insert runs it
// first; the map is the same as written back at once throughout.
TEST(MapWindow, WriteBackOwedByTheInsertRunsLaterWithTheSameMap) {
  OccupancyMapConfig config;
  config.window_size_m = Vector3d(4.0, 4.0, 2.0);  // small: many scrolls
  config.window_recenter_distance_m = 0.3;
  config.max_range_m = 3.0;
  OccupancyMapConfig direct_config = config;
  direct_config.deferred_write_back_cells_per_insert = 0;
  config.deferred_write_back_cells_per_insert = 1;
  OccupancyMap direct(direct_config), owed(config);
  owed.set_write_back_in_insert(false);
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  int owed_inserts = 0, caller_runs = 0;
  for (int step = 0; step < 40; ++step) {
    const Vector3d vehicle(1.5 * std::sin(0.5 * step) + 0.2 * u(rng),
                           0.2 * u(rng), 0.0);
    direct.MoveWindowTo(vehicle);
    owed.MoveWindowTo(vehicle);
    const std::vector<Vector3f> points = PointsAround(vehicle, &rng);
    ASSERT_TRUE(direct.InsertPointCloud(points, vehicle).ok());
    ASSERT_TRUE(owed.InsertPointCloud(points, vehicle).ok());
    // The insert wrote nothing back itself (it may have run the share an
    // earlier insert still owed, before its own rays).
    EXPECT_EQ(owed.WriteBackOwed(), owed.PendingWriteBackCells() > 0);
    owed_inserts += owed.WriteBackOwed();
    if (step % 2 == 0 && owed.WriteBackOwed()) {
      const size_t pending = owed.PendingWriteBackCells();
      owed.WriteBackOwedCells();
      ++caller_runs;
      EXPECT_FALSE(owed.WriteBackOwed());
      EXPECT_LT(owed.PendingWriteBackCells(), pending);
    }
    ExpectSameCells(direct, owed, step);
  }
  EXPECT_GT(owed_inserts, 5);  // both paths were exercised
  EXPECT_GT(caller_runs, 2);
  absl::StatusOr<std::string> a = direct.ToOtBytes();
  absl::StatusOr<std::string> b = owed.ToOtBytes();
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_FALSE(owed.WriteBackOwed());  // synced for the bytes
  EXPECT_EQ(*a, *b);
}

TEST(MapWindow, AfterRandomInsertsAndScrollsWindowAgreesWithOctree) {
  OccupancyMapConfig config;
  config.window_size_m = Vector3d(4.0, 4.0, 2.0);  // small: many scrolls
  config.window_recenter_distance_m = 0.5;
  config.max_range_m = 2.5;
  OccupancyMap map(config);
  std::mt19937 rng(42);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Vector3d vehicle(0.0, 0.0, 0.0);
  int scrolls = 0;
  // A patch observed first, far from the random walk, then revisited.
  const Vector3d patch_origin(-12.0, 12.0, 0.0);
  const Vector3d patch(-11.65, 12.25, 0.15);
  map.MoveWindowTo(patch_origin, /*force=*/true);
  ASSERT_TRUE(map.InsertPointCloud({patch.cast<float>()}, patch_origin).ok());
  const Index3 patch_cell = map.IndexOf(patch);
  ASSERT_EQ(map.State(patch_cell), CellState::kOccupied);
  const Index3 patch_free = map.IndexOf(Vector3d(-11.85, 12.05, 0.05));
  ASSERT_EQ(map.State(patch_free), CellState::kFree);
  map.MoveWindowTo(vehicle, /*force=*/true);
  for (int step = 0; step < 60; ++step) {
    vehicle += Vector3d(0.3 * u(rng), 0.3 * u(rng), 0.1 * u(rng));
    if (step == 30) vehicle = Vector3d(8.0, -6.0, 1.0);  // far away
    const uint64_t rev = map.revision();
    scrolls += map.MoveWindowTo(vehicle);
    EXPECT_EQ(map.revision(), rev);  // scrolling is not a change
    std::vector<Vector3f> points;
    for (int i = 0; i < 300; ++i) {
      points.push_back(
          (vehicle + Vector3d(3.0 * u(rng), 3.0 * u(rng), 1.5 * u(rng)))
              .cast<float>());
    }
    ASSERT_TRUE(map.InsertPointCloud(points, vehicle).ok());
    if (step % 10 == 5) {
      map.SetRegion(Eigen::AlignedBox3d(vehicle, vehicle + Vector3d::Ones()),
                    step % 20 == 5 ? CellState::kFree : CellState::kUnknown);
    }
    ASSERT_TRUE(map.VerifyWindowCaches().ok()) << step;
  }
  EXPECT_GT(scrolls, 5);
  map.SyncOctree();
  const octomap::OcTree& tree = map.octree();
  int64_t known = 0;
  ForEachWindowCell(map, [&](const Index3& g) {
    ASSERT_EQ(map.window().StateAt(g), OctreeState(tree, g)) << g.transpose();
    known += map.window().StateAt(g) != CellState::kUnknown;
  });
  EXPECT_GT(known, 1000);
  // Back to the patch: it was scrolled out (and written back), and comes
  // back with its state.
  ASSERT_FALSE(map.InWindow(patch_cell));
  EXPECT_EQ(map.State(patch_cell), CellState::kOccupied);  // from the octree
  map.MoveWindowTo(patch_origin, /*force=*/true);
  ASSERT_TRUE(map.InWindow(patch_cell));
  EXPECT_EQ(map.window().StateAt(patch_cell), CellState::kOccupied);
  EXPECT_EQ(map.window().StateAt(patch_free), CellState::kFree);
  EXPECT_TRUE(map.VerifyWindowCaches().ok());
}

TEST(MapWindow, MoveWindowHysteresis) {
  const OccupancyMapConfig config;
  const double h = config.window_recenter_distance_m;
  OccupancyMap map(config);
  const Vector3d c = map.WindowCenter();
  // Within the hysteresis in every axis: no scroll; beyond it in one: the
  // window re-centres on the position (to a cell).
  EXPECT_FALSE(map.MoveWindowTo(c + Vector3d(0.9 * h, -0.9 * h, 0.9 * h)));
  EXPECT_TRUE(map.MoveWindowTo(c + Vector3d(h + 0.2, 0.0, 0.0)));
  EXPECT_NEAR(map.WindowCenter().x(), c.x() + h + 0.2, 0.05 + 1e-9);
  EXPECT_TRUE(map.MoveWindowTo(Vector3d(1.5, 0.0, 0.0), /*force=*/true));
  const Eigen::AlignedBox3d b = map.WindowBounds();
  EXPECT_NEAR(b.sizes().x(), 12.0, 1e-9);
  EXPECT_NEAR(b.sizes().z(), 4.0, 1e-9);
}

// --- SetRegion and revision
// ----------------------------------------------------------

TEST(MapRegion, ForgettingWholeOctreeBlocksKeepsTheTreeSound) {
  // Cells outside the window made unknown again, whole 2x2x2 and 4x4x4
  // blocks and then everything: OcTree::deleteNode would leave each emptied
  // parent's children array allocated and abort (Debian's liboctomap keeps
  // its asserts) when deleting that parent (OctoMap/octomap#287).
  OccupancyMapConfig config;
  config.window_size_m = Vector3d(1.0, 1.0, 1.0);
  OccupancyMap map(config);
  const Eigen::AlignedBox3d far(Vector3d(20.0, 20.0, 0.0),
                                Vector3d(20.8, 20.8, 0.8));
  map.SetRegion(far, CellState::kOccupied);
  map.SetRegion(Eigen::AlignedBox3d(Vector3d(30.0, 30.0, 0.0),
                                    Vector3d(30.05, 30.05, 0.05)),
                CellState::kFree);
  map.SyncOctree();
  const Index3 corner = map.IndexOf(Vector3d(20.05, 20.05, 0.05));
  ASSERT_FALSE(map.InWindow(corner));
  ASSERT_EQ(map.State(corner), CellState::kOccupied);
  // A 2x2x2 block (one octree parent), then a 4x4x4 one.
  map.SetRegion(Eigen::AlignedBox3d(Vector3d(20.0, 20.0, 0.0),
                                    Vector3d(20.19, 20.19, 0.19)),
                CellState::kUnknown);
  map.SetRegion(Eigen::AlignedBox3d(Vector3d(20.4, 20.4, 0.4),
                                    Vector3d(20.79, 20.79, 0.79)),
                CellState::kUnknown);
  map.SyncOctree();
  EXPECT_EQ(map.State(corner), CellState::kUnknown);
  EXPECT_EQ(map.State(Vector3d(20.45, 20.45, 0.45)), CellState::kUnknown);
  EXPECT_EQ(map.State(Vector3d(20.25, 20.25, 0.25)), CellState::kOccupied);
  // Everything: the tree empties, and every cell reads unknown (a childless
  // root left behind would read as one known block).
  map.SetRegion(far, CellState::kUnknown);
  map.SetRegion(Eigen::AlignedBox3d(Vector3d(30.0, 30.0, 0.0),
                                    Vector3d(30.05, 30.05, 0.05)),
                CellState::kUnknown);
  map.SyncOctree();
  EXPECT_EQ(map.KnownLeaves(), 0u);
  EXPECT_EQ(map.State(Vector3d(25.05, 25.05, 0.05)), CellState::kUnknown);
  EXPECT_EQ(map.State(corner), CellState::kUnknown);
  // And the map takes new knowledge again.
  map.SetRegion(far, CellState::kFree);
  map.SyncOctree();
  EXPECT_EQ(map.State(corner), CellState::kFree);
  EXPECT_TRUE(map.VerifyWindowCaches().ok());
}

TEST(MapRegion, SetRegionInsideAndOutsideWindowAndRevision) {
  OccupancyMapConfig config;
  OccupancyMap map(config);
  uint64_t rev = map.revision();
  const Eigen::AlignedBox3d box(Vector3d(0.0, 0.0, 0.0),
                                Vector3d(0.3, 0.2, 0.1));
  map.SetRegion(box, CellState::kOccupied);
  EXPECT_EQ(map.revision(), ++rev);
  // Centres in the box: x 0.05..0.25 (3), y 0.05, 0.15 (2), z 0.05 (1).
  int occupied = 0;
  ForEachWindowCell(map, [&](const Index3& g) {
    occupied += map.State(g) == CellState::kOccupied;
  });
  EXPECT_EQ(occupied, 6);
  const Eigen::AlignedBox3d far(Vector3d(20.0, 20.0, 0.0),
                                Vector3d(20.3, 20.3, 0.3));
  map.SetRegion(far, CellState::kFree);
  EXPECT_EQ(map.State(Vector3d(20.15, 20.15, 0.15)), CellState::kFree);
  EXPECT_EQ(map.revision(), ++rev);
  map.SetRegion(box, CellState::kUnknown);
  EXPECT_EQ(map.State(Vector3d(0.05, 0.05, 0.05)), CellState::kUnknown);
  EXPECT_FALSE(map.IsInflatedOccupied(Vector3d(0.05, 0.05, 0.05)));
  EXPECT_EQ(map.revision(), ++rev);
  ASSERT_TRUE(map.InsertPointCloud({Vector3f(2.5f, 2.0f, 1.0f)},
                                   Vector3d(2.0, 2.0, 1.0))
                  .ok());
  EXPECT_EQ(map.revision(), ++rev);
  map.SyncOctree();
  EXPECT_EQ(map.revision(), rev);
  const octomap::OcTree& tree = map.octree();
  const auto* node = tree.search(tree.coordToKey(20.15, 20.15, 0.15));
  ASSERT_NE(node, nullptr);
  EXPECT_FLOAT_EQ(node->getLogOdds(), tree.getClampingThresMinLog());
  EXPECT_EQ(tree.search(tree.coordToKey(0.05, 0.05, 0.05)), nullptr);
}

// --- Inflation
// -----------------------------------------------------------------------

// Scrolls whose slabs are wider than a 64-bit word of the per-slot bit
// masks (an 80-cell slab: each row's run of cleared bits spans two or three
// words) leave the cached bits equal to the cells, and the map the same
// after the window comes back.
TEST(MapWindow, ScrollsBySlabsWiderThanAWordKeepTheCachesAndTheMap) {
  const OccupancyMapConfig config;  // 120 x 120 x 40 cells
  OccupancyMap map(config);
  const Vector3d start = mt::MakeCorridorFrame(0).T_world_camera.translation();
  map.MoveWindowTo(start, true);
  for (int i = 0; i < 12; ++i) {
    const mt::CorridorFrame f = mt::MakeCorridorFrame(i);
    ASSERT_TRUE(map.InsertDepthImage(View(f), f.T_world_camera).ok());
  }
  ASSERT_TRUE(map.VerifyWindowCaches().ok());
  std::vector<std::pair<Index3, CellState>> before;
  ForEachWindowCell(map, [&](const Index3& g) {
    if (map.State(g) != CellState::kUnknown)
      before.emplace_back(g, map.State(g));
  });
  ASSERT_GT(before.size(), 10000u);
  const Vector3d home = map.WindowCenter();
  for (const Vector3d& step :
       {Vector3d(8.05, 0.0, 0.0), Vector3d(0.0, -8.05, 0.0),
        Vector3d(40.05, 0.0, 0.0)}) {  // the last: the whole window reloads
    ASSERT_TRUE(map.MoveWindowTo(home + step, true));
    EXPECT_TRUE(map.VerifyWindowCaches().ok()) << step.transpose();
    ASSERT_TRUE(map.MoveWindowTo(home, true));
    EXPECT_TRUE(map.VerifyWindowCaches().ok()) << step.transpose();
  }
  for (const auto& [g, state] : before) {
    ASSERT_EQ(map.State(g), state) << g.transpose();
  }
}

// A map nothing was written to yet scrolls by moving its origin only; the
// same frames then give the same map as the full scroll does (taken by a
// map whose revision an empty SetRegion bumped, its cells untouched).
TEST(MapWindow, ScrollOfAnUnwrittenMapOnlyMovesTheOrigin) {
  OccupancyMapConfig config;
  config.inflation_radius_m = 0.25;
  OccupancyMap fresh(config), written(config);
  written.SetRegion(Eigen::AlignedBox3d(), CellState::kOccupied);  // empty
  ASSERT_EQ(fresh.revision(), 0u);
  ASSERT_EQ(written.revision(), 1u);
  const mt::CorridorFrame first = mt::MakeCorridorFrame(0, 160, 120);
  // Farther than half a window on x: most of the window leaves.
  const Vector3d far = first.T_world_camera.translation() + Vector3d(8, 0, 0);
  for (OccupancyMap* map : {&fresh, &written}) {
    ASSERT_TRUE(map->MoveWindowTo(far, true));
    ASSERT_TRUE(map->MoveWindowTo(first.T_world_camera.translation(), true));
  }
  EXPECT_EQ(fresh.window().origin(), written.window().origin());
  for (int i = 0; i < 3; ++i) {
    const mt::CorridorFrame f = mt::MakeCorridorFrame(i, 160, 120);
    for (OccupancyMap* map : {&fresh, &written}) {
      map->MoveWindowTo(f.T_world_camera.translation());
      ASSERT_TRUE(map->InsertDepthImage(View(f), f.T_world_camera).ok());
    }
  }
  ASSERT_TRUE(fresh.VerifyWindowCaches().ok());
  int known = 0, inflated = 0;
  ForEachWindowCell(fresh, [&](const Index3& g) {
    ASSERT_EQ(fresh.State(g), written.State(g)) << g.transpose();
    ASSERT_EQ(fresh.window().InflatedAt(g), written.window().InflatedAt(g))
        << g.transpose();
    known += fresh.State(g) != CellState::kUnknown;
    inflated += fresh.window().InflatedAt(g);
  });
  EXPECT_GT(known, 1000);
  EXPECT_GT(inflated, 1000);
}

TEST(MapInflation, SingleCellInflatesExactlyTheSphere) {
  OccupancyMapConfig config;
  config.inflation_radius_m = 0.25;
  OccupancyMap map(config);
  const Index3 c(3, -4, 2);
  map.SetRegion(Eigen::AlignedBox3d(map.CenterOf(c), map.CenterOf(c)),
                CellState::kOccupied);
  ASSERT_EQ(map.State(c), CellState::kOccupied);
  int inflated = 0;
  for (int dz = -4; dz <= 4; ++dz)
    for (int dy = -4; dy <= 4; ++dy)
      for (int dx = -4; dx <= 4; ++dx) {
        const Index3 g = c + Index3(dx, dy, dz);
        const bool expected =
            (map.CenterOf(g) - map.CenterOf(c)).norm() <= 0.25;
        ASSERT_EQ(map.IsInflatedOccupied(g), expected) << g.transpose();
        ASSERT_EQ(map.window().InflatedAt(g), expected);
        inflated += expected;
      }
  EXPECT_EQ(inflated, 81);  // |d|^2 <= 6.25 cells^2
}

TEST(MapInflation, CountersEqualBruteForceAfterRandomInsertsAndScroll) {
  OccupancyMapConfig config;
  config.window_size_m = Vector3d(3.0, 3.0, 1.5);
  config.inflation_radius_m = 0.22;
  OccupancyMap map(config);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-1.4, 1.4);
  for (int scan = 0; scan < 20; ++scan) {
    std::vector<Vector3f> points;
    for (int i = 0; i < 200; ++i) {
      points.push_back(Vector3f(u(rng), u(rng), 0.5 * u(rng)));
    }
    ASSERT_TRUE(
        map.InsertPointCloud(points, Vector3d(0.3 * u(rng), 0, 0)).ok());
    // Scrolls on several axes at once, both signs (incremental counters).
    if (scan == 5) map.MoveWindowTo(Vector3d(-0.35, 0.4, -0.25), true);
    if (scan == 10) map.MoveWindowTo(Vector3d(0.45, -0.3, 0.2), true);
    if (scan == 15) map.MoveWindowTo(Vector3d(0.15, -0.6, 0.0), true);
  }
  const LocalWindow& w = map.window();
  int checked_counter = 0, inflated = 0;
  ForEachWindowCell(map, [&](const Index3& g) {
    const bool brute = BruteInflated(map, g);
    ASSERT_EQ(map.IsInflatedOccupied(g), brute) << g.transpose();
    if (w.ContainsWithMargin(g, w.inflation_cells())) {
      ASSERT_EQ(w.InflatedAt(g), brute) << g.transpose();
      ++checked_counter;
    }
    inflated += brute;
  });
  EXPECT_GT(checked_counter, 1000);
  EXPECT_GT(inflated, 100);
  // Outside the window: octree-backed exact query.
  for (int i = 0; i < 200; ++i) {
    const Index3 g = map.IndexOf(Vector3d(2.0 * u(rng), 2.0 * u(rng), u(rng)));
    ASSERT_EQ(map.IsInflatedOccupied(g), BruteInflated(map, g));
  }
}

// Every window cell's counter, the border included, counts exactly the
// occupied window cells within the radius (the values RecomputeInflation
// gives) after scrolls by less and more than the radius on several axes at
// once, both signs, in windows down to one narrower than the sphere (the
// scroll's leaving cells change only the staying cells' counters, the
// entering ones are counted afresh: window_sync.cc, MoveOrigin).
TEST(MapInflation, EveryWindowCounterIsExactAfterScrolls) {
  const Vector3d sizes[] = {Vector3d(3.0, 2.5, 1.5), Vector3d(0.8, 0.6, 0.5),
                            Vector3d(0.3, 0.4, 0.3)};
  for (const Vector3d& size : sizes) {
    OccupancyMapConfig config;
    config.window_size_m = size;
    config.inflation_radius_m = 0.22;  // 2 cells: the sphere is 5 wide
    OccupancyMap map(config);
    std::mt19937 rng(11);
    std::uniform_real_distribution<double> u(-1.0, 1.0);
    int occupied_seen = 0;
    for (int scan = 0; scan < 30; ++scan) {
      const Vector3d centre = map.WindowCenter();
      std::vector<Vector3f> points;
      for (int i = 0; i < 60; ++i) {
        points.push_back(
            (centre + 0.5 * size.cwiseProduct(Vector3d(u(rng), u(rng), u(rng))))
                .cast<float>());
      }
      ASSERT_TRUE(map.InsertPointCloud(points, centre).ok());
      // Up to 0.45 m per axis: from no shift to more than the radius.
      map.MoveWindowTo(centre + 0.45 * Vector3d(u(rng), u(rng), u(rng)), true);
      const LocalWindow& w = map.window();
      ForEachWindowCell(map, [&](const Index3& g) {
        const int expected = BruteInflationCount(map, g);  // 2 cells
        ASSERT_EQ(w.InflationCountAt(g), expected)
            << "window " << size.transpose() << ", scan " << scan << ", cell "
            << g.transpose();
        occupied_seen += w.StateAt(g) == CellState::kOccupied;
      });
    }
    EXPECT_GT(occupied_seen, 50) << size.transpose();
  }
}

// A cell that re-enters the window both as an octree leaf (written back
// earlier) and as a newer pending value is counted once: when it is freed
// afterwards, no inflation is left around it.
TEST(MapInflation, CellReenteringFromOctreeAndPendingCountsOnce) {
  OccupancyMapConfig config;
  config.window_size_m = Vector3d(2.0, 2.0, 2.0);
  config.inflation_radius_m = 0.15;
  OccupancyMap map(config);
  const Vector3d origin(0.05, 0.05, 0.05);
  const Vector3f wall(0.55f, 0.05f, 0.05f);
  const Index3 cell = map.IndexOf(Vector3d(0.55, 0.05, 0.05));
  const Vector3d away(-1.15, 0.05, 0.05);  // the cell leaves the window
  for (int i = 0; i < 3; ++i)
    ASSERT_TRUE(map.InsertPointCloud({wall}, origin).ok());
  ASSERT_EQ(map.State(cell), CellState::kOccupied);
  // Away, and an insert there writes the cell back to the octree.
  ASSERT_TRUE(map.MoveWindowTo(away, true));
  ASSERT_TRUE(
      map.InsertPointCloud({Vector3f(-1.15f, 0.55f, 0.05f)}, away).ok());
  // Back (loaded from its leaf), hit again, away (pending: no insert
  // flushes it), back: the leaf and the pending value both hold it.
  ASSERT_TRUE(map.MoveWindowTo(origin, true));
  ASSERT_TRUE(map.InsertPointCloud({wall}, origin).ok());
  ASSERT_TRUE(map.MoveWindowTo(away, true));
  ASSERT_TRUE(map.MoveWindowTo(origin, true));
  ASSERT_EQ(map.State(cell), CellState::kOccupied);
  ASSERT_TRUE(map.window().InflatedAt(cell));
  // Rays through it until it is free.
  const Vector3f beyond(0.95f, 0.05f, 0.05f);
  for (int i = 0; i < 20 && map.State(cell) != CellState::kFree; ++i) {
    ASSERT_TRUE(map.InsertPointCloud({beyond}, origin).ok());
  }
  ASSERT_EQ(map.State(cell), CellState::kFree);
  EXPECT_FALSE(BruteInflated(map, cell));
  EXPECT_FALSE(map.window().InflatedAt(cell));
}

// --- Queries
// ---------------------------------------------------------------------------

TEST(MapQuery, TraverseSegmentAnalyticFractions) {
  OccupancyMapConfig config;
  OccupancyMap map(config);
  const Vector3d a(0.05, 0.05, 0.05), b(1.05, 0.05, 0.05);
  // All unknown: the start cell is the first unknown.
  SegmentTraversal t = map.TraverseSegment(a, b);
  ASSERT_TRUE(t.first_unknown.has_value());
  EXPECT_EQ(t.first_unknown->cell, Index3(0, 0, 0));
  EXPECT_DOUBLE_EQ(t.first_unknown->fraction, 0.0);
  EXPECT_FALSE(t.first_occupied.has_value());
  EXPECT_EQ(t.cells_visited, 11);
  // Free up to x = 0.8, occupied cell x in [0.5, 0.6) off the line by two
  // cells (only inflated), and one on it at [0.6, 0.7).
  map.SetRegion(
      Eigen::AlignedBox3d(Vector3d(-0.5, -0.5, -0.5), Vector3d(0.8, 0.5, 0.5)),
      CellState::kFree);
  map.SetRegion(Eigen::AlignedBox3d(Vector3d(0.55, 0.25, 0.05),
                                    Vector3d(0.55, 0.25, 0.05)),
                CellState::kOccupied);
  t = map.TraverseSegment(a, b, OccupancyMap::kRaw);
  EXPECT_FALSE(t.first_occupied.has_value());
  ASSERT_TRUE(t.first_unknown.has_value());
  EXPECT_EQ(t.first_unknown->cell, Index3(8, 0, 0));
  EXPECT_NEAR(t.first_unknown->fraction, 0.75, 1e-9);
  EXPECT_TRUE(t.first_unknown->point.isApprox(Vector3d(0.8, 0.05, 0.05), 1e-9));
  t = map.TraverseSegment(a, b, OccupancyMap::kInflated);
  ASSERT_TRUE(t.first_occupied.has_value());
  // Cells x = 4..6 on the line are within 0.25 m of cell (5, 2, 0).
  EXPECT_EQ(t.first_occupied->cell, Index3(4, 0, 0));
  EXPECT_NEAR(t.first_occupied->fraction, 0.35, 1e-9);
  map.SetRegion(Eigen::AlignedBox3d(Vector3d(0.65, 0.05, 0.05),
                                    Vector3d(0.65, 0.05, 0.05)),
                CellState::kOccupied);
  t = map.TraverseSegment(a, b, OccupancyMap::kRaw);
  ASSERT_TRUE(t.first_occupied.has_value());
  EXPECT_EQ(t.first_occupied->cell, Index3(6, 0, 0));
  EXPECT_NEAR(t.first_occupied->fraction, 0.55, 1e-9);
  EXPECT_NEAR(t.first_occupied->point.x(), 0.6, 1e-9);
  // Stops once both are found: cell 8 is the last one visited.
  EXPECT_EQ(t.cells_visited, 9);
}

TEST(MapQuery, TraverseSegmentVisitsEverySampledCell) {
  OccupancyMapConfig config;
  OccupancyMap map(config);
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(-3.0, 3.0);
  std::uniform_real_distribution<double> f(0.0, 1.0);
  for (int trial = 0; trial < 300; ++trial) {
    const Vector3d a(u(rng), u(rng), 0.5 * u(rng));
    const Vector3d b(u(rng), u(rng), 0.5 * u(rng));
    // No gaps and no detours: one cell per unit step.
    const Index3 d = (map.IndexOf(b) - map.IndexOf(a)).cwiseAbs();
    SegmentTraversal t = map.TraverseSegment(a, b);
    EXPECT_EQ(t.cells_visited, d.sum() + 1);
    // A cell at a sampled point of the segment is found, with an entry
    // point on the segment inside that cell's closure.
    const double s = f(rng);
    const Vector3d p = a + s * (b - a);
    const Index3 c = map.IndexOf(p);
    map.SetRegion(Eigen::AlignedBox3d(map.CenterOf(c), map.CenterOf(c)),
                  CellState::kOccupied);
    t = map.TraverseSegment(a, b);
    ASSERT_TRUE(t.first_occupied.has_value());
    const Vector3d e = t.first_occupied->point;
    EXPECT_LE(t.first_occupied->fraction, s + 1e-9);
    EXPECT_TRUE(e.isApprox(a + t.first_occupied->fraction * (b - a), 1e-9));
    const Eigen::Vector3d lo =
        map.CenterOf(t.first_occupied->cell).array() - 0.05 - 1e-9;
    const Eigen::Vector3d hi =
        map.CenterOf(t.first_occupied->cell).array() + 0.05 + 1e-9;
    EXPECT_TRUE((e.array() >= lo.array()).all() &&
                (e.array() <= hi.array()).all());
    if (t.first_occupied->cell == c) {
      // Fine. Otherwise an earlier trial's cell lies on this segment too.
    } else {
      EXPECT_EQ(map.State(t.first_occupied->cell), CellState::kOccupied);
    }
    map.SetRegion(Eigen::AlignedBox3d(map.CenterOf(c), map.CenterOf(c)),
                  CellState::kUnknown);
  }
}

TEST(MapQuery, NearestOccupiedEqualsBruteForce) {
  OccupancyMapConfig config;
  config.window_size_m = Vector3d(4.0, 4.0, 2.0);
  OccupancyMap map(config);
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-2.5, 2.5);  // some outside window
  std::vector<Index3> occupied;
  for (int i = 0; i < 150; ++i) {
    const Vector3d p(u(rng), u(rng), 0.5 * u(rng));
    map.SetRegion(Eigen::AlignedBox3d(map.CenterOf(map.IndexOf(p)),
                                      map.CenterOf(map.IndexOf(p))),
                  CellState::kOccupied);
    occupied.push_back(map.IndexOf(p));
  }
  for (int q = 0; q < 300; ++q) {
    const Vector3d p(u(rng), u(rng), 0.5 * u(rng));
    const double radius = 0.1 + std::abs(u(rng)) * 0.4;
    double best = std::numeric_limits<double>::infinity();
    for (const Index3& g : occupied) {
      best = std::min(best, (map.CenterOf(g) - p).norm());
    }
    const auto got = map.NearestOccupied(p, radius);
    if (best > radius) {
      EXPECT_FALSE(got.has_value()) << best << " " << radius;
    } else {
      ASSERT_TRUE(got.has_value());
      EXPECT_NEAR((*got - p).norm(), best, 1e-12);
      EXPECT_EQ(map.State(*got), CellState::kOccupied);
    }
  }
  OccupancyMap empty(config);
  EXPECT_FALSE(empty.NearestOccupied(Vector3d(0, 0, 0), 1.0).has_value());
}

// --- Bad inputs
// ----------------------------------------------------------------------------

TEST(MapValidation, NanPointRejectedAndNothingChanged) {
  OccupancyMap map(OccupancyMapConfig{});
  ASSERT_TRUE(map.InsertPointCloud({Vector3f(1, 0, 0)}, Vector3d::Zero()).ok());
  const uint64_t rev = map.revision();
  const auto s = map.InsertPointCloud(
      {Vector3f(2, 0, 0), Vector3f(std::nanf(""), 0, 0)}, Vector3d::Zero());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.status().message().find("points_world[1]"), std::string::npos);
  EXPECT_EQ(map.revision(), rev);
  EXPECT_EQ(map.State(Vector3d(1.5, 0.05, 0.05)), CellState::kUnknown);
  EXPECT_EQ(map.State(Vector3d(2.05, 0.05, 0.05)), CellState::kUnknown);
  const auto o =
      map.InsertPointCloud({Vector3f(2, 0, 0)}, Vector3d(0, std::nan(""), 0));
  EXPECT_EQ(o.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(o.status().message().find("sensor_origin_world"),
            std::string::npos);
  EXPECT_EQ(map.revision(), rev);
}

TEST(MapValidation, BadDepthImagesNameTheField) {
  OccupancyMap map(OccupancyMapConfig{});
  std::vector<uint16_t> mm(4 * 3, 1000);
  std::vector<float> m(4 * 3, 1.0f);
  const Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  auto expect_bad = [&](DepthImageView v, const std::string& field) {
    const auto s = map.InsertDepthImage(v, T);
    EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument) << field;
    EXPECT_NE(s.status().message().find(field), std::string::npos)
        << s.status().message();
  };
  DepthImageView good;
  good.intrinsics = {4, 3, 2.0, 2.0, 1.5, 1.0};
  good.depth_mm = mm.data();
  DepthImageView v = good;
  v.intrinsics.width = 0;
  expect_bad(v, "width");
  v = good;
  v.intrinsics.height = -1;
  expect_bad(v, "height");
  v = good;
  v.intrinsics.fx = 0.0;
  expect_bad(v, "fx");
  v = good;
  v.intrinsics.fy = std::nan("");
  expect_bad(v, "fy");
  v = good;
  v.depth_m = m.data();
  expect_bad(v, "depth_m");
  v = good;
  v.depth_mm = nullptr;
  expect_bad(v, "depth_mm");
  v = good;
  v.depth_mm = nullptr;
  m[7] = -1.0f;
  v.depth_m = m.data();
  expect_bad(v, "depth_m[7]");
  Eigen::Isometry3d bad_pose = T;
  bad_pose.translation().x() = std::numeric_limits<double>::infinity();
  EXPECT_EQ(map.InsertDepthImage(good, bad_pose).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(map.revision(), 0u);
  EXPECT_TRUE(map.InsertDepthImage(good, T).ok());
  EXPECT_EQ(map.revision(), 1u);
}

TEST(MapValidation, BadConfigNamesTheField) {
  EXPECT_TRUE(OccupancyMap::ValidateConfig(OccupancyMapConfig{}).ok());
  auto expect_bad = [](OccupancyMapConfig c, const std::string& text) {
    const absl::Status s = OccupancyMap::ValidateConfig(c);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << text;
    EXPECT_NE(s.message().find(text), std::string::npos) << s.message();
    EXPECT_EQ(OccupancyMap::Create(c).status().code(),
              absl::StatusCode::kInvalidArgument);
  };
  OccupancyMapConfig c;
  c.resolution_m = -1;
  expect_bad(c, "resolution_m must be > 0, got -1");
  c = {};
  c.window_size_m.y() = 0;
  expect_bad(c, "window_size_m.y");
  c = {};
  c.prob_hit = 1.2;
  expect_bad(c, "prob_hit");
  c = {};
  c.prob_miss = 0.0;
  expect_bad(c, "prob_miss");
  c = {};
  c.clamping_min = 0.98;
  expect_bad(c, "clamping_min must be < clamping_max");
  c = {};
  c.occupancy_threshold = 1.0;
  expect_bad(c, "occupancy_threshold");
  c = {};
  c.max_range_m = 0;
  expect_bad(c, "max_range_m");
  c = {};
  c.inflation_radius_m = -0.1;
  expect_bad(c, "inflation_radius_m");
  c = {};
  c.window_recenter_distance_m = std::nan("");
  expect_bad(c, "window_recenter_distance_m");
  c = {};
  c.depth_integration = static_cast<DepthIntegration>(7);
  expect_bad(c, "depth_integration must be RAYCAST or PROJECTIVE, got 7");
  c = {};
  c.depth_noise_std_m = -0.001;
  expect_bad(c, "depth_noise_std_m must be >= 0");
  c = {};
  c.depth_noise_quadratic_per_m = std::nan("");
  expect_bad(c, "depth_noise_quadratic_per_m must be >= 0");
  EXPECT_TRUE(OccupancyMap::Create(OccupancyMapConfig{}).ok());
}

TEST(MapValidationDeathTest, ConstructorAbortsOnInvalidConfig) {
  OccupancyMapConfig c;
  c.resolution_m = 0;
  EXPECT_DEATH({ OccupancyMap map(c); }, "resolution_m");
}

// --- .bt files
// ---------------------------------------------------------------------------

std::string TempPath(const std::string& name) {
  return ::testing::TempDir() + "/" + name;
}

TEST(MapBt, SaveThenLoadGivesSameCellStates) {
  OccupancyMapConfig config;
  OccupancyMap map(config);
  const mt::CorridorFrame f = mt::MakeCorridorFrame(2, 160, 120);
  map.MoveWindowTo(f.T_world_camera.translation());
  ASSERT_TRUE(map.InsertDepthImage(View(f), f.T_world_camera).ok());
  map.SetRegion(
      Eigen::AlignedBox3d(Vector3d(30, 30, 0), Vector3d(30.5, 30.5, 0.5)),
      CellState::kOccupied);
  const std::string path = TempPath("roundtrip.bt");
  ASSERT_TRUE(map.SaveBt(path).ok());
  auto loaded = OccupancyMap::FromBtFile(path, config);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  EXPECT_GT(loaded->revision(), 0u);
  loaded->MoveWindowTo(f.T_world_camera.translation());
  int64_t known = 0;
  ForEachWindowCell(map, [&](const Index3& g) {
    ASSERT_EQ(map.State(g), loaded->State(g)) << g.transpose();
    known += map.State(g) != CellState::kUnknown;
  });
  EXPECT_GT(known, 1000);
  EXPECT_EQ(loaded->State(Vector3d(30.25, 30.25, 0.25)), CellState::kOccupied);
  std::remove(path.c_str());
}

TEST(MapBt, BytesRoundTripAndWindowPlacement) {
  OccupancyMapConfig config;
  OccupancyMap map(config);
  const mt::CorridorFrame f = mt::MakeCorridorFrame(2, 160, 120);
  map.MoveWindowTo(f.T_world_camera.translation());
  ASSERT_TRUE(map.InsertDepthImage(View(f), f.T_world_camera).ok());
  absl::StatusOr<std::string> bytes = map.ToBtBytes();
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  EXPECT_EQ(bytes->rfind("# Octomap OcTree binary file", 0), 0u);
  auto loaded = OccupancyMap::FromBtBytes(*bytes, config);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  loaded->SetWindowOrigin(map.window().origin());
  EXPECT_EQ(loaded->window().origin(), map.window().origin());
  int64_t known = 0;
  ForEachWindowCell(map, [&](const Index3& g) {
    ASSERT_EQ(map.State(g), loaded->State(g)) << g.transpose();
    known += map.State(g) != CellState::kUnknown;
  });
  EXPECT_GT(known, 1000);
  // The same bytes as the file writer.
  const std::string path = TempPath("bytes.bt");
  ASSERT_TRUE(map.SaveBt(path).ok());
  std::ifstream in(path, std::ios::binary);
  const std::string file((std::istreambuf_iterator<char>(in)),
                         std::istreambuf_iterator<char>());
  EXPECT_EQ(file, *bytes);
  std::remove(path.c_str());
  // Garbage and empty input are InvalidArgument.
  EXPECT_EQ(OccupancyMap::FromBtBytes("not a map", config).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(OccupancyMap::FromBtBytes("", config).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(
      OccupancyMap::FromBtBytes(bytes->substr(0, bytes->size() / 2), config)
          .status()
          .code(),
      absl::StatusCode::kInvalidArgument);
}

TEST(MapBt, MissingFileIsNotFoundNamingThePath) {
  const std::string path = "/nonexistent/dir/map.bt";
  const auto s = OccupancyMap::FromBtFile(path, OccupancyMapConfig{});
  EXPECT_EQ(s.status().code(), absl::StatusCode::kNotFound);
  EXPECT_NE(s.status().message().find(path), std::string::npos);
}

// Spot check of a resampled real map: every occupied source leaf lands in an
// occupied cell of the 0.1 m grid.
void CheckResampledRealMap(const std::string& path, double expect_source_res) {
  std::ifstream probe(path);
  ASSERT_TRUE(probe.good()) << "required map file missing: " << path;
  octomap::OcTree source(0.1);
  ASSERT_TRUE(source.readBinary(path));
  ASSERT_NEAR(source.getResolution(), expect_source_res, 1e-9);
  OccupancyMapConfig config;  // 0.1 m
  auto map = OccupancyMap::FromBtFile(path, config);
  ASSERT_TRUE(map.ok()) << map.status();
  int checked = 0, occupied_leaves = 0;
  for (auto it = source.begin_leafs(); it != source.end_leafs(); ++it) {
    if (!source.isNodeOccupied(*it)) continue;
    if (++occupied_leaves % 37 != 0) continue;
    const octomap::point3d c = it.getCoordinate();
    ASSERT_EQ(map->State(Vector3d(c.x(), c.y(), c.z())), CellState::kOccupied)
        << c;
    ++checked;
  }
  EXPECT_GT(checked, 100);
  // A free leaf far from obstacles is free or occupied (max over overlapping
  // leaves), never unknown.
  int free_checked = 0;
  for (auto it = source.begin_leafs();
       it != source.end_leafs() && free_checked < 200; ++it) {
    if (source.isNodeOccupied(*it)) continue;
    const octomap::point3d c = it.getCoordinate();
    ASSERT_NE(map->State(Vector3d(c.x(), c.y(), c.z())), CellState::kUnknown);
    ++free_checked;
  }
}

TEST(MapBt, LoadsFr079ResampledTo10cm) {
  CheckResampledRealMap(std::string(BLINDSPOT_MAPS_DIR) + "/fr_079.bt", 0.05);
}

TEST(MapBt, LoadsGeb079ResampledTo10cm) {
  CheckResampledRealMap("/usr/share/doc/liboctomap-dev/examples/data/geb079.bt",
                        0.08);
}

}  // namespace
}  // namespace blindspot::map
