// BsplineOptimizer: refines a uniform cubic B-spline's control points by
// minimizing J = lambda_s J_s + lambda_d J_d + lambda_c J_c with L-BFGS
// (LBFGS++), docs/METHOD.md section 1:
//   J_s  smoothness: sum |Q_{i+3} - 3 Q_{i+2} + 3 Q_{i+1} - Q_i|^2 (m^2),
//        the squared jerk control points up to the constant dt^-6;
//   J_d  feasibility: sum over velocity control points V_i and acceleration
//        control points A_i, per axis, of the squared excess over the
//        limit ((m/s)^2 and (m/s^2)^2);
//   J_c  collision, EGO-Planner's ESDF-free "rebound": each control point
//        carries anchor pairs (p, v), p on an obstacle surface and v the
//        unit direction out of it toward the guide path; the penalty is
//        c^2 for c = clearance - (Q - p).v > 0 (m^2).
// Pairs are created where the spline collides with inflated occupancy:
// after each solve the spline is traversed cell by cell; for every
// colliding stretch the control points that shape it get a pair pointing
// from the collision toward the nearest point of the guide path, and the
// problem is solved again (up to max_rebound_rounds).
//
// The first and last `degree` control points are fixed (they carry the
// start state and the goal at rest); the rest are free.
//
// Thread safety: thread-compatible (stateless between calls).
#ifndef BLINDSPOT_CORE_INITIAL_BSPLINE_OPTIMIZER_H_
#define BLINDSPOT_CORE_INITIAL_BSPLINE_OPTIMIZER_H_

#include <Eigen/Core>
#include <vector>

#include "core/map/occupancy_map.h"

namespace blindspot::initial {

struct BsplineOptimizerConfig {
  // Weight of the smoothness term J_s (EGO-Planner: 1.0).
  double lambda_smoothness = 1.0;
  // Weight of the feasibility term J_d.
  double lambda_feasibility = 0.1;
  // Weight of the collision term J_c.
  double lambda_collision = 100.0;
  // Distance a control point is pushed beyond an anchor's obstacle
  // surface, metres (on top of the map's inflation).
  double clearance_m = 0.1;
  // L-BFGS iterations per solve, and its relative gradient tolerance.
  int max_iterations = 200;
  double gradient_tolerance = 1e-5;
  // L-BFGS also stops when the cost fell by less than this fraction over
  // its last 3 iterations.
  double relative_cost_tolerance = 1e-4;
  // Solve / re-check rounds before the optimizer gives up.
  int max_rebound_rounds = 6;
};

struct OptimizerLimits {
  double max_speed_mps = 5.0;        // per axis
  double max_accel_mps2 = 4.0;       // per axis
  bool unknown_is_occupied = false;  // collisions include unknown cells
  // Step between samples of the collision check, seconds; the segments
  // between samples are traversed cell by cell.
  double collision_sample_dt_s = 0.01;
};

struct OptimizeResult {
  Eigen::Matrix3Xd control_points;
  int iterations = 0;    // L-BFGS iterations over all rounds
  int rounds = 0;        // solve rounds
  int anchor_pairs = 0;  // rebound pairs created
  bool collision_free = false;
};

class BsplineOptimizer {
 public:
  explicit BsplineOptimizer(const BsplineOptimizerConfig& config)
      : config_(config) {}

  // Precondition: control_points has at least 6 columns; with 6 nothing
  // is free and only the collision check runs.
  // `guide_world` is a collision-free polyline (the pruned A* path).
  OptimizeResult Optimize(const map::OccupancyMap& map,
                          const std::vector<Eigen::Vector3d>& guide_world,
                          Eigen::Matrix3Xd control_points, double knot_span_s,
                          const OptimizerLimits& limits) const;

  // First local time (s) at which the cubic spline with these control
  // points enters inflated occupancy (or unknown, when unknown_is_occupied),
  // ignoring the leading stretch of a spline that starts inside inflation
  // but not in a raw-occupied cell while it stays in that inflation (known,
  // or unknown counting free, and in bounds), crosses no raw occupied cell
  // and comes no nearer one than it has been (OccupancyMap::EscapeFloorM
  // of every sample so far), and, with unknown counting as occupied, the
  // leading stretch of one that starts in an unknown cell clear of
  // inflation while it stays in such cells, in bounds, crossing no raw
  // occupied cell; negative when collision-free. Traverses the
  // segments between samples `sample_dt_s` apart cell by cell; a segment within
  // one cell whose state is already known is not traversed again. Cost: one
  // spline evaluation per sample plus the cells crossed.
  static double FirstCollision(const map::OccupancyMap& map,
                               const Eigen::Matrix3Xd& control_points,
                               double knot_span_s, bool unknown_is_occupied,
                               double sample_dt_s,
                               std::vector<double>* all_times = nullptr);

  // A collision FirstCollision reports for every cubic spline that starts
  // in the state (p, v, a) (local time 0), lasts at least `min_duration_s`
  // and whose acceleration stays within `accel_limit_mps2` per axis after
  // the start (its acceleration control points but the start's own):
  // such a spline's acceleration is within a_b = max(|a|, accel_limit) per
  // axis, so at time t its position lies in the box p + v t +- a_b t^2 / 2.
  // When no cell of that box at the first sample (sample_dt_s) is blocked
  // (FirstCollision's leading exemption then ends there) and every cell of
  // it is blocked (inflated occupancy, outside the map bounds, unknown when
  // unknown_is_occupied) at a later sample t_k <= min_duration_s, every
  // such spline collides at t_k. Returns the first such t_k, or a negative
  // value. Cost: a few cells per sample, up to min_duration_s / sample_dt_s
  // samples.
  static double UnavoidableCollision(
      const map::OccupancyMap& map, const Eigen::Vector3d& p,
      const Eigen::Vector3d& v, const Eigen::Vector3d& a,
      double accel_limit_mps2, double min_duration_s, bool unknown_is_occupied,
      double sample_dt_s);

 private:
  BsplineOptimizerConfig config_;
};

}  // namespace blindspot::initial

#endif  // BLINDSPOT_CORE_INITIAL_BSPLINE_OPTIMIZER_H_
