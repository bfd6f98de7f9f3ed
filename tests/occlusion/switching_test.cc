#include "core/occlusion/switching.h"

#include <gtest/gtest.h>

#include <cmath>
#include <optional>
#include <utility>
#include <vector>

#include "core/initial/initial_planner.h"
#include "core/initial/plan_error.h"
#include "tests/initial/test_worlds.h"

namespace blindspot::occlusion {
namespace {

using Eigen::AlignedBox3d;
using Eigen::Vector3d;
using testing::MakeKnownWorld;
using trajectory::BoundaryState;
using trajectory::PiecewiseTrajectory;
using trajectory::Polynomial7;

const AlignedBox3d kRoom(Vector3d(-2, -4, 0), Vector3d(10, 4, 3));
const Vector3d kGoal(7.5, 0, 1);

struct Fixture {
  map::OccupancyMap map = MakeKnownWorld(kRoom, {}, Vector3d(4, 0, 1.5));
  initial::AstarBsplinePlanner planner{initial::InitialPlannerConfig{}};
  PiecewiseTrajectory active;
  OcclusionConfig config;

  Fixture() {
    auto plan = planner.Plan(
        map,
        BoundaryState{Vector3d(0, 0, 1), Vector3d::Zero(), Vector3d::Zero()},
        kGoal);
    EXPECT_TRUE(plan.ok()) << plan.status();
    EXPECT_TRUE(active.Append(plan->trajectory).ok());
  }

  // A candidate from the active state at t_e to p_e + offset, arriving with
  // velocity `v_end`, in state `state` with score `score`.
  Candidate MakeCandidate(double t_e, const Vector3d& offset,
                          const Vector3d& v_end, CandidateState state,
                          double score) {
    Candidate c;
    const BoundaryState s = active.StateAt(t_e);
    c.terminal_point = s.p + offset;
    c.terminal_velocity = v_end;
    c.duration_s = 1.0;
    c.polynomial = *Polynomial7::MinimumSnap(
        s, BoundaryState{c.terminal_point, v_end, Vector3d::Zero()},
        c.duration_s);
    c.state = state;
    c.score.total = score;
    c.score.t_u_s = c.duration_s;
    return c;
  }

