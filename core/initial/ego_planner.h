// EgoPlanner: an initial planner that behaves as the released EGO-Planner
// (ZJU-FAST-Lab/ego-planner, commit bfda512) does for ONE planning call.
// The behavioural specification, with file:line citations into that commit,
// is docs/EGO-PLANNER.md ("spec" below); EGO file abbreviations (FSM, MGR,
// OPT, UB, POLY, AS, ...) are the spec's.
//
// One call of Plan() is what EGO's FSM does when it (re)plans
// (planFromCurrentTraj, spec 1.5):
//  1. The global reference (planGlobalTraj, spec 2.6): a min-jerk quintic
//     polynomial through the straight line from the start to the goal, at
//     rest at the goal, ignoring obstacles. Set when the goal changes.
//  2. The local target (getLocalTarget, spec 1.7): the first sample of the
//     reference at least planning_horizon_m from the start, with the
//     reference's velocity there (zero near the goal).
//  3. Up to three reboundReplan calls (spec 2.2), one per initial guess,
//     first success wins: the previous trajectory, a quintic polynomial, a
//     polynomial through a random mid point. Each call: initial path ->
//     B-spline fit -> {p, v} guidance pairs from A* around colliding
//     segments (spec 3.2) -> rebound optimisation (spec 3.3-3.4) ->
//     feasibility check and, when infeasible, one time re-allocation with
//     the refine optimisation (spec 2.4, 3.5).
//
// Map semantics as EGO's getInflateOccupancy (spec 4): unknown space is
// free; "occupied" is the map's inflated occupancy (the map is inflated by
// its own config: EGO's extra 0.099 m is NOT added); points outside the
// map's bounds count as occupied (EGO's out-of-map).
//
// Deviations from EGO, all for the InitialPlanner contract (a trajectory
// that starts exactly at the start state and ends exactly at the local
// target):
//  - The B-spline fit (UB:211-281) fixes the first and last three control
//    points exactly from the start state (p, v, a) and the end state
//    (target, target velocity, zero acceleration), and fits only the
//    interior control points to the path by least squares. EGO solves one
//    least-squares system for all of them (boundaries met approximately).
//  - The polynomial initial path (MGR:105-126) is sampled on a grid that
//    ends exactly at the polynomial's end (the knot span EGO's loop picks,
//    shrunk to duration / ceil(duration / span)); EGO samples t < duration
//    only, so its spline ends up to one span short of the target.
//  - kPreviousTrajectory uses `start` for the boundary state and `previous`
//    only for the path shape (EGO ignores the start arguments there and
//    re-reads the old trajectory at the same time).
//  - A* is blindspot's AstarSearch (astar.h) on the map's local window
//    (heuristic weight 1.0001 as EGO's tie breaker, one 3D search, unknown
//    free), limited by expansions and a search margin instead of EGO's
//    0.2 s and its 10 m node pool; its endpoints are first pushed out of
//    occupancy 0.1 m at a time as EGO does (AS:91-119).
//  - L-BFGS is LBFGS++ (Nocedal-Wright strong-Wolfe line search, as
//    bspline_optimizer.cc) instead of EGO's liblbfgs port (More-Thuente);
//    mem, iteration limit, gradient tolerances, max line-search trials and
//    step bounds are EGO's. EGO's early exit (a progress callback before
//    the next line-search trial, LB:776-787) is an exception thrown right
//    after the evaluation that found a rebound (spec 3.3).
//  - The 'random' mid point uses a seeded std::mt19937_64 instead of
//    rand(): deterministic for a fixed random_seed.
//
// Usage:
//   EgoPlanner planner(EgoPlannerConfig{});
//   absl::StatusOr<InitialPlan> plan = planner.Plan(map, start, goal);
//
// Thread safety: not thread-compatible across calls on one instance
// (stateful like EGO: global reference, progress time, failure counter,
// random generator, previous trajectory); one per vehicle.
#ifndef BLINDSPOT_CORE_INITIAL_EGO_PLANNER_H_
#define BLINDSPOT_CORE_INITIAL_EGO_PLANNER_H_

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/initial/astar.h"
#include "core/initial/initial_planner.h"
#include "core/map/occupancy_map.h"
#include "core/trajectory/trajectory.h"
#include "core/trajectory/uniform_bspline.h"

