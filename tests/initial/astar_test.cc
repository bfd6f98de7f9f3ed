#include "core/initial/astar.h"

#include <gtest/gtest.h>

#include <cmath>

#include "core/initial/plan_error.h"
#include "tests/initial/test_worlds.h"

namespace blindspot::initial {
namespace {

using Eigen::AlignedBox3d;
using Eigen::Vector3d;
using testing::MakeKnownWorld;
using testing::WideWall;
using testing::WideWallWorldBounds;

const AlignedBox3d kRoom(Vector3d(-5, -5, 0), Vector3d(5, 5, 3));

TEST(AstarTest, EmptyGridPathHasOctileLength) {
  map::OccupancyMap m = MakeKnownWorld(kRoom, {}, Vector3d(0, 0, 1.5));
  AstarConfig config;
  config.heuristic_weight = 1.0;
  AstarSearch astar(config);
  // 10 cells in x, 6 in y, 3 in z from cell centre to cell centre:
  // octile = 3 sqrt3 + 3 sqrt2 + 4 cells.
  const Vector3d a = m.CenterOf(map::Index3(-5, -3, 10));
  const Vector3d b = m.CenterOf(map::Index3(5, 3, 13));
  absl::StatusOr<AstarResult> r = astar.Search(m, a, b);
  ASSERT_TRUE(r.ok()) << r.status();
  const double expected = 0.1 * (3 * std::sqrt(3.0) + 3 * std::sqrt(2.0) + 4);
  EXPECT_NEAR(r->length_m, expected, 1e-9);
  EXPECT_EQ(r->path_world.front(), a);
  EXPECT_EQ(r->path_world.back(), b);
  // 26-connected: consecutive cells differ by at most one in every axis.
  for (size_t i = 1; i < r->path_world.size(); ++i) {
    const map::Index3 d =
        m.IndexOf(r->path_world[i]) - m.IndexOf(r->path_world[i - 1]);
    EXPECT_LE(d.cwiseAbs().maxCoeff(), 1);
    EXPECT_GE(d.cwiseAbs().maxCoeff(), 1);
  }
}

TEST(AstarTest, GoesAroundAWallAndNeverEntersInflation) {
  // A wall across x = 0 leaving a gap at y > 3.
  const AlignedBox3d wall(Vector3d(-0.1, -5, 0), Vector3d(0.1, 3, 3));
  map::OccupancyMap m = MakeKnownWorld(kRoom, {wall}, Vector3d(0, 0, 1.5));
  AstarSearch astar(AstarConfig{});
  absl::StatusOr<AstarResult> r =
      astar.Search(m, Vector3d(-2, 0, 1.5), Vector3d(2, 0, 1.5));
  ASSERT_TRUE(r.ok()) << r.status();
  double max_y = -1e9;
  for (const Vector3d& p : r->path_world) {
    EXPECT_FALSE(m.IsInflatedOccupied(p)) << p.transpose();
    max_y = std::max(max_y, p.y());
  }
  EXPECT_GT(max_y, 3.0);  // it went through the gap
  // The detour is longer than the straight line by at least the way up to
  // the gap and back.
  EXPECT_GT(r->length_m, 2 * std::hypot(2.0, 3.0));
}

TEST(AstarTest, DiagonalMovesDoNotCutInflatedCorners) {
  const AlignedBox3d wall(Vector3d(-0.1, -5, 0), Vector3d(0.1, 3, 3));
  map::OccupancyMap m = MakeKnownWorld(kRoom, {wall}, Vector3d(0, 0, 1.5));
  AstarSearch astar(AstarConfig{});
  absl::StatusOr<AstarResult> r =
      astar.Search(m, Vector3d(-2, 0, 1.5), Vector3d(2, 0, 1.5));
  ASSERT_TRUE(r.ok()) << r.status();
  for (size_t i = 1; i < r->path_world.size(); ++i) {
    const map::Index3 a = m.IndexOf(r->path_world[i - 1]);
    const map::Index3 d = m.IndexOf(r->path_world[i]) - a;
    // Every cell the step sweeps (a subset of its axes moved) is free.
    for (int mask = 1; mask < 7; ++mask) {
      map::Index3 sub = map::Index3::Zero();
      for (int ax = 0; ax < 3; ++ax) {
        if ((mask >> ax) & 1) sub[ax] = d[ax];
      }
      EXPECT_FALSE(m.IsInflatedOccupied(map::Index3(a + sub)))
          << "step " << i << " sweeps an inflated cell";
    }
  }
}

TEST(AstarTest, LevelFirstGoesAroundALowWallInsteadOfOverIt) {
  // A wall up to 2 m across x = 0 with a gap at y > 3; the room is 3 m high,
  // so going over it is also possible.
  const AlignedBox3d wall(Vector3d(-0.1, -5, 0), Vector3d(0.1, 3, 2));
  map::OccupancyMap m = MakeKnownWorld(kRoom, {wall}, Vector3d(0, 0, 1.5));
  AstarConfig config;
  AstarSearch astar(config);
  absl::StatusOr<AstarResult> r =
      astar.Search(m, Vector3d(-2, 0, 1.0), Vector3d(2, 0, 1.0));
  ASSERT_TRUE(r.ok()) << r.status();
  for (const Vector3d& p : r->path_world) {
    EXPECT_LE(p.z(), 1.0 + config.level_band_m + 0.1) << p.transpose();
  }
  // A wall across the whole room: no level way, so it climbs over.
  const AlignedBox3d full(Vector3d(-0.1, -5, 0), Vector3d(0.1, 5, 2));
  map::OccupancyMap m2 = MakeKnownWorld(kRoom, {full}, Vector3d(0, 0, 1.5));
  absl::StatusOr<AstarResult> over =
      astar.Search(m2, Vector3d(-2, 0, 1.0), Vector3d(2, 0, 1.0));
  ASSERT_TRUE(over.ok()) << over.status();
  double max_z = 0.0;
  for (const Vector3d& p : over->path_world) max_z = std::max(max_z, p.z());
  EXPECT_GT(max_z, 2.0);
}

TEST(AstarTest, RepeatedSearchesReuseStorageAndAgree) {
  const AlignedBox3d pillar(Vector3d(-0.5, -0.5, 0), Vector3d(0.5, 0.5, 3));
  map::OccupancyMap m = MakeKnownWorld(kRoom, {pillar}, Vector3d(0, 0, 1.5));
  AstarSearch astar(AstarConfig{});
  absl::StatusOr<AstarResult> first =
      astar.Search(m, Vector3d(-3, 0.05, 1.5), Vector3d(3, -0.05, 1.5));
  ASSERT_TRUE(first.ok());
  for (int i = 0; i < 3; ++i) {
    absl::StatusOr<AstarResult> again =
        astar.Search(m, Vector3d(-3, 0.05, 1.5), Vector3d(3, -0.05, 1.5));
    ASSERT_TRUE(again.ok());
    EXPECT_EQ(again->path_world, first->path_world);
    EXPECT_EQ(again->expansions, first->expansions);
  }
}

TEST(AstarTest, EnclosedGoalIsNoPath) {
  // A closed box shell around the goal.
  std::vector<AlignedBox3d> shell = {
      AlignedBox3d(Vector3d(1, -1, 0), Vector3d(3, -0.8, 3)),
      AlignedBox3d(Vector3d(1, 0.8, 0), Vector3d(3, 1, 3)),
      AlignedBox3d(Vector3d(1, -1, 0), Vector3d(1.2, 1, 3)),
      AlignedBox3d(Vector3d(2.8, -1, 0), Vector3d(3, 1, 3)),
  };
  map::OccupancyMap m = MakeKnownWorld(kRoom, shell, Vector3d(0, 0, 1.5));
  // A search volume small enough to exhaust before max_expansions.
  AstarConfig config;
  config.search_margin_m = 1.0;
  AstarSearch astar(config);
  absl::StatusOr<AstarResult> r =
      astar.Search(m, Vector3d(-2, 0, 1.5), Vector3d(2, 0, 1.5));
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(GetPlanError(r.status()), PlanError::kNoPath);
}

// The window holds no way round a wall wider than it: Search fails, and
// SearchToBorder ends in the window's border band on a side face, in front
// of the wall, along passable cells.
TEST(AstarTest, SearchToBorderLeavesTheWindowWhenNoWayLiesInside) {
  map::OccupancyMap m =
      MakeKnownWorld(WideWallWorldBounds(), {WideWall()}, Vector3d(0, 0, 1.5));
  AstarSearch astar(AstarConfig{});
  const Vector3d start(0, 0, 1.5), goal(15, 0, 1.5);
  // Behind the wall, inside the window.
  absl::StatusOr<AstarResult> direct =
      astar.Search(m, start, Vector3d(5, 0, 1.5));
  ASSERT_FALSE(direct.ok());  // volume or expansions exhausted

  absl::StatusOr<AstarResult> r = astar.SearchToBorder(m, start, goal);
  ASSERT_TRUE(r.ok()) << r.status();
  ASSERT_GE(r->path_world.size(), 2u);
  EXPECT_TRUE(r->reached_goal);
  EXPECT_EQ((r->path_world.front() - start).norm(), 0.0);
  const map::LocalWindow& window = m.window();
  const int band = window.inflation_cells() + 2;
  const map::Index3 end = m.IndexOf(r->path_world.back());
  const map::Index3 d = end - window.origin();
  // On a side face (|y| near 6 m), not the far face behind the wall.
  EXPECT_TRUE(d.y() <= band || d.y() >= window.size().y() - 1 - band)
      << r->path_world.back().transpose();
  EXPECT_LE(r->path_world.back().x(), 3.0 - 0.25 + 1e-9);
  for (size_t i = 1; i < r->path_world.size(); ++i) {
    EXPECT_TRUE(astar.Passable(m, m.IndexOf(r->path_world[i])))
        << r->path_world[i].transpose();
    const map::Index3 step =
        m.IndexOf(r->path_world[i]) - m.IndexOf(r->path_world[i - 1]);
    EXPECT_LE(step.cwiseAbs().maxCoeff(), 1);
  }
}

// Enclosed, SearchToBorder has no border cell to reach.
TEST(AstarTest, SearchToBorderFromAnEnclosureIsNoPath) {
  std::vector<AlignedBox3d> shell = {
      AlignedBox3d(Vector3d(-2, -2, 0), Vector3d(2, -1.8, 3)),
      AlignedBox3d(Vector3d(-2, 1.8, 0), Vector3d(2, 2, 3)),
      AlignedBox3d(Vector3d(-2, -2, 0), Vector3d(-1.8, 2, 3)),
      AlignedBox3d(Vector3d(1.8, -2, 0), Vector3d(2, 2, 3)),
  };
  map::OccupancyMap m = MakeKnownWorld(kRoom, shell, Vector3d(0, 0, 1.5));
  AstarSearch astar(AstarConfig{});
  absl::StatusOr<AstarResult> r =
      astar.SearchToBorder(m, Vector3d(0, 0, 1.5), Vector3d(15, 0, 1.5));
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(GetPlanError(r.status()), PlanError::kNoPath);
}

TEST(AstarTest, ExpansionLimitIsResourceExhausted) {
  map::OccupancyMap m = MakeKnownWorld(kRoom, {}, Vector3d(0, 0, 1.5));
  AstarConfig config;
  config.max_expansions = 5;
  AstarSearch astar(config);
  absl::StatusOr<AstarResult> r =
      astar.Search(m, Vector3d(-3, 0, 1.5), Vector3d(3, 0, 1.5));
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_EQ(GetPlanError(r.status()), PlanError::kSearchLimit);
}

TEST(AstarTest, StartInObstacleAndOutsideWindow) {
  const AlignedBox3d pillar(Vector3d(-0.5, -0.5, 0), Vector3d(0.5, 0.5, 3));
  map::OccupancyMap m = MakeKnownWorld(kRoom, {pillar}, Vector3d(0, 0, 1.5));
  AstarSearch astar(AstarConfig{});
  absl::StatusOr<AstarResult> r =
      astar.Search(m, Vector3d(0, 0, 1.5), Vector3d(3, 0, 1.5));
  EXPECT_EQ(r.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(GetPlanError(r.status()), PlanError::kStartInObstacle);
  r = astar.Search(m, Vector3d(40, 0, 1.5), Vector3d(3, 0, 1.5));
  EXPECT_EQ(r.status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(GetPlanError(r.status()), PlanError::kStartOutsideMap);
}

// A start inside a wall's inflation may only leave it (docs/ALGORITHM-
// NOTES.md, "A start inside inflation may only leave it"): in a corner of
// two walls, the start 0.2 m from the first wall's cell centres, the second
// wall's inflation within the escape box the search may use near the
// start. The path comes no nearer an occupied cell than the start while it
// is in inflation, and once out of it it never enters inflation again; the
// diagonal toward the goal would cut through the second wall's inflated
// cells 0.2 m from its face.
TEST(AstarTest, StartInInflationOnlyLeavesIt) {
  const AlignedBox3d wall_1(Vector3d(-1.0, 0.8, 0), Vector3d(3, 1.0, 3));
  const AlignedBox3d wall_2(Vector3d(-1.0, -0.5, 0), Vector3d(-0.8, 1.0, 3));
  map::OccupancyMap m =
      MakeKnownWorld(kRoom, {wall_1, wall_2}, Vector3d(0, 0, 1.5));
  const Vector3d start(-0.45, 0.65, 1.05);
  ASSERT_TRUE(m.IsInflatedOccupied(start));
  const double floor_m = m.EscapeFloorM(start);
  ASSERT_NEAR(floor_m, 0.175, 1e-9);
  for (double weight : {1.0, 2.0}) {
    AstarConfig config;
    config.heuristic_weight = weight;
    AstarSearch astar(config);
    absl::StatusOr<AstarResult> r =
        astar.Search(m, start, Vector3d(-2.05, -2.05, 1.05));
    ASSERT_TRUE(r.ok()) << r.status();
    ASSERT_TRUE(r->reached_goal);
    bool left = false;
    for (const Vector3d& p : r->path_world) {
      const bool inflated = m.IsInflatedOccupied(p);
      if (!inflated) left = true;
      EXPECT_FALSE(left && inflated) << "re-entered inflation at "
                                     << p.transpose() << ", weight " << weight;
      if (inflated) {
        EXPECT_GE(m.OccupiedDistanceInReachM(p), floor_m)
            << p.transpose() << ", weight " << weight;
      }
    }
    EXPECT_TRUE(left);
  }
}

TEST(AstarTest, ConservativeModeStaysInKnownFreeSpace) {
  // Only a band y in [-0.6, 0.6] plus a loop through y in [2, 3] is known.
  map::OccupancyMapConfig config;
  config.bounds_m = kRoom;
  config.inflation_radius_m = 0.25;
  map::OccupancyMap m(config);
  m.MoveWindowTo(Vector3d(0, 0, 1.5), true);
  m.SetRegion(AlignedBox3d(Vector3d(-4, -0.6, 1), Vector3d(4, 0.6, 2)),
              map::CellState::kFree);
  AstarConfig c;
  c.unknown_is_occupied = true;
  AstarSearch conservative(c);
  absl::StatusOr<AstarResult> r =
      conservative.Search(m, Vector3d(-3, 0, 1.5), Vector3d(3, 0, 1.5));
  ASSERT_TRUE(r.ok()) << r.status();
  for (const Vector3d& p : r->path_world) {
    EXPECT_EQ(m.State(p), map::CellState::kFree) << p.transpose();
  }
  // A goal in unknown space is not passable for it, but is for optimism.
  r = conservative.Search(m, Vector3d(-3, 0, 1.5), Vector3d(3, 3, 1.5));
  EXPECT_EQ(GetPlanError(r.status()), PlanError::kNoPath);
  AstarSearch optimistic(AstarConfig{});
  EXPECT_TRUE(
      optimistic.Search(m, Vector3d(-3, 0, 1.5), Vector3d(3, 3, 1.5)).ok());
}

}  // namespace
}  // namespace blindspot::initial
