#include "core/initial/initial_planner.h"

#include <algorithm>
#include <cmath>
#include <tuple>

#include "absl/strings/str_cat.h"
#include "core/initial/guide_speed_profile.h"
#include "core/initial/plan_error.h"

namespace blindspot::initial {
namespace {

using Eigen::Vector3d;
constexpr int kDegree = 3;

bool AllFinite(const Vector3d& v) { return v.allFinite(); }

std::string Fmt(const Vector3d& v) {
  return absl::StrCat("(", v.x(), ", ", v.y(), ", ", v.z(), ")");
}

// Whether the straight segment a -> b is free for the planner.
bool SegmentFree(const map::OccupancyMap& map, const Vector3d& a,
                 const Vector3d& b, bool unknown_is_occupied) {
  const map::SegmentTraversal tr =
      map.TraverseSegment(a, b, map::OccupancyMap::kInflated);
  return !tr.first_occupied && !(unknown_is_occupied && tr.first_unknown);
}

// Greedy line-of-sight pruning: from each kept vertex jump to the farthest
// following vertex still visible through free cells. The first vertex is
// never skipped past when the start lies in inflation (no line leaves it).
std::vector<Vector3d> PrunePath(const map::OccupancyMap& map,
                                const std::vector<Vector3d>& path,
                                bool unknown_is_occupied) {
  if (path.size() <= 2) return path;
  std::vector<Vector3d> out = {path.front()};
  size_t i = 0;
  while (i + 1 < path.size()) {
    size_t j = i + 1;
    while (j + 1 < path.size() &&
           SegmentFree(map, path[i], path[j + 1], unknown_is_occupied)) {
      ++j;
    }
    out.push_back(path[j]);
    i = j;
  }
  return out;
}

// Point at arc length s along the polyline (clamped).
Vector3d AlongPolyline(const std::vector<Vector3d>& line, double s) {
  for (size_t i = 1; i < line.size(); ++i) {
    const double len = (line[i] - line[i - 1]).norm();
    if (s <= len || i + 1 == line.size()) {
      const double f = len > 0.0 ? std::clamp(s / len, 0.0, 1.0) : 1.0;
      return line[i - 1] + f * (line[i] - line[i - 1]);
    }
    s -= len;
  }
  return line.back();
}

// Trapezoidal (or triangular) speed profile over length L from speed v0 to
// rest, peak speed vmax, acceleration a. Distance travelled at time t.
struct SpeedProfile {
  double length, v0, vmax, a;
  double t_acc = 0, t_cruise = 0, t_dec = 0, v_peak = 0;