namespace blindspot::initial {

struct EgoPlannerConfig {
  // Per-axis velocity limit, m/s: the optimiser's feasibility cost, the
  // feasibility check, the initial knot span and the polynomial time
  // allocations (spec 0: manager/max_vel and optimization/max_vel; EGO
  // launches 2.0, we pass the scenario's limit).
  double max_speed_mps = 5.0;
  // Per-axis acceleration limit, m/s^2 (spec 0: max_acc; EGO 3.0).
  double max_accel_mps2 = 4.0;
  // Local target distance along the global reference, metres; also the
  // bound on the previous-trajectory guess's point count (spec 0:
  // fsm/planning_horizon and manager/planning_horizon, EGO 7.5).
  double planning_horizon_m = 7.5;
  // Control point spacing, metres: the initial knot span is
  // control_point_spacing_m / max_speed_mps * 1.2 (spec 2.2 step 1, MGR:65;
  // EGO 0.4).
  double control_point_spacing_m = 0.4;
  // Relative tolerance of the feasibility check: a velocity (acceleration)
  // control point is infeasible above max * (1 + tolerance) + 1e-4 per axis
  // (spec 2.2 step 6, UB:136-194; EGO 0.05).
  double feasibility_tolerance = 0.05;
  // Cost weights (spec 3.1, OPT:1044-1091; EGO ADV:119-122): lambda1
  // smoothness, lambda2 collision (doubled on every post-convergence
  // collision restart), lambda3 feasibility, lambda4 fitness (refine only).
  double lambda_smoothness = 1.0;
  double lambda_collision = 0.5;
  double lambda_feasibility = 0.1;
  double lambda_fitness = 1.0;
  // Safety distance of the rebound collision cost, metres: a control point
  // is pushed to (Q - p).v >= dist0_m for each of its {p, v} pairs (spec
  // 3.1, OPT:42; EGO 0.5).
  double dist0_m = 0.5;
  // reboundReplan refuses a start closer than this to the local target,
  // metres ("Close to goal", spec 2.2 step 0, MGR:54; EGO 0.2).
  double close_to_target_m = 0.2;
  // The global reference splits the straight line into floor(d / this) + 1
  // pieces when longer, metres (spec 2.6, MGR:379; EGO 4.0).
  double global_piece_length_m = 4.0;
  // Post-convergence collision restarts allowed in the rebound loop (spec
  // 3.4, OPT:882 MAX_RESART_NUMS_SET; EGO 3).
  int max_collision_restarts = 3;
  // Rebound cancels allowed: the loop continues while the count is <= this
  // (spec 3.4, OPT:969; EGO 20, i.e. the 21st ends the loop).
  int max_rebounds = 20;
  // L-BFGS settings (spec 3.4-3.5, OPT:895-899, 991-995, LB:942-954):
  // history 16, 200 iterations, convergence |g| / max(1, |x|) <= tolerance
  // (0.01 rebound, 0.001 refine), 40 line-search trials, steps in
  // [1e-20, 1e20], sufficient decrease 1e-4, curvature 0.9.
  int lbfgs_memory = 16;
  int lbfgs_max_iterations = 200;
  double rebound_gradient_tolerance = 0.01;
  double refine_gradient_tolerance = 0.001;
  int lbfgs_max_linesearch = 40;
  // The rebound check starts after this many cost evaluations of a run
  // (iter_num_ > 3) and only when J_s / (N - 6) < rebound_smoothness_gate
  // (spec 3.3, OPT:351; EGO 3 and 0.1).
  int rebound_min_evaluations = 3;
  double rebound_smoothness_gate = 0.1;
  // A* search (spec 3.2 step 3): the search volume is the box around the
  // two endpoints grown by this, metres (stands in for EGO's 100^3 pool of
  // 0.1 m cells centred between them, AS/MGR:33), and the expansion limit
  // stands in for EGO's 0.2 s time limit.
  double astar_search_margin_m = 4.9;
  int astar_max_expansions = 200000;
  // Seed of the random mid point of kRandomPolynomial (spec 2.2 (A)); the
  // guess is deterministic for a fixed seed.
  uint64_t random_seed = 1;
};

// InvalidArgument naming the field when a parameter is out of range.
absl::Status ValidateEgoPlannerConfig(const EgoPlannerConfig& config);

// The three initial guesses of spec 1.5 / 2.2 step 2.
enum class EgoInitialGuess {
  kPreviousTrajectory,  // (B) the trajectory flown so far, resampled
  kPolynomial,          // (A) one quintic start -> target
  kRandomPolynomial,    // (A) two quintics through a random mid point
};

// getLocalTarget's result (spec 1.7).
struct EgoLocalTarget {
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  Eigen::Vector3d v = Eigen::Vector3d::Zero();
  bool is_final_goal = false;  // the target is the global goal itself
};

// EGO's PolynomialTraj (POLY): piecewise quintic polynomials on one time
// axis [0, Duration()], 6 coefficients per axis and piece (c_k t^k, t local
// to the piece).
class EgoPolynomial : public trajectory::Trajectory {
 public:
  using Coefficients = Eigen::Matrix<double, 3, 6>;

