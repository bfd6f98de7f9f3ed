#include "core/initial/ego_planner.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "core/initial/plan_error.h"
#include "tests/initial/test_worlds.h"

namespace blindspot::initial {
namespace {

using Eigen::AlignedBox3d;
using Eigen::Vector3d;
using testing::MakeKnownWorld;
using trajectory::BoundaryState;

constexpr double kSampleDt = 0.01;  // check step, seconds

BoundaryState AtRest(const Vector3d& p) {
  return BoundaryState{p, Vector3d::Zero(), Vector3d::Zero()};
}

// Occupied as EGO sees it: inflated occupancy or outside the map bounds.
bool Blocked(const map::OccupancyMap& m, const Vector3d& p) {
  const map::Index3 c = m.IndexOf(p);
  return !m.InBounds(c) || m.IsInflatedOccupied(c);
}

// Distance from p to the segment [a, b].
double DistanceToSegment(const Vector3d& p, const Vector3d& a,
                         const Vector3d& b) {
  const Vector3d ab = b - a;
  const double s = std::clamp((p - a).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
  return (p - (a + s * ab)).norm();
}

// Every 0.01 s sample outside blocked space.
void ExpectCollisionFree(const map::OccupancyMap& m,
                         const trajectory::Trajectory& traj) {
  for (double t = 0.0; t <= traj.Duration(); t += kSampleDt) {
    const Vector3d p = traj.Position(t);
    ASSERT_FALSE(Blocked(m, p)) << "t=" << t << " p=" << p.transpose();
  }
  ASSERT_FALSE(Blocked(m, traj.Position(traj.Duration())));
}

// The same trajectory: the same duration and positions every 0.05 s.
void ExpectSameTrajectory(const trajectory::Trajectory& a,
                          const trajectory::Trajectory& b) {
  ASSERT_EQ(a.Duration(), b.Duration());
  for (double t = 0.0; t <= a.Duration(); t += 0.05) {
    EXPECT_EQ(a.Position(t), b.Position(t)) << t;
  }
}

// Starts exactly at `start`, ends exactly at (p, v) of the target, and
// stays within the per-axis limits with EGO's 5 % tolerance.
void ExpectFlyable(const InitialPlan& plan, const BoundaryState& start,
                   const Vector3d& end_p, const Vector3d& end_v,
                   const EgoPlannerConfig& c) {
  const auto& traj = plan.trajectory;
  ASSERT_GT(traj.Duration(), 0.0);
  EXPECT_LT((traj.Position(0) - start.p).norm(), 1e-6);
  EXPECT_LT((traj.Velocity(0) - start.v).norm(), 1e-6);
  EXPECT_LT((traj.Acceleration(0) - start.a).norm(), 1e-6);
  const double end = traj.Duration();
  EXPECT_LT((traj.Position(end) - end_p).norm(), 1e-6);
  EXPECT_LT((traj.Velocity(end) - end_v).norm(), 1e-6);
  const double v_lim = c.max_speed_mps * (1.0 + c.feasibility_tolerance);
  const double a_lim = c.max_accel_mps2 * (1.0 + c.feasibility_tolerance);
  for (double t = 0.0; t <= end; t += kSampleDt) {
    ASSERT_LE(traj.Velocity(t).cwiseAbs().maxCoeff(), v_lim + 1e-3)
        << "t=" << t;
    ASSERT_LE(traj.Acceleration(t).cwiseAbs().maxCoeff(), a_lim + 1e-3)
        << "t=" << t;
  }
}

// ---------------------------------------------------------------------------
// Global reference (spec 2.6).

TEST(EgoPlannerTest, GlobalReferenceIsAStraightLineToTheGoalAtRest) {
  EgoPlannerConfig config;
  EgoPlanner planner(config);
  const Vector3d start_p(-3, -2, 1);
  const Vector3d goal(12, 9, 2);
  const Vector3d dir = (goal - start_p).normalized();
  const BoundaryState start{start_p, 0.8 * dir, Vector3d::Zero()};
  ASSERT_TRUE(planner.SetGlobalReference(start, goal).ok());
  ASSERT_TRUE(planner.has_global_reference());
  const EgoPolynomial& ref = planner.global_reference();
  // floor(d / 4) + 1 pieces of d / n, each taking (d / n) / v_max, the
  // first and the last doubled (MGR:379-415).
  const double d = (goal - start_p).norm();
  const int n = static_cast<int>(std::floor(d / 4.0)) + 1;
  EXPECT_EQ(ref.num_pieces(), n);
  EXPECT_NEAR(ref.Duration(), (n + 2) * (d / n) / config.max_speed_mps, 1e-9);
  EXPECT_LT((ref.Position(0) - start.p).norm(), 1e-9);
  EXPECT_LT((ref.Velocity(0) - start.v).norm(), 1e-9);
  EXPECT_LT((ref.Position(ref.Duration()) - goal).norm(), 1e-9);
  EXPECT_LT(ref.Velocity(ref.Duration()).norm(), 1e-9);
  EXPECT_LT(ref.Acceleration(ref.Duration()).norm(), 1e-9);
  for (double t = 0.0; t <= ref.Duration(); t += kSampleDt) {
    ASSERT_LT(DistanceToSegment(ref.Position(t), start_p, goal), 1e-9)
        << "t=" << t;
  }
  // A goal at the start is refused.
  EXPECT_EQ(planner.SetGlobalReference(start, start_p).code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(EgoPlannerTest, MinimumJerkPolynomialIsMinimal) {
  // Three waypoints: the optimum's interior velocity and acceleration are
  // free, so perturbing them (any continuous quintic through the same
  // waypoints) can only raise the integrated squared jerk.
  const std::vector<Vector3d> w = {Vector3d(0, 0, 0), Vector3d(2, 1, 0),
                                   Vector3d(4, 0, 1)};
  const std::vector<double> t = {1.0, 1.5};
  absl::StatusOr<EgoPolynomial> poly =
      EgoPolynomial::MinimumJerk(w, t, Vector3d(1, 0, 0), Vector3d::Zero(),
                                 Vector3d::Zero(), Vector3d::Zero());
  ASSERT_TRUE(poly.ok()) << poly.status();
  auto jerk_cost = [](const trajectory::Trajectory& traj) {
    double cost = 0.0;
    const int steps = 5000;
    const double dt = traj.Duration() / steps;
    for (int k = 0; k < steps; ++k) {
      cost += traj.Jerk((k + 0.5) * dt).squaredNorm() * dt;
    }
    return cost;
  };
  const double best = jerk_cost(*poly);
  const Vector3d v_mid = poly->Velocity(1.0);
  const Vector3d a_mid = poly->Acceleration(1.0);
  EXPECT_LT((poly->Position(1.0) - w[1]).norm(), 1e-9);
  for (const Vector3d& dv : {Vector3d(0.3, 0, 0), Vector3d(0, -0.2, 0.1)}) {
    for (const Vector3d& da : {Vector3d(0, 0, 0), Vector3d(0, 0.5, 0)}) {
      auto a =
          EgoPolynomial::MinimumJerk({w[0], w[1]}, {t[0]}, Vector3d(1, 0, 0),
                                     Vector3d::Zero(), v_mid + dv, a_mid + da);
      auto b = EgoPolynomial::MinimumJerk({w[1], w[2]}, {t[1]}, v_mid + dv,
                                          a_mid + da, Vector3d::Zero(),
                                          Vector3d::Zero());
      ASSERT_TRUE(a.ok() && b.ok());
      EXPECT_GT(jerk_cost(*a) + jerk_cost(*b), best);
    }
  }
}

// ---------------------------------------------------------------------------
// Local target (spec 1.7).

TEST(EgoPlannerTest, LocalTargetIsTheFirstSampleBeyondTheHorizon) {
  EgoPlannerConfig config;
  EgoPlanner planner(config);
  const Vector3d start_p(0, 0, 1);
  const Vector3d goal(20, 0, 1);
  ASSERT_TRUE(planner.SetGlobalReference(AtRest(start_p), goal).ok());
  const EgoPolynomial& ref = planner.global_reference();
  // The scan of FSM:508-535 done here independently: samples every
  // horizon / 20 / v_max from t = 0.
  const double step = config.planning_horizon_m / 20.0 / config.max_speed_mps;
  int k = 0;
  while ((ref.Position(k * step) - start_p).norm() <
         config.planning_horizon_m) {
    ++k;
  }
  const double t_target = k * step;
  const EgoLocalTarget target = planner.LocalTarget(start_p);
  EXPECT_FALSE(target.is_final_goal);
  EXPECT_LT((target.p - ref.Position(t_target)).norm(), 1e-9);
  EXPECT_GE((target.p - start_p).norm(), config.planning_horizon_m);
  EXPECT_LT((ref.Position(t_target - step) - start_p).norm(),
            config.planning_horizon_m);
  // Far from the goal: the reference's velocity there, along the line.
  EXPECT_LT((target.v - ref.Velocity(t_target)).norm(), 1e-9);
  EXPECT_GT(target.v.x(), 1.0);
  // Progress moves to the sample closest to the replan start, t = 0 here.
  EXPECT_EQ(planner.last_progress_time_s(), 0.0);

  // Guard: the first sample (the progress time) already beyond the horizon
  // keeps the previous target and its velocity.
  const EgoLocalTarget kept = planner.LocalTarget(Vector3d(0, 10, 1));
  EXPECT_EQ(kept.p, target.p);
  EXPECT_EQ(kept.v, target.v);
  EXPECT_EQ(kept.is_final_goal, target.is_final_goal);
  EXPECT_EQ(planner.last_progress_time_s(), 0.0);
}

TEST(EgoPlannerTest, LocalTargetNearTheGoalIsAtRest) {
  EgoPlannerConfig config;
  EgoPlanner planner(config);
  const Vector3d goal(20, 0, 1);
  ASSERT_TRUE(planner.SetGlobalReference(AtRest(Vector3d(0, 0, 1)), goal).ok());
  const EgoPolynomial& ref = planner.global_reference();
  const double braking =
      config.max_speed_mps * config.max_speed_mps / (2 * config.max_accel_mps2);
  // Progress along the reference: each replan start within the horizon of
  // the previous progress point.
  for (double x : {0.0, 3.0, 6.0, 9.0}) {
    const EgoLocalTarget target = planner.LocalTarget(Vector3d(x, 0, 1));
    EXPECT_FALSE(target.is_final_goal) << x;
    EXPECT_GT((goal - target.p).norm(), braking) << x;
    EXPECT_GT(target.v.norm(), 0.5) << x;
    // The progress time is the sample closest to the replan start.
    EXPECT_LT((ref.Position(planner.last_progress_time_s()) - Vector3d(x, 0, 1))
                  .norm(),
              config.max_speed_mps * config.planning_horizon_m / 20.0 /
                  config.max_speed_mps)
        << x;
  }
  // A target sample within the braking distance of the goal: at rest.
  EgoLocalTarget target = planner.LocalTarget(Vector3d(11.5, 0, 1));
  EXPECT_FALSE(target.is_final_goal);
  EXPECT_GE((target.p - Vector3d(11.5, 0, 1)).norm(),
            config.planning_horizon_m);
  EXPECT_LT((goal - target.p).norm(), braking);
  EXPECT_GT((goal - target.p).norm(), 0.1);
  EXPECT_EQ(target.v, Vector3d::Zero());
  // Nothing on the reference beyond the horizon: the goal itself, at rest.
  target = planner.LocalTarget(Vector3d(14, 0, 1));
  EXPECT_TRUE(target.is_final_goal);
  EXPECT_EQ(target.p, goal);
  EXPECT_EQ(target.v, Vector3d::Zero());
}

// ---------------------------------------------------------------------------
// Plans.

TEST(EgoPlannerTest, FreeSpacePlanIsFlyableAndEndsAtTheLocalTarget) {
  const AlignedBox3d bounds(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  map::OccupancyMap m = MakeKnownWorld(bounds, {}, Vector3d(4, 0, 1.5));
  EgoPlannerConfig config;
  EgoPlanner planner(config);
  const BoundaryState start = AtRest(Vector3d(0, 0, 1));
  const Vector3d goal(20, 0, 1);
  // The local target the plan must end at (spec 1.7, tested above).
  EgoPlanner twin(config);
  ASSERT_TRUE(twin.SetGlobalReference(start, goal).ok());
  const EgoLocalTarget target = twin.LocalTarget(start.p);

  absl::StatusOr<InitialPlan> plan = planner.Plan(m, start, goal);
  ASSERT_TRUE(plan.ok()) << plan.status();
  EXPECT_FALSE(plan->reached_final_goal);
  EXPECT_LT((plan->local_goal - target.p).norm(), 1e-9);
  EXPECT_GT(plan->optimizer_iterations, 0);
  EXPECT_GE(plan->rebound_rounds, 1);
  ExpectFlyable(*plan, start, target.p, target.v, config);
  ExpectCollisionFree(m, plan->trajectory);
  // Not at rest at the end: the local target's velocity.
  EXPECT_GT(plan->trajectory.Velocity(plan->trajectory.Duration()).x(), 0.5);

  // A second plan from a later state of the first one uses it as the
  // previous trajectory, and starts exactly there.
  const double t_mid = 0.5;
  const BoundaryState later = plan->trajectory.StateAt(t_mid);
  absl::StatusOr<InitialPlan> again = planner.Plan(m, later, goal);
  ASSERT_TRUE(again.ok()) << again.status();
  const EgoLocalTarget target2 = twin.LocalTarget(later.p);
  ExpectFlyable(*again, later, target2.p, target2.v, config);
  ExpectCollisionFree(m, again->trajectory);
}

TEST(EgoPlannerTest, PreviousTrajectoryGuessStartsAtTheGivenState) {
  const AlignedBox3d bounds(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  map::OccupancyMap m = MakeKnownWorld(bounds, {}, Vector3d(4, 0, 1.5));
  EgoPlannerConfig config;
  EgoPlanner planner(config);
  const BoundaryState start = AtRest(Vector3d(0, 0, 1));
  ASSERT_TRUE(planner.SetGlobalReference(start, Vector3d(20, 0, 1)).ok());
  const EgoLocalTarget target = planner.LocalTarget(start.p);
  absl::StatusOr<InitialPlan> first = planner.PlanOnce(
      m, start, target, EgoInitialGuess::kPolynomial, nullptr, 0.0);
  ASSERT_TRUE(first.ok()) << first.status();
  // Without a previous trajectory that guess is refused.
  absl::StatusOr<InitialPlan> refused = planner.PlanOnce(
      m, start, target, EgoInitialGuess::kPreviousTrajectory, nullptr, 0.0);
  EXPECT_EQ(GetPlanError(refused.status()), PlanError::kInvalidRequest);

  const double t = 0.6;
  const BoundaryState later = first->trajectory.StateAt(t);
  const EgoLocalTarget target2 = planner.LocalTarget(later.p);
  absl::StatusOr<InitialPlan> plan =
      planner.PlanOnce(m, later, target2, EgoInitialGuess::kPreviousTrajectory,
                       &first->trajectory, t);
  ASSERT_TRUE(plan.ok()) << plan.status();
  ExpectFlyable(*plan, later, target2.p, target2.v, config);
  ExpectCollisionFree(m, plan->trajectory);
}

// PlanAlong is Plan with the first guess taken from the trajectory being
// flown (EGO's planFromCurrentTraj, spec 1.5, 2.2(B)), not from the last
// plan returned: for a client that flies trajectories EGO did not plan.
TEST(EgoPlannerTest, PlanAlongTakesItsFirstGuessFromTheFlownTrajectory) {
  const AlignedBox3d bounds(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  map::OccupancyMap m = MakeKnownWorld(bounds, {}, Vector3d(4, 0, 1.5));
  EgoPlannerConfig config;
  const Vector3d goal(20, 0, 1);
  const BoundaryState start = AtRest(Vector3d(0, 0, 1));
  EgoPlanner planner(config);
  ASSERT_TRUE(planner.Plan(m, start, goal).ok());
  // A trajectory EGO did not plan as its own: towards (6, 3, 1).
  EgoPlanner other(config);
  ASSERT_TRUE(other.SetGlobalReference(start, goal).ok());
  absl::StatusOr<InitialPlan> flown = other.PlanOnce(
      m, start, EgoLocalTarget{Vector3d(6, 3, 1), Vector3d::Zero()},
      EgoInitialGuess::kPolynomial, nullptr, 0.0);
  ASSERT_TRUE(flown.ok()) << flown.status();
  const double t = 0.6;
  const BoundaryState later = flown->trajectory.StateAt(t);

  // Three planners in the same state.
  EgoPlanner along(config), reference(config), own(config);
  for (EgoPlanner* p : {&along, &reference, &own}) {
    ASSERT_TRUE(p->RestoreState(planner.State()).ok());
  }
  absl::StatusOr<InitialPlan> a =
      along.PlanAlong(m, later, goal, flown->trajectory, t);
  ASSERT_TRUE(a.ok()) << a.status();
  // The same as the previous-trajectory guess along `flown` from t.
  const EgoLocalTarget target = reference.LocalTarget(later.p);
  absl::StatusOr<InitialPlan> r =
      reference.PlanOnce(m, later, target, EgoInitialGuess::kPreviousTrajectory,
                         &flown->trajectory, t);
  ASSERT_TRUE(r.ok()) << r.status();
  ExpectSameTrajectory(a->trajectory, r->trajectory);
  // Plan from the same state follows the last plan instead: another path.
  absl::StatusOr<InitialPlan> o = own.Plan(m, later, goal);
  ASSERT_TRUE(o.ok()) << o.status();
  double apart = 0.0;
  for (double s = 0.0;
       s <= std::min(a->trajectory.Duration(), o->trajectory.Duration());
       s += 0.05) {
    apart = std::max(
        apart, (a->trajectory.Position(s) - o->trajectory.Position(s)).norm());
  }
  EXPECT_GT(apart, 0.01);
  ExpectFlyable(*a, later, target.p, target.v, config);
  ExpectCollisionFree(m, a->trajectory);
}

// A hypothetical plan (the framework's connectors, from states the vehicle
// is not in) leaves everything the planner remembers as it was: the next
// own plan is the one it would have made without it.
TEST(EgoPlannerTest, HypotheticalPlansLeaveTheMemoryAsItWas) {
  const AlignedBox3d bounds(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  map::OccupancyMap m = MakeKnownWorld(bounds, {}, Vector3d(4, 0, 1.5));
  EgoPlannerConfig config;
  const Vector3d goal(20, 0, 1);
  EgoPlanner planner(config), twin(config);
  for (EgoPlanner* p : {&planner, &twin}) {
    ASSERT_TRUE(p->Plan(m, AtRest(Vector3d(0, 0, 1)), goal).ok());
  }
  const EgoPlannerState before = planner.State();
  HypotheticalEgoPlanner hypothetical(&planner);
  // From far along the way, and once toward another goal (a new reference).
  const BoundaryState far{Vector3d(9, 2, 1), Vector3d(3, 0, 0),
                          Vector3d::Zero()};
  ASSERT_TRUE(hypothetical.Plan(m, far, goal).ok());
  ASSERT_TRUE(hypothetical.Plan(m, far, Vector3d(18, -4, 1)).ok());
  // Plan itself would have moved the progress and the reference.
  EgoPlanner moved(config);
  ASSERT_TRUE(moved.RestoreState(before).ok());
  ASSERT_TRUE(moved.Plan(m, far, Vector3d(18, -4, 1)).ok());
  EXPECT_NE(moved.State().goal, before.goal);
  const EgoPlannerState after = planner.State();
  EXPECT_EQ(after.has_reference, before.has_reference);
  EXPECT_EQ(after.goal, before.goal);
  EXPECT_EQ(after.reference_start.p, before.reference_start.p);
  EXPECT_EQ(after.last_progress_time_s, before.last_progress_time_s);
  EXPECT_EQ(after.local_target.p, before.local_target.p);
  EXPECT_EQ(after.continuous_failures, before.continuous_failures);
  EXPECT_EQ(after.rng_state, before.rng_state);
  ASSERT_TRUE(after.previous.has_value());
  EXPECT_EQ(after.previous->control_points(),
            before.previous->control_points());
  // The next own plan equals the twin's, which made no hypothetical plan.
  const BoundaryState next{Vector3d(1.5, 0.1, 1), Vector3d(3, 0, 0),
                           Vector3d::Zero()};
  absl::StatusOr<InitialPlan> a = planner.Plan(m, next, goal);
  absl::StatusOr<InitialPlan> b = twin.Plan(m, next, goal);
  ASSERT_TRUE(a.ok()) << a.status();
  ASSERT_TRUE(b.ok()) << b.status();
  ExpectSameTrajectory(a->trajectory, b->trajectory);
}

// A wall across the straight line with a gap beside it: the plan goes
// through the gap.
TEST(EgoPlannerTest, WallWithAGapIsPassedThroughTheGap) {
  const AlignedBox3d bounds(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  const double wall_x0 = 3.0, wall_x1 = 3.2;
  const double gap_y0 = 0.6, gap_y1 = 2.6;
  const std::vector<AlignedBox3d> wall = {
      AlignedBox3d(Vector3d(wall_x0, -6, 0), Vector3d(wall_x1, gap_y0, 3)),
      AlignedBox3d(Vector3d(wall_x0, gap_y1, 0), Vector3d(wall_x1, 6, 3)),
  };
  map::OccupancyMap m = MakeKnownWorld(bounds, wall, Vector3d(4, 0, 1.5));
  const BoundaryState start = AtRest(Vector3d(0, 0, 1));
  const Vector3d goal(20, 0, 1);
  // The straight line is blocked.
  ASSERT_TRUE(Blocked(m, Vector3d(3.1, 0, 1)));
  EgoPlannerConfig config;
  EgoPlanner planner(config);
  absl::StatusOr<InitialPlan> plan = planner.Plan(m, start, goal);
  ASSERT_TRUE(plan.ok()) << plan.status();
  ExpectCollisionFree(m, plan->trajectory);
  EXPECT_LT((plan->trajectory.Position(0) - start.p).norm(), 1e-6);
  EXPECT_LT((plan->trajectory.Position(plan->trajectory.Duration()) -
             plan->local_goal)
                .norm(),
            1e-6);
  // It crosses x = 3.1 inside the gap.
  const auto& traj = plan->trajectory;
  bool crossed = false;
  for (double t = 0.0; t <= traj.Duration(); t += kSampleDt) {
    const Vector3d p = traj.Position(t);
    if (p.x() >= wall_x0 && p.x() <= wall_x1) {
      crossed = true;
      EXPECT_GT(p.y(), gap_y0);
      EXPECT_LT(p.y(), gap_y1);
    }
  }
  EXPECT_TRUE(crossed);
  EXPECT_FALSE(plan->astar_path.empty());
}

// The session tests' wall world (tests/session/wall_world.h, rebuilt here on
// the map alone): default map config, the box in front of the wall known
// free, the wall 6 m wide across the whole flyable height, everything else
// unknown (free for EGO).
map::OccupancyMap MakeSessionWallWorld() {
  map::OccupancyMapConfig mc;
  mc.bounds_m = AlignedBox3d(Vector3d(-2, -8, 0), Vector3d(12, 8, 3));
  map::OccupancyMap m(mc);
  m.MoveWindowTo(Vector3d(0, 0, 1), /*force=*/true);
  m.SetRegion(AlignedBox3d(Vector3d(-1.5, -3.4, 0.2), Vector3d(2.9, 3.4, 2.5)),
              map::CellState::kFree);
  m.SetRegion(AlignedBox3d(Vector3d(3.0, -3.0, 0), Vector3d(3.2, 3.0, 3)),
              map::CellState::kOccupied);
  return m;
}

// The wall world from (0, 0, 1) to (8, 0, 1). The only way is around the
// ends of the wall (inflated to |y| < 3.2), about 3.2 m sideways 2.8 m ahead.
// EGO's rebound stage keeps the knot span fixed: the time of the polynomial
// initial path (MGR:83), T = (d - v^2/a) / v + 2 v / a. The feasibility
// term is only a soft penalty (OPT:579-655). From rest, going out 3.2 m
// sideways and coming back to rest needs at least 4 sqrt(3.2 / a_y).
//  - EGO's launch limits (2 m/s, 3 m/s^2, spec 0): T = 4.44 s, a_y >= 2.6
//    is enough. The rebound finds a collision-free path around the end and
//    the refine re-times it (spec 2.4).
//  - The scenario limits (5 m/s, 4 m/s^2, the config defaults): T = 2.76 s
//    (N = 31 control points of 0.096 s), which needs a_y >= 7 m/s^2. Each
//    rebound run ends at its 200 iterations (OPT:898) with the pulled
//    control point still inside the inflated wall: y = 1.7, 2.3, 2.8 on
//    EGO's own code, 1.7, 2.5, 3.0 here. The feasibility cost grows
//    (20 -> 64 -> 179) as lambda2 doubles (OPT:951). After the third
//    collision restart (MAX_RESART_NUMS_SET = 3, OPT:882, 968-969),
//    rebound_optimize returns false (OPT:971) and reboundReplan fails
//    (MGR:226-233). The same happens with the start moving at 2 m/s
//    toward the wall, and for the random guess. EGO-Planner itself fails
//    here, so this planner must fail too, with no workaround.
TEST(EgoPlannerTest, WallAcrossTheWayIsFlownAround) {
  const map::OccupancyMap m = MakeSessionWallWorld();
  const Vector3d goal(8, 0, 1);
  // The wall blocks the straight line at every flyable height; its
  // inflated ends stop at |y| = 3.2.
  for (double z = 0.05; z < 3.0; z += 0.1) {
    ASSERT_TRUE(Blocked(m, Vector3d(3.1, 0, z))) << z;
  }
  ASSERT_TRUE(Blocked(m, Vector3d(3.1, 3.15, 1)));
  ASSERT_TRUE(Blocked(m, Vector3d(3.1, -3.15, 1)));
  ASSERT_FALSE(Blocked(m, Vector3d(3.1, 3.25, 1)));
  ASSERT_FALSE(Blocked(m, Vector3d(3.1, -3.25, 1)));

  // EGO's launch limits: flown around an end of the wall.
  {
    EgoPlannerConfig config;
    config.max_speed_mps = 2.0;
    config.max_accel_mps2 = 3.0;
    EgoPlanner planner(config);
    const BoundaryState start = AtRest(Vector3d(0, 0, 1));
    absl::StatusOr<InitialPlan> plan = planner.Plan(m, start, goal);
    ASSERT_TRUE(plan.ok()) << plan.status();
    EXPECT_FALSE(plan->astar_path.empty());
    EXPECT_EQ(plan->time_reallocations, 1);
    ExpectCollisionFree(m, plan->trajectory);
    // The local target is within the braking distance of the goal: at rest.
    EXPECT_GT(plan->local_goal.x(), 7.0);
    ExpectFlyable(*plan, start, plan->local_goal, Vector3d::Zero(), config);
    const auto& traj = plan->trajectory;
    double max_abs_y = 0.0;
    bool passed = false;
    for (double t = 0.0; t <= traj.Duration(); t += kSampleDt) {
      const Vector3d p = traj.Position(t);
      max_abs_y = std::max(max_abs_y, std::abs(p.y()));
      passed = passed || p.x() > 3.4;
    }
    EXPECT_GT(max_abs_y, 3.2);
    EXPECT_TRUE(passed);
  }

  // The scenario limits: EGO's rebound loop gives up after its collision
  // restarts, for the start at rest and moving at 2 m/s toward the wall.
  // Both guesses of a new target fail (the polynomial and the random one;
  // the previous-trajectory guess is skipped, FSM:426).
  for (const double vx : {0.0, 2.0}) {
    EgoPlannerConfig config;
    ASSERT_EQ(config.max_speed_mps, 5.0);
    ASSERT_EQ(config.max_accel_mps2, 4.0);
    EgoPlanner planner(config);
    BoundaryState start = AtRest(Vector3d(0, 0, 1));
    start.v.x() = vx;
    absl::StatusOr<InitialPlan> plan = planner.Plan(m, start, goal);
    ASSERT_FALSE(plan.ok()) << "vx=" << vx;
    EXPECT_EQ(GetPlanError(plan.status()), PlanError::kOptimizerFailed)
        << plan.status();
    EXPECT_NE(plan.status().message().find(
                  "still collides after 3 collision restarts"),
              std::string::npos)
        << plan.status();
    EXPECT_EQ(planner.continuous_failures(), 2) << "vx=" << vx;
  }
}

// EGO checks (and segments) only the first 2/3 of a trajectory (spec 7.2:
// OPT:55, 667, 921): an obstacle on the last third of the way to the local
// target is left for later replans, while the same obstacle on the first
// two thirds is avoided.
TEST(EgoPlannerTest, OnlyTheFirstTwoThirdsAreChecked) {
  const AlignedBox3d bounds(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  const BoundaryState start = AtRest(Vector3d(0, 0, 1));
  const Vector3d goal(20, 0, 1);
  EgoPlannerConfig config;
  // Where the straight plan of the free-space test is at 2/3 of its time.
  map::OccupancyMap free_map = MakeKnownWorld(bounds, {}, Vector3d(4, 0, 1.5));
  EgoPlanner free_planner(config);
  absl::StatusOr<InitialPlan> straight =
      free_planner.Plan(free_map, start, goal);
  ASSERT_TRUE(straight.ok()) << straight.status();
  const double x_two_thirds =
      straight->trajectory.Position(straight->trajectory.Duration() * 2 / 3)
          .x();
  ASSERT_LT(x_two_thirds + 1.0, straight->local_goal.x());

  // A block across the line beyond it (inflated face 0.3 m past it).
  const double x0 = x_two_thirds + 0.55;
  map::OccupancyMap m = MakeKnownWorld(
      bounds, {AlignedBox3d(Vector3d(x0, -0.5, 0), Vector3d(x0 + 0.4, 0.5, 3))},
      Vector3d(4, 0, 1.5));
  EgoPlanner planner(config);
  absl::StatusOr<InitialPlan> plan = planner.Plan(m, start, goal);
  ASSERT_TRUE(plan.ok()) << plan.status();
  const auto& traj = plan->trajectory;
  bool late_hit = false;
  for (double t = 0.0; t <= traj.Duration(); t += kSampleDt) {
    if (!Blocked(m, traj.Position(t))) continue;
    EXPECT_GT(t, traj.Duration() * 2 / 3) << "t=" << t;
    late_hit = true;
  }
  EXPECT_TRUE(late_hit);
}

TEST(EgoPlannerTest, UnknownSpaceIsFree) {
  map::OccupancyMapConfig mc;
  mc.bounds_m = AlignedBox3d(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  map::OccupancyMap m(mc);  // nothing observed: all unknown
  m.MoveWindowTo(Vector3d(4, 0, 1.5), /*force=*/true);
  EgoPlannerConfig config;
  EgoPlanner planner(config);
  const BoundaryState start = AtRest(Vector3d(0, 0, 1));
  absl::StatusOr<InitialPlan> plan = planner.Plan(m, start, Vector3d(20, 0, 1));
  ASSERT_TRUE(plan.ok()) << plan.status();
  for (double t = 0.0; t <= plan->trajectory.Duration(); t += kSampleDt) {
    ASSERT_EQ(m.State(plan->trajectory.Position(t)), map::CellState::kUnknown);
  }
  ExpectCollisionFree(m, plan->trajectory);

  // An unknown box across the line in an otherwise known map does not
  // deflect the plan, an occupied one of the same size does.
  map::OccupancyMap known =
      MakeKnownWorld(mc.bounds_m, {}, Vector3d(4, 0, 1.5));
  known.SetRegion(AlignedBox3d(Vector3d(3, -6, 0), Vector3d(3.2, 6, 3)),
                  map::CellState::kUnknown);
  EgoPlanner planner2(config);
  plan = planner2.Plan(known, start, Vector3d(20, 0, 1));
  ASSERT_TRUE(plan.ok()) << plan.status();
  EXPECT_TRUE(plan->astar_path.empty());
  for (double t = 0.0; t <= plan->trajectory.Duration(); t += kSampleDt) {
    ASSERT_LT(std::abs(plan->trajectory.Position(t).y()), 1e-6);
  }
}

TEST(EgoPlannerTest, RandomGuessIsDeterministicForASeed) {
  const AlignedBox3d bounds(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  map::OccupancyMap m = MakeKnownWorld(bounds, {}, Vector3d(4, 0, 1.5));
  const BoundaryState start = AtRest(Vector3d(0, 0, 1));
  const EgoLocalTarget target{Vector3d(6, 0, 1), Vector3d::Zero(), true};
  // Two failures first ("Close to goal", MGR:54-59): the random mid point's
  // spread grows with the consecutive failures (g(0) ~ 1e-4, g(2) ~ 0.66).
  auto run = [&](uint64_t seed) {
    EgoPlannerConfig config;
    config.random_seed = seed;
    EgoPlanner planner(config);
    const EgoLocalTarget near{start.p + Vector3d(0.1, 0, 0), Vector3d::Zero(),
                              true};
    for (int i = 0; i < 2; ++i) {
      absl::StatusOr<InitialPlan> close = planner.PlanOnce(
          m, start, near, EgoInitialGuess::kPolynomial, nullptr, 0.0);
      EXPECT_EQ(GetPlanError(close.status()), PlanError::kInvalidRequest);
    }
    EXPECT_EQ(planner.continuous_failures(), 2);
    absl::StatusOr<InitialPlan> plan = planner.PlanOnce(
        m, start, target, EgoInitialGuess::kRandomPolynomial, nullptr, 0.0);
    EXPECT_TRUE(plan.ok()) << plan.status();
    if (plan.ok()) {
      EXPECT_EQ(planner.continuous_failures(), 0);
    }
    return plan;
  };
  absl::StatusOr<InitialPlan> a = run(7), b = run(7), c = run(8);
  ASSERT_TRUE(a.ok() && b.ok() && c.ok());
  EXPECT_EQ(a->guide_path, b->guide_path);
  EXPECT_EQ(a->trajectory.control_points(), b->trajectory.control_points());
  EXPECT_EQ(a->trajectory.knot_span_s(), b->trajectory.knot_span_s());
  // Another seed, another mid point: the initial paths leave the line
  // differently.
  ASSERT_EQ(a->guide_path.size(), c->guide_path.size());
  double diff = 0.0;
  for (size_t i = 0; i < a->guide_path.size(); ++i) {
    diff = std::max(diff, (a->guide_path[i] - c->guide_path[i]).norm());
  }
  EXPECT_GT(diff, 0.05);
  // And the random path is off the straight line at all.
  double off = 0.0;
  for (const Vector3d& p : a->guide_path) {
    off = std::max(off, DistanceToSegment(p, start.p, target.p));
  }
  EXPECT_GT(off, 0.05);
}

TEST(EgoPlannerTest, InvalidConfigNamesTheField) {
  EXPECT_TRUE(ValidateEgoPlannerConfig(EgoPlannerConfig{}).ok());
  auto expect_named = [](EgoPlannerConfig c, const char* field) {
    const absl::Status s = ValidateEgoPlannerConfig(c);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << field;
    EXPECT_NE(s.message().find(field), std::string::npos) << s;
  };
  EgoPlannerConfig c;
  c.max_speed_mps = 0.0;
  expect_named(c, "max_speed_mps");
  c = EgoPlannerConfig{};
  c.max_accel_mps2 = -1.0;
  expect_named(c, "max_accel_mps2");
  c = EgoPlannerConfig{};
  c.planning_horizon_m = std::nan("");
  expect_named(c, "planning_horizon_m");
  c = EgoPlannerConfig{};
  c.dist0_m = -0.5;
  expect_named(c, "dist0_m");
  c = EgoPlannerConfig{};
  c.feasibility_tolerance = -0.01;
  expect_named(c, "feasibility_tolerance");
  c = EgoPlannerConfig{};
  c.lambda_collision = -1.0;
  expect_named(c, "lambda_collision");
  c = EgoPlannerConfig{};
  c.lbfgs_memory = 0;
  expect_named(c, "lbfgs_memory");
  c = EgoPlannerConfig{};
  c.max_rebounds = -1;
  expect_named(c, "max_rebounds");
}

TEST(EgoPlannerTest, BadRequestsGiveTypedErrors) {
  const AlignedBox3d bounds(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  map::OccupancyMap m = MakeKnownWorld(bounds, {}, Vector3d(4, 0, 1.5));
  EgoPlanner planner(EgoPlannerConfig{});
  BoundaryState bad = AtRest(Vector3d(0, 0, 1));
  bad.v.y() = std::nan("");
  EXPECT_EQ(GetPlanError(planner.Plan(m, bad, Vector3d(5, 0, 1)).status()),
            PlanError::kInvalidRequest);
  // At the goal: "Close to goal" on every guess.
  absl::StatusOr<InitialPlan> plan =
      planner.Plan(m, AtRest(Vector3d(5, 0, 1)), Vector3d(5.1, 0, 1));
  EXPECT_EQ(GetPlanError(plan.status()), PlanError::kInvalidRequest);
  EXPECT_NE(plan.status().message().find("Close to goal"), std::string::npos);
}

TEST(EgoPlannerTest, StartInAnObstacleOrOutsideTheMapIsTypedAsForGuided) {
  const AlignedBox3d bounds(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  const AlignedBox3d wall(Vector3d(2, -6, 0), Vector3d(2.4, 6, 3));
  map::OccupancyMap m = MakeKnownWorld(bounds, {wall}, Vector3d(4, 0, 1.5));
  EgoPlanner planner(EgoPlannerConfig{});
  EXPECT_EQ(GetPlanError(
                planner.Plan(m, AtRest(Vector3d(2.2, 0, 1)), Vector3d(8, 0, 1))
                    .status()),
            PlanError::kStartInObstacle);
  EXPECT_EQ(GetPlanError(
                planner.Plan(m, AtRest(Vector3d(40, 0, 1)), Vector3d(8, 0, 1))
                    .status()),
            PlanError::kStartOutsideMap);
}

TEST(EgoPlannerTest, RestoredStateContinuesExactly) {
  const AlignedBox3d bounds(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  map::OccupancyMap m = MakeKnownWorld(bounds, {}, Vector3d(4, 0, 1.5));
  EgoPlannerConfig config;
  EgoPlanner original(config);
  const Vector3d goal(20, 0, 1);
  ASSERT_TRUE(original.Plan(m, AtRest(Vector3d(0, 0, 1)), goal).ok());
  const BoundaryState next{Vector3d(1.5, 0.1, 1), Vector3d(3, 0, 0),
                           Vector3d::Zero()};
  EgoPlanner restored(config);
  ASSERT_TRUE(restored.RestoreState(original.State()).ok());
  EXPECT_EQ(restored.last_progress_time_s(), original.last_progress_time_s());
  absl::StatusOr<InitialPlan> a = original.Plan(m, next, goal);
  absl::StatusOr<InitialPlan> b = restored.Plan(m, next, goal);
  ASSERT_TRUE(a.ok()) << a.status();
  ASSERT_TRUE(b.ok()) << b.status();
  ExpectSameTrajectory(a->trajectory, b->trajectory);
  // A state no planner can be in changes nothing.
  EgoPlannerState bad = original.State();
  bad.rng_state = "not a generator";
  const double before = restored.last_progress_time_s();
  bad.last_progress_time_s = before + 1.0;
  EXPECT_EQ(restored.RestoreState(bad).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(restored.last_progress_time_s(), before);
  bad = original.State();
  bad.goal = bad.reference_start.p;  // a reference from the goal to itself
  EXPECT_EQ(restored.RestoreState(bad).code(),
            absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace blindspot::initial
