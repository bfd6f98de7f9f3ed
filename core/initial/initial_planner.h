// The initial planner (paper section 3.1, docs/METHOD.md section 1): A* on the
// local window from the vehicle to the local goal, then a uniform cubic
// B-spline refined for smoothness, feasibility and collision, re-timed when
// the limits are exceeded. The occlusion framework needs only the
// InitialPlanner interface ("map + state + goal -> parameterized
// trajectory"), so this stage can be swapped.
//
// Steps of AstarBsplinePlanner::Plan:
//  1. A* target: the goal, or where the straight line to it leaves the
//     window; a target in an (inflated) obstacle moves back along the line
//     toward the start to the nearest cell outside it.
//  2. A* (astar.h) to the target; when the target cannot be reached (a
//     closed pocket, or unknown in conservative mode) and is not a
//     reachable goal, the path to the expanded cell nearest to it. The path
//     is cut at planning_horizon_m of length: its end is the local goal.
//     Then line-of-sight pruning on the inflated map (the guide polyline).
//  3. Time allocation: a trapezoidal speed profile along the guide (from the
//     start speed along it, to rest at the local goal, at max speed and max
//     acceleration), sampled every knot span (control_point_spacing_m /
//     max_speed_mps) to seed the control points; the first three carry the
//     start state (p, v, a) exactly, the last three the local goal at rest.
//  4. Optimization (bspline_optimizer.h), then re-timing: when a velocity or
//     acceleration control point exceeds the per-axis limits (the spline
//     lies in their convex hull, so the sampled curve then respects them
//     too) the knot span grows by the excess ratio and step 4 repeats;
//     after max_time_reallocations rounds the last clear spline is
//     re-timed alone (shape kept) and kept if then within the limits.
//     A spline with no free control point (the local goal within kDegree
//     knot spans of the start) is only re-timed, and its re-timings' limit
//     ratios follow from the start state and the local goal alone: when
//     they stay exceeded after max_time_reallocations the plan fails with
//     kInfeasible before any collision check (docs/METHOD.md section 1,
//     "re-time if the limits are exceeded"; the slow seeds, a fallback for
//     collisions, are then not tried).
//
// Usage:
//   AstarBsplinePlanner planner(InitialPlannerConfig{});
//   absl::StatusOr<InitialPlan> plan = planner.Plan(map, start, goal);
//   if (!plan.ok()) { ... GetPlanError(plan.status()) ... }
//
// Thread safety: not thread-safe (reuses A* storage); one per vehicle.
#ifndef BLINDSPOT_CORE_INITIAL_INITIAL_PLANNER_H_
#define BLINDSPOT_CORE_INITIAL_INITIAL_PLANNER_H_

#include <Eigen/Core>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/initial/astar.h"
#include "core/initial/bspline_optimizer.h"
#include "core/map/occupancy_map.h"
#include "core/trajectory/trajectory.h"
#include "core/trajectory/uniform_bspline.h"

