#include "core/sim/world.h"

#include <octomap/OcTree.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <limits>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "core/sim/scenario.h"

namespace blindspot::sim {
namespace {

// Cells per brick edge: a brick of 4 x 4 x 4 cells is one 64-bit word.
constexpr int kBrickShift = 2;
constexpr int kBrickEdgeCells = 1 << kBrickShift;
constexpr int kBrickMask = kBrickEdgeCells - 1;
// The dense grid refuses occupied extents above this many cells (2^31 cells
// are 256 MiB of bits); fr_079.bt needs about 2.2e7.
constexpr int64_t kMaxGridCells = int64_t{1} << 31;

constexpr double kInf = std::numeric_limits<double>::infinity();

// Componentwise 1 / dir; 0 components give +inf (never read: the slab and
// DDA code branch on dir == 0 first).
Eigen::Vector3d InverseDirection(const Eigen::Vector3d& dir) {
  Eigen::Vector3d inv;
  for (int a = 0; a < 3; ++a) inv[a] = dir[a] != 0.0 ? 1.0 / dir[a] : kInf;
  return inv;
}

// Entry distance t in [0, limit_m] of the ray o + t dir into `box` (slab
// method); 0 when o is inside or on the box; nullopt on a miss or when the
// entry lies beyond limit_m.
std::optional<double> RayBoxEntry(const Eigen::Vector3d& o,
                                  const Eigen::Vector3d& dir,
                                  const Eigen::Vector3d& inv_dir,
                                  const Eigen::AlignedBox3d& box,
                                  double limit_m) {
  double t_near = 0.0;
  double t_far = limit_m;
  for (int a = 0; a < 3; ++a) {
    if (dir[a] == 0.0) {
      // Parallel to this slab: inside it for every t, or never.
      if (o[a] < box.min()[a] || o[a] > box.max()[a]) return std::nullopt;
      continue;
    }
    double t1 = (box.min()[a] - o[a]) * inv_dir[a];
    double t2 = (box.max()[a] - o[a]) * inv_dir[a];
    if (t1 > t2) std::swap(t1, t2);
    t_near = std::max(t_near, t1);
    t_far = std::min(t_far, t2);
    if (t_near > t_far) return std::nullopt;
  }
  return t_near;
}

// Squared distance from p to the box [lo, hi] (0 inside).
double SquaredBoxDistance(const Eigen::Vector3d& p, const Eigen::Vector3d& lo,
                          const Eigen::Vector3d& hi) {
  double d2 = 0.0;
  for (int a = 0; a < 3; ++a) {
    const double d = std::max({lo[a] - p[a], 0.0, p[a] - hi[a]});
    d2 += d * d;
  }
  return d2;
}

}  // namespace

// The occupied leaves of the ground-truth .bt as a dense bit grid at the
// tree's resolution over the bounding box of those leaves (coarse, pruned
// leaves expanded to all their cells). Cell (i, j, k) covers
// [origin_m + (i, j, k) res, origin_m + (i + 1, j + 1, k + 1) res), which
// is exactly the OctoMap key cell. Bits are stored in bricks of 4^3 cells
// (one uint64 each), so empty space is skipped 64 cells at a time in
// Distance and VoxelBoxes.
struct World::Voxels {
  double resolution_m = 0.0;
  double inv_resolution = 0.0;
  Eigen::Vector3d origin_m = Eigen::Vector3d::Zero();  // min corner, cell 0
  Eigen::Vector3i size_cells = Eigen::Vector3i::Zero();
  Eigen::Vector3i size_bricks = Eigen::Vector3i::Zero();
  Eigen::AlignedBox3d extent_m;  // the grid's box
  std::vector<uint64_t> bricks;
  int64_t occupied_cells = 0;

  void Allocate(const Eigen::Vector3i& cells) {
    size_cells = cells;
    for (int a = 0; a < 3; ++a) {
      size_bricks[a] = (cells[a] + kBrickMask) >> kBrickShift;
    }
    bricks.assign(static_cast<size_t>(size_bricks.cast<int64_t>().prod()), 0);
    extent_m = Eigen::AlignedBox3d(
        origin_m, origin_m + cells.cast<double>() * resolution_m);
  }