  // With brake_from_start, a start speed above v_max is kept and braked
  // down to v_max at `acc` first (the slow fallback seeds); otherwise it is
  // clipped to v_max.
  SpeedProfile(double L, double v_start, double v_max, double acc,
               bool brake_from_start = false)
      : length(L),
        v0(brake_from_start ? v_start : std::min(v_start, v_max)),
        vmax(v_max),
        a(acc) {
    // Peak speed reachable: accelerate from v0 then brake to 0 within L.
    const double v_tri = std::sqrt(std::max(0.0, a * L + 0.5 * v0 * v0));
    v_peak = v0 > vmax ? vmax : std::max(v0, std::min(vmax, v_tri));
    t_acc = std::abs(v_peak - v0) / a;
    sign = v_peak >= v0 ? 1.0 : -1.0;
    t_dec = v_peak / a;
    const double d_acc = 0.5 * (v0 + v_peak) * t_acc;
    const double d_dec = 0.5 * v_peak * t_dec;
    t_cruise = std::max(0.0, (L - d_acc - d_dec) / std::max(v_peak, 1e-9));
  }
  double sign = 1.0;
  double Duration() const { return t_acc + t_cruise + t_dec; }
  double Distance(double t) const {
    if (t <= t_acc) return std::min(length, v0 * t + 0.5 * sign * a * t * t);
    const double d_acc = 0.5 * (v0 + v_peak) * t_acc;
    t -= t_acc;
    if (t <= t_cruise) return d_acc + v_peak * t;
    const double d_cr = v_peak * t_cruise;
    t = std::min(t - t_cruise, t_dec);
    return std::min(length, d_acc + d_cr + v_peak * t - 0.5 * a * t * t);
  }
};

// The first three control points of a uniform cubic B-spline whose start
// state is (p, v, a): p = (Q0 + 4 Q1 + Q2) / 6, v = (Q2 - Q0) / (2 dt),
// a = (Q0 - 2 Q1 + Q2) / dt^2.
void SetStartState(const trajectory::BoundaryState& s, double dt,
                   Eigen::Matrix3Xd* q) {
  const Vector3d q1 = s.p - s.a * dt * dt / 6.0;
  q->col(1) = q1;
  q->col(0) = q1 + 0.5 * s.a * dt * dt - s.v * dt;
  q->col(2) = q1 + 0.5 * s.a * dt * dt + s.v * dt;
}

// Largest ratio of a velocity / acceleration control point over its
// per-axis limit, over the control points that involve a free point (the
// start state's own are the caller's). Returns {v_ratio, a_ratio}.
std::pair<double, double> LimitRatios(const Eigen::Matrix3Xd& q, double dt,
                                      double vmax, double amax) {
  const int n = static_cast<int>(q.cols());
  double v = 0.0, a = 0.0;
  for (int i = kDegree - 1; i + 1 < n; ++i) {
    v = std::max(v, ((q.col(i + 1) - q.col(i)) / dt).cwiseAbs().maxCoeff());
  }
  for (int i = 1; i + 2 < n; ++i) {
    a = std::max(a, ((q.col(i + 2) - 2.0 * q.col(i + 1) + q.col(i)) / (dt * dt))
                        .cwiseAbs()
                        .maxCoeff());
  }
  return {v / vmax, a / amax};
}

}  // namespace

absl::Status CheckPlanStart(const map::OccupancyMap& map,
                            const Vector3d& start_p) {
  const map::Index3 start_cell = map.IndexOf(start_p);
  if (!map.window().Contains(start_cell) || !map.InBounds(start_cell)) {
    return MakePlanError(PlanError::kStartOutsideMap,
                         absl::StrCat("start ", Fmt(start_p),
                                      " is outside the local window or the "
                                      "map bounds"));
  }
  if (map.State(start_cell) == map::CellState::kOccupied) {
    return MakePlanError(
        PlanError::kStartInObstacle,
        absl::StrCat("start ", Fmt(start_p), " lies in an occupied cell"));
  }
  return absl::OkStatus();
}

absl::Status ValidateInitialPlannerConfig(const InitialPlannerConfig& c) {
  auto positive = [](double v, const char* name) -> absl::Status {
    if (!(v > 0.0) || !std::isfinite(v)) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " must be finite and > 0, got ", v));
    }
    return absl::OkStatus();
  };
  for (auto [v, name] : std::initializer_list<std::pair<double, const char*>>{
           {c.max_speed_mps, "max_speed_mps"},
           {c.max_accel_mps2, "max_accel_mps2"},
           {c.planning_horizon_m, "planning_horizon_m"},
           {c.control_point_spacing_m, "control_point_spacing_m"},
           {c.collision_check_cell_fraction, "collision_check_cell_fraction"},
           {c.feasibility_target, "feasibility_target"},
           {c.astar.heuristic_weight, "astar.heuristic_weight"},
           {c.optimizer.lambda_smoothness, "optimizer.lambda_smoothness"},
           {c.optimizer.gradient_tolerance, "optimizer.gradient_tolerance"}}) {
    if (absl::Status s = positive(v, name); !s.ok()) return s;
  }
  if (c.feasibility_target > 1.0) {
    return absl::InvalidArgumentError("feasibility_target must be <= 1");
  }
  if (!(c.fallback_speed_factor > 0.0 && c.fallback_speed_factor < 1.0)) {
    return absl::InvalidArgumentError(
        "fallback_speed_factor must be in (0, 1)");
  }
  if (!(c.min_fallback_speed_fraction > 0.0)) {
    return absl::InvalidArgumentError(
        "min_fallback_speed_fraction must be > 0");
  }
  if (c.limit_tolerance < 0.0) {
    return absl::InvalidArgumentError("limit_tolerance must be >= 0");
  }
  if (c.max_time_reallocations < 0) {
    return absl::InvalidArgumentError("max_time_reallocations must be >= 0");
  }
  if (c.astar.max_expansions <= 0) {
    return absl::InvalidArgumentError("astar.max_expansions must be > 0");
  }
  if (c.astar.search_margin_m < 0.0) {
    return absl::InvalidArgumentError("astar.search_margin_m must be >= 0");
  }
  if (c.optimizer.lambda_feasibility < 0.0 ||
      c.optimizer.lambda_collision < 0.0 || c.optimizer.clearance_m < 0.0) {
    return absl::InvalidArgumentError(
        "optimizer.lambda_feasibility, lambda_collision and clearance_m must "
        "be >= 0");
  }
  if (c.optimizer.max_iterations <= 0 || c.optimizer.max_rebound_rounds <= 0) {
    return absl::InvalidArgumentError(
        "optimizer.max_iterations and max_rebound_rounds must be > 0");
  }
  return absl::OkStatus();
}