namespace blindspot::initial {

struct InitialPlannerConfig {
  // Per-axis velocity limit, m/s (paper: 5 partial routes, 4 full).
  double max_speed_mps = 5.0;
  // Per-axis acceleration limit, m/s^2 (docs/METHOD.md section 0: 4).
  double max_accel_mps2 = 4.0;
  // Path length to the local goal when the goal is farther, metres
  // (EGO: 7.5).
  double planning_horizon_m = 7.5;
  // Spacing of control points at max speed, metres; the knot span is
  // control_point_spacing_m / max_speed_mps (EGO-Planner: 0.4 m).
  double control_point_spacing_m = 0.4;
  // Re-timing rounds before PlanError::kInfeasible.
  int max_time_reallocations = 4;
  // Relative excess over a limit that re-timing tolerates.
  double limit_tolerance = 1e-3;
  // Fraction of the limits at which the optimizer's feasibility penalty
  // starts; below 1 so that its small residual excess stays under the
  // limits and re-timing rarely runs.
  double feasibility_target = 0.95;
  // Sampling step of the final collision check, as a fraction of the time
  // to cross one cell at max speed.
  double collision_check_cell_fraction = 0.5;
  // When the optimized spline still collides and the seed does too, the
  // planner tries seeds along the same guide at successively slower
  // speeds: the cruise times fallback_speed_factor, its square, ... down
  // to min_fallback_speed_fraction, each first only near the guide's
  // corners (GuideSpeedProfile, full cruise on the legs), then along the
  // whole guide (braking from the start speed at max_accel_mps2 first).
  // The first clear one is optimized at its own knot span and flown
  // optimized when that stays clear, as it is otherwise. Denser control
  // points follow the collision-free guide more closely
  // (docs/ALGORITHM-NOTES.md, "Slow-seed fallback").
  double fallback_speed_factor = 0.5;
  double min_fallback_speed_fraction = 0.1;
  // When A* finds no way to the local goal inside the window and the goal
  // lies beyond the window (a known wall as wide as the window), the local
  // goal becomes the cell of the window's border that A* toward the goal
  // reaches first (AstarSearch::SearchToBorder). Flying there moves the
  // window, which then holds more of the way (docs/ALGORITHM-NOTES.md, "A
  // way out of the window"). blindspot's, not the paper's; the optimistic
  // mode only (the conservative baseline stays in its known space).
  bool window_exit = true;
  AstarConfig astar;
  BsplineOptimizerConfig optimizer;
};

// InvalidArgument naming the field when a parameter is out of range.
absl::Status ValidateInitialPlannerConfig(const InitialPlannerConfig& config);

// The start checks every initial planner makes (plan_error.h): OK, or
// kStartOutsideMap (outside the local window or the map bounds) or
// kStartInObstacle (its cell occupied).
absl::Status CheckPlanStart(const map::OccupancyMap& map,
                            const Eigen::Vector3d& start_p);

// The planner's output: the trajectory and how it was obtained.
struct InitialPlan {
  trajectory::UniformBspline trajectory;  // local time 0 = the start state
  Eigen::Vector3d local_goal = Eigen::Vector3d::Zero();
  bool local_goal_moved = false;    // clipped or moved out of obstacle
  bool reached_final_goal = false;  // local goal is the requested goal
  // The local goal is a cell of the window's border (window_exit): no way
  // to the goal lay inside the window.
  bool border_goal = false;
  std::vector<Eigen::Vector3d> astar_path;  // raw A* cells
  std::vector<Eigen::Vector3d> guide_path;  // pruned polyline
  int astar_expansions = 0;
  int optimizer_iterations = 0;
  int rebound_rounds = 0;
  int time_reallocations = 0;
  // Both per optimize / re-time round (a plan re-timed after a slow seed
  // counts again in the next round): rounds in which the optimized spline
  // still collided and a slower seed along the guide replaced it ...
  int slow_seeds = 0;
  // ... and rounds in which a collision-free seed (that round's seed, or a
  // slow seed whose own optimization collided) was kept unoptimized.
  int unoptimized_fallbacks = 0;
  // The ego planner: the initial guess the plan was optimized from ("the
  // last plan", "the flown trajectory", "polynomial", "random polynomial";
  // docs/EGO-PLANNER.md 1.5). Empty for the guided planner.
  std::string initial_guess;
};

class InitialPlanner {
 public:
  virtual ~InitialPlanner() = default;
  // A trajectory starting exactly at `start` and ending at rest at the
  // local goal for `goal_world`, collision-free on the inflated map. Errors
  // are typed (plan_error.h).
  virtual absl::StatusOr<InitialPlan> Plan(
      const map::OccupancyMap& map, const trajectory::BoundaryState& start,
      const Eigen::Vector3d& goal_world) = 0;
};

class AstarBsplinePlanner : public InitialPlanner {
 public:
  // Precondition: ValidateInitialPlannerConfig(config).ok().
  explicit AstarBsplinePlanner(const InitialPlannerConfig& config);

  absl::StatusOr<InitialPlan> Plan(const map::OccupancyMap& map,
                                   const trajectory::BoundaryState& start,
                                   const Eigen::Vector3d& goal_world) override;

  // Plan with the cruise speed of step 3 at cruise_speed_mps (in
  // (0, max_speed_mps]; kInvalidRequest otherwise) and the horizon scaled by
  // cruise_speed_mps / max_speed_mps, so that the plan lasts about as long
  // as a full-speed one; a start speed above it is braked at max_accel_mps2
  // first. The limits the optimizer and the re-timing enforce stay the
  // configured ones. Plan(...) is PlanAtSpeed(..., max_speed_mps).
  absl::StatusOr<InitialPlan> PlanAtSpeed(
      const map::OccupancyMap& map, const trajectory::BoundaryState& start,
      const Eigen::Vector3d& goal_world, double cruise_speed_mps);

  const InitialPlannerConfig& config() const { return config_; }

 private:
  // The stages of PlanAtSpeed (steps 1-4 above).
  // 1. plan->local_goal, local_goal_moved and reached_final_goal.
  absl::Status PlaceLocalGoal(const map::OccupancyMap& map,
                              const Eigen::Vector3d& start_p,
                              const Eigen::Vector3d& goal_world,
                              InitialPlan* plan) const;
  // kStartCannotAvoid when every trajectory from `start` within the limits
  // runs into blocked cells within the first knot spans.
  absl::Status CheckStartCanAvoid(const map::OccupancyMap& map,
                                  const trajectory::BoundaryState& start) const;
  // 2. A* to plan->local_goal, the path cut at horizon_m and pruned:
  // plan->astar_path, guide_path (and the local goal when it moved).
  absl::Status SearchGuide(const map::OccupancyMap& map,
                           const Eigen::Vector3d& start_p,
                           const Eigen::Vector3d& goal_world, double horizon_m,
                           InitialPlan* plan);
  // 3-4. Time allocation along plan.guide_path at cruise_speed_mps, the
  // optimization with its fallbacks and the re-timing: plan.trajectory.
  absl::StatusOr<InitialPlan> OptimizeAlongGuide(
      const map::OccupancyMap& map, const trajectory::BoundaryState& start,
      double cruise_speed_mps, InitialPlan plan);
  // Sampling step of the collision checks, s.
  double CollisionSampleDt(const map::OccupancyMap& map) const;

  InitialPlannerConfig config_;
  AstarSearch astar_;
  BsplineOptimizer optimizer_;
};

}  // namespace blindspot::initial

#endif  // BLINDSPOT_CORE_INITIAL_INITIAL_PLANNER_H_