  size_t BrickIndex(int bx, int by, int bz) const {
    return (static_cast<size_t>(bz) * size_bricks.y() + by) * size_bricks.x() +
           bx;
  }
  static int BitOf(int x, int y, int z) {
    return ((z & kBrickMask) << (2 * kBrickShift)) |
           ((y & kBrickMask) << kBrickShift) | (x & kBrickMask);
  }
  // Precondition: (x, y, z) inside size_cells.
  bool Occupied(int x, int y, int z) const {
    const uint64_t word = bricks[BrickIndex(x >> kBrickShift, y >> kBrickShift,
                                            z >> kBrickShift)];
    return (word >> BitOf(x, y, z)) & 1u;
  }
  void Set(int x, int y, int z) {
    uint64_t& word = bricks[BrickIndex(x >> kBrickShift, y >> kBrickShift,
                                       z >> kBrickShift)];
    const uint64_t bit = uint64_t{1} << BitOf(x, y, z);
    if ((word & bit) == 0) ++occupied_cells;
    word |= bit;
  }
  // Min corner of cell (x, y, z).
  Eigen::Vector3d CellMin(int x, int y, int z) const {
    return origin_m + Eigen::Vector3d(x, y, z) * resolution_m;
  }

  // 3D DDA (Amanatides-Woo) from o along the unit dir up to limit_m: the
  // distance to the entry face of the first occupied cell (0 when o lies in
  // one). Boundaries are computed from the cell index each step, not
  // accumulated, so a hit is exact up to one rounding.
  std::optional<double> Raycast(const Eigen::Vector3d& o,
                                const Eigen::Vector3d& dir,
                                const Eigen::Vector3d& inv_dir,
                                double limit_m) const {
    // Clip to the grid: [t_enter, t_exit].
    double t_enter = 0.0;
    double t_exit = limit_m;
    for (int a = 0; a < 3; ++a) {
      const double lo = extent_m.min()[a];
      const double hi = extent_m.max()[a];
      if (dir[a] == 0.0) {
        if (o[a] < lo || o[a] >= hi) return std::nullopt;
        continue;
      }
      double t1 = (lo - o[a]) * inv_dir[a];
      double t2 = (hi - o[a]) * inv_dir[a];
      if (t1 > t2) std::swap(t1, t2);
      t_enter = std::max(t_enter, t1);
      t_exit = std::min(t_exit, t2);
      if (t_enter > t_exit) return std::nullopt;
    }
    const Eigen::Vector3d p = o + t_enter * dir;
    int idx[3];
    int step[3];
    double t_next[3];  // ray distance to the next boundary per axis
    for (int a = 0; a < 3; ++a) {
      const int i =
          static_cast<int>(std::floor((p[a] - origin_m[a]) * inv_resolution));
      idx[a] = std::clamp(i, 0, size_cells[a] - 1);
      if (dir[a] > 0.0) {
        step[a] = 1;
        t_next[a] =
            (origin_m[a] + (idx[a] + 1) * resolution_m - o[a]) * inv_dir[a];
      } else if (dir[a] < 0.0) {
        step[a] = -1;
        t_next[a] = (origin_m[a] + idx[a] * resolution_m - o[a]) * inv_dir[a];
      } else {
        step[a] = 0;
        t_next[a] = kInf;
      }
    }
    if (Occupied(idx[0], idx[1], idx[2])) return t_enter;
    while (true) {
      int a = t_next[0] < t_next[1] ? 0 : 1;
      if (t_next[2] < t_next[a]) a = 2;
      const double t = t_next[a];
      if (t > limit_m) return std::nullopt;
      idx[a] += step[a];
      if (idx[a] < 0 || idx[a] >= size_cells[a]) return std::nullopt;
      if (Occupied(idx[0], idx[1], idx[2])) return std::max(t, t_enter);
      t_next[a] = (origin_m[a] +
                   (idx[a] + (step[a] > 0 ? 1 : 0)) * resolution_m - o[a]) *
                  inv_dir[a];
    }
  }

