// Synthetic depth frames of a corridor, shared by the map test and the map
// benchmark (bench/map_bench.cc), plus the map-agreement measure against a
// plain OctoMap. Header-only test support; not part of the library.
//
// Scene (world frame, metres, z up): a corridor along +x, 3 m wide and 2.8 m
// high (floor z = 0), closed behind the camera and open beyond x = 6 (rays
// leaving there give no return), with three boxes 1 to 4 m ahead. The depth
// sensor returns nothing beyond kSensorCutoffM either.
#ifndef BLINDSPOT_TESTS_MAP_CORRIDOR_SCENE_H_
#define BLINDSPOT_TESTS_MAP_CORRIDOR_SCENE_H_

#include <octomap/OcTree.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <unordered_set>
#include <vector>

#include "core/map/occupancy_map.h"

namespace blindspot::map::testing {

struct CorridorFrame {
  PinholeIntrinsics intrinsics;
  Eigen::Isometry3d T_world_camera = Eigen::Isometry3d::Identity();
  std::vector<uint16_t> depth_mm;  // row-major, 0 = no return
};

inline constexpr double kSensorCutoffM = 6.0;

// Distance along the unit ray (o, d) to the first box it enters, or +inf.
inline double RayBoxes(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                       const std::vector<Eigen::AlignedBox3d>& boxes) {
  double best = std::numeric_limits<double>::infinity();
  for (const Eigen::AlignedBox3d& b : boxes) {
    double t0 = 0.0, t1 = best;
    bool hit = true;
    for (int i = 0; i < 3 && hit; ++i) {
      if (std::abs(d[i]) < 1e-12) {
        hit = o[i] >= b.min()[i] && o[i] <= b.max()[i];
        continue;
      }
      double ta = (b.min()[i] - o[i]) / d[i];
      double tb = (b.max()[i] - o[i]) / d[i];
      if (ta > tb) std::swap(ta, tb);
      t0 = std::max(t0, ta);
      t1 = std::min(t1, tb);
      hit = t0 <= t1;
    }
    if (hit) best = std::min(best, t0);
  }
  return best;
}

inline std::vector<Eigen::AlignedBox3d> CorridorBoxes() {
  using B = Eigen::AlignedBox3d;
  using V = Eigen::Vector3d;
  return {
      B(V(-3.0, -1.7, -0.2), V(6.0, -1.5, 3.0)),  // right wall
      B(V(-3.0, 1.5, -0.2), V(6.0, 1.7, 3.0)),    // left wall
      B(V(-3.0, -1.7, -0.2), V(6.0, 1.7, 0.0)),   // floor
      B(V(-3.0, -1.7, 2.8), V(6.0, 1.7, 3.0)),    // ceiling
      B(V(-3.2, -1.7, -0.2), V(-3.0, 1.7, 3.0)),  // back wall
      B(V(1.0, -1.5, 0.0), V(1.6, -0.7, 1.2)),    // crate
      B(V(2.2, 0.4, 0.0), V(2.6, 0.8, 2.8)),      // pillar
      B(V(1.2, -0.2, 1.9), V(1.5, 0.3, 2.3)),     // hanging lamp
  };
}

// Frame i of a short sequence: the camera walks down the corridor at 1.4 m
// height, swinging its yaw and pitch a little.
inline CorridorFrame MakeCorridorFrame(int i, int width = 320,
                                       int height = 240) {
  CorridorFrame f;
  f.intrinsics.width = width;
  f.intrinsics.height = height;
  f.intrinsics.fx = f.intrinsics.fy = 0.625 * width;
  f.intrinsics.cx = 0.5 * width - 0.5;
  f.intrinsics.cy = 0.5 * height - 0.5;
  // Optical frame (z forward, x right, y down) looking along world +x.
  Eigen::Matrix3d r0;
  r0.col(0) = Eigen::Vector3d(0, -1, 0);
  r0.col(1) = Eigen::Vector3d(0, 0, -1);
  r0.col(2) = Eigen::Vector3d(1, 0, 0);
  const double yaw = 0.25 * std::sin(0.9 * i);
  const double pitch = 0.1 * std::cos(1.3 * i);
  const Eigen::Matrix3d r = (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
                             Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()))
                                .toRotationMatrix() *
                            r0;
  f.T_world_camera.linear() = r;
  f.T_world_camera.translation() =
      Eigen::Vector3d(-1.0 + 0.25 * (i % 8), 0.3 * std::sin(0.7 * i), 1.4);
  const std::vector<Eigen::AlignedBox3d> boxes = CorridorBoxes();
  f.depth_mm.assign(size_t(width) * height, 0);
  const Eigen::Vector3d o = f.T_world_camera.translation();
  for (int v = 0; v < height; ++v) {
    for (int u = 0; u < width; ++u) {
      const Eigen::Vector3d ray_cam((u - f.intrinsics.cx) / f.intrinsics.fx,
                                    (v - f.intrinsics.cy) / f.intrinsics.fy,
                                    1.0);
      const Eigen::Vector3d d = (r * ray_cam).normalized();
      const double t = RayBoxes(o, d, boxes);
      const double z = t / ray_cam.norm();  // depth is the z coordinate
      if (std::isfinite(t) && z < kSensorCutoffM) {
        f.depth_mm[size_t(v) * width + u] =
            static_cast<uint16_t>(std::lround(z * 1000.0));
      }
    }
  }
  return f;
}