  CandidateSet MakeSet(double t_e) {
    CandidateSet set;
    set.t_e = t_e;
    const BoundaryState s = active.StateAt(t_e);
    set.p_e = s.p;
    set.v_e = s.v;
    set.a_e = s.a;
    set.p_goal = kGoal;
    return set;
  }
};

// p, v, a of consecutive segments agree at each join.
void ExpectContinuous(const PiecewiseTrajectory& t, double tol) {
  for (int i = 0; i + 1 < t.num_segments(); ++i) {
    const double join = t.segment_start(i + 1);
    const double eps = 0.0;
    const auto& before = t.segment(i);
    const double local_end = join - t.segment_start(i);
    const BoundaryState a = std::visit(
        [&](const auto& seg) { return seg.StateAt(local_end - eps); }, before);
    const BoundaryState b = std::visit(
        [&](const auto& seg) { return seg.StateAt(0.0); }, t.segment(i + 1));
    EXPECT_LT((a.p - b.p).norm(), tol) << "join " << i;
    EXPECT_LT((a.v - b.v).norm(), tol) << "join " << i;
    EXPECT_LT((a.a - b.a).norm(), tol) << "join " << i;
  }
}

TEST(SwitchingTest, CollisionBeforeTeSwitchesToBestCandidateAndConnector) {
  Fixture f;
  const double t_e = 0.6;
  // A wall appears across the straight path at x = 4.
  f.map.SetRegion(AlignedBox3d(Vector3d(4, -1.5, 0), Vector3d(4.3, 1.5, 3)),
                  map::CellState::kOccupied);
  ASSERT_TRUE(FirstCollisionAhead(f.map, f.active, 0.0, 0.02).has_value());

  CandidateSet set = f.MakeSet(t_e);
  const Vector3d v_e = set.v_e;
  // 0: weaker primary to the left; 1: best primary to the right; 2: a
  // dropped one with the highest score (must be ignored).
  set.candidates.push_back(f.MakeCandidate(t_e, Vector3d(1.5, 1.0, 0),
                                           Vector3d(1, 1, 0),
                                           CandidateState::kPrimary, 0.5));
  set.candidates.push_back(f.MakeCandidate(t_e, Vector3d(1.5, -1.0, 0),
                                           Vector3d(1, -1, 0),
                                           CandidateState::kPrimary, 0.9));
  set.candidates.push_back(f.MakeCandidate(t_e, Vector3d(1.5, 0, 0), v_e,
                                           CandidateState::kDropped, 2.0));

  SwitchDecision d =
      DecideSwitch(f.map, f.active, 0.1, set, kGoal, f.planner, f.config);
  ASSERT_EQ(d.kind, SwitchKind::kSwitch);
  EXPECT_EQ(d.candidate_index, 1);
  EXPECT_FALSE(d.secondary);
  EXPECT_DOUBLE_EQ(d.candidate_flown_s, 1.0);
  ASSERT_TRUE(d.connector.has_value());
  ASSERT_EQ(d.trajectory.num_segments(), 3);  // prefix, candidate, connector
  EXPECT_NEAR(d.trajectory.segment_start(1), t_e, 1e-12);
  EXPECT_NEAR(d.trajectory.segment_start(2), t_e + 1.0, 1e-12);
  ExpectContinuous(d.trajectory, 1e-6);
  // The prefix is the old trajectory.
  for (double t = 0; t <= t_e; t += 0.05) {
    EXPECT_LT((d.trajectory.Position(t) - f.active.Position(t)).norm(), 1e-12);
  }
  // Collision-free on the known map from the vehicle on.
  for (double t = 0.1; t <= d.trajectory.Duration(); t += 0.01) {
    ASSERT_FALSE(f.map.IsInflatedOccupied(d.trajectory.Position(t)))
        << "t=" << t;
  }
  // It ends where the connector ends: at the goal, at rest.
  const Vector3d end = d.trajectory.Position(d.trajectory.Duration());
  EXPECT_LT((end - kGoal).norm(), 1e-6);
}

TEST(SwitchingTest, SecondaryIsCutAtItsCollisionTimeMinusTq) {
  Fixture f;
  const double t_e = 0.6;
  f.map.SetRegion(AlignedBox3d(Vector3d(4, -1.5, 0), Vector3d(4.3, 1.5, 3)),
                  map::CellState::kOccupied);
  CandidateSet set = f.MakeSet(t_e);
  Candidate c = f.MakeCandidate(t_e, Vector3d(1.5, -1.5, 0), Vector3d(1, -1, 0),
                                CandidateState::kSecondary, 0.7);
  c.collision_time_s = 0.7;
  set.candidates.push_back(c);
  SwitchDecision d =
      DecideSwitch(f.map, f.active, 0.0, set, kGoal, f.planner, f.config);
  ASSERT_EQ(d.kind, SwitchKind::kSwitch);
  EXPECT_TRUE(d.secondary);
  EXPECT_NEAR(d.candidate_flown_s, 0.7 - f.config.t_q_s, 1e-12);
  EXPECT_NEAR(d.trajectory.segment_start(2), t_e + 0.7 - f.config.t_q_s, 1e-12);
  ExpectContinuous(d.trajectory, 1e-6);
}

TEST(SwitchingTest, PrimaryPreferredOverHigherScoringSecondary) {
  Fixture f;
  f.map.SetRegion(AlignedBox3d(Vector3d(4, -1.5, 0), Vector3d(4.3, 1.5, 3)),
                  map::CellState::kOccupied);
  CandidateSet set = f.MakeSet(0.6);
  Candidate sec = f.MakeCandidate(0.6, Vector3d(1.5, 1.5, 0), Vector3d(1, 1, 0),
                                  CandidateState::kSecondary, 1.9);
  sec.collision_time_s = 0.8;
  set.candidates.push_back(sec);
  set.candidates.push_back(f.MakeCandidate(0.6, Vector3d(1.5, -1.5, 0),
                                           Vector3d(1, -1, 0),
                                           CandidateState::kPrimary, 0.2));
  SwitchDecision d =
      DecideSwitch(f.map, f.active, 0.0, set, kGoal, f.planner, f.config);
  ASSERT_EQ(d.kind, SwitchKind::kSwitch);
  EXPECT_EQ(d.candidate_index, 1);
}

TEST(SwitchingTest, NoCollisionKeepsAndPassingTeDiscards) {
  Fixture f;
  CandidateSet set = f.MakeSet(0.6);
  set.candidates.push_back(f.MakeCandidate(0.6, Vector3d(1.5, 1.0, 0),
                                           Vector3d(1, 1, 0),
                                           CandidateState::kPrimary, 0.5));
  SwitchDecision keep =
      DecideSwitch(f.map, f.active, 0.2, set, kGoal, f.planner, f.config);
  EXPECT_EQ(keep.kind, SwitchKind::kKeep);
  EXPECT_FALSE(keep.collision_time.has_value());
  EXPECT_EQ(keep.trajectory.num_segments(), 0);  // nothing new to fly
  SwitchDecision discard =
      DecideSwitch(f.map, f.active, 0.6, set, kGoal, f.planner, f.config);
  EXPECT_EQ(discard.kind, SwitchKind::kDiscard);
}

TEST(SwitchingTest, CollisionWithoutUsableCandidateIsNoCandidate) {
  Fixture f;
  f.map.SetRegion(AlignedBox3d(Vector3d(4, -1.5, 0), Vector3d(4.3, 1.5, 3)),
                  map::CellState::kOccupied);
  CandidateSet set = f.MakeSet(0.6);
  set.candidates.push_back(f.MakeCandidate(0.6, Vector3d(1.5, 1.0, 0),
                                           Vector3d(1, 1, 0),
                                           CandidateState::kDropped, 0.5));
  SwitchDecision d =
      DecideSwitch(f.map, f.active, 0.0, set, kGoal, f.planner, f.config);
  EXPECT_EQ(d.kind, SwitchKind::kNoCandidate);
  ASSERT_TRUE(d.collision_time.has_value());
  // The wall face minus the inflation, reached along the trajectory.
  const Vector3d hit = f.active.Position(*d.collision_time);
  EXPECT_NEAR(hit.x(), 4.0 - 0.25, 0.11);
}

// A collision on the part of T every candidate keeps (before t_e) is not
// avoided by any of them: no switch, the caller replans. The same set with
// the collision after t_e switches.
TEST(SwitchingTest, CollisionBeforeTheBranchPointIsNoCandidate) {
  Fixture f;
  f.map.SetRegion(AlignedBox3d(Vector3d(4, -1.5, 0), Vector3d(4.3, 1.5, 3)),
                  map::CellState::kOccupied);
  const std::optional<double> hit =
      FirstCollisionAhead(f.map, f.active, 0.0, 0.02);
  ASSERT_TRUE(hit.has_value());
  for (const double t_e : {*hit + 0.2, *hit - 0.2}) {
    SCOPED_TRACE(t_e);
    ASSERT_GT(t_e, 0.1);
    CandidateSet set = f.MakeSet(t_e);
    // The candidate ends clear of the wall's inflation (a connector from a
    // state inside inflation moving nearer the wall is not a way out).
    set.candidates.push_back(f.MakeCandidate(t_e, Vector3d(1.0, -2.0, 0),
                                             Vector3d(1, -1, 0),
                                             CandidateState::kPrimary, 0.9));
    SwitchDecision d =
        DecideSwitch(f.map, f.active, 0.1, set, kGoal, f.planner, f.config);
    ASSERT_TRUE(d.collision_time.has_value());
    EXPECT_NEAR(*d.collision_time, *hit, 1e-9);
    if (t_e > *hit) {
      EXPECT_EQ(d.kind, SwitchKind::kNoCandidate);
      EXPECT_TRUE(d.collision_before_branch);
      EXPECT_TRUE(d.rejected.empty());  // no candidate was even tried
    } else {
      EXPECT_EQ(d.kind, SwitchKind::kSwitch);
      EXPECT_FALSE(d.collision_before_branch);
    }
  }
}

// A connector planner whose first calls fail as scripted (then it plans
// with the guided planner), counting its calls.
class ScriptedPlanner : public initial::InitialPlanner {
 public:
  explicit ScriptedPlanner(std::vector<initial::PlanError> failures)
      : failures_(std::move(failures)) {}
  absl::StatusOr<initial::InitialPlan> Plan(
      const map::OccupancyMap& map, const BoundaryState& start,
      const Vector3d& goal_world) override {
    const size_t call = calls_++;
    if (call < failures_.size()) {
      return initial::MakePlanError(failures_[call], "scripted");
    }
    return real_.Plan(map, start, goal_world);
  }
  int calls() const { return static_cast<int>(calls_); }

