#include "core/sim/map_truth.h"

#include <octomap/OcTree.h>

#include "absl/strings/str_cat.h"

namespace blindspot::sim {
namespace {

constexpr int kTreeDepth = 16;
constexpr int kKeyOffset = 1 << 15;

}  // namespace

std::string MapTruth::DebugString() const {
  return absl::StrCat(
      "known ", known_cells, "; unambiguous free: ", unambiguous_free_free,
      " free, ", unambiguous_free_occupied,
      " occupied; unambiguous occupied: ", unambiguous_occupied_free, " free, ",
      unambiguous_occupied_occupied,
      " occupied; near, outside: ", near_outside_free, " free, ",
      near_outside_occupied, " occupied; near, inside: ", near_inside_free,
      " free, ", near_inside_occupied, " occupied");
}

MapTruth CompareMapWithWorld(map::OccupancyMap* map, const World& world) {
  MapTruth out;
  const octomap::OcTree& tree = map->octree();  // synced
  const double res = map->resolution();
  const Eigen::AlignedBox3d& bounds = world.bounds();
  auto classify = [&](const Eigen::Vector3d& c, bool occupied) {
    if (!bounds.contains(c)) return;
    ++out.known_cells;
    const double d = world.Distance(c, res);
    if (d >= res) {
      ++(occupied ? out.unambiguous_free_occupied : out.unambiguous_free_free);
      return;
    }
    if (d > 0.0) {
      ++(occupied ? out.near_outside_occupied : out.near_outside_free);
      return;
    }
    bool deep = true;
    for (int dz = -1; dz <= 1 && deep; ++dz) {
      for (int dy = -1; dy <= 1 && deep; ++dy) {
        for (int dx = -1; dx <= 1 && deep; ++dx) {
          if (dx == 0 && dy == 0 && dz == 0) continue;
          deep =
              world.Distance(c + res * Eigen::Vector3d(dx, dy, dz), res) == 0.0;
        }
      }
    }
    if (deep) {
      ++(occupied ? out.unambiguous_occupied_occupied
                  : out.unambiguous_occupied_free);
    } else {
      ++(occupied ? out.near_inside_occupied : out.near_inside_free);
    }
  };
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    const bool occupied = tree.isNodeOccupied(*it);
    const int n = 1 << (kTreeDepth - it.getDepth());
    const octomap::OcTreeKey key = it.getKey();
    int base[3];
    for (int i = 0; i < 3; ++i) {
      base[i] = (int{key[i]} & ~(n - 1)) - kKeyOffset;
    }
    for (int z = 0; z < n; ++z) {
      for (int y = 0; y < n; ++y) {
        for (int x = 0; x < n; ++x) {
          const Eigen::Vector3d c((base[0] + x + 0.5) * res,
                                  (base[1] + y + 0.5) * res,
                                  (base[2] + z + 0.5) * res);
          classify(c, occupied);
        }
      }
    }
  }
  return out;
}

void SeedMapWithWorld(const World& world, map::OccupancyMap* map) {
  const Eigen::AlignedBox3d& map_bounds = map->config().bounds_m;
  const Eigen::AlignedBox3d region =
      map_bounds.isEmpty() ? world.bounds()
                           : world.bounds().intersection(map_bounds);
  if (region.isEmpty()) return;
  map->SetRegion(region, map::CellState::kFree);
  // A cell [c - r/2, c + r/2] overlaps an obstacle with positive volume
  // when its centre lies strictly within r/2 of the obstacle along every
  // axis. SetRegion takes the centres in a closed box with a rounding
  // tolerance of 1e-6 cells, hence a shrink well above it (1e-4 cells). An
  // obstacle thinner than that along an axis (a plane, which the world
  // still collides with) takes every cell it touches on that axis instead.
  const double r = map->resolution();
  const double grow = (0.5 - 1e-4) * r;
  const double grow_thin = (0.5 + 1e-4) * r;
  auto occupy = [&](const Eigen::AlignedBox3d& obstacle) {
    Eigen::Vector3d g;
    for (int a = 0; a < 3; ++a) {
      g[a] =
          obstacle.max()[a] - obstacle.min()[a] < 2e-4 * r ? grow_thin : grow;
    }
    const Eigen::AlignedBox3d grown(obstacle.min() - g, obstacle.max() + g);
    map->SetRegion(grown.intersection(region), map::CellState::kOccupied);
  };
  for (const Eigen::AlignedBox3d& box : world.boxes()) occupy(box);
  // VoxelBoxes selects by centre: a margin keeps the voxels that straddle
  // the region's faces (1 m: more than half a voxel plus half a cell for
  // any ground truth a scenario uses).
  const Eigen::AlignedBox3d search(region.min() - Eigen::Vector3d::Ones(),
                                   region.max() + Eigen::Vector3d::Ones());
  for (const Eigen::AlignedBox3d& voxel : world.VoxelBoxes(search)) {
    occupy(voxel);
  }
}

}  // namespace blindspot::sim