AstarBsplinePlanner::AstarBsplinePlanner(const InitialPlannerConfig& config)
    : config_(config), astar_(config.astar), optimizer_(config.optimizer) {}

absl::StatusOr<InitialPlan> AstarBsplinePlanner::Plan(
    const map::OccupancyMap& map, const trajectory::BoundaryState& start,
    const Vector3d& goal_world) {
  return PlanAtSpeed(map, start, goal_world, config_.max_speed_mps);
}

absl::StatusOr<InitialPlan> AstarBsplinePlanner::PlanAtSpeed(
    const map::OccupancyMap& map, const trajectory::BoundaryState& start,
    const Vector3d& goal_world, double cruise_speed_mps) {
  if (!(cruise_speed_mps > 0.0) ||
      cruise_speed_mps > config_.max_speed_mps * (1.0 + 1e-12)) {
    return MakePlanError(PlanError::kInvalidRequest,
                         absl::StrCat("cruise speed ", cruise_speed_mps,
                                      " m/s must be in (0, max_speed_mps = ",
                                      config_.max_speed_mps, "]"));
  }
  if (!AllFinite(start.p) || !AllFinite(start.v) || !AllFinite(start.a)) {
    return MakePlanError(PlanError::kInvalidRequest,
                         "start p, v and a must be finite");
  }
  if (!AllFinite(goal_world)) {
    return MakePlanError(PlanError::kInvalidRequest, "goal must be finite");
  }
  if (absl::Status s = CheckPlanStart(map, start.p); !s.ok()) return s;
  InitialPlan plan;
  // 1. Local goal on the straight line.
  if (absl::Status s = PlaceLocalGoal(map, start.p, goal_world, &plan);
      !s.ok()) {
    return s;
  }
  if (absl::Status s = CheckStartCanAvoid(map, start); !s.ok()) return s;
  // 2. A* to it, cut at the (scaled) horizon, pruned.
  if (absl::Status s = SearchGuide(
          map, start.p, goal_world,
          config_.planning_horizon_m * cruise_speed_mps / config_.max_speed_mps,
          &plan);
      !s.ok()) {
    return s;
  }
  // 3-4. Time allocation, optimization and re-timing.
  return OptimizeAlongGuide(map, start, cruise_speed_mps, std::move(plan));
}