  // Distance from p to the nearest occupied cell's box, capped at cap_m.
  // Visits bricks in Chebyshev shells around p's brick; every brick of shell
  // r lies at least (r - 1) brick edges from p, which stops the search.
  double Distance(const Eigen::Vector3d& p, double cap_m) const {
    if (!(extent_m.exteriorDistance(p) < cap_m)) return cap_m;
    const double brick_m = kBrickEdgeCells * resolution_m;
    Eigen::Vector3i pb;
    for (int a = 0; a < 3; ++a) {
      pb[a] = static_cast<int>(std::floor((p[a] - origin_m[a]) / brick_m));
    }
    double best2 = cap_m * cap_m;
    // Shells beyond the farthest grid brick are empty; the cap bounds them
    // too (an infinite cap is fine: the grid bound applies).
    int r_max = 0;
    for (int a = 0; a < 3; ++a) {
      r_max = std::max(
          {r_max, std::abs(pb[a]), std::abs(pb[a] - (size_bricks[a] - 1))});
    }
    if (cap_m / brick_m < r_max) {
      r_max = static_cast<int>(std::ceil(cap_m / brick_m)) + 1;
    }
    const Eigen::Vector3d cell_diag = Eigen::Vector3d::Constant(resolution_m);
    const Eigen::Vector3d brick_diag = Eigen::Vector3d::Constant(brick_m);
    auto visit_brick = [&](int bx, int by, int bz) {
      uint64_t word = bricks[BrickIndex(bx, by, bz)];
      if (word == 0) return;
      const Eigen::Vector3d brick_lo =
          origin_m + Eigen::Vector3d(bx, by, bz) * brick_m;
      if (SquaredBoxDistance(p, brick_lo, brick_lo + brick_diag) >= best2) {
        return;
      }
      while (word != 0) {
        const int bit = __builtin_ctzll(word);
        word &= word - 1;
        const Eigen::Vector3d lo =
            brick_lo + Eigen::Vector3d(bit & kBrickMask,
                                       (bit >> kBrickShift) & kBrickMask,
                                       bit >> (2 * kBrickShift)) *
                           resolution_m;
        best2 = std::min(best2, SquaredBoxDistance(p, lo, lo + cell_diag));
      }
    };
    for (int r = 0; r <= r_max; ++r) {
      const double lower_m = std::max(0, r - 1) * brick_m;
      if (lower_m * lower_m >= best2) break;
      const int z0 = std::max(pb.z() - r, 0);
      const int z1 = std::min(pb.z() + r, size_bricks.z() - 1);
      const int y0 = std::max(pb.y() - r, 0);
      const int y1 = std::min(pb.y() + r, size_bricks.y() - 1);
      const int x0 = std::max(pb.x() - r, 0);
      const int x1 = std::min(pb.x() + r, size_bricks.x() - 1);
      for (int bz = z0; bz <= z1; ++bz) {
        for (int by = y0; by <= y1; ++by) {
          if (std::abs(bz - pb.z()) == r || std::abs(by - pb.y()) == r) {
            for (int bx = x0; bx <= x1; ++bx) visit_brick(bx, by, bz);
          } else {
            // Interior rows of the shell: only its two x faces.
            const int left = pb.x() - r;
            const int right = pb.x() + r;
            if (left >= x0 && left <= x1) visit_brick(left, by, bz);
            if (right != left && right >= x0 && right <= x1) {
              visit_brick(right, by, bz);
            }
          }
        }
      }
    }
    return std::min(std::sqrt(best2), cap_m);
  }
};

World::World() = default;
World::World(World&&) noexcept = default;
World& World::operator=(World&&) noexcept = default;
World::~World() = default;

bool World::has_voxels() const {
  return voxels_ != nullptr && voxels_->occupied_cells > 0;
}

World World::FromBoxes(const Eigen::AlignedBox3d& bounds,
                       std::vector<Eigen::AlignedBox3d> boxes) {
  World world;
  world.bounds_ = bounds;
  world.boxes_ = std::move(boxes);
  return world;
}

absl::StatusOr<World> World::FromScenario(const v1::Scenario& scenario,
                                          const std::string& scenario_dir) {
  std::vector<Eigen::AlignedBox3d> boxes;
  boxes.reserve(scenario.obstacles_size());
  for (const v1::Obstacle& obstacle : scenario.obstacles()) {
    if (obstacle.has_box()) boxes.push_back(ToEigen(obstacle.box()));
  }
  World world = FromBoxes(ToEigen(scenario.bounds()), std::move(boxes));
  if (scenario.ground_truth_map().empty()) return world;

  std::filesystem::path path(scenario.ground_truth_map());
  if (path.is_relative() && !scenario_dir.empty()) {
    path = std::filesystem::path(scenario_dir) / path;
  }
  const std::string path_str = path.string();
  std::ifstream file(path_str, std::ios::binary);
  if (!file) {
    return absl::NotFoundError(absl::StrCat("ground_truth_map: cannot read ",
                                            path_str,
                                            " (missing or unreadable)"));
  }
  octomap::OcTree tree(0.1);  // readBinary takes the file's resolution
  if (!tree.readBinary(file)) {
    return absl::NotFoundError(
        absl::StrCat("ground_truth_map: cannot read ", path_str,
                     " (not an OctoMap binary tree .bt)"));
  }

  // Key box of the occupied leaves, pruned leaves expanded.
  const unsigned max_depth = tree.getTreeDepth();
  int key_min[3] = {std::numeric_limits<int>::max(),
                    std::numeric_limits<int>::max(),
                    std::numeric_limits<int>::max()};
  int key_max[3] = {std::numeric_limits<int>::min(),
                    std::numeric_limits<int>::min(),
                    std::numeric_limits<int>::min()};
  bool any = false;
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    if (!tree.isNodeOccupied(*it)) continue;
    const octomap::OcTreeKey k = it.getIndexKey();
    const int span = 1 << (max_depth - it.getDepth());
    for (int a = 0; a < 3; ++a) {
      key_min[a] = std::min(key_min[a], static_cast<int>(k[a]));
      key_max[a] = std::max(key_max[a], static_cast<int>(k[a]) + span - 1);
    }
    any = true;
  }
  if (!any) return world;  // a .bt with no occupied leaf: boxes only

