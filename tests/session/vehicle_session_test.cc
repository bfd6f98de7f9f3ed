#include "core/session/vehicle_session.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <memory>

#include "absl/strings/str_cat.h"
#include "tests/session/wall_world.h"

namespace blindspot::session {
namespace {

using Eigen::AlignedBox3d;
using Eigen::Vector3d;

// Points on the faces of a box as a sensor at `origin` would see them: a
// grid over the box face nearest to the origin in x (for walls across x).
std::vector<Eigen::Vector3f> FacePoints(const AlignedBox3d& box, double step) {
  std::vector<Eigen::Vector3f> points;
  for (double y = box.min().y(); y <= box.max().y() + 1e-9; y += step) {
    for (double z = box.min().z(); z <= box.max().z() + 1e-9; z += step) {
      points.emplace_back(box.min().x() + 0.01, y, z);
    }
  }
  return points;
}

using testing::WallWorldConfig;

void SeedWallWorld(VehicleSession* s) {
  testing::SeedWallWorld(&s->mutable_map());
}

VehicleState At(const Vector3d& p, double stamp) {
  VehicleState s;
  s.p = p;
  s.stamp_s = stamp;
  return s;
}

// The vehicle exactly on `traj` at its local time t, stamped `stamp`.
VehicleState On(const trajectory::Trajectory& traj, double t, double stamp) {
  VehicleState s;
  s.p = traj.Position(t);
  s.v = traj.Velocity(t);
  s.a = traj.Acceleration(t);
  s.stamp_s = stamp;
  return s;
}

// A framework session at the large wall, planned from (0, 0, 1) to
// (8, 0, 1) and stepped once at t = 0: FULL occlusion, candidates live.
// The same, planned but not stepped.
// PlannedAtTheWall: the same with any configuration of the wall world.
std::unique_ptr<VehicleSession> PlannedAtTheWall(const SessionConfig& config) {
  auto s = VehicleSession::Create(config);
  EXPECT_TRUE(s.ok()) << s.status();
  if (!s.ok()) return nullptr;
  SeedWallWorld(s->get());
  EXPECT_TRUE(
      (*s)->PlanInitial(At(Vector3d(0, 0, 1), 0), Vector3d(8, 0, 1)).ok());
  return *std::move(s);
}

std::unique_ptr<VehicleSession> FrameworkPlannedAtTheWall() {
  return PlannedAtTheWall(WallWorldConfig(PlannerMode::kFramework));
}

std::unique_ptr<VehicleSession> FrameworkAtTheWall() {
  std::unique_ptr<VehicleSession> s = FrameworkPlannedAtTheWall();
  if (s == nullptr) return nullptr;
  EXPECT_TRUE(s->Step(nullptr, At(Vector3d(0, 0, 1), 0.0)).ok());
  return s;
}

// A new session restored from `snap` with a copy of `session`'s map (its
// octree bytes), as a server's restart restores one.
absl::StatusOr<std::unique_ptr<VehicleSession>> RestoreWithMapOf(
    VehicleSession& session, const SessionSnapshot& snap) {
  absl::StatusOr<std::string> bytes = session.mutable_map().ToBtBytes();
  if (!bytes.ok()) return bytes.status();
  absl::StatusOr<map::OccupancyMap> map =
      map::OccupancyMap::FromBtBytes(*bytes, session.config().map);
  if (!map.ok()) return map.status();
  return VehicleSession::Restore(session.config(), *std::move(map), snap);
}

TEST(VehicleSessionTest, BadConfigNamesTheField) {
  SessionConfig c;
  c.occlusion.curvature_threshold_per_m = -1;
  auto s = VehicleSession::Create(c);
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.status().message().find("occlusion.curvature_threshold_per_m"),
            std::string::npos)
      << s.status();
  c = SessionConfig{};
  c.map.max_range_m = 5.0;
  s = VehicleSession::Create(c);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().message().find("map.max_range_m"), std::string::npos);
  c = SessionConfig{};
  c.planner.max_speed_mps = 0;
  s = VehicleSession::Create(c);
  EXPECT_NE(s.status().message().find("planner.max_speed_mps"),
            std::string::npos);
  c = SessionConfig{};
  c.occlusion.max_speed_mps = 4.0;  // planner.max_speed_mps is 5
  s = VehicleSession::Create(c);
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.status().message().find("must equal occlusion.max_speed_mps"),
            std::string::npos)
      << s.status();
  c = SessionConfig{};
  c.emergency_min_stop_factor = 0.0;
  s = VehicleSession::Create(c);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().message().find("emergency_min_stop_factor"),
            std::string::npos);
  EXPECT_TRUE(VehicleSession::Create(SessionConfig{}).ok());
}

