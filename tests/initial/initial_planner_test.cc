#include "core/initial/initial_planner.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "core/initial/plan_error.h"
#include "tests/initial/test_worlds.h"

namespace blindspot::initial {
namespace {

using Eigen::AlignedBox3d;
using Eigen::Vector3d;
using testing::CornerCorridorWalls;
using testing::MakeKnownWorld;
using testing::WideWall;
using testing::WideWallWorldBounds;
using trajectory::BoundaryState;

constexpr double kSampleDt = 0.01;  // the check step, seconds

double PathLength(const std::vector<Vector3d>& path) {
  double length = 0.0;
  for (size_t i = 1; i < path.size(); ++i) {
    length += (path[i] - path[i - 1]).norm();
  }
  return length;
}

// Checks every property the planner promises, sampling every 0.01 s.
void ExpectFlyable(const map::OccupancyMap& m, const InitialPlan& plan,
                   const BoundaryState& start, const InitialPlannerConfig& c) {
  const auto& traj = plan.trajectory;
  ASSERT_GT(traj.Duration(), 0.0);
  // Starts exactly in the start state.
  EXPECT_LT((traj.Position(0) - start.p).norm(), 1e-9);
  EXPECT_LT((traj.Velocity(0) - start.v).norm(), 1e-9);
  EXPECT_LT((traj.Acceleration(0) - start.a).norm(), 1e-9);
  // Ends at rest at the local goal.
  EXPECT_LT((traj.Position(traj.Duration()) - plan.local_goal).norm(), 1e-9);
  EXPECT_LT(traj.Velocity(traj.Duration()).norm(), 1e-9);
  const double v_lim = c.max_speed_mps * (1 + 2 * c.limit_tolerance);
  const double a_lim = c.max_accel_mps2 * (1 + 2 * c.limit_tolerance);
  for (double t = 0.0; t <= traj.Duration(); t += kSampleDt) {
    const Vector3d p = traj.Position(t);
    ASSERT_FALSE(m.IsInflatedOccupied(p))
        << "collision at t=" << t << " p=" << p.transpose();
    ASSERT_LE(traj.Velocity(t).cwiseAbs().maxCoeff(), v_lim) << "t=" << t;
    ASSERT_LE(traj.Acceleration(t).cwiseAbs().maxCoeff(), a_lim) << "t=" << t;
  }
}

TEST(InitialPlannerTest, CorridorCornerIsFlyable) {
  const AlignedBox3d bounds(Vector3d(-1.5, -1.5, 0), Vector3d(6.5, 6.5, 3));
  map::OccupancyMap m =
      MakeKnownWorld(bounds, CornerCorridorWalls(), Vector3d(2.5, 2.5, 1.5));
  InitialPlannerConfig config;
  config.planning_horizon_m = 12.0;  // the path round the corner is ~9 m
  AstarBsplinePlanner planner(config);
  const BoundaryState start{Vector3d(0, 0, 1), Vector3d::Zero(),
                            Vector3d::Zero()};
  const Vector3d goal(5, 5, 1);
  absl::StatusOr<InitialPlan> plan = planner.Plan(m, start, goal);
  ASSERT_TRUE(plan.ok()) << plan.status();
  EXPECT_TRUE(plan->reached_final_goal);
  EXPECT_LT((plan->local_goal - goal).norm(), 1e-9);
  ExpectFlyable(m, *plan, start, config);
  // The straight line crosses the corner's walls, so the plan turned.
  EXPECT_FALSE(m.TraverseSegment(start.p, goal, map::OccupancyMap::kRaw)
                   .first_occupied == std::nullopt);
}

// A known wall wider than the window, the vehicle at its face: the plan
// heads for the window's border (window_exit) instead of failing; without
// it, NO_PATH (A* aims at the local goal behind the wall, and no expanded
// cell is nearer to it than the start).
TEST(InitialPlannerTest, NoWayInsideTheWindowHeadsForItsBorder) {
  map::OccupancyMap m =
      MakeKnownWorld(WideWallWorldBounds(), {WideWall()}, Vector3d(0, 0, 1.5));
  const BoundaryState start{Vector3d(2.7, 0, 1.5), Vector3d::Zero(),
                            Vector3d::Zero()};
  const Vector3d goal(15, 0, 1.5);
  InitialPlannerConfig config;
  AstarBsplinePlanner planner(config);
  absl::StatusOr<InitialPlan> plan = planner.Plan(m, start, goal);
  ASSERT_TRUE(plan.ok()) << plan.status();
  EXPECT_TRUE(plan->border_goal);
  EXPECT_FALSE(plan->reached_final_goal);
  // Toward a side of the window (|y| beyond 3 m at the horizon), in front
  // of the wall.
  EXPECT_GT(std::abs(plan->local_goal.y()), 3.0)
      << plan->local_goal.transpose();
  EXPECT_LE(plan->local_goal.x(), 3.0 - 0.25 + 1e-9);
  ExpectFlyable(m, *plan, start, config);

  config.window_exit = false;
  AstarBsplinePlanner without(config);
  absl::StatusOr<InitialPlan> stuck = without.Plan(m, start, goal);
  ASSERT_FALSE(stuck.ok());
  EXPECT_EQ(GetPlanError(stuck.status()), PlanError::kNoPath);
}

TEST(InitialPlannerTest, CorridorCornerFromAMovingStart) {
  const AlignedBox3d bounds(Vector3d(-1.5, -1.5, 0), Vector3d(6.5, 6.5, 3));
  map::OccupancyMap m =
      MakeKnownWorld(bounds, CornerCorridorWalls(), Vector3d(2.5, 2.5, 1.5));
  InitialPlannerConfig config;
  AstarBsplinePlanner planner(config);
  const BoundaryState start{Vector3d(0.5, 0.1, 1), Vector3d(2.0, 0.0, 0.0),
                            Vector3d(0.5, 0.0, 0.0)};
  absl::StatusOr<InitialPlan> plan = planner.Plan(m, start, Vector3d(5, 5, 1));
  ASSERT_TRUE(plan.ok()) << plan.status();
  ExpectFlyable(m, *plan, start, config);
}

// Every re-timing round re-optimizes, and at a low speed the optimizer's
// soft feasibility penalty gives back part of each stretch (the velocity
// stayed ~2% over the limit after every round: the initial plan of the
// shipped partial routes 6 and 7 failed at 2 m/s). The last round then
// re-times the clear spline alone: every plan here is within the limits.
TEST(InitialPlannerTest, SlowCorridorCornersStayWithinTheLimits) {
  const AlignedBox3d bounds(Vector3d(-1.5, -1.5, 0), Vector3d(6.5, 6.5, 3));
  map::OccupancyMap m =
      MakeKnownWorld(bounds, CornerCorridorWalls(), Vector3d(2.5, 2.5, 1.5));
  for (const double v_max : {1.0, 1.5, 2.0, 2.5, 3.0}) {
    SCOPED_TRACE(v_max);
    InitialPlannerConfig config;
    config.max_speed_mps = v_max;
    config.planning_horizon_m = 12.0;
    AstarBsplinePlanner planner(config);
    const BoundaryState start{Vector3d(0, 0, 1), Vector3d::Zero(),
                              Vector3d::Zero()};
    absl::StatusOr<InitialPlan> plan =
        planner.Plan(m, start, Vector3d(5, 5, 1));
    ASSERT_TRUE(plan.ok()) << plan.status();
    ExpectFlyable(m, *plan, start, config);
  }
}

TEST(InitialPlannerTest, RoomWithPillarIsFlyable) {
  const AlignedBox3d room(Vector3d(-4, -4, 0), Vector3d(4, 4, 3));
  const AlignedBox3d pillar(Vector3d(-0.4, -0.4, 0), Vector3d(0.4, 0.4, 3));
  map::OccupancyMap m = MakeKnownWorld(room, {pillar}, Vector3d(0, 0, 1.5));
  InitialPlannerConfig config;
  AstarBsplinePlanner planner(config);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> jitter(-0.2, 0.2);
  for (int i = 0; i < 5; ++i) {
    const BoundaryState start{Vector3d(-3, jitter(rng), 1.2), Vector3d::Zero(),
                              Vector3d::Zero()};
    const Vector3d goal(3, jitter(rng), 1.2);
    absl::StatusOr<InitialPlan> plan = planner.Plan(m, start, goal);
    ASSERT_TRUE(plan.ok()) << plan.status();
    EXPECT_LT((plan->local_goal - goal).norm(), 1e-9);
    ExpectFlyable(m, *plan, start, config);
  }
}

TEST(InitialPlannerTest, FarGoalGivesLocalGoalAtHorizon) {
  const AlignedBox3d bounds(Vector3d(-20, -5, 0), Vector3d(20, 5, 3));
  map::OccupancyMap m = MakeKnownWorld(bounds, {}, Vector3d(0, 0, 1.5));
  InitialPlannerConfig config;
  config.planning_horizon_m = 4.0;  // inside the 6 m half window
  AstarBsplinePlanner planner(config);
  const BoundaryState start{Vector3d(0, 0, 1), Vector3d::Zero(),
                            Vector3d::Zero()};
  absl::StatusOr<InitialPlan> plan = planner.Plan(m, start, Vector3d(15, 0, 1));
  ASSERT_TRUE(plan.ok()) << plan.status();
  EXPECT_FALSE(plan->reached_final_goal);
  // planning_horizon_m along the A* path, which runs through cell centres
  // (y = 0.05, z = 1.05) from the exact start.
  EXPECT_LT((plan->local_goal - Vector3d(4, 0, 1)).norm(), 0.1);
  EXPECT_NEAR(PathLength(plan->astar_path), 4.0, 1e-9);
  ExpectFlyable(m, *plan, start, config);
}

TEST(InitialPlannerTest, GoalInsideObstacleMovesBackAlongTheLine) {
  const AlignedBox3d room(Vector3d(-4, -4, 0), Vector3d(4, 4, 3));
  const AlignedBox3d block(Vector3d(2, -1, 0), Vector3d(3, 1, 3));
  map::OccupancyMap m = MakeKnownWorld(room, {block}, Vector3d(0, 0, 1.5));
  InitialPlannerConfig config;
  AstarBsplinePlanner planner(config);
  const BoundaryState start{Vector3d(-2, 0, 1), Vector3d::Zero(),
                            Vector3d::Zero()};
  absl::StatusOr<InitialPlan> plan =
      planner.Plan(m, start, Vector3d(2.5, 0, 1));
  ASSERT_TRUE(plan.ok()) << plan.status();
  EXPECT_TRUE(plan->local_goal_moved);
  // On the line y = 0, z = 1, before the inflated block face (x = 2 - 0.25),
  // and no farther back than one cell from it.
  EXPECT_NEAR(plan->local_goal.y(), 0.0, 1e-9);
  EXPECT_NEAR(plan->local_goal.z(), 1.0, 1e-9);
  EXPECT_LT(plan->local_goal.x(), 2.0 - 0.25 + 1e-9);
  EXPECT_GT(plan->local_goal.x(), 2.0 - 0.25 - 0.2);
  EXPECT_FALSE(m.IsInflatedOccupied(plan->local_goal));
  ExpectFlyable(m, *plan, start, config);
}

// A start 0.4 m before a block's inflated face, at 4 m/s toward it: within
// the acceleration limit no spline turns in time, so the planner fails at
// once with kStartCannotAvoid; at rest, or slowly, the same start is fine.
TEST(InitialPlannerTest, StartRunningIntoAnObstacleFailsAtOnce) {
  const AlignedBox3d room(Vector3d(-4, -4, 0), Vector3d(4, 4, 3));
  const AlignedBox3d block(Vector3d(2, -1, 0), Vector3d(3, 1, 3));
  map::OccupancyMap m = MakeKnownWorld(room, {block}, Vector3d(0, 0, 1.5));
  InitialPlannerConfig config;
  AstarBsplinePlanner planner(config);
  const double sample_dt = config.collision_check_cell_fraction *
                           m.resolution() / config.max_speed_mps;
  const double min_duration =
      3 * config.control_point_spacing_m / config.max_speed_mps;
  const Vector3d p(1.35, 0.05, 1.05);
  const Vector3d fast(4, 0, 0);
  const double t_hit = BsplineOptimizer::UnavoidableCollision(
      m, p, fast, Vector3d::Zero(), config.max_accel_mps2, min_duration, false,
      sample_dt);
  EXPECT_GT(t_hit, 0.0);
  EXPECT_LE(t_hit, min_duration);
  absl::StatusOr<InitialPlan> plan = planner.Plan(
      m, BoundaryState{p, fast, Vector3d::Zero()}, Vector3d(-2, 2, 1));
  EXPECT_EQ(GetPlanError(plan.status()), PlanError::kStartCannotAvoid)
      << plan.status();

  EXPECT_LT(BsplineOptimizer::UnavoidableCollision(
                m, p, Vector3d(1, 0, 0), Vector3d::Zero(),
                config.max_accel_mps2, min_duration, false, sample_dt),
            0.0);
  const BoundaryState slow{p, Vector3d(1, 0, 0), Vector3d::Zero()};
  plan = planner.Plan(m, slow, Vector3d(-2, 2, 1));
  ASSERT_TRUE(plan.ok()) << plan.status();
  ExpectFlyable(m, *plan, slow, config);
}

TEST(InitialPlannerTest, ImpossibleRequestsGiveTypedErrors) {
  const AlignedBox3d room(Vector3d(-4, -4, 0), Vector3d(4, 4, 3));
  const AlignedBox3d pillar(Vector3d(-0.4, -0.4, 0), Vector3d(0.4, 0.4, 3));
  std::vector<AlignedBox3d> cage = {
      AlignedBox3d(Vector3d(1.5, -1.5, 0), Vector3d(3.5, -1.3, 3)),
      AlignedBox3d(Vector3d(1.5, 1.3, 0), Vector3d(3.5, 1.5, 3)),
      AlignedBox3d(Vector3d(1.5, -1.5, 0), Vector3d(1.7, 1.5, 3)),
      AlignedBox3d(Vector3d(3.3, -1.5, 0), Vector3d(3.5, 1.5, 3)),
      pillar,
  };
  map::OccupancyMap m = MakeKnownWorld(room, cage, Vector3d(0, 0, 1.5));
  // A search volume small enough to exhaust before max_expansions.
  InitialPlannerConfig config;
  config.astar.search_margin_m = 1.0;
  AstarBsplinePlanner planner(config);
  const BoundaryState rest{Vector3d(-2, 0, 1), Vector3d::Zero(),
                           Vector3d::Zero()};

  // Goal inside a closed cage: A* exhausts the search volume.
  absl::StatusOr<InitialPlan> plan = planner.Plan(m, rest, Vector3d(2.5, 0, 1));
  EXPECT_EQ(plan.status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(GetPlanError(plan.status()), PlanError::kNoPath);

  // Start inside the pillar.
  BoundaryState inside = rest;
  inside.p = Vector3d(0, 0, 1);
  plan = planner.Plan(m, inside, Vector3d(-3, -3, 1));
  EXPECT_EQ(GetPlanError(plan.status()), PlanError::kStartInObstacle);
  EXPECT_EQ(plan.status().code(), absl::StatusCode::kFailedPrecondition);

  // Non-finite inputs.
  BoundaryState bad = rest;
  bad.v.x() = std::nan("");
  plan = planner.Plan(m, bad, Vector3d(-3, -3, 1));
  EXPECT_EQ(plan.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(GetPlanError(plan.status()), PlanError::kInvalidRequest);
  plan = planner.Plan(m, rest, Vector3d(INFINITY, 0, 1));
  EXPECT_EQ(plan.status().code(), absl::StatusCode::kInvalidArgument);

  // Start outside the window.
  BoundaryState far = rest;
  far.p = Vector3d(30, 0, 1);
  plan = planner.Plan(m, far, Vector3d(-3, -3, 1));
  EXPECT_EQ(GetPlanError(plan.status()), PlanError::kStartOutsideMap);

  // Too few expansions allowed.
  InitialPlannerConfig tight;
  tight.astar.max_expansions = 3;
  AstarBsplinePlanner limited(tight);
  plan = limited.Plan(m, rest, Vector3d(-3, 3, 1));
  EXPECT_EQ(GetPlanError(plan.status()), PlanError::kSearchLimit);
  EXPECT_EQ(plan.status().code(), absl::StatusCode::kResourceExhausted);
}

TEST(InitialPlannerTest, ConservativePlanStaysInKnownFreeSpace) {
  const AlignedBox3d room(Vector3d(-5, -5, 0), Vector3d(5, 5, 3));
  map::OccupancyMapConfig mc;
  mc.bounds_m = room;
  map::OccupancyMap m(mc);
  m.MoveWindowTo(Vector3d(0, 0, 1.5), true);
  // Known free: an L-shaped band; everything else unknown.
  m.SetRegion(AlignedBox3d(Vector3d(-4, -0.8, 0.5), Vector3d(2, 0.8, 2)),
              map::CellState::kFree);
  m.SetRegion(AlignedBox3d(Vector3d(0.4, -0.8, 0.5), Vector3d(2, 4, 2)),
              map::CellState::kFree);
  InitialPlannerConfig config;
  config.astar.unknown_is_occupied = true;
  AstarBsplinePlanner planner(config);
  const BoundaryState start{Vector3d(-3, 0, 1.2), Vector3d::Zero(),
                            Vector3d::Zero()};
  // The straight line to the goal crosses unknown space: the plan must go
  // round the corner of the known band.
  absl::StatusOr<InitialPlan> plan =
      planner.Plan(m, start, Vector3d(1.2, 3.0, 1.2));
  ASSERT_TRUE(plan.ok()) << plan.status();
  for (double t = 0; t <= plan->trajectory.Duration(); t += kSampleDt) {
    const Vector3d p = plan->trajectory.Position(t);
    ASSERT_EQ(m.State(p), map::CellState::kFree) << "t=" << t;
  }
  ExpectFlyable(m, *plan, start, config);
}

// A local goal in the start cell, with the start moving across the line to
// it (no speed toward it for the time allocation), leaves the spline no free
// control point: only re-timing acts, and its limit ratios follow from the
// start state and the goal alone. Moving fast, the limits stay exceeded after
// max_time_reallocations, so the plan fails with kInfeasible from the
// limits, before any collision check; from rest the same goal is planned.
TEST(InitialPlannerTest, NoFreeControlPointDecidesFromTheLimits) {
  const AlignedBox3d room(Vector3d(-4, -4, 0), Vector3d(4, 4, 3));
  map::OccupancyMap m = MakeKnownWorld(room, {}, Vector3d(0, 0, 1.5));
  InitialPlannerConfig config;
  AstarBsplinePlanner planner(config);
  const Vector3d p(0.05, 0.05, 1.05);     // a cell centre
  const Vector3d goal(0.07, 0.05, 1.05);  // the same cell
  const BoundaryState fast{p, Vector3d(0, 3, 0), Vector3d::Zero()};
  absl::StatusOr<InitialPlan> plan = planner.Plan(m, fast, goal);
  EXPECT_EQ(GetPlanError(plan.status()), PlanError::kInfeasible)
      << plan.status();
  EXPECT_NE(plan.status().message().find("no free control point"),
            std::string::npos)
      << plan.status();

  const BoundaryState rest{p, Vector3d::Zero(), Vector3d::Zero()};
  plan = planner.Plan(m, rest, goal);
  ASSERT_TRUE(plan.ok()) << plan.status();
  EXPECT_EQ(plan->trajectory.control_points().cols(), 6);
  ExpectFlyable(m, *plan, rest, config);
}

// FirstCollision skips a step that stays in one cell whose state it knows;
// its answers (first time and every colliding sample) are those of
// traversing every step, as this reference does.
double ReferenceFirstCollision(const map::OccupancyMap& map,
                               const Eigen::Matrix3Xd& q, double dt,
                               bool unknown_is_occupied, double sample_dt,
                               std::vector<double>* all_times) {
  auto blocked = [&](const Vector3d& x) {
    const map::Index3 c = map.IndexOf(x);
    if (!map.InBounds(c) || map.IsInflatedOccupied(c)) return true;
    return unknown_is_occupied && map.State(c) == map::CellState::kUnknown;
  };
  all_times->clear();
  const trajectory::UniformBspline spline(q, dt, 3);
  const double duration = spline.Duration();
  const int steps =
      std::max(1, static_cast<int>(std::ceil(duration / sample_dt)));
  double first = -1.0;
  Vector3d a = spline.Position(0.0);
  bool leading =
      map.IsInflatedOccupied(a) && map.State(a) != map::CellState::kOccupied;
  double floor_m = map.EscapeFloorM(a);
  // Conservative: a start in unknown clear of inflation may leave it.
  bool leading_unknown = !leading && unknown_is_occupied &&
                         map.State(a) == map::CellState::kUnknown;
  for (int k = 1; k <= steps; ++k) {
    const double t = std::min(duration, k * sample_dt);
    const Vector3d b = spline.Position(t);
    if (leading || leading_unknown) {
      const map::Index3 c = map.IndexOf(b);
      const bool raw_clear =
          !map.TraverseSegment(a, b, map::OccupancyMap::kRaw).first_occupied;
      const bool stays =
          leading_unknown
              ? map.InBounds(c) && map.State(c) == map::CellState::kUnknown &&
                    !map.IsInflatedOccupied(c) && raw_clear
              : map.IsInflatedOccupied(c) && map.InBounds(c) &&
                    map.State(c) != map::CellState::kOccupied &&
                    !(unknown_is_occupied &&
                      map.State(c) == map::CellState::kUnknown) &&
                    map.OccupiedDistanceInReachM(b) >= floor_m && raw_clear;
      if (stays) {
        if (leading) floor_m = std::max(floor_m, map.EscapeFloorM(b));
        a = b;
        continue;
      }
      leading = leading_unknown = false;
      if (!blocked(b)) {
        a = b;
        continue;
      }
    }
    const map::SegmentTraversal tr =
        map.TraverseSegment(a, b, map::OccupancyMap::kInflated);
    if (tr.first_occupied || (unknown_is_occupied && tr.first_unknown) ||
        !map.InBounds(map.IndexOf(b))) {
      if (first < 0.0) first = t;
      all_times->push_back(t);
    }
    a = b;
  }
  return first;
}

TEST(BsplineOptimizerTest, FirstCollisionMatchesTraversingEveryStep) {
  const AlignedBox3d room(Vector3d(-4, -4, 0), Vector3d(4, 4, 3));
  const std::vector<AlignedBox3d> blocks = {
      AlignedBox3d(Vector3d(0.5, -0.6, 0), Vector3d(0.9, 0.6, 3)),
      AlignedBox3d(Vector3d(-1.6, 1.0, 0), Vector3d(1.6, 1.3, 3)),
      AlignedBox3d(Vector3d(-2.0, -2.0, 0), Vector3d(-1.5, -0.5, 2))};
  map::OccupancyMap m = MakeKnownWorld(room, blocks, Vector3d(0, 0, 1.5));
  // Unknown space too, for the conservative check.
  m.SetRegion(AlignedBox3d(Vector3d(1.5, -3, 0), Vector3d(3, -1.5, 3)),
              map::CellState::kUnknown);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> xy(-3.5, 3.5), z(0.3, 2.7);
  int compared = 0, colliding = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const int n = 6 + trial % 8;
    Eigen::Matrix3Xd q(3, n);
    for (int i = 0; i < n; ++i) q.col(i) = Vector3d(xy(rng), xy(rng), z(rng));
    // Knot spans from fast (many cells per sample) to slow (many samples
    // per cell).
    const double dt = 0.05 * (1 + trial % 20);
    for (bool unknown_is_occupied : {false, true}) {
      std::vector<double> got, want;
      const double first = BsplineOptimizer::FirstCollision(
          m, q, dt, unknown_is_occupied, kSampleDt, &got);
      const double ref = ReferenceFirstCollision(m, q, dt, unknown_is_occupied,
                                                 kSampleDt, &want);
      ASSERT_EQ(first, ref) << "trial " << trial;
      ASSERT_EQ(got, want) << "trial " << trial;
      EXPECT_EQ(BsplineOptimizer::FirstCollision(m, q, dt, unknown_is_occupied,
                                                 kSampleDt),
                ref);
      ++compared;
      if (ref >= 0.0) ++colliding;
    }
  }
  EXPECT_EQ(compared, 400);
  EXPECT_GT(colliding, 50);
  EXPECT_LT(colliding, 400);
}

// The optimizer's collision check lets a spline that starts inside
// inflation only leave it (docs/ALGORITHM-NOTES.md, "A start inside
// inflation may only leave it"): a wall of cells x in [3.0, 3.5), the
// spline from x = 2.85 (0.2 m from the wall's centres) along x at 1 m/s.
TEST(BsplineOptimizerTest, FirstCollisionLetsAStartInInflationOnlyLeave) {
  const AlignedBox3d room(Vector3d(-4, -4, 0), Vector3d(6, 4, 3));
  const AlignedBox3d wall(Vector3d(3.0, -4, 0), Vector3d(3.5, 4, 3));
  map::OccupancyMap m = MakeKnownWorld(room, {wall}, Vector3d(1, 0, 1.5));
  const Vector3d start(2.85, 0.05, 1.05);
  ASSERT_TRUE(m.IsInflatedOccupied(start));
  // Control points q_i = start + (i - 1) d: a cubic uniform B-spline at
  // constant velocity d / dt from q_1 = start.
  auto line = [&](const Vector3d& d, int n) {
    Eigen::Matrix3Xd q(3, n);
    for (int i = 0; i < n; ++i) q.col(i) = start + (i - 1) * d;
    return q;
  };
  constexpr double kDt = 0.1;
  const Eigen::Matrix3Xd away = line(Vector3d(-0.1, 0, 0), 16);
  EXPECT_LT(BsplineOptimizer::FirstCollision(m, away, kDt, false, kSampleDt),
            0.0);
  // Along the wall: the distance stays 0.2 m.
  EXPECT_LT(BsplineOptimizer::FirstCollision(m, line(Vector3d(0, 0.1, 0), 12),
                                             kDt, false, kSampleDt),
            0.0);
  // Toward it: a collision within the first sample past the floor
  // (0.175 m, reached 0.025 m in, at 0.025 s).
  const double toward = BsplineOptimizer::FirstCollision(
      m, line(Vector3d(0.1, 0, 0), 12), kDt, false, kSampleDt);
  EXPECT_GE(toward, 0.0);
  EXPECT_LE(toward, 0.025 + kSampleDt);
  // Leaving, then a block's inflation ahead (its inflated cells reach
  // x = 1.7, entered at (2.85 - 1.7) s): a collision there.
  map::OccupancyMap m2 = MakeKnownWorld(
      room, {wall, AlignedBox3d(Vector3d(1.0, -4, 0), Vector3d(1.5, 4, 3))},
      Vector3d(1, 0, 1.5));
  const double second =
      BsplineOptimizer::FirstCollision(m2, away, kDt, false, kSampleDt);
  EXPECT_GT(second, 2.85 - 1.7 - 1e-9);
  EXPECT_LT(second, 2.85 - 1.7 + kSampleDt + 1e-9);
}

// Only a start inside inflation has a leading stretch, and it ends where
// the spline leaves that inflation for anything else: a free start 0.255 m
// from the wall's cell centres (x = 2.795, its cell's centre 0.3 m) that
// moves toward the wall at 1 m/s collides at the first sample past the
// inflated face x = 2.8; a start inside inflation that runs along the wall
// into unknown space collides there when unknown counts as occupied.
TEST(BsplineOptimizerTest, OnlyAStartInInflationHasALeadingStretch) {
  const AlignedBox3d room(Vector3d(-4, -4, 0), Vector3d(6, 4, 3));
  const AlignedBox3d wall(Vector3d(3.0, -4, 0), Vector3d(3.5, 4, 3));
  map::OccupancyMap m = MakeKnownWorld(room, {wall}, Vector3d(1, 0, 1.5));
  auto line = [](const Vector3d& p0, const Vector3d& d, int n) {
    Eigen::Matrix3Xd q(3, n);
    for (int i = 0; i < n; ++i) q.col(i) = p0 + (i - 1) * d;
    return q;
  };
  constexpr double kDt = 0.1;
  const Vector3d free_start(2.795, 0.05, 1.05);
  ASSERT_FALSE(m.IsInflatedOccupied(free_start));
  EXPECT_EQ(
      BsplineOptimizer::FirstCollision(
          m, line(free_start, Vector3d(0.1, 0, 0), 8), kDt, false, kSampleDt),
      kSampleDt);
  m.SetRegion(AlignedBox3d(Vector3d(2.0, 0.3, 0), Vector3d(3.0, 1.0, 3)),
              map::CellState::kUnknown);
  const Vector3d start(2.85, 0.045, 1.05);
  ASSERT_TRUE(m.IsInflatedOccupied(start));
  const Eigen::Matrix3Xd along = line(start, Vector3d(0, 0.1, 0), 16);
  // y = 0.305 at 0.26 s: the first sample in the unknown cells.
  EXPECT_NEAR(BsplineOptimizer::FirstCollision(m, along, kDt, true, kSampleDt),
              0.26, 1e-9);
  // Unknown counting free, the stretch stays in the wall's inflation at
  // 0.2 m: no collision.
  EXPECT_LT(BsplineOptimizer::FirstCollision(m, along, kDt, false, kSampleDt),
            0.0);
}

// Conservative (unknown counts as occupied): a spline that starts in
// unknown cells may leave them for known free space, but one that starts
// free may not enter unknown, and the unknown start's stretch ends at
// inflation.
TEST(BsplineOptimizerTest, AConservativeStartInUnknownMayLeaveIt) {
  const AlignedBox3d room(Vector3d(-4, -4, 0), Vector3d(6, 4, 3));
  const AlignedBox3d wall(Vector3d(3.0, -4, 0), Vector3d(3.5, 4, 3));
  map::OccupancyMap m = MakeKnownWorld(room, {wall}, Vector3d(1, 0, 1.5));
  m.SetRegion(AlignedBox3d(Vector3d(-0.5, -0.5, 0.5), Vector3d(0.5, 0.5, 1.5)),
              map::CellState::kUnknown);
  auto line = [](const Vector3d& p0, const Vector3d& d, int n) {
    Eigen::Matrix3Xd q(3, n);
    for (int i = 0; i < n; ++i) q.col(i) = p0 + (i - 1) * d;
    return q;
  };
  constexpr double kDt = 0.1;
  const Vector3d unknown_start(0.05, 0.05, 1.05);
  ASSERT_EQ(m.State(unknown_start), map::CellState::kUnknown);
  // +x out of the unknown box into the known free room, short of the wall.
  EXPECT_LT(BsplineOptimizer::FirstCollision(
                m, line(unknown_start, Vector3d(0.1, 0, 0), 12), kDt, true,
                kSampleDt),
            0.0);
  // From the free room back into the unknown box: blocked at the first
  // unknown sample, x = 0.495 at 0.26 s.
  const Vector3d free_start(0.755, 0.05, 1.05);
  ASSERT_EQ(m.State(free_start), map::CellState::kFree);
  EXPECT_NEAR(
      BsplineOptimizer::FirstCollision(
          m, line(free_start, Vector3d(-0.1, 0, 0), 8), kDt, true, kSampleDt),
      0.26, 1e-9);
  // Unknown counting free, neither collides.
  EXPECT_LT(
      BsplineOptimizer::FirstCollision(
          m, line(free_start, Vector3d(-0.1, 0, 0), 8), kDt, false, kSampleDt),
      0.0);
}

TEST(InitialPlannerTest, InvalidConfigNamesTheField) {
  InitialPlannerConfig c;
  c.max_speed_mps = -1;
  absl::Status s = ValidateInitialPlannerConfig(c);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("max_speed_mps"), std::string::npos) << s;
  c = InitialPlannerConfig{};
  c.astar.max_expansions = 0;
  s = ValidateInitialPlannerConfig(c);
  EXPECT_NE(s.message().find("astar.max_expansions"), std::string::npos) << s;
  c = InitialPlannerConfig{};
  c.fallback_speed_factor = 1.0;
  s = ValidateInitialPlannerConfig(c);
  EXPECT_NE(s.message().find("fallback_speed_factor"), std::string::npos) << s;
  c = InitialPlannerConfig{};
  c.min_fallback_speed_fraction = 0.0;
  s = ValidateInitialPlannerConfig(c);
  EXPECT_NE(s.message().find("min_fallback_speed_fraction"), std::string::npos)
      << s;
  EXPECT_TRUE(ValidateInitialPlannerConfig(InitialPlannerConfig{}).ok());
}

// A replan from inside partial route 7's hairpin (framework, seed 1, the
// fallback replan at 7.65 s; the flight's map written with SaveBt): the
// optimized spline and the half-speed seeds collide, the quarter-speed
// corner seed is clear, and the start velocity (2.4 m/s) points 45 degrees
// off the guide's first leg. Flown as it is, that seed's first knots ask
// ~6.7 x max_accel_mps2 and re-timing stretched the whole spline 4.7x (a
// 12.7 s plan for a 4.7 m guide); optimized at its own knot span it keeps
// its pace (2.7 s). No plan that falls back to a slow seed may be slower
// than the guide flown at the slowest fallback speed. The window centre is
// the flight's at that replan.
TEST(InitialPlannerTest, SlowSeedJoinsAMovingStartWithoutStretchingThePlan) {
  map::OccupancyMapConfig map_config;
  map_config.inflation_radius_m = 0.25;
  map_config.bounds_m =
      AlignedBox3d(Vector3d(-1.45, -4.45, 0.25), Vector3d(6.45, 1.25, 2.75));
  absl::StatusOr<map::OccupancyMap> m = map::OccupancyMap::FromBtFile(
      std::string(BLINDSPOT_SOURCE_DIR) +
          "/tests/initial/data/route7_hairpin_7.65s.bt",
      map_config);
  ASSERT_TRUE(m.ok()) << m.status();
  m->MoveWindowTo(Vector3d(5.1, -2.2, 1.1), /*force=*/true);
  InitialPlannerConfig config;
  config.max_speed_mps = 5.0;
  config.max_accel_mps2 = 4.0;
  AstarBsplinePlanner planner(config);
  const BoundaryState start{
      Vector3d(5.1670219243479636, -2.1628676752428957, 1.1664250318986447),
      Vector3d(-0.74303227751233214, -2.282703797948586, 0.13166595736710462),
      Vector3d(1.9336045615426167, 3.7661273158090269, 1.9912520099542526)};
  absl::StatusOr<InitialPlan> plan =
      planner.Plan(*m, start, Vector3d(1.0, -3.2, 1.0));
  ASSERT_TRUE(plan.ok()) << plan.status();
  // The fixture's point: the main optimization collides here. If a better
  // planner no longer reaches the slow seeds on this map, find another
  // replan that does (the README beside the map says how it was written).
  ASSERT_GE(plan->slow_seeds, 1)
      << "the fixture no longer reaches the slow-seed fallback";
  // The slow seed was flown optimized.
  EXPECT_EQ(plan->unoptimized_fallbacks, 0);
  ExpectFlyable(*m, *plan, start, config);
  const double guide_m = PathLength(plan->guide_path);
  const double slowest_mps =
      config.min_fallback_speed_fraction * config.max_speed_mps;
  EXPECT_LE(plan->trajectory.Duration(), guide_m / slowest_mps)
      << "guide " << guide_m << " m, " << plan->time_reallocations
      << " re-timings, " << plan->unoptimized_fallbacks
      << " unoptimized fallbacks";
}

}  // namespace
}  // namespace blindspot::initial