  EgoPolynomial() = default;

  // The minimum-jerk ("minSnapTraj", which integrates the squared third
  // derivative, POLY:4-185) piecewise quintic through `waypoints` (>= 2)
  // with piece durations `durations` (waypoints.size() - 1 entries, each
  // > 0): positions fixed at the waypoints, velocity and acceleration free
  // but continuous at interior waypoints, fixed at both ends. With two
  // waypoints it is EGO's one_segment_traj_gen (POLY:187-224), the unique
  // quintic. InvalidArgument on bad sizes, non-finite values or durations.
  static absl::StatusOr<EgoPolynomial> MinimumJerk(
      const std::vector<Eigen::Vector3d>& waypoints,
      const std::vector<double>& durations, const Eigen::Vector3d& start_v,
      const Eigen::Vector3d& start_a, const Eigen::Vector3d& end_v,
      const Eigen::Vector3d& end_a);

  double Duration() const override { return duration_s_; }
  Eigen::Vector3d Derivative(double t, int k) const override;

  int num_pieces() const { return static_cast<int>(pieces_.size()); }
  const Coefficients& piece(int i) const { return pieces_[i]; }
  double piece_duration(int i) const { return durations_[i]; }

 private:
  std::vector<Coefficients> pieces_;
  std::vector<double> durations_;
  double duration_s_ = 0.0;
};

// What an EgoPlanner remembers between calls, for persistence: restoring
// it into a planner of the same config continues exactly where State() was
// taken (the global reference is re-planned from its start and goal, which
// is deterministic).
struct EgoPlannerState {
  bool has_reference = false;
  trajectory::BoundaryState reference_start;  // p and v are used
  Eigen::Vector3d goal = Eigen::Vector3d::Zero();
  double last_progress_time_s = 0.0;
  EgoLocalTarget local_target;
  bool have_new_target = false;
  int continuous_failures = 0;
  std::optional<trajectory::UniformBspline> previous;
  std::string rng_state;  // std::mt19937_64's text form
};

class EgoPlanner : public InitialPlanner {
 public:
  // Precondition: ValidateEgoPlannerConfig(config).ok().
  explicit EgoPlanner(const EgoPlannerConfig& config);

  // EGO's planGlobalTraj(start p, start v, 0, goal, 0, 0) (spec 2.6,
  // MGR:367-429): the obstacle-ignoring min-jerk polynomial along the
  // straight line from the start to the goal at rest. The start's
  // acceleration is not used (EGO passes zero: odometry has none). Resets
  // the progress time (PC:36-49). InvalidArgument for non-finite values or
  // a goal at the start.
  absl::Status SetGlobalReference(const trajectory::BoundaryState& start,
                                  const Eigen::Vector3d& goal);
  bool has_global_reference() const { return memory_.has_reference; }
  // Precondition: has_global_reference().
  const EgoPolynomial& global_reference() const { return memory_.reference; }
  const Eigen::Vector3d& global_goal() const { return memory_.goal; }

  // getLocalTarget (spec 1.7, FSM:504-553): scans the reference from the
  // progress time in steps of planning_horizon_m / 20 / max_speed_mps;
  // the first sample at least planning_horizon_m from replan_start_p is
  // the target and the progress time moves to the closest sample seen; when
  // no sample is that far, the target is the goal. The velocity is zero
  // when the target is within max_speed^2 / (2 max_accel) of the goal, else
  // the reference's velocity at the final scan time. Guard: when the first
  // sample is already farther than the horizon, the previous target is
  // returned unchanged (initially the reference's start, at rest).
  // Precondition: has_global_reference().
  EgoLocalTarget LocalTarget(const Eigen::Vector3d& replan_start_p);
  double last_progress_time_s() const { return memory_.last_progress_time_s; }

  // One reboundReplan call (spec 2.2) from `start` toward `target` with
  // the given initial guess. `previous` (may be null; required for
  // kPreviousTrajectory) is the trajectory flown so far, `previous_t_s`
  // the local time of `start` on it. Errors (plan_error.h):
  // kInvalidRequest for non-finite input, a missing previous trajectory or
  // a start within close_to_target_m of the target ("Close to goal");
  // kOptimizerFailed when the rebound loop fails (start's first span in
  // an obstacle, a terminal control point in one, collisions after the
  // restarts, too many rebounds, a solver error) or the refined trajectory
  // hits an obstacle. Every failure but non-finite input / a missing
  // previous trajectory counts in continuous_failures() (MGR:57, 231,
  // 258), which widens the random mid point; success resets it (MGR:270).
  absl::StatusOr<InitialPlan> PlanOnce(const map::OccupancyMap& map,
                                       const trajectory::BoundaryState& start,
                                       const EgoLocalTarget& target,
                                       EgoInitialGuess guess,
                                       const trajectory::Trajectory* previous,
                                       double previous_t_s);