TEST(VehicleSessionTest, ModesParseAndName) {
  for (PlannerMode m : {PlannerMode::kFramework, PlannerMode::kOptimistic,
                        PlannerMode::kConservative}) {
    auto parsed = ParsePlannerMode(PlannerModeName(m));
    ASSERT_TRUE(parsed.ok());
    EXPECT_EQ(*parsed, m);
  }
  EXPECT_EQ(ParsePlannerMode("ego").status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(VehicleSessionTest, BadCallsGetExactCodesAndChangeNothing) {
  auto s = VehicleSession::Create(WallWorldConfig(PlannerMode::kFramework));
  ASSERT_TRUE(s.ok());
  VehicleSession& session = **s;
  // Before PlanInitial.
  EXPECT_EQ(session.Step(nullptr, At(Vector3d(0, 0, 1), 0)).status().code(),
            absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(session.ClassifyOcclusion(At(Vector3d(0, 0, 1), 0)).status().code(),
            absl::StatusCode::kFailedPrecondition);
  SeedWallWorld(&session);
  ASSERT_TRUE(
      session.PlanInitial(At(Vector3d(0, 0, 1), 1.0), Vector3d(8, 0, 1)).ok());
  const uint64_t id = session.active_id();
  // Non-finite state, stamps going backwards, non-finite goal.
  VehicleState bad = At(Vector3d(0, 0, 1), 1.5);
  bad.v.y() = NAN;
  EXPECT_EQ(session.Step(nullptr, bad).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(session.Step(nullptr, At(Vector3d(0, 0, 1), 0.5)).status().code(),
            absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(session.PlanInitial(At(Vector3d(0, 0, 1), 2.0), Vector3d(NAN, 0, 1))
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
  // Bad sensor data: nothing fused, nothing replanned.
  const uint64_t revision = session.map().revision();
  std::vector<Eigen::Vector3f> nan_points = {{NAN, 0.f, 1.f}};
  PointCloudFrame frame{&nan_points, Vector3d(0, 0, 1)};
  EXPECT_EQ(session.UpdateMap(frame, 1.2).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(session.map().revision(), revision);
  EXPECT_EQ(session.active_id(), id);
}

TEST(VehicleSessionTest, OtherModesHaveNoCandidates) {
  auto s = VehicleSession::Create(WallWorldConfig(PlannerMode::kOptimistic));
  ASSERT_TRUE(s.ok());
  SeedWallWorld(s->get());
  ASSERT_TRUE(
      (*s)->PlanInitial(At(Vector3d(0, 0, 1), 0), Vector3d(8, 0, 1)).ok());
  EXPECT_EQ((*s)->GetBestCandidate(At(Vector3d(0, 0, 1), 0.1)).status().code(),
            absl::StatusCode::kFailedPrecondition);
  auto c = (*s)->ClassifyOcclusion(At(Vector3d(0, 0, 1), 0.1));
  ASSERT_TRUE(c.ok());
  EXPECT_FALSE(c->candidates_created);
  EXPECT_FALSE((*s)->candidates().has_value());
}

TEST(VehicleSessionTest, OptimisticReplansWhenANewObstacleBlocksTheTrajectory) {
  auto s = VehicleSession::Create(WallWorldConfig(PlannerMode::kOptimistic));
  ASSERT_TRUE(s.ok());
  VehicleSession& session = **s;
  map::OccupancyMap& m = session.mutable_map();
  m.MoveWindowTo(Vector3d(0, 0, 1), true);
  // Known free up to x = 2.4; beyond, unknown (optimistic: free).
  m.SetRegion(AlignedBox3d(Vector3d(-1.5, -3, 0.2), Vector3d(2.4, 3, 2.5)),
              map::CellState::kFree);
  ASSERT_TRUE(
      session.PlanInitial(At(Vector3d(0, 0, 1), 0), Vector3d(5, 0, 1)).ok());
  const uint64_t first = session.active_id();
  // A wall appears across the path: seen by the sensor at the vehicle.
  const AlignedBox3d wall(Vector3d(2.5, -1.0, 0.3), Vector3d(2.7, 1.0, 1.8));
  std::vector<Eigen::Vector3f> points = FacePoints(wall, 0.05);
  SensorFrame frame = PointCloudFrame{&points, Vector3d(0.2, 0, 1)};
  absl::StatusOr<StepResult> step =
      session.Step(&frame, At(Vector3d(0.2, 0, 1), 0.3));
  ASSERT_TRUE(step.ok()) << step.status();
  ASSERT_TRUE(step->map_update.has_value());
  EXPECT_TRUE(step->map_update->active_collision_stamp_s.has_value());
  ASSERT_FALSE(step->decisions.empty());
  EXPECT_EQ(step->decisions.front().kind, DecisionKind::kReplanCollision);
  EXPECT_NE(step->trajectory_id, first);
  EXPECT_EQ(session.counters().replans, 1);
  for (double t = 0; t <= step->trajectory.Duration(); t += 0.01) {
    ASSERT_FALSE(session.map().IsInflatedOccupied(step->trajectory.Position(t)))
        << "t=" << t;
  }
}

// The periodic replan counts the progress along the active trajectory
// (EGO-Planner's rule), not the reported position: a vehicle that reports
// positions a second behind its trajectory gets a replan every
// replan_distance_m of trajectory, not one every cycle from the same
// trajectory.
TEST(VehicleSessionTest, PeriodicReplanCountsProgressAlongTheTrajectory) {
  SessionConfig config = WallWorldConfig(PlannerMode::kOptimistic);
  auto s = VehicleSession::Create(config);
  ASSERT_TRUE(s.ok());
  VehicleSession& session = **s;
  map::OccupancyMap& m = session.mutable_map();
  m.MoveWindowTo(Vector3d(0, 0, 1), true);
  m.SetRegion(AlignedBox3d(Vector3d(-1.5, -3, 0.2), Vector3d(6, 3, 2.5)),
              map::CellState::kFree);
  ASSERT_TRUE(
      session.PlanInitial(At(Vector3d(0, 0, 1), 0), Vector3d(11, 0, 1)).ok());
  // The vehicle reports where its trajectory was 1 s earlier.
  std::vector<trajectory::PiecewiseTrajectory> flown = {
      *session.active_trajectory()};
  std::vector<double> starts = {0.0};
  Vector3d last_start = session.active_trajectory()->Position(0.0);
  int periodic = 0;
  for (int k = 1; k <= 30; ++k) {
    const double t = 0.1 * k;
    const double lagged = std::max(0.0, t - 1.0);
    size_t i = starts.size() - 1;
    while (i > 0 && starts[i] > lagged) --i;
    const Vector3d p = flown[i].Position(lagged - starts[i]);
    absl::StatusOr<StepResult> step = session.Step(nullptr, At(p, t));
    ASSERT_TRUE(step.ok()) << step.status();
    for (const DecisionRecord& d : step->decisions) {
      if (d.kind != DecisionKind::kReplanPeriodic) continue;
      ++periodic;
      const Vector3d start = step->trajectory.Position(0.0);
      EXPECT_GE((start - last_start).norm(), config.replan_distance_m - 1e-6)
          << "t=" << t << " " << d.detail;
      last_start = start;
      flown.push_back(step->trajectory);
      starts.push_back(step->trajectory_start_stamp_s);
    }
  }
  EXPECT_GE(periodic, 2);
  EXPECT_LE(periodic, 6);
}

// A CANDIDATES_CREATED detail lists the set's dropped candidates by reason,
// "; dropped N REASON, ...", and names no reason the set has none of.
// Returns how many were dropped.
int ExpectDropsListedByReason(const std::string& detail,
                              const occlusion::CandidateSet& set) {
  int dropped = 0;
  for (occlusion::DropReason reason :
       {occlusion::DropReason::kOutOfBounds,
        occlusion::DropReason::kAboveAltitude,
        occlusion::DropReason::kBeyondLimits, occlusion::DropReason::kCollision,
        occlusion::DropReason::kNoBrakingRoom}) {
    int n = 0;
    for (const occlusion::Candidate& c : set.candidates) {
      n += c.state == occlusion::CandidateState::kDropped &&
           c.drop_reason == reason;
    }
    dropped += n;
    if (n > 0) {
      EXPECT_THAT(detail, ::testing::HasSubstr(absl::StrCat(
                              " ", n, " ", occlusion::DropReasonName(reason))))
          << detail;
    } else {
      EXPECT_THAT(detail, ::testing::Not(::testing::HasSubstr(
                              occlusion::DropReasonName(reason))))
          << detail;
    }
  }
  EXPECT_EQ(dropped, set.num_in_state(occlusion::CandidateState::kDropped));
  EXPECT_EQ(detail.find("; dropped ") != std::string::npos, dropped > 0)
      << detail;
  return dropped;
}

TEST(VehicleSessionTest, FrameworkDetectsFullOcclusionAtALargeWall) {
  std::unique_ptr<VehicleSession> s = FrameworkPlannedAtTheWall();
  ASSERT_NE(s, nullptr);
  VehicleSession& session = *s;
  absl::StatusOr<StepResult> step =
      session.Step(nullptr, At(Vector3d(0, 0, 1), 0.0));
  ASSERT_TRUE(step.ok()) << step.status();
  ASSERT_TRUE(step->occlusion.has_value());
  EXPECT_EQ(step->occlusion->occlusion_class, occlusion::OcclusionClass::kFull)
      << occlusion::DetectionReasonName(step->occlusion->reason);
  ASSERT_TRUE(session.candidates().has_value());
  EXPECT_EQ(session.candidates()->candidates.size(), 24u);
  EXPECT_EQ(session.counters().full_occlusions, 1);
  ASSERT_FALSE(step->decisions.empty());
  EXPECT_EQ(step->decisions.back().kind, DecisionKind::kCandidatesCreated);
  ExpectDropsListedByReason(step->decisions.back().detail,
                            *session.candidates());
}

// The same wall under a 1.6 m ceiling: the candidates that climb leave the
// map's bounds, and the decision says how many and why.
TEST(VehicleSessionTest, CandidateDecisionCountsTheDroppedByReason) {
  SessionConfig config = WallWorldConfig(PlannerMode::kFramework);
  config.map.bounds_m.max().z() = 1.6;
  std::unique_ptr<VehicleSession> planned = PlannedAtTheWall(config);
  ASSERT_NE(planned, nullptr);
  VehicleSession& session = *planned;
  absl::StatusOr<StepResult> step =
      session.Step(nullptr, At(Vector3d(0, 0, 1), 0.0));
  ASSERT_TRUE(step.ok()) << step.status();
  ASSERT_TRUE(session.candidates().has_value());
  ASSERT_FALSE(step->decisions.empty());
  ASSERT_EQ(step->decisions.back().kind, DecisionKind::kCandidatesCreated);
  const std::string& detail = step->decisions.back().detail;
  EXPECT_GT(ExpectDropsListedByReason(detail, *session.candidates()), 0);
  EXPECT_THAT(detail, ::testing::HasSubstr(" OUT_OF_BOUNDS")) << detail;
}

// A plan whose seed the initial planner could not optimize has the pace of
// its re-timing, which eq. 10 would copy into the candidates: no set is
// made on it, and a restored flag says the same.
TEST(VehicleSessionTest, NoCandidatesOnAnUnoptimizedFallback) {
  std::unique_ptr<VehicleSession> s = FrameworkPlannedAtTheWall();
  ASSERT_NE(s, nullptr);
  VehicleSession& session = *s;
  SessionSnapshot snap = session.Snapshot();
  ASSERT_TRUE(snap.active.has_value());
  ASSERT_FALSE(snap.active->unoptimized_fallback);  // an optimized plan
  for (const bool fallback : {false, true}) {
    SCOPED_TRACE(fallback);
    snap.active->unoptimized_fallback = fallback;
    absl::StatusOr<std::unique_ptr<VehicleSession>> restored =
        RestoreWithMapOf(session, snap);
    ASSERT_TRUE(restored.ok()) << restored.status();
    VehicleSession& r = **restored;
    absl::StatusOr<StepResult> step = r.Step(nullptr, At(Vector3d(0, 0, 1), 0));
    ASSERT_TRUE(step.ok()) << step.status();
    ASSERT_TRUE(step->occlusion.has_value());
    EXPECT_EQ(step->occlusion->occlusion_class,
              occlusion::OcclusionClass::kFull);
    EXPECT_EQ(r.candidates().has_value(), !fallback);
    EXPECT_EQ(r.counters().full_occlusions, fallback ? 0 : 1);
  }
}

TEST(VehicleSessionTest, FrameworkSwitchesWhenTheWayRoundTheWallIsBlocked) {
  std::unique_ptr<VehicleSession> s = FrameworkAtTheWall();
  ASSERT_NE(s, nullptr);
  VehicleSession& session = *s;
  ASSERT_TRUE(session.candidates().has_value());
  const uint64_t before = session.active_id();
  const double t_e = session.candidates()->t_e;
  const trajectory::PiecewiseTrajectory old = *session.active_trajectory();

  // Where the active trajectory passes the wall's edge, a hidden box stands
  // in the unknown: the sensor sees its face now.
  const double t_edge = [&] {
    for (double t = 0; t <= old.Duration(); t += 0.01) {
      if (old.Position(t).x() >= 3.1) return t;
    }
    return old.Duration();
  }();
  const Vector3d edge = old.Position(t_edge);
  const AlignedBox3d hidden(Vector3d(3.6, edge.y() - 1.0, 0.0),
                            Vector3d(3.8, edge.y() + 1.0, 3.0));
  std::vector<Eigen::Vector3f> points = FacePoints(hidden, 0.05);
  const double stamp = 0.5 * t_e;  // before p_e
  const VehicleState st = On(old, stamp, stamp);
  SensorFrame frame = PointCloudFrame{&points, st.p};
  absl::StatusOr<StepResult> step = session.Step(&frame, st);
  ASSERT_TRUE(step.ok()) << step.status();
  ASSERT_TRUE(step->map_update->active_collision_stamp_s.has_value());
  ASSERT_TRUE(step->candidate_decision.has_value());
  ASSERT_EQ(step->candidate_decision->kind, occlusion::SwitchKind::kSwitch);
  EXPECT_EQ(step->decisions.front().kind, DecisionKind::kSwitch);
  EXPECT_NE(step->trajectory_id, before);
  EXPECT_EQ(session.counters().switches, 1);
  // Same time axis, same prefix up to t_e, then collision-free.
  EXPECT_EQ(step->trajectory_start_stamp_s, 0.0);
  for (double t = 0; t <= t_e; t += 0.05) {
    EXPECT_LT((step->trajectory.Position(t) - old.Position(t)).norm(), 1e-9);
  }
  for (double t = stamp; t <= step->trajectory.Duration(); t += 0.01) {
    ASSERT_FALSE(session.map().IsInflatedOccupied(step->trajectory.Position(t)))
        << "t=" << t;
  }
}

// On the ego initial planner the connectors of a switch decision are
// planned with EGO from the candidates' ends, where the vehicle is not: they
// leave what EGO remembers of its own replans (progress along the
// reference, failure count, previous plan, generator) as it was
// (docs/ALGORITHM-NOTES.md, "EGO's memory after a switch").
TEST(VehicleSessionTest, ConnectorsLeaveEgosMemoryAsItWas) {
  SessionConfig config = WallWorldConfig(PlannerMode::kFramework);
  config.initial_planner = InitialPlannerKind::kEgo;
  // EGO's launch limits: at 5 m/s and 4 m/s^2 its rebound cannot leave
  // this wall (docs/ALGORITHM-NOTES.md, the ego initial planner).
  config.planner.max_speed_mps = config.occlusion.max_speed_mps = 2.0;
  config.planner.max_accel_mps2 = config.occlusion.max_accel_mps2 = 3.0;
  std::unique_ptr<VehicleSession> planned = PlannedAtTheWall(config);
  ASSERT_NE(planned, nullptr);
  VehicleSession& session = *planned;
  ASSERT_TRUE(session.Step(nullptr, At(Vector3d(0, 0, 1), 0.0)).ok());
  ASSERT_TRUE(session.candidates().has_value());
  const trajectory::PiecewiseTrajectory old = *session.active_trajectory();
  const double t_e = session.candidates()->t_e;
  // A box across the active trajectory where it passes the wall's edge.
  double t_edge = old.Duration();
  for (double t = 0; t <= old.Duration(); t += 0.01) {
    if (old.Position(t).x() >= 3.1) {
      t_edge = t;
      break;
    }
  }
  const Vector3d edge = old.Position(t_edge);
  const AlignedBox3d hidden(Vector3d(3.6, edge.y() - 1.0, 0.0),
                            Vector3d(3.8, edge.y() + 1.0, 3.0));
  std::vector<Eigen::Vector3f> points = FacePoints(hidden, 0.05);
  const double stamp = 0.5 * t_e;
  const VehicleState st = On(old, stamp, stamp);
  SensorFrame frame = PointCloudFrame{&points, st.p};
  const SessionSnapshot before = session.Snapshot();
  ASSERT_TRUE(before.ego_planner.has_value());
  absl::StatusOr<StepResult> step = session.Step(&frame, st);
  ASSERT_TRUE(step.ok()) << step.status();
  ASSERT_TRUE(step->candidate_decision.has_value());
  ASSERT_EQ(step->candidate_decision->kind, occlusion::SwitchKind::kSwitch);
  const SessionSnapshot after = session.Snapshot();
  ASSERT_TRUE(after.ego_planner.has_value());
  const initial::EgoPlannerState& a = *before.ego_planner;
  const initial::EgoPlannerState& b = *after.ego_planner;
  EXPECT_EQ(b.has_reference, a.has_reference);
  EXPECT_EQ(b.reference_start.p, a.reference_start.p);
  EXPECT_EQ(b.goal, a.goal);
  EXPECT_EQ(b.last_progress_time_s, a.last_progress_time_s);
  EXPECT_EQ(b.local_target.p, a.local_target.p);
  EXPECT_EQ(b.continuous_failures, a.continuous_failures);
  EXPECT_EQ(b.rng_state, a.rng_state);
  ASSERT_EQ(b.previous.has_value(), a.previous.has_value());
  if (a.previous) {
    EXPECT_EQ(b.previous->control_points(), a.previous->control_points());
  }
  // EGO's next replan, on the switched trajectory, takes its first guess
  // from that trajectory (planFromCurrentTraj), not from EGO's last plan.
  const trajectory::PiecewiseTrajectory switched = *session.active_trajectory();
  std::string replan;
  for (double t = stamp + 0.05; t < switched.Duration() && replan.empty();
       t += 0.05) {
    absl::StatusOr<StepResult> next = session.Step(nullptr, On(switched, t, t));
    ASSERT_TRUE(next.ok()) << next.status();
    if (session.active_id() == step->trajectory_id) continue;
    for (const DecisionRecord& r : next->decisions) {
      if (r.kind == DecisionKind::kReplanPeriodic ||
          r.kind == DecisionKind::kReplanCollision) {
        replan = r.detail;
      }
    }
    break;
  }
  EXPECT_NE(replan.find("first guess: the flown trajectory"), std::string::npos)
      << replan;
}

// On the ego initial planner the framework switches only for a collision
// EGO's own collision check would act on: one on the active trajectory
// within [t_cur, 2/3 of its duration] (to its end once past 2/3;
// ego_replan_fsm.cpp checkCollisionCallback, FSM:386-392). A collision
// beyond that is kept, as EGO alone flies on there (its periodic replan
// replaces the trajectory and the candidates with it); one inside it
// switches (docs/ALGORITHM-NOTES.md, "On EGO a switch waits for EGO's
// collision check").
TEST(VehicleSessionTest, OnEgoOnlyACollisionWithinEgosCheckSwitches) {
  SessionConfig config = WallWorldConfig(PlannerMode::kFramework);
  config.initial_planner = InitialPlannerKind::kEgo;
  // EGO's launch limits (as in ConnectorsLeaveEgosMemoryAsItWas).
  config.planner.max_speed_mps = config.occlusion.max_speed_mps = 2.0;
  config.planner.max_accel_mps2 = config.occlusion.max_accel_mps2 = 3.0;
  constexpr double kCheckFraction = 2.0 / 3.0;  // FSM:386-392
  ASSERT_EQ(config.ego.collision_check_fraction, kCheckFraction);
  // A cube on the active trajectory at the fraction `at` of its duration;
  // the decision at half way to p_e (kDiscard if the setup failed).
  const auto decide = [&](double at, double* collision, double* check_end) {
    constexpr occlusion::SwitchKind kFailed = occlusion::SwitchKind::kDiscard;
    auto created = VehicleSession::Create(config);
    EXPECT_TRUE(created.ok()) << created.status();
    if (!created.ok()) return kFailed;
    VehicleSession& session = **created;
    SeedWallWorld(&session);
    EXPECT_TRUE(
        session.PlanInitial(At(Vector3d(0, 0, 1), 0), Vector3d(8, 0, 1)).ok());
    EXPECT_TRUE(session.Step(nullptr, At(Vector3d(0, 0, 1), 0.0)).ok());
    EXPECT_TRUE(session.candidates().has_value());
    if (!session.candidates()) return kFailed;
    const trajectory::PiecewiseTrajectory old = *session.active_trajectory();
    const double t_e = session.candidates()->t_e;
    const double stamp = 0.5 * t_e;
    *check_end = kCheckFraction * old.Duration();
    EXPECT_LT(stamp, *check_end);
    const Vector3d p = old.Position(at * old.Duration());
    session.mutable_map().SetRegion(
        AlignedBox3d(p - Vector3d::Constant(0.1), p + Vector3d::Constant(0.1)),
        map::CellState::kOccupied);
    const uint64_t id = session.active_id();
    absl::StatusOr<CandidateDecision> d =
        session.GetBestCandidate(On(old, stamp, stamp));
    EXPECT_TRUE(d.ok()) << d.status();
    if (!d.ok() || !d->decision) return kFailed;
    *collision = d->decision->collision_time.value_or(-1.0);
    EXPECT_GT(*collision, t_e);  // beyond the branch: a candidate could
    EXPECT_EQ(session.active_id() != id,
              d->kind == occlusion::SwitchKind::kSwitch);
    return d->kind;
  };
  double collision = 0.0, check_end = 0.0;
  // Beyond the checked part: kept, the trajectory flown on.
  EXPECT_EQ(decide(0.85, &collision, &check_end), occlusion::SwitchKind::kKeep);
  EXPECT_GT(collision, check_end);
  // Within it: switched.
  EXPECT_EQ(decide(0.55, &collision, &check_end),
            occlusion::SwitchKind::kSwitch);
  EXPECT_LT(collision, check_end);
}

// A live candidate set does not hold back the replanning cycle: once the
// vehicle has flown replan_distance_m along the trajectory the session
// replans though the set is live and p_e not yet reached, and the set goes
// with the old trajectory (any new one branches from the new trajectory).
TEST(VehicleSessionTest, FrameworkReplansOnScheduleWhileCandidatesAreLive) {
  const SessionConfig config = WallWorldConfig(PlannerMode::kFramework);
  std::unique_ptr<VehicleSession> s = FrameworkAtTheWall();
  ASSERT_NE(s, nullptr);
  VehicleSession& session = *s;
  ASSERT_TRUE(session.candidates().has_value());
  const uint64_t before = session.active_id();
  const double t_e = session.candidates()->t_e;
  const trajectory::PiecewiseTrajectory old = *session.active_trajectory();
  // The first time the vehicle is replan_distance_m from where T started.
  double t_due = -1.0;
  for (double t = 0.0; t <= old.Duration(); t += 0.01) {
    if ((old.Position(t) - old.Position(0.0)).norm() >=
        config.replan_distance_m + 0.01) {
      t_due = t;
      break;
    }
  }
  ASSERT_GT(t_due, 0.0);
  ASSERT_LT(t_due, t_e) << "the test needs p_e beyond the replan point";
  absl::StatusOr<StepResult> step =
      session.Step(nullptr, On(old, t_due, t_due));
  ASSERT_TRUE(step.ok()) << step.status();
  ASSERT_TRUE(step->candidate_decision.has_value());
  EXPECT_EQ(step->candidate_decision->kind, occlusion::SwitchKind::kKeep);
  bool periodic = false;
  for (const DecisionRecord& d : step->decisions) {
    periodic = periodic || d.kind == DecisionKind::kReplanPeriodic;
  }
  EXPECT_TRUE(periodic);
  EXPECT_NE(step->trajectory_id, before);
  EXPECT_EQ(step->trajectory_start_stamp_s, t_due);
  if (session.candidates().has_value()) {
    const occlusion::CandidateSet& set = *session.candidates();
    const Vector3d p_e = session.active_trajectory()->Position(set.t_e);
    EXPECT_LT((set.p_e - p_e).norm(), 1e-9);
  }
}

// Runs a fixed call sequence and returns everything it produced, as bytes.
std::string RunScript() {
  auto s = VehicleSession::Create(WallWorldConfig(PlannerMode::kFramework));
  VehicleSession& session = **s;
  SeedWallWorld(&session);
  std::string out;
  auto append = [&out](const void* p, size_t n) {
    out.append(static_cast<const char*>(p), n);
  };
  auto dump = [&](const trajectory::Trajectory& t) {
    for (double x = 0; x <= t.Duration(); x += 0.05) {
      const Vector3d p = t.Position(x);
      append(p.data(), sizeof(double) * 3);
    }
  };
  auto plan = session.PlanInitial(At(Vector3d(0, 0, 1), 0), Vector3d(8, 0, 1));
  if (!plan.ok()) return "plan failed";
  const AlignedBox3d hidden(Vector3d(3.4, 2.6, 0.2), Vector3d(3.6, 6.0, 2.5));
  std::vector<Eigen::Vector3f> points = FacePoints(hidden, 0.05);
  for (int k = 0; k < 12; ++k) {
    const double stamp = 0.1 * k;
    const trajectory::PiecewiseTrajectory& active =
        *session.active_trajectory();
    const VehicleState st =
        On(active, stamp - session.active_start_stamp_s(), stamp);
    SensorFrame frame = PointCloudFrame{&points, st.p};
    auto step = session.Step(k >= 6 ? &frame : nullptr, st);
    if (!step.ok()) return std::string(step.status().message());
    append(&step->trajectory_id, sizeof(step->trajectory_id));
    dump(step->trajectory);
    for (const DecisionRecord& d : step->decisions) {
      out += DecisionKindName(d.kind);
      out += d.detail;
    }
    if (step->occlusion) {
      append(&step->occlusion->occlusion_class, sizeof(int));
    }
  }
  return out;
}

TEST(VehicleSessionTest, SameCallsSameStampsGiveIdenticalOutputs) {
  const std::string a = RunScript();
  const std::string b = RunScript();
  ASSERT_GT(a.size(), 1000u) << a;
  EXPECT_TRUE(a == b);
}

}  // namespace
}  // namespace blindspot::session

namespace blindspot::session {
namespace {

// A session mid-flight in the wall world: planned, a wall seen, a few
// cycles flown.
std::unique_ptr<VehicleSession> MidFlight() {
  auto created =
      VehicleSession::Create(WallWorldConfig(PlannerMode::kFramework));
  EXPECT_TRUE(created.ok());
  std::unique_ptr<VehicleSession> s = *std::move(created);
  SeedWallWorld(s.get());
  EXPECT_TRUE(
      s->PlanInitial(At(Vector3d(0, 0, 1), 0.0), Vector3d(8, 0, 1)).ok());
  for (int k = 1; k <= 5; ++k) {
    const double t = 0.1 * k;
    const auto* traj = s->active_trajectory();
    VehicleState st = At(traj->Position(t - s->active_start_stamp_s()), t);
    st.v = traj->Velocity(t - s->active_start_stamp_s());
    EXPECT_TRUE(s->Step(nullptr, st).ok());
  }
  return s;
}

TEST(VehicleSessionTest, SnapshotRestoreGivesTheSameNextStep) {
  std::unique_ptr<VehicleSession> original = MidFlight();
  ASSERT_TRUE(original->candidates().has_value());  // the wall is FULL
  const SessionSnapshot snap = original->Snapshot();
  absl::StatusOr<std::unique_ptr<VehicleSession>> restored =
      RestoreWithMapOf(*original, snap);
  ASSERT_TRUE(restored.ok()) << restored.status();
  VehicleSession& r = **restored;
  EXPECT_EQ(r.active_id(), original->active_id());
  EXPECT_EQ(r.active_start_stamp_s(), original->active_start_stamp_s());
  EXPECT_EQ(r.goal(), original->goal());
  EXPECT_EQ(r.counters().plans, original->counters().plans);
  EXPECT_EQ(r.map().window().origin(), original->map().window().origin());
  ASSERT_EQ(r.candidates().has_value(), original->candidates().has_value());
  // Same cells in the window.
  const map::LocalWindow& wo = original->map().window();
  for (int i = 0; i < 2000; ++i) {
    const map::Index3 c = wo.origin() + map::Index3((i * 7) % wo.size().x(),
                                                    (i * 13) % wo.size().y(),
                                                    (i * 3) % wo.size().z());
    ASSERT_EQ(r.map().State(c), original->map().State(c)) << c.transpose();
  }
  // The next cycle decides the same for both (a new stamp moves on).
  const double t = 0.6;
  VehicleState st = At(original->active_trajectory()->Position(
                           t - original->active_start_stamp_s()),
                       t);
  absl::StatusOr<StepResult> a = original->Step(nullptr, st);
  absl::StatusOr<StepResult> b = r.Step(nullptr, st);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->trajectory_id, b->trajectory_id);
  ASSERT_EQ(a->decisions.size(), b->decisions.size());
  for (size_t i = 0; i < a->decisions.size(); ++i) {
    EXPECT_EQ(a->decisions[i].kind, b->decisions[i].kind);
    EXPECT_EQ(a->decisions[i].detail, b->decisions[i].detail);
  }
  for (double u = 0.0; u <= a->trajectory.Duration(); u += 0.05) {
    ASSERT_EQ(a->trajectory.Position(u), b->trajectory.Position(u)) << u;
  }
  // Stamps keep going forward only, also after a restore.
  EXPECT_EQ(r.Step(nullptr, At(st.p, 0.2)).status().code(),
            absl::StatusCode::kFailedPrecondition);
}

TEST(VehicleSessionTest, RestoreRejectsInconsistentSnapshots) {
  std::unique_ptr<VehicleSession> s = MidFlight();
  SessionSnapshot snap = s->Snapshot();
  snap.next_trajectory_id = snap.active->id;  // id not below next
  EXPECT_EQ(VehicleSession::Restore(s->config(),
                                    map::OccupancyMap(s->config().map), snap)
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
  map::OccupancyMapConfig other = s->config().map;
  other.inflation_radius_m += 0.1;
  EXPECT_EQ(VehicleSession::Restore(s->config(), map::OccupancyMap(other),
                                    s->Snapshot())
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(VehicleSessionTest, ReconfigureKeepsTheMapSectionFixed) {
  std::unique_ptr<VehicleSession> s = MidFlight();
  const uint64_t id = s->active_id();
  SessionConfig c = s->config();
  c.occlusion.curvature_threshold_per_m = 0.5;
  c.history_limit = 2;
  ASSERT_TRUE(s->Reconfigure(c).ok());
  EXPECT_EQ(s->config().occlusion.curvature_threshold_per_m, 0.5);
  EXPECT_LE(s->history().size(), 2u);
  EXPECT_EQ(s->active_id(), id);
  EXPECT_FALSE(s->candidates().has_value());
  // The map section cannot change; a bad value changes nothing.
  SessionConfig m = s->config();
  m.map.resolution_m = 0.2;
  EXPECT_EQ(s->Reconfigure(m).code(), absl::StatusCode::kFailedPrecondition);
  SessionConfig bad = s->config();
  bad.occlusion.t_m_s = -1.0;
  EXPECT_EQ(s->Reconfigure(bad).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(s->config().occlusion.t_m_s, SessionConfig{}.occlusion.t_m_s);
  // Conservative mode turns unknown cells into obstacles for the planner.
  SessionConfig cons = s->config();
  cons.mode = PlannerMode::kConservative;
  ASSERT_TRUE(s->Reconfigure(cons).ok());
  EXPECT_TRUE(s->config().planner.astar.unknown_is_occupied);
}

TEST(VehicleSessionTest, GoalOutsideTheBoundsIsOutOfRange) {
  std::unique_ptr<VehicleSession> s = MidFlight();
  const uint64_t id = s->active_id();
  // WallWorldConfig bounds: x in [-2, 12].
  EXPECT_EQ(s->PlanInitial(At(Vector3d(0, 0, 1), 1.0), Vector3d(13, 0, 1))
                .status()
                .code(),
            absl::StatusCode::kOutOfRange);
  EXPECT_EQ(s->active_id(), id);
}

TEST(VehicleSessionTest, ReplaceMapAndMapStampsGoForward) {
  std::unique_ptr<VehicleSession> s = MidFlight();
  std::vector<Eigen::Vector3f> points = {{5.f, 0.f, 1.f}};
  PointCloudFrame frame{&points, Vector3d(4, 0, 1)};
  ASSERT_TRUE(s->UpdateMap(frame, 1.0).ok());
  const uint64_t revision = s->map().revision();
  EXPECT_EQ(s->UpdateMap(frame, 0.9).status().code(),
            absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(s->map().revision(), revision);
  EXPECT_TRUE(s->UpdateMap(frame, 1.0).ok());  // equal stamps are fine
  // A map of another configuration is refused; a fresh one replaces.
  map::OccupancyMapConfig other = s->config().map;
  other.resolution_m = 0.2;
  EXPECT_EQ(s->ReplaceMap(map::OccupancyMap(other)).code(),
            absl::StatusCode::kInvalidArgument);
  const uint64_t before_replace = s->map().revision();
  ASSERT_TRUE(s->ReplaceMap(map::OccupancyMap(s->config().map)).ok());
  EXPECT_GT(s->map().revision(), before_replace);
  EXPECT_EQ(s->map().State(Vector3d(3.1, 0, 1)), map::CellState::kUnknown);
  EXPECT_FALSE(s->candidates().has_value());
  EXPECT_TRUE(s->has_active());
}

// --- Blind motion (core/occlusion/blind_motion.h) ---------------------------

// Known free ahead of a camera at (1, 0, 1) facing +x (x in [0, 6]),
// unknown behind it; the goal 5 m behind the camera.
constexpr double kBlindPi = 3.14159265358979323846;
const Vector3d kBlindStart(1.0, 0.0, 1.025);
const Vector3d kBlindGoal(-4.0, 0.0, 1.025);

std::unique_ptr<VehicleSession> BlindSession(SessionConfig c) {
  c.map.bounds_m = AlignedBox3d(Vector3d(-6, -4, 0), Vector3d(8, 4, 3));
  auto s = VehicleSession::Create(c);
  EXPECT_TRUE(s.ok()) << s.status();
  if (!s.ok()) return nullptr;
  map::OccupancyMap& m = (*s)->mutable_map();
  m.MoveWindowTo(kBlindStart, /*force=*/true);
  m.SetRegion(AlignedBox3d(Vector3d(0, -3, 0.2), Vector3d(6, 3, 2.5)),
              map::CellState::kFree);
  return *std::move(s);
}

double PeakSpeed(const trajectory::Trajectory& t) {
  double v = 0.0;
  for (double u = 0.0; u <= t.Duration(); u += 0.01) {
    v = std::max(v, t.Velocity(u).norm());
  }
  return v;
}

VehicleState Facing(const Vector3d& p, double yaw_rad, double stamp) {
  VehicleState s = At(p, stamp);
  s.yaw_rad = yaw_rad;
  return s;
}

TEST(VehicleSessionTest, APlanBehindTheCameraIsCappedUntilItCanSee) {
  SessionConfig c;
  c.initial_planner = InitialPlannerKind::kGuided;
  std::unique_ptr<VehicleSession> s = BlindSession(c);
  ASSERT_NE(s, nullptr);
  ASSERT_TRUE(s->PlanInitial(Facing(kBlindStart, 0.0, 0.0), kBlindGoal).ok());
  // The entry is x < 0, 1 m behind and 135 deg outside the half field of
  // view: the camera can see it at t_see = 1/30 + 0.75 s (180 deg/s). The
  // plan must then still brake to rest 0.25 m (the inflation radius) short
  // of it (blind_motion.h), and reach it no earlier.
  const double t_see = c.blind_motion.perception_delay_s + 0.75;
  const double a = c.planner.max_accel_mps2;
  ASSERT_NE(s->active_trajectory(), nullptr);
  const trajectory::Trajectory& plan = *s->active_trajectory();
  const double room_m = plan.Position(t_see).x() - c.map.inflation_radius_m;
  const double v_see = plan.Velocity(t_see).norm();
  EXPECT_GE(room_m, v_see * v_see / (2.0 * a)) << s->history().back().detail;
  EXPECT_LT(PeakSpeed(plan), 1.5);
  EXPECT_NE(s->history().back().detail.find("blind space"), std::string::npos)
      << s->history().back().detail;
  // Before t_see the cycle keeps the capped plan; at t_see (the camera has
  // turned) it replans, now at full speed: the entry is in view.
  const trajectory::PiecewiseTrajectory capped = *s->active_trajectory();
  const uint64_t capped_id = s->active_id();
  auto before = s->Step(nullptr, Facing(capped.Position(0.5 * t_see),
                                        0.5 * kBlindPi, 0.5 * t_see));
  ASSERT_TRUE(before.ok()) << before.status();
  EXPECT_EQ(s->active_id(), capped_id);
  auto after = s->Step(
      nullptr, Facing(capped.Position(t_see + 0.01), kBlindPi, t_see + 0.01));
  ASSERT_TRUE(after.ok()) << after.status();
  EXPECT_NE(s->active_id(), capped_id);
  bool periodic = false;
  for (const DecisionRecord& r : after->decisions) {
    periodic = periodic || r.kind == DecisionKind::kReplanPeriodic;
  }
  EXPECT_TRUE(periodic);
  EXPECT_GT(PeakSpeed(*s->active_trajectory()), 2.0);
}

TEST(VehicleSessionTest, BlindMotionNeedsTheYawTheRuleAndTheGuidedPlanner) {
  SessionConfig c;
  c.initial_planner = InitialPlannerKind::kGuided;
  {
    // No yaw reported: no bearing, no cap.
    std::unique_ptr<VehicleSession> s = BlindSession(c);
    ASSERT_TRUE(s->PlanInitial(At(kBlindStart, 0.0), kBlindGoal).ok());
    EXPECT_GT(PeakSpeed(*s->active_trajectory()), 2.0);
  }
  {
    SessionConfig off = c;
    off.blind_motion.enabled = false;
    std::unique_ptr<VehicleSession> s = BlindSession(off);
    ASSERT_TRUE(s->PlanInitial(Facing(kBlindStart, 0.0, 0.0), kBlindGoal).ok());
    EXPECT_GT(PeakSpeed(*s->active_trajectory()), 2.0);
  }
  {
    // Facing the goal: the unknown is in view.
    std::unique_ptr<VehicleSession> s = BlindSession(c);
    ASSERT_TRUE(
        s->PlanInitial(Facing(kBlindStart, kBlindPi, 0.0), kBlindGoal).ok());
    EXPECT_GT(PeakSpeed(*s->active_trajectory()), 2.0);
  }
  {
    // Reconfigured from guided to EGO: the EGO plan, uncapped, as a session
    // created on EGO makes it (the guided planner it had is gone).
    SessionConfig ego = c;
    ego.initial_planner = InitialPlannerKind::kEgo;
    std::unique_ptr<VehicleSession> s = BlindSession(c);
    ego.map = s->config().map;  // the map section is fixed
    ASSERT_TRUE(s->Reconfigure(ego).ok());
    std::unique_ptr<VehicleSession> fresh = BlindSession(ego);
    ASSERT_TRUE(s->PlanInitial(Facing(kBlindStart, 0.0, 0.0), kBlindGoal).ok());
    ASSERT_TRUE(
        fresh->PlanInitial(Facing(kBlindStart, 0.0, 0.0), kBlindGoal).ok());
    EXPECT_EQ(s->history().back().detail.find("blind space"), std::string::npos)
        << s->history().back().detail;
    const trajectory::Trajectory& a = *s->active_trajectory();
    const trajectory::Trajectory& b = *fresh->active_trajectory();
    ASSERT_EQ(a.Duration(), b.Duration());
    for (double t = 0.0; t <= a.Duration(); t += 0.05) {
      EXPECT_EQ(a.Position(t), b.Position(t)) << t;
    }
  }
}

// An optimistic session on the guided planner whose map bounds are `bounds`,
// all known free, the window centred at `window_centre`.
absl::StatusOr<std::unique_ptr<VehicleSession>> OptimisticInFreeBounds(
    const AlignedBox3d& bounds, const Vector3d& window_centre) {
  SessionConfig c;
  c.mode = PlannerMode::kOptimistic;
  c.initial_planner = InitialPlannerKind::kGuided;
  c.map.bounds_m = bounds;
  auto created = VehicleSession::Create(c);
  if (!created.ok()) return created.status();
  map::OccupancyMap& m = (*created)->mutable_map();
  m.MoveWindowTo(window_centre, /*force=*/true);
  m.SetRegion(bounds, map::CellState::kFree);
  return created;
}

// A vehicle at 4 m/s 1.8 m short of a wall that closes the whole flyable
// cross-section: no plan avoids it (braking takes 2 m), so the cycle
// brakes (EMERGENCY_STOP). The next cycles' replans fail too; the stop
// already braking is kept, not planned again from its own state (which
// would restart its deceleration ramp).
TEST(VehicleSessionTest, AnEmergencyStopInProgressIsKept) {
  auto created = OptimisticInFreeBounds(
      AlignedBox3d(Vector3d(-1, -1.5, 0), Vector3d(8, 1.5, 3)),
      Vector3d(0.5, 0, 1));
  ASSERT_TRUE(created.ok()) << created.status();
  VehicleSession& s = **created;
  const SessionConfig& c = s.config();
  map::OccupancyMap& m = s.mutable_map();
  VehicleState start = At(Vector3d(0.5, 0, 1.025), 0.0);
  start.v = Vector3d(4, 0, 0);
  ASSERT_TRUE(s.PlanInitial(start, Vector3d(7, 0, 1.025)).ok());
  m.SetRegion(AlignedBox3d(Vector3d(2.3, -1.5, 0), Vector3d(2.5, 1.5, 3)),
              map::CellState::kOccupied);
  auto first = s.Step(nullptr, On(*s.active_trajectory(), 0.01, 0.01));
  ASSERT_TRUE(first.ok()) << first.status();
  ASSERT_EQ(s.counters().emergency_stops, 1);
  // The stop is within the vehicle's limit: a constant deceleration of at
  // most a_max against the velocity, ending at rest |v| T / 2 ahead.
  {
    const auto& stop = *s.active_trajectory();
    const double T = stop.Duration();
    const Vector3d v0 = stop.Velocity(0.0);
    ASSERT_GT(v0.norm(), 3.0);
    const double a_max = c.planner.max_accel_mps2;
    for (double t = 0.0; t <= T; t += 0.01) {
      const Vector3d a = stop.Acceleration(t);
      EXPECT_LE(a.norm(), a_max * (1.0 + 1e-9)) << "t=" << t;
      EXPECT_NEAR(a.dot(v0.normalized()), -v0.norm() / T, 1e-9) << "t=" << t;
    }
    EXPECT_LT(stop.Velocity(T).norm(), 1e-9);
    EXPECT_LT((stop.Position(T) - stop.Position(0.0) - 0.5 * T * v0).norm(),
              1e-9);
  }
  const uint64_t stop_id = s.active_id();
  const double stop_start_s = s.active_start_stamp_s();
  for (double t = 0.05; t < 0.3; t += 0.033) {
    SCOPED_TRACE(t);
    auto step =
        s.Step(nullptr, On(*s.active_trajectory(), t - stop_start_s, t));
    ASSERT_TRUE(step.ok()) << step.status();
    EXPECT_EQ(s.active_id(), stop_id);
  }
  EXPECT_EQ(s.counters().emergency_stops, 1);
  EXPECT_GE(s.counters().replan_failures, 2);
}

// A vehicle at rest inside a wall's inflation (an emergency stop can end
// there) flies the plan that leaves it: the cycle's collision check lets a
// trajectory from inside inflation leave (docs/ALGORITHM-NOTES.md, "A start
// inside inflation may only leave it"), so the plan is kept, cycle after
// cycle, and never comes nearer the wall than it started. Before, the
// check found a collision at the current point every cycle: each cycle
// replaced the plan with a new one from the same spot, never flown.
TEST(VehicleSessionTest, AVehicleInsideInflationFliesThePlanThatLeavesIt) {
  auto created = OptimisticInFreeBounds(
      AlignedBox3d(Vector3d(-2, -2, 0), Vector3d(4, 2, 3)), Vector3d(1, 0, 1));
  ASSERT_TRUE(created.ok()) << created.status();
  VehicleSession& s = **created;
  map::OccupancyMap& m = s.mutable_map();
  m.SetRegion(AlignedBox3d(Vector3d(3.0, -2, 0), Vector3d(3.2, 2, 3)),
              map::CellState::kOccupied);
  const Vector3d start(2.85, 0.05, 1.05);  // 0.2 m from the wall's cells
  ASSERT_TRUE(m.IsInflatedOccupied(start));
  const double floor_m = m.EscapeFloorM(start);
  ASSERT_TRUE(s.PlanInitial(At(start, 0.0), Vector3d(-1, 0.05, 1.05)).ok());
  const uint64_t plan_id = s.active_id();
  for (double t = 0.033; t < 0.4; t += 0.033) {
    SCOPED_TRACE(t);
    auto step = s.Step(nullptr, On(*s.active_trajectory(), t, t));
    ASSERT_TRUE(step.ok()) << step.status();
    EXPECT_EQ(s.active_id(), plan_id);
  }
  EXPECT_EQ(s.counters().replans, 0);
  EXPECT_EQ(s.counters().emergency_stops, 0);
  const trajectory::Trajectory& plan = *s.active_trajectory();
  for (double t = 0.0; t <= plan.Duration(); t += 0.01) {
    const Vector3d p = plan.Position(t);
    if (m.IsInflatedOccupied(p)) {
      EXPECT_GE(m.OccupiedDistanceInReachM(p), floor_m) << "t=" << t;
    }
  }
  EXPECT_FALSE(m.IsInflatedOccupied(plan.Position(0.4)));
}

}  // namespace
}  // namespace blindspot::session