absl::Status AstarBsplinePlanner::PlaceLocalGoal(const map::OccupancyMap& map,
                                                 const Vector3d& start_p,
                                                 const Vector3d& goal_world,
                                                 InitialPlan* plan) const {
  // The A* target is the goal itself when it lies in the window, else the
  // last point of the straight line to it inside the window; the local goal
  // is then the point planning_horizon_m along the A* path (docs/METHOD.md
  // section 1: "the point of ... the previous global path at the horizon
  // distance", with A* on the window as the global path), so the horizon
  // follows corridors instead of cutting through their walls.
  const map::Index3 start_cell = map.IndexOf(start_p);
  const Vector3d to_goal = goal_world - start_p;
  const double goal_dist = to_goal.norm();
  Vector3d local_goal = goal_world;
  {
    const int margin = map.window().inflation_cells() + 1;
    const double step = 0.5 * map.resolution();
    double last_inside = 0.0;
    for (double s = 0.0; s <= goal_dist; s += step) {
      const map::Index3 c = map.IndexOf(start_p + to_goal * (s / goal_dist));
      if (!map.window().ContainsWithMargin(c, margin) || !map.InBounds(c)) {
        break;
      }
      last_inside = s;
    }
    if (goal_dist > 0.0 &&
        !map.window().ContainsWithMargin(map.IndexOf(goal_world), margin)) {
      local_goal = start_p + to_goal * (last_inside / goal_dist);
    }
  }
  // Moved back toward the start out of (inflated) obstacles.
  const double line_len = (local_goal - start_p).norm();
  const double step = 0.5 * map.resolution();
  const int start_margin = map.window().inflation_cells();
  double s = line_len;
  Vector3d candidate = local_goal;
  bool found = false;
  while (s >= 0.0) {
    candidate =
        line_len > 0.0
            ? Vector3d(start_p + (local_goal - start_p) * (s / line_len))
            : start_p;
    const map::Index3 cell = map.IndexOf(candidate);
    // Moved back out of obstacles only: an unknown local goal in
    // conservative mode stays, and A* aims at it partially (it ends at the
    // known free cell nearest to it).
    if (map.window().Contains(cell) && map.InBounds(cell) &&
        !map.IsInflatedOccupied(cell)) {
      found = true;
      break;
    }
    // Within the start's own inflation the start cell itself is the goal.
    if ((cell - start_cell).cwiseAbs().maxCoeff() <= start_margin) break;
    s -= step;
  }
  if (!found) {
    return MakePlanError(
        PlanError::kGoalUnreachable,
        absl::StrCat("no passable cell on the line from the start ",
                     Fmt(start_p), " to the goal ", Fmt(goal_world),
                     " within the local window"));
  }
  plan->local_goal_moved = (candidate - local_goal).norm() > 1e-9;
  plan->local_goal = candidate;
  plan->reached_final_goal =
      (candidate - goal_world).norm() <= map.resolution();
  return absl::OkStatus();
}

absl::Status AstarBsplinePlanner::CheckStartCanAvoid(
    const map::OccupancyMap& map,
    const trajectory::BoundaryState& start) const {
  // A start state that runs into blocked cells within the first knot spans
  // whatever the control points (its velocity carries it there before any
  // acceleration within the limits can turn it) fails every collision
  // check of OptimizeAlongGuide: fail now instead of after the search, all
  // rebound rounds, re-timings and slow seeds. Every spline this planner
  // returns passes FirstCollision at its final knot span (>= the initial
  // one, so it lasts at least kDegree initial spans) and LimitRatios, so
  // UnavoidableCollision's preconditions hold for it.
  const double dt_initial =
      config_.control_point_spacing_m / config_.max_speed_mps;
  if (const double t_hit = BsplineOptimizer::UnavoidableCollision(
          map, start.p, start.v, start.a,
          config_.max_accel_mps2 * (1.0 + config_.limit_tolerance),
          kDegree * dt_initial, config_.astar.unknown_is_occupied,
          CollisionSampleDt(map));
      t_hit >= 0.0) {
    return MakePlanError(
        PlanError::kStartCannotAvoid,
        absl::StrCat("every trajectory from the start ", Fmt(start.p),
                     " at velocity ", Fmt(start.v),
                     " collides: within max_accel_mps2 it reaches only "
                     "blocked cells at t = ",
                     t_hit, " s"));
  }
  return absl::OkStatus();
}

double AstarBsplinePlanner::CollisionSampleDt(
    const map::OccupancyMap& map) const {
  return config_.collision_check_cell_fraction * map.resolution() /
         config_.max_speed_mps;
}