// The world-frame cloud of a frame, computed exactly as InsertDepthImage
// does: no-return pixels become points at depth 2 * max_range_m (beyond
// range, so their rays mark free space up to max range and no hit).
inline std::vector<Eigen::Vector3f> FrameToCloud(const CorridorFrame& f,
                                                 double max_range_m) {
  std::vector<Eigen::Vector3f> cloud;
  cloud.reserve(f.depth_mm.size());
  const PinholeIntrinsics& k = f.intrinsics;
  const Eigen::Matrix3d r = f.T_world_camera.linear();
  const Eigen::Vector3d origin = f.T_world_camera.translation();
  for (int v = 0; v < k.height; ++v) {
    for (int u = 0; u < k.width; ++u) {
      const uint16_t mm = f.depth_mm[size_t(v) * k.width + u];
      const double z = mm > 0 ? mm / 1000.0 : 2.0 * max_range_m;
      const double xc = (u - k.cx) / k.fx * z, yc = (v - k.cy) / k.fy * z;
      cloud.emplace_back(
          float(r(0, 0) * xc + r(0, 1) * yc + r(0, 2) * z + origin.x()),
          float(r(1, 0) * xc + r(1, 1) * yc + r(1, 2) * z + origin.y()),
          float(r(2, 0) * xc + r(2, 1) * yc + r(2, 2) * z + origin.z()));
    }
  }
  return cloud;
}

inline octomap::Pointcloud ToOctomapCloud(
    const std::vector<Eigen::Vector3f>& cloud) {
  octomap::Pointcloud pc;
  pc.reserve(cloud.size());
  for (const Eigen::Vector3f& p : cloud) pc.push_back(p.x(), p.y(), p.z());
  return pc;
}

// An OcTree with the map's fusion parameters.
inline std::unique_ptr<octomap::OcTree> MakePeerTree(
    const OccupancyMapConfig& c) {
  auto tree = std::make_unique<octomap::OcTree>(c.resolution_m);
  tree->setProbHit(c.prob_hit);
  tree->setProbMiss(c.prob_miss);
  tree->setClampingThresMin(c.clamping_min);
  tree->setClampingThresMax(c.clamping_max);
  tree->setOccupancyThres(c.occupancy_threshold);
  return tree;
}

// Adds the keys of every finest-level cell covered by a leaf of `tree`.
inline void CollectCells(const octomap::OcTree& tree,
                         std::unordered_set<uint64_t>* cells) {
  const double res = tree.getResolution();
  for (auto it = tree.begin_leafs(); it != tree.end_leafs(); ++it) {
    const int n = static_cast<int>(std::lround(it.getSize() / res));
    const octomap::point3d c = it.getCoordinate();
    const double half = 0.5 * it.getSize();
    const octomap::OcTreeKey k0 =
        tree.coordToKey(c.x() - half + 0.5 * res, c.y() - half + 0.5 * res,
                        c.z() - half + 0.5 * res);
    for (int dz = 0; dz < n; ++dz)
      for (int dy = 0; dy < n; ++dy)
        for (int dx = 0; dx < n; ++dx)
          cells->insert((uint64_t(k0[0] + dx) << 32) |
                        (uint64_t(k0[1] + dy) << 16) | uint64_t(k0[2] + dz));
  }
}

struct Agreement {
  int64_t touched = 0;  // cells known to either map
  int64_t agree = 0;    // same state in both
  double percent() const { return touched ? 100.0 * agree / touched : 100.0; }
};

// Compares `map` with a plain OctoMap peer on every cell either touched.
inline Agreement CompareWithPeer(OccupancyMap& map,
                                 const octomap::OcTree& peer) {
  std::unordered_set<uint64_t> cells;
  CollectCells(map.octree(), &cells);
  CollectCells(peer, &cells);
  Agreement a;
  for (uint64_t packed : cells) {
    const octomap::OcTreeKey key(uint16_t(packed >> 32),
                                 uint16_t((packed >> 16) & 0xffff),
                                 uint16_t(packed & 0xffff));
    const Index3 g(int(key[0]) - 32768, int(key[1]) - 32768,
                   int(key[2]) - 32768);
    const octomap::OcTreeNode* node = peer.search(key);
    const CellState peer_state =
        node == nullptr ? CellState::kUnknown
                        : (peer.isNodeOccupied(node) ? CellState::kOccupied
                                                     : CellState::kFree);
    ++a.touched;
    if (map.State(g) == peer_state) ++a.agree;
  }
  return a;
}

}  // namespace blindspot::map::testing

#endif  // BLINDSPOT_TESTS_MAP_CORRIDOR_SCENE_H_