  auto voxels = std::make_unique<Voxels>();
  voxels->resolution_m = tree.getResolution();
  voxels->inv_resolution = 1.0 / voxels->resolution_m;
  // Key k covers [(k - k0) res, (k - k0 + 1) res) with k0 the key of 0.0.
  const int key_of_zero = tree.coordToKey(0.0);
  Eigen::Vector3i cells;
  for (int a = 0; a < 3; ++a) {
    voxels->origin_m[a] = (key_min[a] - key_of_zero) * voxels->resolution_m;
    cells[a] = key_max[a] - key_min[a] + 1;
  }
  if (cells.cast<int64_t>().prod() > kMaxGridCells) {
    return absl::InvalidArgumentError(absl::StrCat(
        "ground_truth_map: occupied extent of ", path_str, " is ", cells.x(),
        " x ", cells.y(), " x ", cells.z(), " cells, above the limit of ",
        kMaxGridCells, " for the dense ground-truth grid"));
  }
  voxels->Allocate(cells);
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    if (!tree.isNodeOccupied(*it)) continue;
    const octomap::OcTreeKey k = it.getIndexKey();
    const int span = 1 << (max_depth - it.getDepth());
    const int x0 = k[0] - key_min[0];
    const int y0 = k[1] - key_min[1];
    const int z0 = k[2] - key_min[2];
    for (int z = z0; z < z0 + span; ++z) {
      for (int y = y0; y < y0 + span; ++y) {
        for (int x = x0; x < x0 + span; ++x) voxels->Set(x, y, z);
      }
    }
  }
  world.voxels_ = std::move(voxels);
  return world;
}

std::optional<double> World::Raycast(const Eigen::Vector3d& origin,
                                     const Eigen::Vector3d& dir,
                                     double max_range_m) const {
  const Eigen::Vector3d inv_dir = InverseDirection(dir);
  double best_m = max_range_m;
  bool hit = false;
  for (const Eigen::AlignedBox3d& box : boxes_) {
    if (std::optional<double> t =
            RayBoxEntry(origin, dir, inv_dir, box, best_m)) {
      best_m = *t;
      hit = true;
    }
  }
  if (voxels_ != nullptr) {
    // Only a voxel nearer than the nearest box matters.
    if (std::optional<double> t =
            voxels_->Raycast(origin, dir, inv_dir, best_m)) {
      best_m = std::min(best_m, *t);
      hit = true;
    }
  }
  if (!hit) return std::nullopt;
  return best_m;
}

double World::Distance(const Eigen::Vector3d& p, double max_distance_m) const {
  double best_m = max_distance_m;
  for (const Eigen::AlignedBox3d& box : boxes_) {
    best_m = std::min(best_m, box.exteriorDistance(p));
  }
  if (voxels_ != nullptr && best_m > 0.0) {
    best_m = std::min(best_m, voxels_->Distance(p, best_m));
  }
  return best_m;
}

std::vector<Eigen::AlignedBox3d> World::VoxelBoxes(
    const Eigen::AlignedBox3d& region) const {
  std::vector<Eigen::AlignedBox3d> out;
  if (voxels_ == nullptr || region.isEmpty()) return out;
  const Voxels& v = *voxels_;
  const double brick_m = kBrickEdgeCells * v.resolution_m;
  Eigen::Vector3i b0, b1;
  for (int a = 0; a < 3; ++a) {
    b0[a] = std::max(0, static_cast<int>(std::floor(
                            (region.min()[a] - v.origin_m[a]) / brick_m)));
    b1[a] = std::min(v.size_bricks[a] - 1,
                     static_cast<int>(std::floor(
                         (region.max()[a] - v.origin_m[a]) / brick_m)));
  }
  const Eigen::Vector3d cell_diag = Eigen::Vector3d::Constant(v.resolution_m);
  for (int bz = b0.z(); bz <= b1.z(); ++bz) {
    for (int by = b0.y(); by <= b1.y(); ++by) {
      for (int bx = b0.x(); bx <= b1.x(); ++bx) {
        uint64_t word = v.bricks[v.BrickIndex(bx, by, bz)];
        while (word != 0) {
          const int bit = __builtin_ctzll(word);
          word &= word - 1;
          const Eigen::Vector3d lo = v.CellMin(
              (bx << kBrickShift) | (bit & kBrickMask),
              (by << kBrickShift) | ((bit >> kBrickShift) & kBrickMask),
              (bz << kBrickShift) | (bit >> (2 * kBrickShift)));
          const Eigen::Vector3d centre = lo + 0.5 * cell_diag;
          if (region.contains(centre)) {
            out.emplace_back(lo, lo + cell_diag);
          }
        }
      }
    }
  }
  return out;
}

}  // namespace blindspot::sim