absl::Status AstarBsplinePlanner::SearchGuide(const map::OccupancyMap& map,
                                              const Vector3d& start_p,
                                              const Vector3d& goal_world,
                                              double horizon_m,
                                              InitialPlan* plan) {
  // When the local goal is only a point on the line to a farther goal, it
  // may lie in a pocket the vehicle cannot reach: then aim for the reachable
  // cell nearest to it. So also for a goal the planner may not enter yet
  // (unknown, in conservative mode). A passable goal within the horizon
  // must be reached.
  const bool allow_partial =
      !plan->reached_final_goal ||
      !astar_.Passable(map, map.IndexOf(plan->local_goal));
  absl::StatusOr<AstarResult> astar =
      astar_.Search(map, start_p, plan->local_goal, allow_partial);
  // No way inside the window to a goal beyond it: head for the window's
  // border (config_.window_exit); the plans from there search again.
  if (!astar.ok() && !plan->reached_final_goal && config_.window_exit &&
      !config_.astar.unknown_is_occupied &&
      GetPlanError(astar.status()) == PlanError::kNoPath) {
    absl::StatusOr<AstarResult> exit =
        astar_.SearchToBorder(map, start_p, goal_world);
    if (exit.ok()) {
      astar = *std::move(exit);
      plan->local_goal = astar->path_world.back();
      plan->local_goal_moved = true;
      plan->border_goal = true;
    }
  }
  if (!astar.ok()) return astar.status();
  if (!astar->reached_goal) {
    plan->local_goal = astar->path_world.back();
    plan->local_goal_moved = true;
  }
  plan->astar_expansions = astar->expansions;
  plan->astar_path = std::move(astar->path_world);
  // Cut the path at the horizon.
  std::vector<Vector3d>& path = plan->astar_path;
  double walked = 0.0;
  for (size_t i = 1; i < path.size(); ++i) {
    const double len = (path[i] - path[i - 1]).norm();
    if (walked + len > horizon_m) {
      const double f = (horizon_m - walked) / len;
      path[i] = path[i - 1] + f * (path[i] - path[i - 1]);
      path.resize(i + 1);
      plan->local_goal = path.back();
      plan->local_goal_moved = true;
      plan->reached_final_goal = false;
      break;
    }
    walked += len;
  }
  plan->guide_path =
      PrunePath(map, plan->astar_path, config_.astar.unknown_is_occupied);
  return absl::OkStatus();
}

