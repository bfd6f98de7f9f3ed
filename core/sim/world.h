// World: the ground truth the simulator flies in, known only to the
// simulator (the planner sees it through DepthCamera). Axis-aligned boxes
// and/or the occupied leaves of an OctoMap .bt file, inside the scenario's
// bounds. Units: metres, world frame, z up.
//
// Usage:
//   absl::StatusOr<World> world = World::FromScenario(scenario,
//   "scenarios/full"); std::optional<double> hit = world->Raycast(origin,
//   dir, 4.0); double clearance = world->Distance(p, 2.0);
//
// Thread safety: immutable after construction; thread-safe.
#ifndef BLINDSPOT_CORE_SIM_WORLD_H_
#define BLINDSPOT_CORE_SIM_WORLD_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "blindspot/sim/v1/scenario.pb.h"

namespace blindspot::sim {

class World {
 public:
  World(const World&) = delete;
  World& operator=(const World&) = delete;
  World(World&&) noexcept;
  World& operator=(World&&) noexcept;
  ~World();

  // Boxes of the scenario plus the .bt ground truth, if any
  // (scenario.ground_truth_map, relative to `scenario_dir` unless absolute).
  // NotFound naming the file when the .bt cannot be read.
  static absl::StatusOr<World> FromScenario(const v1::Scenario& scenario,
                                            const std::string& scenario_dir);
  // A world of boxes only (tests).
  static World FromBoxes(const Eigen::AlignedBox3d& bounds,
                         std::vector<Eigen::AlignedBox3d> boxes);

  const Eigen::AlignedBox3d& bounds() const { return bounds_; }
  const std::vector<Eigen::AlignedBox3d>& boxes() const { return boxes_; }
  bool has_voxels() const;

  // Distance along the unit direction `dir` from `origin` to the first
  // obstacle surface (box slabs; 3D DDA over the ground-truth voxels),
  // nullopt when nothing lies within max_range_m.
  std::optional<double> Raycast(const Eigen::Vector3d& origin,
                                const Eigen::Vector3d& dir,
                                double max_range_m) const;

  // Distance from p to the nearest obstacle surface, capped at
  // max_distance_m (returned when nothing is nearer); 0 inside an obstacle.
  double Distance(const Eigen::Vector3d& p, double max_distance_m) const;

  // Occupied ground-truth voxels as boxes (for plots), those whose centre
  // lies in `region`.
  std::vector<Eigen::AlignedBox3d> VoxelBoxes(
      const Eigen::AlignedBox3d& region) const;

 private:
  World();
  struct Voxels;  // the .bt ground truth, defined in world.cc
  Eigen::AlignedBox3d bounds_;
  std::vector<Eigen::AlignedBox3d> boxes_;
  std::unique_ptr<Voxels> voxels_;
};

}  // namespace blindspot::sim

#endif  // BLINDSPOT_CORE_SIM_WORLD_H_