 private:
  std::vector<initial::PlanError> failures_;
  size_t calls_ = 0;
  initial::AstarBsplinePlanner real_{initial::InitialPlannerConfig{}};
};

// A switch plans at most max_failed_connectors connectors that fail in the
// planner proper, then gives up (the session replans); rejected starts
// (found before any search) do not count.
TEST(SwitchingTest, FailedConnectorsAreBoundedByMaxFailedConnectors) {
  using initial::PlanError;
  Fixture f;
  f.map.SetRegion(AlignedBox3d(Vector3d(4, -1.5, 0), Vector3d(4.3, 1.5, 3)),
                  map::CellState::kOccupied);
  const double t_e = 0.6;
  CandidateSet set = f.MakeSet(t_e);
  // Five primaries to one clear end, tried in score order 0, 1, .., 4.
  for (int k = 0; k < 5; ++k) {
    set.candidates.push_back(
        f.MakeCandidate(t_e, Vector3d(1.5, -1.0, 0), Vector3d(1, -1, 0),
                        CandidateState::kPrimary, 1.0 - 0.1 * k));
  }
  ASSERT_EQ(f.config.max_failed_connectors, 3);
  {
    // Every connector fails: three are planned, two left untried.
    ScriptedPlanner planner(std::vector<PlanError>(5, PlanError::kNoPath));
    SwitchDecision d =
        DecideSwitch(f.map, f.active, 0.1, set, kGoal, planner, f.config);
    EXPECT_EQ(d.kind, SwitchKind::kNoCandidate);
    EXPECT_EQ(planner.calls(), 3);
    ASSERT_EQ(d.rejected.size(), 3u);
    EXPECT_EQ(d.rejected[2].first, 2);
    EXPECT_EQ(d.untried_candidates, 2);
  }
  {
    // Two failures leave the budget one: the third connector is taken.
    ScriptedPlanner planner(
        {PlanError::kOptimizerFailed, PlanError::kInfeasible});
    SwitchDecision d =
        DecideSwitch(f.map, f.active, 0.1, set, kGoal, planner, f.config);
    ASSERT_EQ(d.kind, SwitchKind::kSwitch);
    EXPECT_EQ(d.candidate_index, 2);
    EXPECT_EQ(d.untried_candidates, 0);
  }
  {
    // Rejected starts are not counted: the fifth candidate's connector is
    // planned after four of them.
    ScriptedPlanner planner(
        {PlanError::kStartCannotAvoid, PlanError::kStartOutsideMap,
         PlanError::kStartInObstacle, PlanError::kStartCannotAvoid});
    SwitchDecision d =
        DecideSwitch(f.map, f.active, 0.1, set, kGoal, planner, f.config);
    ASSERT_EQ(d.kind, SwitchKind::kSwitch);
    EXPECT_EQ(d.candidate_index, 4);
    EXPECT_EQ(planner.calls(), 5);
  }
  {
    // A budget of one.
    OcclusionConfig one = f.config;
    one.max_failed_connectors = 1;
    ScriptedPlanner planner({PlanError::kOptimizerFailed});
    SwitchDecision d =
        DecideSwitch(f.map, f.active, 0.1, set, kGoal, planner, one);
    EXPECT_EQ(d.kind, SwitchKind::kNoCandidate);
    EXPECT_EQ(planner.calls(), 1);
    EXPECT_EQ(d.untried_candidates, 4);
  }
}

TEST(SwitchingTest, FirstCollisionAheadFindsTheEntryTime) {
  // A straight constant-velocity line at 2 m/s along x through a block.
  map::OccupancyMap m = MakeKnownWorld(kRoom, {}, Vector3d(4, 0, 1.5), 0.0);
  m.SetRegion(AlignedBox3d(Vector3d(3.0, -1, 0), Vector3d(3.5, 1, 3)),
              map::CellState::kOccupied);
  auto line = Polynomial7::MinimumSnap(
      BoundaryState{Vector3d(0.05, 0.05, 1.05), Vector3d(2, 0, 0),
                    Vector3d::Zero()},
      BoundaryState{Vector3d(6.05, 0.05, 1.05), Vector3d(2, 0, 0),
                    Vector3d::Zero()},
      3.0);
  ASSERT_TRUE(line.ok());
  std::optional<double> t = FirstCollisionAhead(m, *line, 0.0, 0.02);
  ASSERT_TRUE(t.has_value());
  // Enters the cell at x = 3.0 at t = (3.0 - 0.05) / 2.
  EXPECT_NEAR(*t, (3.0 - 0.05) / 2.0, 1e-6);
  // From beyond the block nothing is ahead.
  EXPECT_FALSE(FirstCollisionAhead(m, *line, 1.8, 0.02).has_value());
}

// A straight line at constant velocity: p(t) = p0 + v t on [0, duration].
Polynomial7 Line(const Vector3d& p0, const Vector3d& v, double duration) {
  Polynomial7::Coefficients c = Polynomial7::Coefficients::Zero();
  c.col(0) = p0;
  c.col(1) = v;
  return Polynomial7(c, duration);
}

// A start inside inflation may only leave it (InflatedStart::kMayLeave,
// docs/ALGORITHM-NOTES.md "A start inside inflation may only leave it"):
// a wall of cells x in [3.0, 3.5) (centres 3.05 .. 3.45), inflation 0.25 m,
// and a start at the cell centre x = 2.85, 0.2 m from the wall's centres.
TEST(SwitchingTest, FirstCollisionAheadLetsAStartInInflationOnlyLeave) {
  map::OccupancyMap m = MakeKnownWorld(kRoom, {}, Vector3d(3, 0, 1.5));
  m.SetRegion(AlignedBox3d(Vector3d(3.0, -3, 0), Vector3d(3.5, 3, 3)),
              map::CellState::kOccupied);
  const Vector3d start(2.85, 0.05, 1.05);
  ASSERT_TRUE(m.IsInflatedOccupied(start));
  EXPECT_NEAR(m.OccupiedDistanceInReachM(start), 0.2, 1e-9);
  EXPECT_NEAR(m.EscapeFloorM(start), 0.2 - 0.025, 1e-9);
  constexpr double kDt = 0.02;
  // Away from the wall: no collision; EGO's rule: a collision now.
  const Polynomial7 away = Line(start, Vector3d(-1, 0, 0), 2.0);
  EXPECT_FALSE(FirstCollisionAhead(m, away, 0.0, kDt).has_value());
  std::optional<double> ego =
      FirstCollisionAhead(m, away, 0.0, kDt, InflatedStart::kCollides);
  ASSERT_TRUE(ego.has_value());
  EXPECT_EQ(*ego, 0.0);
  // Along the wall the distance stays 0.2 m: still leaving (it never
  // comes nearer), so no collision.
  EXPECT_FALSE(
      FirstCollisionAhead(m, Line(start, Vector3d(0, 1, 0), 2.0), 0.0, kDt)
          .has_value());
  // Toward the wall at 1 m/s: the sample at 0.02 s (x = 2.87, 0.18 m) is
  // above the floor (0.175 m), the one at 0.04 s (0.16 m) below it: the
  // collision is reported at the last sample that kept the floor.
  std::optional<double> toward =
      FirstCollisionAhead(m, Line(start, Vector3d(1, 0, 0), 1.0), 0.0, kDt);
  ASSERT_TRUE(toward.has_value());
  EXPECT_NEAR(*toward, 0.02, 1e-12);
  // Out of the wall's inflation, a second block's inflation counts: block
  // x in [1.0, 1.5), its inflated cells reach x = 1.7 (centre 1.65, 0.2 m
  // from the centre 1.45), entered at t = (2.85 - 1.7) / 1 s.
  m.SetRegion(AlignedBox3d(Vector3d(1.0, -3, 0), Vector3d(1.5, 3, 3)),
              map::CellState::kOccupied);
  std::optional<double> second = FirstCollisionAhead(m, away, 0.0, kDt);
  ASSERT_TRUE(second.has_value());
  EXPECT_NEAR(*second, 2.85 - 1.7, 1e-9);
  // A start in a raw occupied cell collides at once under either rule.
  const Polynomial7 inside =
      Line(Vector3d(3.25, 0.05, 1.05), Vector3d(-1, 0, 0), 1.0);
  for (InflatedStart rule :
       {InflatedStart::kMayLeave, InflatedStart::kCollides}) {
    std::optional<double> t = FirstCollisionAhead(m, inside, 0.0, kDt, rule);
    ASSERT_TRUE(t.has_value());
    EXPECT_EQ(*t, 0.0);
  }
}

}  // namespace
}  // namespace blindspot::occlusion