  // InitialPlanner: when no reference is set or goal_world differs from its
  // goal, SetGlobalReference(start, goal_world) (a new target: EGO's
  // have_new_target_ then forces the polynomial guess). Then LocalTarget
  // (start.p) and the guesses in EGO's order (spec 1.5): the previous
  // trajectory (the last plan returned here, at the time of its sample
  // nearest to start.p; skipped for a new target or when there is none),
  // the polynomial, the random polynomial; the first success wins and
  // becomes the previous trajectory. The trajectory ends at the local
  // target with the local target's velocity (at rest only when that is
  // zero). Fails with the last attempt's error.
  absl::StatusOr<InitialPlan> Plan(const map::OccupancyMap& map,
                                   const trajectory::BoundaryState& start,
                                   const Eigen::Vector3d& goal_world) override;

  // Plan, with the first guess following `flown` from its local time
  // `flown_t_s` instead of the last plan returned here: EGO's
  // planFromCurrentTraj takes its initial path from the trajectory being
  // flown (spec 1.5, 2.2(B)), which is the last plan only while every
  // trajectory flown is EGO's own. For a client that flies trajectories EGO
  // did not plan (the framework's switched candidate + connector). Skipped
  // for a new target, as in Plan.
  absl::StatusOr<InitialPlan> PlanAlong(const map::OccupancyMap& map,
                                        const trajectory::BoundaryState& start,
                                        const Eigen::Vector3d& goal_world,
                                        const trajectory::Trajectory& flown,
                                        double flown_t_s);

  const EgoPlannerConfig& config() const { return config_; }
  int continuous_failures() const { return memory_.continuous_failures; }

  // Everything Plan may change besides its result: the global reference
  // (set when there is none or the goal moved), the progress along it, the
  // local target, the pending new target, the failure count, the previous
  // plan and the generator. For plans made from states the vehicle is not
  // in (HypotheticalEgoPlanner below), which must leave EGO's memory of its
  // own replans as it was. (A*'s scratch is not memory: each search starts
  // afresh.)
  struct Memory {
    bool has_reference = false;
    trajectory::BoundaryState reference_start;
    EgoPolynomial reference;
    Eigen::Vector3d goal = Eigen::Vector3d::Zero();
    double last_progress_time_s = 0.0;
    EgoLocalTarget local_target;
    bool have_new_target = false;
    int continuous_failures = 0;
    std::optional<trajectory::UniformBspline> previous;
    std::mt19937_64 rng;
  };
  Memory memory() const { return memory_; }
  void set_memory(Memory m) { memory_ = std::move(m); }

  EgoPlannerState State() const;
  // InvalidArgument naming the field for a state no planner can be in (a
  // reference from the goal to itself, non-finite values, a negative
  // failure count, an unreadable generator state); nothing changes then.
  absl::Status RestoreState(const EgoPlannerState& state);

 private:
  absl::StatusOr<InitialPlan> PlanWithFirstGuess(
      const map::OccupancyMap& map, const trajectory::BoundaryState& start,
      const Eigen::Vector3d& goal_world, const trajectory::Trajectory* flown,
      double flown_t_s);

  EgoPlannerConfig config_;
  AstarSearch astar_;
  Memory memory_;  // everything a plan changes (see Memory)
};

// An EgoPlanner's Plan for trajectories from states the vehicle is not in
// (the framework's connectors, from the candidates' ends): every call
// leaves the planner's memory as it found it, so one such plan changes
// neither the next (the other candidates' connectors) nor EGO's own
// replans (docs/ALGORITHM-NOTES.md, "EGO's memory after a switch").
class HypotheticalEgoPlanner : public InitialPlanner {
 public:
  explicit HypotheticalEgoPlanner(EgoPlanner* ego) : ego_(ego) {}
  absl::StatusOr<InitialPlan> Plan(const map::OccupancyMap& map,
                                   const trajectory::BoundaryState& start,
                                   const Eigen::Vector3d& goal_world) override {
    EgoPlanner::Memory memory = ego_->memory();
    absl::StatusOr<InitialPlan> plan = ego_->Plan(map, start, goal_world);
    ego_->set_memory(std::move(memory));
    return plan;
  }

 private:
  EgoPlanner* ego_;
};

}  // namespace blindspot::initial

#endif  // BLINDSPOT_CORE_INITIAL_EGO_PLANNER_H_