absl::StatusOr<InitialPlan> AstarBsplinePlanner::OptimizeAlongGuide(
    const map::OccupancyMap& map, const trajectory::BoundaryState& start,
    double cruise_speed_mps, InitialPlan plan) {
  const bool conservative = config_.astar.unknown_is_occupied;
  const bool capped = cruise_speed_mps < config_.max_speed_mps;
  const Vector3d local_goal = plan.local_goal;
  // 3. Time allocation and control points.
  double length = 0.0;
  for (size_t i = 1; i < plan.guide_path.size(); ++i) {
    length += (plan.guide_path[i] - plan.guide_path[i - 1]).norm();
  }
  const Vector3d first_dir =
      plan.guide_path.size() >= 2 && length > 0.0
          ? Vector3d((plan.guide_path[1] - plan.guide_path[0]).normalized())
          : Vector3d::Zero();
  const double start_speed = std::max(0.0, start.v.dot(first_dir));
  // Control points sampled every dt from a speed profile along the guide.
  auto seed = [&](const auto& profile, double dt) {
    const int k_max =
        std::max(kDegree, static_cast<int>(std::ceil(profile.Duration() / dt)));
    const int n = k_max + kDegree;
    Eigen::Matrix3Xd q(3, n);
    for (int k = 0; k <= k_max; ++k) {
      q.col(k + 1) = AlongPolyline(plan.guide_path, profile.Distance(k * dt));
    }
    for (int i = n - kDegree; i < n; ++i) q.col(i) = local_goal;
    SetStartState(start, dt, &q);
    return q;
  };
  double dt = config_.control_point_spacing_m / config_.max_speed_mps;
  Eigen::Matrix3Xd q =
      seed(SpeedProfile(length, start_speed, cruise_speed_mps,
                        config_.max_accel_mps2, /*brake_from_start=*/capped),
           dt);

  // 4. Optimize, re-time while the limits are exceeded.
  OptimizerLimits limits;
  // The soft feasibility penalty leaves a small excess at its optimum, so it
  // aims a little inside the limits that the re-timing enforces.
  limits.max_speed_mps = config_.max_speed_mps * config_.feasibility_target;
  limits.max_accel_mps2 = config_.max_accel_mps2 * config_.feasibility_target;
  limits.unknown_is_occupied = conservative;
  limits.collision_sample_dt_s = CollisionSampleDt(map);
  // Stretching the knot span by r scales velocities by 1/r and
  // accelerations by 1/r^2: the re-timing of step 4.
  auto retimed = [&](double v_ratio, double a_ratio) {
    const double ratio = std::max({1.0, v_ratio, std::sqrt(a_ratio)});
    return dt * (ratio * (1.0 + config_.limit_tolerance));
  };
  auto within_limits = [&](double v_ratio, double a_ratio) {
    return v_ratio <= 1.0 + config_.limit_tolerance &&
           a_ratio <= 1.0 + config_.limit_tolerance;
  };
  // With no free control point (a guide shorter than kDegree knot spans)
  // neither the optimizer nor re-timing moves a point but the start
  // state's, so the re-timings' limit ratios follow from the start state
  // and the local goal alone: when they stay exceeded after
  // max_time_reallocations, fail before any collision check.
  // Re-timing alone (no optimization between rounds): the curve keeps its
  // shape but for the start state's control points, which SetStartState
  // refits to the new knot span. Returns whether the limits then hold;
  // *v_ratio, *a_ratio are the last round's.
  auto retime_only = [&](Eigen::Matrix3Xd* cp, double* span, double* v_ratio,
                         double* a_ratio) {
    for (int r = 0; r <= config_.max_time_reallocations; ++r) {
      std::tie(*v_ratio, *a_ratio) = LimitRatios(
          *cp, *span, config_.max_speed_mps, config_.max_accel_mps2);
      if (within_limits(*v_ratio, *a_ratio)) return true;
      if (r == config_.max_time_reallocations) break;
      *span = retimed(*v_ratio, *a_ratio);
      SetStartState(start, *span, cp);
    }
    return false;
  };
  if (q.cols() <= 2 * kDegree) {
    Eigen::Matrix3Xd fixed = q;
    double dt_fixed = dt;
    double v_ratio = 0.0, a_ratio = 0.0;
    const bool feasible = retime_only(&fixed, &dt_fixed, &v_ratio, &a_ratio);
    if (!feasible) {
      return MakePlanError(
          PlanError::kInfeasible,
          absl::StrCat("limits still exceeded after ",
                       config_.max_time_reallocations,
                       " re-timings of a spline with no free control point "
                       "(the local goal is within ",
                       kDegree, " knot spans): velocity at ", v_ratio,
                       " x max_speed_mps, acceleration at ", a_ratio,
                       " x max_accel_mps2"));
    }
  }
  for (int r = 0;; ++r) {
    {
      OptimizeResult opt =
          optimizer_.Optimize(map, plan.guide_path, q, dt, limits);
      plan.optimizer_iterations += opt.iterations;
      plan.rebound_rounds += opt.rounds;
      if (!opt.collision_free &&
          BsplineOptimizer::FirstCollision(map, q, dt, conservative,
                                           limits.collision_sample_dt_s) < 0) {
        // The rebound could not clear the optimized spline, but the seed
        // (control points on the collision-free guide) is clear: fly it
        // unsmoothed rather than fail; re-timing still applies.
        opt.control_points = q;
        opt.collision_free = true;
        ++plan.unoptimized_fallbacks;
      }
      // Slower seeds: the same guide at a fraction of the speed, braking
      // from the start speed at max_accel_mps2 first. Their control points
      // are denser along the collision-free guide, so the curve (in the
      // hull of 4 consecutive points) cuts its corners less.
      // First slow within kDegree control-point spacings of each corner
      // only (control points on a straight leg keep the curve on it at any
      // spacing; speed changes at the optimizer's target acceleration,
      // inside the limits re-timing enforces), then, if that still
      // collides (a start off the guide's first leg, a guide with no
      // corner), slow everywhere.
      auto clear = [&](const Eigen::Matrix3Xd& cp) {
        return BsplineOptimizer::FirstCollision(
                   map, cp, dt, conservative, limits.collision_sample_dt_s) < 0;
      };
      for (double f = config_.fallback_speed_factor;
           !opt.collision_free && f >= config_.min_fallback_speed_fraction;
           f *= config_.fallback_speed_factor) {
        const double v_slow = f * cruise_speed_mps;
        Eigen::Matrix3Xd slow =
            seed(GuideSpeedProfile(
                     plan.guide_path, start_speed, cruise_speed_mps, v_slow,
                     kDegree * v_slow * dt, limits.max_accel_mps2),
                 dt);
        bool slow_clear = clear(slow);
        if (!slow_clear) {
          slow = seed(
              SpeedProfile(length, start_speed, v_slow, config_.max_accel_mps2,
                           /*brake_from_start=*/true),
              dt);
          slow_clear = clear(slow);
        }
        if (!slow_clear) continue;
        ++plan.slow_seeds;
        // A clear slow seed is optimized at its own knot span before it is
        // flown as it is, as EGO-Planner optimizes every initial guess it
        // flies (docs/ALGORITHM-NOTES.md, "Slow-seed fallback"): its first
        // free control points lie on the guide while the start state's
        // velocity may point elsewhere, a kink of up to ~7 x max_accel_mps2
        // that re-timing would otherwise remove by stretching the whole
        // spline (4.7 x slower on partial route 7). The smoothness and
        // feasibility terms remove the kink; the rebound keeps it clear.
        OptimizeResult smoothed =
            optimizer_.Optimize(map, plan.guide_path, slow, dt, limits);
        plan.optimizer_iterations += smoothed.iterations;
        plan.rebound_rounds += smoothed.rounds;
        if (smoothed.collision_free) {
          opt = std::move(smoothed);
        } else {
          opt.control_points = std::move(slow);
          opt.collision_free = true;
          ++plan.unoptimized_fallbacks;
        }
      }
      if (!opt.collision_free) {
        return MakePlanError(
            PlanError::kOptimizerFailed,
            absl::StrCat("the optimized B-spline still collides after ",
                         opt.rounds, " rebound rounds (", opt.anchor_pairs,
                         " anchors)"));
      }
      q = std::move(opt.control_points);
    }
    const auto [v_ratio, a_ratio] =
        LimitRatios(q, dt, config_.max_speed_mps, config_.max_accel_mps2);
    if (within_limits(v_ratio, a_ratio)) break;
    if (r >= config_.max_time_reallocations) {
      // Each round re-optimizes at the new knot span, and the optimizer can
      // give back what the re-timing took (its feasibility penalty is soft
      // and weaker at a longer span): last, re-time the collision-free
      // spline of the last round alone, which keeps its shape, and accept
      // it when it is within the limits and still clear (the start state's
      // control points move with the span).
      Eigen::Matrix3Xd stretched = q;
      double dt_stretched = dt;
      double v_last = 0.0, a_last = 0.0;
      if (retime_only(&stretched, &dt_stretched, &v_last, &a_last) &&
          BsplineOptimizer::FirstCollision(map, stretched, dt_stretched,
                                           conservative,
                                           limits.collision_sample_dt_s) < 0) {
        q = std::move(stretched);
        dt = dt_stretched;
        ++plan.time_reallocations;
        break;
      }
      return MakePlanError(PlanError::kInfeasible,
                           absl::StrCat("limits still exceeded after ", r,
                                        " re-timings: velocity at ", v_ratio,
                                        " x max_speed_mps, acceleration at ",
                                        a_ratio, " x max_accel_mps2"));
    }
    dt = retimed(v_ratio, a_ratio);
    SetStartState(start, dt, &q);
    ++plan.time_reallocations;
  }
  plan.trajectory = trajectory::UniformBspline(std::move(q), dt, kDegree);
  return plan;
}

}  // namespace blindspot::initial
