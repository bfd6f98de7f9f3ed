#include "server/persistence.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <octomap/OcTree.h>
#include <signal.h>
#include <stdlib.h>
#include <sys/resource.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <map>
#include <set>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#include "absl/strings/match.h"
#include "absl/time/clock.h"
#include "convert/convert.h"
#include "google/protobuf/util/json_util.h"
#include "google/protobuf/util/message_differencer.h"
#include "tests/session/wall_world.h"

namespace blindspot::server {

// The wire conversions (convert/convert.h).
using convert::FrameLimits;
using convert::OwnedSensorFrame;
using convert::ToProto;
using convert::ToSensorFrame;
namespace {

namespace fs = std::filesystem;
using Eigen::AlignedBox3d;
using Eigen::Vector3d;
using session::PlannerMode;
using session::SessionSnapshot;
using session::StepResult;
using session::VehicleSession;
using session::VehicleState;
using ::testing::HasSubstr;

// ------------------------------------------------------------------ helpers

class PersistenceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string pattern = ::testing::TempDir();
    if (pattern.empty() || pattern.back() != '/') pattern += '/';
    pattern += "persistence_XXXXXX";
    ASSERT_NE(mkdtemp(pattern.data()), nullptr);
    root_ = pattern;
    data_dir_ = root_ + "/data";
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(root_, ec);
  }

  std::unique_ptr<VehicleStore> OpenStore() {
    absl::StatusOr<std::unique_ptr<VehicleStore>> store =
        VehicleStore::Open(data_dir_);
    EXPECT_TRUE(store.ok()) << store.status();
    return store.ok() ? *std::move(store) : nullptr;
  }

  // A restart: the store closed, a new one opened, everything loaded.
  std::vector<StoredVehicle> Reload(std::unique_ptr<VehicleStore>* store,
                                    std::vector<std::string>* warnings) {
    store->reset();
    *store = OpenStore();
    if (*store == nullptr) return {};
    absl::StatusOr<std::vector<StoredVehicle>> loaded =
        (*store)->LoadAll(session::SessionConfig{}, warnings);
    EXPECT_TRUE(loaded.ok()) << loaded.status();
    return loaded.ok() ? *std::move(loaded) : std::vector<StoredVehicle>{};
  }

  // Saves `session` as `id` in a fresh store, reopens it and loads it
  // back: the one vehicle's session (null, with a failure, otherwise).
  std::unique_ptr<VehicleSession> SaveAndReloadOne(const std::string& id,
                                                   VehicleSession& session) {
    std::unique_ptr<VehicleStore> store = OpenStore();
    EXPECT_NE(store, nullptr);
    if (store == nullptr) return nullptr;
    const absl::Status saved = store->Save(id, session);
    EXPECT_TRUE(saved.ok()) << saved;
    std::vector<std::string> warnings;
    std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
    EXPECT_THAT(warnings, ::testing::IsEmpty());
    EXPECT_EQ(loaded.size(), 1u);
    if (loaded.size() != 1u) return nullptr;
    return std::move(loaded[0].session);
  }

  std::string root_;
  std::string data_dir_;
};

VehicleState At(const Vector3d& p, double stamp) {
  VehicleState s;
  s.p = p;
  s.stamp_s = stamp;
  return s;
}

// The state of a vehicle flying its active trajectory exactly, at a stamp.
VehicleState OnActive(const VehicleSession& s, double stamp) {
  const trajectory::PiecewiseTrajectory& traj = *s.active_trajectory();
  const double t = stamp - s.active_start_stamp_s();
  VehicleState st = At(traj.Position(t), stamp);
  st.v = traj.Velocity(t);
  st.a = traj.Acceleration(t);
  return st;
}

// Points on the face of a box nearest to a sensor at smaller x.
std::vector<Eigen::Vector3f> FacePoints(const AlignedBox3d& box, double step) {
  std::vector<Eigen::Vector3f> points;
  for (double y = box.min().y(); y <= box.max().y() + 1e-9; y += step) {
    for (double z = box.min().z(); z <= box.max().z() + 1e-9; z += step) {
      points.emplace_back(box.min().x() + 0.01, y, z);
    }
  }
  return points;
}

// A hidden box beside the wall (seen through the sensor in later cycles).
const AlignedBox3d kHiddenBox(Vector3d(3.4, 2.6, 0.2), Vector3d(3.6, 6.0, 2.5));

// A vehicle in the middle of a flight in the wall world: planned, a few
// cycles flown, some of them with a point cloud fused (so the map holds
// cells fused by the sensor, not only seeded ones).
std::unique_ptr<VehicleSession> MidFlight(PlannerMode mode) {
  absl::StatusOr<std::unique_ptr<VehicleSession>> created =
      VehicleSession::Create(testing::WallWorldConfig(mode));
  EXPECT_TRUE(created.ok()) << created.status();
  if (!created.ok()) return nullptr;
  std::unique_ptr<VehicleSession> s = *std::move(created);
  testing::SeedWallWorld(&s->mutable_map());
  absl::StatusOr<session::PlanResult> plan =
      s->PlanInitial(At(Vector3d(0, 0, 1), 0.0), Vector3d(8, 0, 1));
  EXPECT_TRUE(plan.ok()) << plan.status();
  if (!plan.ok()) return nullptr;
  const std::vector<Eigen::Vector3f> points = FacePoints(kHiddenBox, 0.1);
  for (int k = 1; k <= 5; ++k) {
    const VehicleState st = OnActive(*s, 0.1 * k);
    session::SensorFrame frame = session::PointCloudFrame{&points, st.p};
    absl::StatusOr<StepResult> step =
        s->Step(k % 2 == 0 ? &frame : nullptr, st);
    EXPECT_TRUE(step.ok()) << step.status();
  }
  return s;
}

std::vector<std::string> ListDir(const std::string& dir) {
  std::vector<std::string> names;
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end;
       it.increment(ec)) {
    names.push_back(it->path().filename().string());
  }
  std::sort(names.begin(), names.end());
  return names;
}

// The one committed file of a kind ("map." + ".ot", "config." + ".json").
std::string FindFile(const std::string& dir, const std::string& prefix,
                     const std::string& suffix) {
  std::string found;
  for (const std::string& name : ListDir(dir)) {
    if (absl::StartsWith(name, prefix) && absl::EndsWith(name, suffix)) {
      EXPECT_TRUE(found.empty()) << "two files " << found << ", " << name;
      found = name;
    }
  }
  EXPECT_FALSE(found.empty())
      << "no " << prefix << "*" << suffix << " in " << dir;
  return dir + "/" + found;
}

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

void WriteFile(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  ASSERT_TRUE(out.good()) << path;
}

// FNV-1a 64 as specified (offset basis 0xcbf29ce484222325, prime
// 0x100000001b3), to rewrite state.pb files the way a valid save would.
uint64_t Fnv1a64(const std::string& bytes) {
  uint64_t hash = 0xcbf29ce484222325ull;
  for (const char c : bytes) {
    hash = (hash ^ static_cast<unsigned char>(c)) * 0x100000001b3ull;
  }
  return hash;
}

// Applies `edit` to the snapshot in dir/state.pb and writes it back with a
// valid checksum.
void RewriteState(const std::string& dir,
                  const std::function<void(persist::VehicleSnapshot*)>& edit) {
  persist::StateFile state;
  ASSERT_TRUE(state.ParseFromString(ReadFile(dir + "/state.pb")));
  persist::VehicleSnapshot snapshot;
  ASSERT_TRUE(snapshot.ParseFromString(state.snapshot()));
  edit(&snapshot);
  state.set_snapshot(snapshot.SerializeAsString());
  state.set_snapshot_fnv1a64(Fnv1a64(state.snapshot()));
  WriteFile(dir + "/state.pb", state.SerializeAsString());
}

// ------------------------------------------------------------ comparisons

void ExpectSameTrajectory(const trajectory::PiecewiseTrajectory& a,
                          const trajectory::PiecewiseTrajectory& b) {
  ASSERT_EQ(a.num_segments(), b.num_segments());
  EXPECT_EQ(a.Duration(), b.Duration());
  for (int i = 0; i < a.num_segments(); ++i) {
    EXPECT_EQ(a.segment_start(i), b.segment_start(i)) << "segment " << i;
    EXPECT_EQ(a.segment(i).index(), b.segment(i).index()) << "segment " << i;
  }
  // Bit-identical at many times, past the end too.
  const int n = 400;
  for (int k = 0; k <= n + 20; ++k) {
    const double t = a.Duration() * k / n;
    ASSERT_EQ(a.Position(t), b.Position(t)) << "t=" << t;
    ASSERT_EQ(a.Velocity(t), b.Velocity(t)) << "t=" << t;
    ASSERT_EQ(a.Acceleration(t), b.Acceleration(t)) << "t=" << t;
  }
}

void ExpectSameCounters(const session::SessionCounters& a,
                        const session::SessionCounters& b) {
  EXPECT_EQ(a.plans, b.plans);
  EXPECT_EQ(a.replans, b.replans);
  EXPECT_EQ(a.replan_failures, b.replan_failures);
  EXPECT_EQ(a.emergency_stops, b.emergency_stops);
  EXPECT_EQ(a.partial_occlusions, b.partial_occlusions);
  EXPECT_EQ(a.full_occlusions, b.full_occlusions);
  EXPECT_EQ(a.cannot_stop_before_unknown, b.cannot_stop_before_unknown);
  EXPECT_EQ(a.switches, b.switches);
  EXPECT_EQ(a.discards, b.discards);
  EXPECT_EQ(a.no_candidate_fallbacks, b.no_candidate_fallbacks);
}

void ExpectSameCandidates(const occlusion::CandidateSet& a,
                          const occlusion::CandidateSet& b) {
  EXPECT_EQ(a.created_for, b.created_for);
  EXPECT_EQ(a.rules, b.rules);
  EXPECT_EQ(a.t_e, b.t_e);
  EXPECT_EQ(a.p_e, b.p_e);
  EXPECT_EQ(a.v_e, b.v_e);
  EXPECT_EQ(a.p_unk, b.p_unk);
  EXPECT_EQ(a.heading_rad, b.heading_rad);
  EXPECT_EQ(a.v_exp.has_value(), b.v_exp.has_value());
  ASSERT_EQ(a.candidates.size(), b.candidates.size());
  for (size_t i = 0; i < a.candidates.size(); ++i) {
    const occlusion::Candidate& ca = a.candidates[i];
    const occlusion::Candidate& cb = b.candidates[i];
    EXPECT_EQ(ca.state, cb.state) << i;
    EXPECT_EQ(ca.drop_reason, cb.drop_reason) << i;
    EXPECT_EQ(ca.score.total, cb.score.total) << i;
    EXPECT_EQ(ca.duration_s, cb.duration_s) << i;
    for (double t = 0; t <= ca.duration_s; t += ca.duration_s / 10) {
      EXPECT_EQ(ca.polynomial.Position(t), cb.polynomial.Position(t)) << i;
    }
  }
}

// Everything Snapshot() reports, except the map revision the candidates
// were evaluated at (the revision restarts): whether each set is current
// for its own map must agree.
void ExpectSameSession(const VehicleSession& a, const VehicleSession& b) {
  const SessionSnapshot sa = a.Snapshot();
  const SessionSnapshot sb = b.Snapshot();
  ASSERT_EQ(sa.active.has_value(), sb.active.has_value());
  if (sa.active) {
    ExpectSameTrajectory(sa.active->trajectory, sb.active->trajectory);
    EXPECT_EQ(sa.active->start_stamp_s, sb.active->start_stamp_s);
    EXPECT_EQ(sa.active->id, sb.active->id);
    EXPECT_EQ(sa.active->local_goal, sb.active->local_goal);
    EXPECT_EQ(sa.active->planned_from, sb.active->planned_from);
  }
  ASSERT_EQ(sa.candidates.has_value(), sb.candidates.has_value());
  if (sa.candidates) {
    ExpectSameCandidates(*sa.candidates, *sb.candidates);
    EXPECT_EQ(sa.candidates->evaluated_revision == a.map().revision(),
              sb.candidates->evaluated_revision == b.map().revision());
  }
  EXPECT_EQ(sa.goal, sb.goal);
  EXPECT_EQ(sa.last_stamp_s, sb.last_stamp_s);
  EXPECT_EQ(sa.last_map_stamp_s, sb.last_map_stamp_s);
  EXPECT_EQ(sa.last_position, sb.last_position);
  EXPECT_EQ(sa.next_trajectory_id, sb.next_trajectory_id);
  EXPECT_EQ(sa.goal_reached, sb.goal_reached);
  ExpectSameCounters(sa.counters, sb.counters);
  EXPECT_EQ(sa.window_origin, sb.window_origin);
  if (sa.active) {
    EXPECT_EQ(sa.active->emergency_hold, sb.active->emergency_hold);
    EXPECT_EQ(sa.active->blind_release_local_s,
              sb.active->blind_release_local_s);
    EXPECT_EQ(sa.active->emergency_stop, sb.active->emergency_stop);
    EXPECT_EQ(sa.active->unoptimized_fallback, sb.active->unoptimized_fallback);
  }
  EXPECT_EQ(sa.last_collision_check_stamp_s, sb.last_collision_check_stamp_s);
  EXPECT_EQ(sa.ego_replan_pending, sb.ego_replan_pending);
  ASSERT_EQ(sa.ego_planner.has_value(), sb.ego_planner.has_value());
  if (sa.ego_planner) {
    const initial::EgoPlannerState& ea = *sa.ego_planner;
    const initial::EgoPlannerState& eb = *sb.ego_planner;
    EXPECT_EQ(ea.has_reference, eb.has_reference);
    EXPECT_EQ(ea.reference_start.p, eb.reference_start.p);
    EXPECT_EQ(ea.reference_start.v, eb.reference_start.v);
    EXPECT_EQ(ea.goal, eb.goal);
    EXPECT_EQ(ea.last_progress_time_s, eb.last_progress_time_s);
    EXPECT_EQ(ea.local_target.p, eb.local_target.p);
    EXPECT_EQ(ea.local_target.v, eb.local_target.v);
    EXPECT_EQ(ea.local_target.is_final_goal, eb.local_target.is_final_goal);
    EXPECT_EQ(ea.have_new_target, eb.have_new_target);
    EXPECT_EQ(ea.continuous_failures, eb.continuous_failures);
    EXPECT_EQ(ea.rng_state, eb.rng_state);
    ASSERT_EQ(ea.previous.has_value(), eb.previous.has_value());
    if (ea.previous) {
      ASSERT_EQ(ea.previous->Duration(), eb.previous->Duration());
      for (double t = 0.0; t <= ea.previous->Duration(); t += 0.05) {
        EXPECT_EQ(ea.previous->Position(t), eb.previous->Position(t)) << t;
      }
    }
  }
}

// The finest-level cells of an octree's known leaves, with their state.
std::set<std::tuple<int, int, int, bool>> KnownCells(
    const octomap::OcTree& tree) {
  std::set<std::tuple<int, int, int, bool>> cells;
  const double res = tree.getResolution();
  for (auto it = tree.begin_leafs(); it != tree.end_leafs(); ++it) {
    const bool occupied = tree.isNodeOccupied(*it);
    const int n = static_cast<int>(std::lround(it.getSize() / res));
    const octomap::point3d c = it.getCoordinate();
    const double half = it.getSize() / 2;
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) {
        for (int k = 0; k < n; ++k) {
          const octomap::OcTreeKey key = tree.coordToKey(
              c.x() - half + (i + 0.5) * res, c.y() - half + (j + 0.5) * res,
              c.z() - half + (k + 0.5) * res);
          cells.emplace(key[0], key[1], key[2], occupied);
        }
      }
    }
  }
  return cells;
}

// Cell by cell: every window cell's state and inflated occupancy, and the
// octree's known cells (occupied and free).
void ExpectSameMap(VehicleSession& a, VehicleSession& b) {
  const map::LocalWindow& wa = a.map().window();
  const map::LocalWindow& wb = b.map().window();
  ASSERT_EQ(wa.origin(), wb.origin());
  ASSERT_EQ(wa.size(), wb.size());
  int64_t state_mismatches = 0, inflated_mismatches = 0, occupied = 0;
  for (int z = 0; z < wa.size().z(); ++z) {
    for (int y = 0; y < wa.size().y(); ++y) {
      for (int x = 0; x < wa.size().x(); ++x) {
        const map::Index3 g = wa.origin() + map::Index3(x, y, z);
        const map::CellState sa = a.map().State(g);
        if (sa == map::CellState::kOccupied) ++occupied;
        if (sa != b.map().State(g)) ++state_mismatches;
        if (a.map().IsInflatedOccupied(g) != b.map().IsInflatedOccupied(g)) {
          ++inflated_mismatches;
        }
      }
    }
  }
  EXPECT_GT(occupied, 0);  // the comparison saw the wall
  EXPECT_EQ(state_mismatches, 0);
  EXPECT_EQ(inflated_mismatches, 0);
  const auto cells_a = KnownCells(a.mutable_map().octree());
  const auto cells_b = KnownCells(b.mutable_map().octree());
  EXPECT_GT(cells_a.size(), 1000u);
  EXPECT_TRUE(cells_a == cells_b) << cells_a.size() << " known cells before, "
                                  << cells_b.size() << " after";
}

void ExpectSameStep(const StepResult& a, const StepResult& b) {
  EXPECT_EQ(a.trajectory_id, b.trajectory_id);
  EXPECT_EQ(a.trajectory_start_stamp_s, b.trajectory_start_stamp_s);
  ExpectSameTrajectory(a.trajectory, b.trajectory);
  EXPECT_EQ(a.goal_reached, b.goal_reached);
  ASSERT_EQ(a.decisions.size(), b.decisions.size());
  for (size_t i = 0; i < a.decisions.size(); ++i) {
    EXPECT_EQ(a.decisions[i].kind, b.decisions[i].kind) << i;
    EXPECT_EQ(a.decisions[i].detail, b.decisions[i].detail) << i;
  }
  ASSERT_EQ(a.occlusion.has_value(), b.occlusion.has_value());
  if (a.occlusion) {
    EXPECT_EQ(a.occlusion->occlusion_class, b.occlusion->occlusion_class);
  }
  ASSERT_EQ(a.candidate_decision.has_value(), b.candidate_decision.has_value());
  if (a.candidate_decision) {
    EXPECT_EQ(a.candidate_decision->kind, b.candidate_decision->kind);
  }
  ASSERT_EQ(a.map_update.has_value(), b.map_update.has_value());
  if (a.map_update) {
    EXPECT_EQ(a.map_update->active_collision_stamp_s,
              b.map_update->active_collision_stamp_s);
  }
}

bool SameConfig(const v1::VehicleConfig& a, const v1::VehicleConfig& b) {
  return google::protobuf::util::MessageDifferencer::Equals(a, b);
}

// ------------------------------------------------------------------- tests

class RoundTripTest : public PersistenceTest,
                      public ::testing::WithParamInterface<PlannerMode> {};

TEST_P(RoundTripTest, MidFlightVehicleComesBackAndFliesOnTheSame) {
  std::unique_ptr<VehicleSession> original = MidFlight(GetParam());
  ASSERT_NE(original, nullptr);
  ASSERT_TRUE(original->has_active());
  if (GetParam() == PlannerMode::kFramework) {
    ASSERT_TRUE(original->candidates().has_value());  // the wall is FULL
  }
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("drone-1", *original).ok());

  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 1u);
  EXPECT_EQ(loaded[0].vehicle_id, "drone-1");
  ASSERT_NE(loaded[0].session, nullptr);
  VehicleSession& restored = *loaded[0].session;
  EXPECT_TRUE(SameConfig(loaded[0].config, ToProto(original->config())));
  EXPECT_TRUE(
      SameConfig(ToProto(restored.config()), ToProto(original->config())));
  EXPECT_EQ(restored.config().mode, GetParam());
  ExpectSameSession(*original, restored);
  ExpectSameMap(*original, restored);

  // The next cycles decide the same: one without data, one with a cloud of
  // the hidden box, one more without.
  const std::vector<Eigen::Vector3f> points = FacePoints(kHiddenBox, 0.1);
  for (int k = 6; k <= 8; ++k) {
    SCOPED_TRACE(k);
    const VehicleState st = OnActive(*original, 0.1 * k);
    session::SensorFrame frame = session::PointCloudFrame{&points, st.p};
    const session::SensorFrame* f = k == 7 ? &frame : nullptr;
    absl::StatusOr<StepResult> a = original->Step(f, st);
    absl::StatusOr<StepResult> b = restored.Step(f, st);
    ASSERT_TRUE(a.ok()) << a.status();
    ASSERT_TRUE(b.ok()) << b.status();
    ExpectSameStep(*a, *b);
  }
  ExpectSameSession(*original, restored);
  // Stamps keep going forward only, across the restart too.
  EXPECT_EQ(restored.Step(nullptr, At(Vector3d(0, 0, 1), 0.05)).status().code(),
            absl::StatusCode::kFailedPrecondition);
}

INSTANTIATE_TEST_SUITE_P(Modes, RoundTripTest,
                         ::testing::Values(PlannerMode::kFramework,
                                           PlannerMode::kOptimistic),
                         [](const ::testing::TestParamInfo<PlannerMode>& info) {
                           return std::string(
                               session::PlannerModeName(info.param));
                         });

// The ego initial planner's state (global reference, progress, previous
// trajectory, generator) and EGO's FSM state come back with the vehicle.
TEST_F(PersistenceTest, EgoVehicleComesBackWithItsPlannerState) {
  session::SessionConfig config;
  config.mode = PlannerMode::kOptimistic;
  config.initial_planner = session::InitialPlannerKind::kEgo;
  config.map.bounds_m = AlignedBox3d(Vector3d(-3, -6, 0), Vector3d(23, 6, 3));
  absl::StatusOr<std::unique_ptr<VehicleSession>> created =
      VehicleSession::Create(config);
  ASSERT_TRUE(created.ok()) << created.status();
  VehicleSession& original = **created;
  ASSERT_TRUE(
      original.PlanInitial(At(Vector3d(0, 0, 1), 0.0), Vector3d(20, 0, 1))
          .ok());
  for (int k = 1; k <= 25; ++k) {
    ASSERT_TRUE(original.Step(nullptr, OnActive(original, 0.1 * k)).ok());
  }
  ASSERT_GE(original.counters().replans, 1);  // a previous trajectory exists
  const SessionSnapshot snap = original.Snapshot();
  ASSERT_TRUE(snap.ego_planner.has_value());
  ASSERT_TRUE(snap.ego_planner->previous.has_value());
  EXPECT_GT(snap.ego_planner->last_progress_time_s, 0.0);

  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("ego-1", original).ok());
  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 1u);
  VehicleSession& restored = *loaded[0].session;
  EXPECT_EQ(restored.config().initial_planner,
            session::InitialPlannerKind::kEgo);
  ExpectSameSession(original, restored);
  for (int k = 26; k <= 40; ++k) {
    SCOPED_TRACE(k);
    const VehicleState st = OnActive(original, 0.1 * k);
    absl::StatusOr<StepResult> a = original.Step(nullptr, st);
    absl::StatusOr<StepResult> b = restored.Step(nullptr, st);
    ASSERT_TRUE(a.ok()) << a.status();
    ASSERT_TRUE(b.ok()) << b.status();
    ExpectSameStep(*a, *b);
  }
  ExpectSameSession(original, restored);
}

TEST_F(PersistenceTest, APlanCappedForBlindMotionComesBackCapped) {
  session::SessionConfig config;
  config.mode = PlannerMode::kFramework;
  config.initial_planner = session::InitialPlannerKind::kGuided;
  config.map.bounds_m = AlignedBox3d(Vector3d(-6, -4, 0), Vector3d(8, 4, 3));
  absl::StatusOr<std::unique_ptr<VehicleSession>> created =
      VehicleSession::Create(config);
  ASSERT_TRUE(created.ok()) << created.status();
  VehicleSession& original = **created;
  // Free ahead of a camera facing +x, unknown behind it, the goal behind:
  // the plan is capped until the camera has turned (blind_motion.h).
  original.mutable_map().MoveWindowTo(Vector3d(1, 0, 1), /*force=*/true);
  original.mutable_map().SetRegion(
      AlignedBox3d(Vector3d(0, -3, 0.2), Vector3d(6, 3, 2.5)),
      map::CellState::kFree);
  VehicleState start = At(Vector3d(1, 0, 1.025), 0.0);
  start.yaw_rad = 0.0;
  ASSERT_TRUE(original.PlanInitial(start, Vector3d(-4, 0, 1.025)).ok());
  const SessionSnapshot snap = original.Snapshot();
  ASSERT_TRUE(snap.active.has_value());
  ASSERT_TRUE(snap.active->blind_release_local_s.has_value());
  const double release_s = *snap.active->blind_release_local_s;

  std::unique_ptr<VehicleSession> reloaded =
      SaveAndReloadOne("blind-1", original);
  ASSERT_NE(reloaded, nullptr);
  VehicleSession& restored = *reloaded;
  ExpectSameSession(original, restored);
  // Both replan at the release, the same way.
  VehicleState st = OnActive(original, release_s + 0.01);
  st.yaw_rad = 3.14159265358979323846;
  absl::StatusOr<StepResult> a = original.Step(nullptr, st);
  absl::StatusOr<StepResult> b = restored.Step(nullptr, st);
  ASSERT_TRUE(a.ok()) << a.status();
  ASSERT_TRUE(b.ok()) << b.status();
  ExpectSameStep(*a, *b);
  EXPECT_FALSE(original.Snapshot().active->blind_release_local_s.has_value());
  ExpectSameSession(original, restored);
}

TEST_F(PersistenceTest, AnEmergencyStopComesBackAsOne) {
  // A vehicle at 4 m/s 1.8 m short of a wall across the whole flyable
  // cross-section brakes; restored, it keeps braking on the same stop.
  session::SessionConfig config;
  config.mode = PlannerMode::kOptimistic;
  config.initial_planner = session::InitialPlannerKind::kGuided;
  config.map.bounds_m =
      AlignedBox3d(Vector3d(-1, -1.5, 0), Vector3d(8, 1.5, 3));
  absl::StatusOr<std::unique_ptr<VehicleSession>> created =
      VehicleSession::Create(config);
  ASSERT_TRUE(created.ok()) << created.status();
  VehicleSession& original = **created;
  map::OccupancyMap& m = original.mutable_map();
  m.MoveWindowTo(Vector3d(0.5, 0, 1), /*force=*/true);
  m.SetRegion(AlignedBox3d(Vector3d(-1, -1.5, 0), Vector3d(8, 1.5, 3)),
              map::CellState::kFree);
  VehicleState start = At(Vector3d(0.5, 0, 1.025), 0.0);
  start.v = Vector3d(4, 0, 0);
  ASSERT_TRUE(original.PlanInitial(start, Vector3d(7, 0, 1.025)).ok());
  m.SetRegion(AlignedBox3d(Vector3d(2.3, -1.5, 0), Vector3d(2.5, 1.5, 3)),
              map::CellState::kOccupied);
  ASSERT_TRUE(original.Step(nullptr, OnActive(original, 0.01)).ok());
  ASSERT_EQ(original.counters().emergency_stops, 1);
  ASSERT_TRUE(original.Snapshot().active->emergency_stop);

  std::unique_ptr<VehicleSession> reloaded =
      SaveAndReloadOne("stop-1", original);
  ASSERT_NE(reloaded, nullptr);
  VehicleSession& restored = *reloaded;
  ExpectSameSession(original, restored);
  for (int k = 1; k <= 4; ++k) {
    SCOPED_TRACE(k);
    const VehicleState st = OnActive(original, 0.01 + 0.033 * k);
    absl::StatusOr<StepResult> a = original.Step(nullptr, st);
    absl::StatusOr<StepResult> b = restored.Step(nullptr, st);
    ASSERT_TRUE(a.ok()) << a.status();
    ASSERT_TRUE(b.ok()) << b.status();
    ExpectSameStep(*a, *b);
  }
  EXPECT_EQ(restored.counters().emergency_stops, 1);
  ExpectSameSession(original, restored);
}

TEST_F(PersistenceTest, AnUnoptimizedFallbackComesBackAsOne) {
  // The flag that keeps candidates off a fallback plan survives the store:
  // set on a restored session (a real fallback needs a map the optimizer
  // cannot clear), saved, reloaded.
  session::SessionConfig config;
  config.mode = PlannerMode::kFramework;
  config.initial_planner = session::InitialPlannerKind::kGuided;
  config.map.bounds_m = AlignedBox3d(Vector3d(-1, -3, 0), Vector3d(9, 3, 3));
  absl::StatusOr<std::unique_ptr<VehicleSession>> created =
      VehicleSession::Create(config);
  ASSERT_TRUE(created.ok()) << created.status();
  VehicleSession& planned = **created;
  planned.mutable_map().MoveWindowTo(Vector3d(1, 0, 1), /*force=*/true);
  planned.mutable_map().SetRegion(
      AlignedBox3d(Vector3d(-1, -3, 0.2), Vector3d(9, 3, 2.5)),
      map::CellState::kFree);
  ASSERT_TRUE(
      planned.PlanInitial(At(Vector3d(0, 0, 1.025), 0.0), Vector3d(7, 0, 1.025))
          .ok());
  SessionSnapshot snap = planned.Snapshot();
  ASSERT_TRUE(snap.active.has_value());
  snap.active->unoptimized_fallback = true;
  absl::StatusOr<std::string> bytes = planned.mutable_map().ToBtBytes();
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  absl::StatusOr<map::OccupancyMap> map =
      map::OccupancyMap::FromBtBytes(*bytes, config.map);
  ASSERT_TRUE(map.ok()) << map.status();
  absl::StatusOr<std::unique_ptr<VehicleSession>> original =
      VehicleSession::Restore(config, *std::move(map), snap);
  ASSERT_TRUE(original.ok()) << original.status();
  ASSERT_TRUE((*original)->Snapshot().active->unoptimized_fallback);

  std::unique_ptr<VehicleSession> reloaded =
      SaveAndReloadOne("fallback-1", **original);
  ASSERT_NE(reloaded, nullptr);
  EXPECT_TRUE(reloaded->Snapshot().active->unoptimized_fallback);
  ExpectSameSession(**original, *reloaded);
}

TEST_F(PersistenceTest, VehicleWithoutAPlanComesBackWithout) {
  session::SessionConfig config;
  config.mode = PlannerMode::kConservative;
  config.goal_tolerance_m = 0.75;
  absl::StatusOr<std::unique_ptr<VehicleSession>> s =
      VehicleSession::Create(config);
  ASSERT_TRUE(s.ok());
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("fresh", **s).ok());
  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 1u);
  VehicleSession& r = *loaded[0].session;
  EXPECT_FALSE(r.has_active());
  EXPECT_FALSE(r.goal().has_value());
  EXPECT_FALSE(r.candidates().has_value());
  EXPECT_EQ(r.config().mode, PlannerMode::kConservative);
  EXPECT_EQ(r.config().goal_tolerance_m, 0.75);
  EXPECT_EQ(r.Step(nullptr, At(Vector3d(0, 0, 1), 1.0)).status().code(),
            absl::StatusCode::kFailedPrecondition);
}

TEST_F(PersistenceTest, FilesAreAnOctomapOtAndTheConfigAsJson) {
  std::unique_ptr<VehicleSession> original = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(original, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("v", *original).ok());
  const std::string dir = store->VehicleDir("v");
  EXPECT_EQ(dir, data_dir_ + "/vehicles/v");

  // map.*.ot: what ToOtBytes gives (full probabilities), and OctoMap
  // reads it.
  const std::string map_path = FindFile(dir, "map.", ".ot");
  absl::StatusOr<std::string> ot = original->mutable_map().ToOtBytes();
  ASSERT_TRUE(ot.ok()) << ot.status();
  EXPECT_TRUE(ReadFile(map_path) == *ot);
  std::unique_ptr<octomap::AbstractOcTree> read(
      octomap::AbstractOcTree::read(map_path));
  auto* tree = dynamic_cast<octomap::OcTree*>(read.get());
  ASSERT_NE(tree, nullptr);
  EXPECT_GT(tree->getNumLeafNodes(), 0u);
  // A fresh vehicle's log: there, empty.
  EXPECT_EQ(fs::file_size(FindFile(dir, "log.", ".wal")), 0u);

  // config.*.json: protobuf JSON of the effective config.
  v1::VehicleConfig parsed;
  ASSERT_TRUE(google::protobuf::util::JsonStringToMessage(
                  ReadFile(FindFile(dir, "config.", ".json")), &parsed)
                  .ok());
  EXPECT_TRUE(SameConfig(parsed, ToProto(original->config())));
  EXPECT_TRUE(fs::exists(dir + "/state.pb"));
}

TEST_F(PersistenceTest, SavingAgainReplacesTheStateAndKeepsOneGeneration) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("v", *s).ok());
  const std::string first_map = FindFile(store->VehicleDir("v"), "map.", ".ot");
  // Fly on: new stamps, a cloud fused (the map changes), maybe a new plan.
  const std::vector<Eigen::Vector3f> points = FacePoints(
      AlignedBox3d(Vector3d(2.6, -1, 0.5), Vector3d(2.8, 1, 1.5)), 0.1);
  const VehicleState st = OnActive(*s, 0.7);
  session::SensorFrame frame = session::PointCloudFrame{&points, st.p};
  ASSERT_TRUE(s->Step(&frame, st).ok());
  ASSERT_TRUE(store->Save("v", *s).ok());

  const std::vector<std::string> files = ListDir(store->VehicleDir("v"));
  // state.pb, config, map, log, LEASE.
  ASSERT_EQ(files.size(), 5u) << ::testing::PrintToString(files);
  EXPECT_FALSE(fs::exists(first_map));  // the old generation is gone

  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 1u);
  EXPECT_EQ(loaded[0].session->Snapshot().last_stamp_s, 0.7);
  ExpectSameSession(*s, *loaded[0].session);
  ExpectSameMap(*s, *loaded[0].session);
}

TEST_F(PersistenceTest, RemoveDeletesTheVehicleAndStaleWritesAreRefused) {
  absl::StatusOr<std::unique_ptr<VehicleSession>> a =
      VehicleSession::Create(session::SessionConfig{});
  absl::StatusOr<std::unique_ptr<VehicleSession>> b =
      VehicleSession::Create(session::SessionConfig{});
  ASSERT_TRUE(a.ok() && b.ok());
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("a", **a).ok());
  ASSERT_TRUE(store->Save("b", **b).ok());

  ASSERT_TRUE(store->Remove("a").ok());
  EXPECT_FALSE(fs::exists(store->VehicleDir("a")));
  EXPECT_TRUE(store->Remove("a").ok());            // again: nothing to do
  EXPECT_TRUE(store->Remove("never-saved").ok());  // never had a directory
  EXPECT_THAT(ListDir(data_dir_ + "/vehicles"), ::testing::ElementsAre("b"));

  // A record captured before the vehicle was deleted is not written.
  absl::StatusOr<VehicleRecord> record = store->Capture("b", **b);
  ASSERT_TRUE(record.ok()) << record.status();
  EXPECT_EQ(record->vehicle_id(), "b");
  EXPECT_GT(record->size_bytes(), 0u);
  ASSERT_TRUE(store->Remove("b").ok());
  EXPECT_EQ(store->Write(*record).code(), absl::StatusCode::kAborted);
  EXPECT_FALSE(fs::exists(store->VehicleDir("b")));

  std::vector<std::string> warnings;
  EXPECT_TRUE(Reload(&store, &warnings).empty());
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  // The id can be used again.
  ASSERT_TRUE(store->Save("b", **b).ok());
  EXPECT_EQ(Reload(&store, &warnings).size(), 1u);
}

TEST_F(PersistenceTest, LoadAllOnAnEmptyDirectoryFindsNothing) {
  data_dir_ = root_ + "/not/yet/there";
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  EXPECT_TRUE(fs::is_directory(data_dir_ + "/vehicles"));
  std::vector<std::string> warnings;
  absl::StatusOr<std::vector<StoredVehicle>> loaded =
      store->LoadAll(session::SessionConfig{}, &warnings);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  EXPECT_TRUE(loaded->empty());
  EXPECT_TRUE(warnings.empty());
  // A null warnings vector is allowed.
  EXPECT_TRUE(store->LoadAll(session::SessionConfig{}, nullptr).ok());
}

TEST_F(PersistenceTest, DamagedVehiclesAreSkippedWithAWarningNamingThem) {
  std::unique_ptr<VehicleSession> flying = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(flying, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  for (const char* id : {"good", "short-map", "short-state", "flipped-map",
                         "flipped-state", "bad-json"}) {
    ASSERT_TRUE(store->Save(id, *flying).ok()) << id;
  }
  // Half a map; one byte of a map changed; a state.pb one byte short; one
  // byte of a state.pb changed; a config replaced by text that is not JSON
  // (caught by its checksum before the parser sees it).
  const std::string short_map =
      FindFile(store->VehicleDir("short-map"), "map.", ".ot");
  std::string bytes = ReadFile(short_map);
  WriteFile(short_map, bytes.substr(0, bytes.size() / 2));
  const std::string flipped_map =
      FindFile(store->VehicleDir("flipped-map"), "map.", ".ot");
  bytes = ReadFile(flipped_map);
  bytes[bytes.size() / 2] ^= 0x10;
  WriteFile(flipped_map, bytes);
  const std::string short_state =
      store->VehicleDir("short-state") + "/state.pb";
  bytes = ReadFile(short_state);
  WriteFile(short_state, bytes.substr(0, bytes.size() - 1));
  const std::string flipped_state =
      store->VehicleDir("flipped-state") + "/state.pb";
  bytes = ReadFile(flipped_state);
  bytes[bytes.size() / 3] ^= 0x01;
  WriteFile(flipped_state, bytes);
  const std::string bad_json =
      FindFile(store->VehicleDir("bad-json"), "config.", ".json");
  WriteFile(bad_json, "{ not json");
  // A directory whose first save never got to state.pb.
  fs::create_directories(data_dir_ + "/vehicles/unfinished");
  WriteFile(data_dir_ + "/vehicles/unfinished/map.1.bt", "partial");

  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  ASSERT_EQ(loaded.size(), 1u);
  EXPECT_EQ(loaded[0].vehicle_id, "good");
  ExpectSameSession(*flying, *loaded[0].session);
  ASSERT_EQ(warnings.size(), 6u) << ::testing::PrintToString(warnings);
  // Sorted by id: bad-json, flipped-map, flipped-state, short-map,
  // short-state, unfinished.
  EXPECT_THAT(warnings[0], HasSubstr("'bad-json'"));
  EXPECT_THAT(warnings[0], HasSubstr(fs::path(bad_json).filename().string()));
  EXPECT_THAT(warnings[1], HasSubstr("'flipped-map'"));
  EXPECT_THAT(warnings[1],
              HasSubstr(fs::path(flipped_map).filename().string()));
  EXPECT_THAT(warnings[2], HasSubstr("'flipped-state'"));
  EXPECT_THAT(warnings[2], HasSubstr("state.pb"));
  EXPECT_THAT(warnings[3], HasSubstr("'short-map'"));
  EXPECT_THAT(warnings[3], HasSubstr(fs::path(short_map).filename().string()));
  EXPECT_THAT(warnings[4], HasSubstr("'short-state'"));
  EXPECT_THAT(warnings[4], HasSubstr("state.pb"));
  EXPECT_THAT(warnings[5], HasSubstr("'unfinished'"));
  EXPECT_THAT(warnings[5], HasSubstr("state.pb"));
  // Skipped directories are left as they were, for a person to look at.
  EXPECT_TRUE(fs::exists(short_map));
  EXPECT_EQ(ReadFile(bad_json), "{ not json");
}

TEST_F(PersistenceTest, EveryTruncationOfStatePbIsRejected) {
  absl::StatusOr<std::unique_ptr<VehicleSession>> s =
      VehicleSession::Create(testing::WallWorldConfig(PlannerMode::kFramework));
  ASSERT_TRUE(s.ok());
  testing::SeedWallWorld(&(*s)->mutable_map());
  ASSERT_TRUE(
      (*s)->PlanInitial(At(Vector3d(0, 0, 1), 0.0), Vector3d(8, 0, 1)).ok());
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("v", **s).ok());
  const std::string state = store->VehicleDir("v") + "/state.pb";
  const std::string full = ReadFile(state);
  ASSERT_GT(full.size(), 100u);
  const size_t stride = std::max<size_t>(1, full.size() / 97);
  for (size_t n = 0; n < full.size(); n += stride) {
    WriteFile(state, full.substr(0, n));
    std::vector<std::string> warnings;
    absl::StatusOr<std::vector<StoredVehicle>> loaded =
        store->LoadAll(session::SessionConfig{}, &warnings);
    ASSERT_TRUE(loaded.ok());
    EXPECT_TRUE(loaded->empty()) << n << " of " << full.size() << " bytes";
    ASSERT_EQ(warnings.size(), 1u) << n;
    EXPECT_THAT(warnings[0], HasSubstr("'v'"));
  }
  WriteFile(state, full);
  EXPECT_EQ(store->LoadAll(session::SessionConfig{}, nullptr)->size(), 1u);
}

TEST_F(PersistenceTest, ConsistentButInvalidStatesAreSkippedWithTheReason) {
  EXPECT_EQ(Fnv1a64("a"), 0xaf63dc4c8601ec8cull);  // the published vector
  std::unique_ptr<VehicleSession> flying = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(flying, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  for (const char* id :
       {"edited", "newer-format", "bad-config", "wrong-id", "bad-ids"}) {
    ASSERT_TRUE(store->Save(id, *flying).ok()) << id;
  }
  // A valid edit loads, with the edit (the rewriting itself is sound).
  RewriteState(store->VehicleDir("edited"), [](persist::VehicleSnapshot* s) {
    s->mutable_counters()->set_discards(41);
  });
  RewriteState(store->VehicleDir("newer-format"),
               [](persist::VehicleSnapshot* s) { s->set_format_version(99); });
  RewriteState(store->VehicleDir("wrong-id"), [](persist::VehicleSnapshot* s) {
    s->set_vehicle_id("someone-else");
  });
  RewriteState(store->VehicleDir("bad-ids"), [](persist::VehicleSnapshot* s) {
    s->set_next_trajectory_id(s->active_trajectory().trajectory_id());
  });
  // A config whose file and checksum agree but whose value is out of range.
  const std::string config_path =
      FindFile(store->VehicleDir("bad-config"), "config.", ".json");
  v1::VehicleConfig config;
  ASSERT_TRUE(google::protobuf::util::JsonStringToMessage(ReadFile(config_path),
                                                          &config)
                  .ok());
  config.mutable_map()->set_resolution_m(-0.1);
  std::string json;
  ASSERT_TRUE(google::protobuf::util::MessageToJsonString(config, &json).ok());
  WriteFile(config_path, json);
  RewriteState(store->VehicleDir("bad-config"),
               [&json](persist::VehicleSnapshot* s) {
                 s->mutable_config_file()->set_size_bytes(json.size());
                 s->mutable_config_file()->set_fnv1a64(Fnv1a64(json));
               });

  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  ASSERT_EQ(loaded.size(), 1u);
  EXPECT_EQ(loaded[0].vehicle_id, "edited");
  EXPECT_EQ(loaded[0].session->counters().discards, 41);
  ASSERT_EQ(warnings.size(), 4u) << ::testing::PrintToString(warnings);
  // Sorted by id: bad-config, bad-ids, newer-format, wrong-id.
  EXPECT_THAT(warnings[0], HasSubstr("'bad-config'"));
  EXPECT_THAT(warnings[0], HasSubstr("resolution_m"));
  EXPECT_THAT(warnings[1], HasSubstr("'bad-ids'"));
  EXPECT_THAT(warnings[1], HasSubstr("next_trajectory_id"));
  EXPECT_THAT(warnings[2], HasSubstr("'newer-format'"));
  EXPECT_THAT(warnings[2], HasSubstr("format_version 99"));
  EXPECT_THAT(warnings[3], HasSubstr("'wrong-id'"));
  EXPECT_THAT(warnings[3], HasSubstr("someone-else"));
}

TEST_F(PersistenceTest, AVersionOneStateRestoresWithRayCasting) {
  // Format 1 was written when depth images were always ray cast: a config
  // without map.depth_integration restores as RAYCAST there, and as the
  // defaults' value (here PROJECTIVE) in a newer state.
  std::unique_ptr<VehicleSession> flying = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(flying, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  for (const char* id : {"format-1", "format-2"}) {
    ASSERT_TRUE(store->Save(id, *flying).ok()) << id;
    const std::string config_path =
        FindFile(store->VehicleDir(id), "config.", ".json");
    v1::VehicleConfig config;
    ASSERT_TRUE(google::protobuf::util::JsonStringToMessage(
                    ReadFile(config_path), &config)
                    .ok());
    // The session's default, written explicitly.
    ASSERT_EQ(config.map().depth_integration(),
              v1::DEPTH_INTEGRATION_PROJECTIVE);
    config.mutable_map()->clear_depth_integration();
    std::string json;
    ASSERT_TRUE(
        google::protobuf::util::MessageToJsonString(config, &json).ok());
    WriteFile(config_path, json);
    const bool old = std::string(id) == "format-1";
    RewriteState(store->VehicleDir(id),
                 [&json, old](persist::VehicleSnapshot* s) {
                   s->mutable_config_file()->set_size_bytes(json.size());
                   s->mutable_config_file()->set_fnv1a64(Fnv1a64(json));
                   if (old) s->set_format_version(1);
                 });
  }
  session::SessionConfig defaults;
  defaults.map.depth_integration = map::DepthIntegration::kProjective;
  store.reset();
  store = OpenStore();
  ASSERT_NE(store, nullptr);
  std::vector<std::string> warnings;
  absl::StatusOr<std::vector<StoredVehicle>> loaded =
      store->LoadAll(defaults, &warnings);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  ASSERT_EQ(loaded->size(), 2u) << ::testing::PrintToString(warnings);
  for (const StoredVehicle& v : *loaded) {
    EXPECT_EQ(v.session->config().map.depth_integration,
              v.vehicle_id == "format-1" ? map::DepthIntegration::kRaycast
                                         : map::DepthIntegration::kProjective)
        << v.vehicle_id;
  }
}

TEST_F(PersistenceTest, AMapFromAnotherSaveIsDetected) {
  // The map file of one vehicle put in place of another's (what a crash
  // between the map and state.pb would look like with fixed file names).
  std::unique_ptr<VehicleSession> flying = MidFlight(PlannerMode::kFramework);
  absl::StatusOr<std::unique_ptr<VehicleSession>> fresh =
      VehicleSession::Create(testing::WallWorldConfig(PlannerMode::kFramework));
  ASSERT_TRUE(flying != nullptr && fresh.ok());
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("a", *flying).ok());
  ASSERT_TRUE(store->Save("b", **fresh).ok());
  const std::string map_a = FindFile(store->VehicleDir("a"), "map.", ".ot");
  WriteFile(map_a, ReadFile(FindFile(store->VehicleDir("b"), "map.", ".ot")));
  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  ASSERT_EQ(loaded.size(), 1u);
  EXPECT_EQ(loaded[0].vehicle_id, "b");
  ASSERT_EQ(warnings.size(), 1u);
  EXPECT_THAT(warnings[0], HasSubstr("'a'"));
  EXPECT_THAT(warnings[0], HasSubstr(fs::path(map_a).filename().string()));
}

TEST_F(PersistenceTest, LeftoversOfACrashAreIgnoredAndCleanedUp) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("v", *s).ok());
  const std::string dir = store->VehicleDir("v");
  const std::vector<std::string> committed = ListDir(dir);
  // A save that crashed before its commit: temporaries of every file and a
  // complete next generation of data files (here: another vehicle's).
  absl::StatusOr<std::unique_ptr<VehicleSession>> other =
      VehicleSession::Create(session::SessionConfig{});
  ASSERT_TRUE(other.ok());
  ASSERT_TRUE(store->Save("other", **other).ok());
  WriteFile(dir + "/state.pb.tmp", "garbage");
  WriteFile(dir + "/map.41.bt.tmp", "garbage");
  WriteFile(dir + "/config.41.json.tmp", "{");
  WriteFile(dir + "/map.40.bt",
            ReadFile(FindFile(store->VehicleDir("other"), "map.", ".ot")));
  WriteFile(dir + "/config.40.json",
            ReadFile(FindFile(store->VehicleDir("other"), "config.", ".json")));
  ASSERT_TRUE(store->Remove("other").ok());
  // A removal that crashed after its rename.
  fs::create_directories(data_dir_ + "/vehicles/gone~removing");
  WriteFile(data_dir_ + "/vehicles/gone~removing/state.pb", "x");
  // Something that is not the store's.
  WriteFile(dir + "/NOTES.txt", "operator notes");

  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 1u);
  EXPECT_EQ(loaded[0].vehicle_id, "v");
  ExpectSameSession(*s, *loaded[0].session);  // the old, complete state
  ExpectSameMap(*s, *loaded[0].session);
  EXPECT_FALSE(fs::exists(data_dir_ + "/vehicles/gone~removing"));  // Open

  // The next save writes past every generation present and cleans up.
  ASSERT_TRUE(store->Save("v", *loaded[0].session).ok());
  std::vector<std::string> files = ListDir(dir);
  EXPECT_EQ(files.size(), 6u) << ::testing::PrintToString(files);
  EXPECT_THAT(files, ::testing::Contains("NOTES.txt"));
  EXPECT_THAT(files, ::testing::Contains("state.pb"));
  for (const std::string& name : committed) {
    if (name != "state.pb" && name != "LEASE") {
      EXPECT_FALSE(fs::exists(dir + "/" + name)) << name;
    }
  }
  loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 1u);
  ExpectSameSession(*s, *loaded[0].session);
}

TEST_F(PersistenceTest, VehicleIdsWithDotsAndDashes) {
  const std::vector<std::string> ids = {
      "drone-1.a_b", ".hidden", "a..b", "-", "...", std::string(128, 'x')};
  absl::StatusOr<std::unique_ptr<VehicleSession>> s =
      VehicleSession::Create(session::SessionConfig{});
  ASSERT_TRUE(s.ok());
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  for (const std::string& id : ids) {
    ASSERT_TRUE(store->Save(id, **s).ok()) << id;
  }
  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  std::vector<std::string> loaded_ids;
  for (const StoredVehicle& v : loaded) loaded_ids.push_back(v.vehicle_id);
  std::vector<std::string> sorted = ids;
  std::sort(sorted.begin(), sorted.end());
  EXPECT_EQ(loaded_ids, sorted);

  for (const std::string& bad :
       {std::string(), std::string("."), std::string(".."), std::string("a/b"),
        std::string("a b"), std::string("x~removing"), std::string(129, 'x')}) {
    const absl::Status save = store->Save(bad, **s);
    EXPECT_EQ(save.code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(std::string(save.message()), HasSubstr("vehicle_id")) << bad;
    EXPECT_EQ(store->Remove(bad).code(), absl::StatusCode::kInvalidArgument)
        << bad;
  }
  EXPECT_EQ(Reload(&store, &warnings).size(), ids.size());
}

TEST_F(PersistenceTest, ConcurrentSavesOfManyVehicles) {
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  constexpr int kThreads = 4;
  std::vector<std::unique_ptr<VehicleSession>> sessions;
  for (int i = 0; i < kThreads; ++i) {
    session::SessionConfig config;
    config.goal_tolerance_m = 0.1 * (i + 1);  // tells them apart
    absl::StatusOr<std::unique_ptr<VehicleSession>> s =
        VehicleSession::Create(config);
    ASSERT_TRUE(s.ok());
    sessions.push_back(*std::move(s));
  }
  // Each thread saves its own vehicle and also "shared" (the store
  // serializes saves of one vehicle; the session of each thread is its own).
  std::vector<absl::Status> results(kThreads);
  std::vector<std::thread> threads;
  for (int i = 0; i < kThreads; ++i) {
    threads.emplace_back([&, i] {
      for (int round = 0; round < 3 && results[i].ok(); ++round) {
        results[i] = store->Save("v" + std::to_string(i), *sessions[i]);
        if (results[i].ok()) {
          results[i] = store->Save("shared", *sessions[i]);
        }
      }
    });
  }
  for (std::thread& t : threads) t.join();
  for (int i = 0; i < kThreads; ++i) EXPECT_TRUE(results[i].ok()) << results[i];
  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), kThreads + 1u);
  EXPECT_EQ(loaded[0].vehicle_id, "shared");
  // "shared" is one complete save of one of them.
  const double shared_tolerance = loaded[0].session->config().goal_tolerance_m;
  bool matches_one = false;
  for (int i = 0; i < kThreads; ++i) {
    EXPECT_EQ(loaded[i + 1].vehicle_id, "v" + std::to_string(i));
    EXPECT_EQ(loaded[i + 1].session->config().goal_tolerance_m, 0.1 * (i + 1));
    matches_one |= shared_tolerance == 0.1 * (i + 1);
  }
  EXPECT_TRUE(matches_one) << shared_tolerance;
  EXPECT_EQ(ListDir(store->VehicleDir("shared")).size(), 5u);
}

// ------------------------------------------------------------ update log

// Every known cell of the octree (pruned leaves expanded) with its exact
// log-odds.
std::map<std::tuple<int, int, int>, float> CellLogOdds(
    const octomap::OcTree& tree) {
  std::map<std::tuple<int, int, int>, float> cells;
  const double res = tree.getResolution();
  for (auto it = tree.begin_leafs(); it != tree.end_leafs(); ++it) {
    const int n = static_cast<int>(std::lround(it.getSize() / res));
    const octomap::point3d c = it.getCoordinate();
    const double half = it.getSize() / 2;
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) {
        for (int k = 0; k < n; ++k) {
          const octomap::OcTreeKey key = tree.coordToKey(
              c.x() - half + (i + 0.5) * res, c.y() - half + (j + 0.5) * res,
              c.z() - half + (k + 0.5) * res);
          cells[{key[0], key[1], key[2]}] = it->getLogOdds();
        }
      }
    }
  }
  return cells;
}

void ExpectSameLogOdds(VehicleSession& a, VehicleSession& b) {
  const auto cells_a = CellLogOdds(a.mutable_map().octree());
  const auto cells_b = CellLogOdds(b.mutable_map().octree());
  EXPECT_GT(cells_a.size(), 1000u);
  EXPECT_EQ(cells_a.size(), cells_b.size());
  int64_t mismatches = 0;
  for (const auto& [key, value] : cells_a) {
    auto it = cells_b.find(key);
    if (it == cells_b.end() || it->second != value) ++mismatches;
  }
  EXPECT_EQ(mismatches, 0) << "of " << cells_a.size() << " cells";
  EXPECT_EQ(a.map().revision(), b.map().revision());
}

// The k-th update of a deterministic sequence: a cloud on a face of the
// hidden box, seen from a sensor that moves along x.
v1::PointCloud UpdateCloud(int k) {
  v1::PointCloud cloud;
  const double dx = 0.05 * k;
  for (const Eigen::Vector3f& p :
       FacePoints(AlignedBox3d(Vector3d(2.4 + dx, -1.5 + 0.1 * k, 0.3),
                               Vector3d(2.6 + dx, 1.5, 1.8)),
                  0.07)) {
    cloud.add_points_xyz_m(p.x());
    cloud.add_points_xyz_m(p.y());
    cloud.add_points_xyz_m(p.z());
  }
  cloud.mutable_sensor_origin_m()->set_x(0.2 * k);
  cloud.mutable_sensor_origin_m()->set_y(0.05 * k);
  cloud.mutable_sensor_origin_m()->set_z(1.0);
  return cloud;
}

// What the server does for one UpdateMap: the session fuses, then the
// store logs.
absl::Status UpdateAndLog(VehicleStore& store, const std::string& id,
                          VehicleSession& s, int k, double stamp) {
  const v1::PointCloud cloud = UpdateCloud(k);
  OwnedSensorFrame frame;
  if (absl::Status st = ToSensorFrame(cloud, FrameLimits{}, &frame); !st.ok()) {
    return st;
  }
  const map::Index3 origin = s.map().window().origin();
  absl::StatusOr<session::MapUpdateResult> r =
      s.UpdateMap(frame.frame(), stamp);
  if (!r.ok()) return r.status();
  return store.AppendMapUpdate(id, s, stamp, origin, &cloud, nullptr);
}

TEST_F(PersistenceTest, OtBytesKeepEveryLogOddsExactly) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  for (int k = 1; k <= 6; ++k) {  // fused cells with in-between log-odds
    const v1::PointCloud cloud = UpdateCloud(k);
    OwnedSensorFrame frame;
    ASSERT_TRUE(ToSensorFrame(cloud, FrameLimits{}, &frame).ok());
    ASSERT_TRUE(s->UpdateMap(frame.frame(), 1.0 + k).ok());
  }
  map::OccupancyMap& live = s->mutable_map();
  absl::StatusOr<std::string> ot = live.ToOtBytes();
  ASSERT_TRUE(ot.ok()) << ot.status();
  absl::StatusOr<map::OccupancyMap> back =
      map::OccupancyMap::FromOtBytes(*ot, s->config().map);
  ASSERT_TRUE(back.ok()) << back.status();
  back->SetWindowOrigin(live.window().origin());
  const auto cells_live = CellLogOdds(live.octree());
  EXPECT_GT(cells_live.size(), 1000u);
  EXPECT_TRUE(cells_live == CellLogOdds(back->octree()));
  // Not all at the clamping values (what a .bt would have kept).
  int in_between = 0;
  for (const auto& [key, value] : cells_live) {
    if (value > -1.9f && value < 3.4f) ++in_between;
  }
  EXPECT_GT(in_between, 0);
  // The window (loaded from the octree) agrees cell by cell, and a further
  // update fuses identically in both.
  const map::LocalWindow& w = live.window();
  int64_t mismatches = 0;
  for (int z = 0; z < w.size().z(); ++z) {
    for (int y = 0; y < w.size().y(); ++y) {
      for (int x = 0; x < w.size().x(); ++x) {
        const map::Index3 g = w.origin() + map::Index3(x, y, z);
        if (live.State(g) != back->State(g)) ++mismatches;
      }
    }
  }
  EXPECT_EQ(mismatches, 0);
  OwnedSensorFrame frame;
  ASSERT_TRUE(ToSensorFrame(UpdateCloud(7), FrameLimits{}, &frame).ok());
  const session::SensorFrame sensor = frame.frame();
  const auto& cloud = std::get<session::PointCloudFrame>(sensor);
  ASSERT_TRUE(
      live.InsertPointCloud(*cloud.points_world, cloud.sensor_origin_world)
          .ok());
  ASSERT_TRUE(
      back->InsertPointCloud(*cloud.points_world, cloud.sensor_origin_world)
          .ok());
  EXPECT_TRUE(CellLogOdds(live.octree()) == CellLogOdds(back->octree()));
  // Not an .ot: InvalidArgument.
  EXPECT_EQ(map::OccupancyMap::FromOtBytes("garbage", s->config().map)
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(PersistenceTest, LogReplayEqualsTheLiveMapAndGivesTheSameNextStep) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("v", *s).ok());
  const uint64_t syncs_before = store->log_syncs();
  for (int k = 1; k <= 5; ++k) {
    ASSERT_TRUE(UpdateAndLog(*store, "v", *s, k, 0.5 + 0.01 * k).ok());
  }
  EXPECT_EQ(store->log_syncs() - syncs_before, 5u);  // every_call
  const std::string log = FindFile(store->VehicleDir("v"), "log.", ".wal");
  EXPECT_GT(fs::file_size(log), 5 * 1000u);

  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 1u);
  VehicleSession& back = *loaded[0].session;
  ExpectSameLogOdds(*s, back);
  ExpectSameMap(*s, back);
  EXPECT_EQ(back.Snapshot().last_map_stamp_s, s->Snapshot().last_map_stamp_s);
  // The same next step (with a cloud, which the server logs as it does an
  // UpdateMap's: update, log, then the cycle) on both.
  const VehicleState st = OnActive(*s, 0.6);
  ASSERT_TRUE(UpdateAndLog(*store, "v", back, 8, st.stamp_s).ok());
  {
    OwnedSensorFrame frame;
    ASSERT_TRUE(ToSensorFrame(UpdateCloud(8), FrameLimits{}, &frame).ok());
    ASSERT_TRUE(s->UpdateMap(frame.frame(), st.stamp_s).ok());
  }
  absl::StatusOr<StepResult> a = s->Step(nullptr, st);
  absl::StatusOr<StepResult> b = back.Step(nullptr, st);
  ASSERT_TRUE(a.ok() && b.ok()) << a.status() << b.status();
  ExpectSameStep(*a, *b);
  ExpectSameLogOdds(*s, back);

  // The log continues after a load: more updates, reload, still equal.
  for (int k = 6; k <= 7; ++k) {
    ASSERT_TRUE(UpdateAndLog(*store, "v", back, k, 0.7 + 0.01 * k).ok());
    ASSERT_TRUE(UpdateAndLog(*store, "other-untouched", *s, k, 0.7 + 0.01 * k)
                    .ok());  // first append of a new id: a snapshot
  }
  loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 2u);
  ExpectSameLogOdds(*s, *loaded[0].session);  // "other-untouched"
  ExpectSameLogOdds(*s, *loaded[1].session);  // "v"
}

TEST_F(PersistenceTest, ATornLastRecordIsIgnoredWithAWarningAndCutOff) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  std::unique_ptr<VehicleSession> reference =
      MidFlight(PlannerMode::kFramework);
  ASSERT_TRUE(s != nullptr && reference != nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("v", *s).ok());
  for (int k = 1; k <= 3; ++k) {
    ASSERT_TRUE(UpdateAndLog(*store, "v", *s, k, 0.5 + 0.01 * k).ok());
    if (k < 3) {
      ASSERT_TRUE(
          UpdateAndLog(*store, "ref", *reference, k, 0.5 + 0.01 * k).ok());
    }
  }
  // A crash in the middle of the third append.
  const std::string log = FindFile(store->VehicleDir("v"), "log.", ".wal");
  const uint64_t size = fs::file_size(log);
  store.reset();
  fs::resize_file(log, size - 100);
  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  ASSERT_EQ(loaded.size(), 2u);
  ASSERT_EQ(warnings.size(), 1u);
  EXPECT_THAT(warnings[0], HasSubstr("'v'"));
  EXPECT_THAT(warnings[0], HasSubstr("torn record"));
  EXPECT_THAT(warnings[0], HasSubstr("record 2"));
  ExpectSameLogOdds(*reference, *loaded[1].session);  // two updates, not 3
  // Appends continue after the last complete record: no warning next time.
  ASSERT_TRUE(UpdateAndLog(*store, "v", *loaded[1].session, 4, 0.6).ok());
  ASSERT_TRUE(UpdateAndLog(*store, "ref", *reference, 4, 0.6).ok());
  warnings.clear();
  loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 2u);
  ExpectSameLogOdds(*reference, *loaded[1].session);
}

TEST_F(PersistenceTest, ADamagedRecordBeforeTheEndIsDataLossForThatVehicle) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("v", *s).ok());
  ASSERT_TRUE(store->Save("fine", *s).ok());
  for (int k = 1; k <= 3; ++k) {
    ASSERT_TRUE(UpdateAndLog(*store, "v", *s, k, 0.5 + 0.01 * k).ok());
  }
  const std::string log = FindFile(store->VehicleDir("v"), "log.", ".wal");
  store.reset();
  std::string bytes = ReadFile(log);
  bytes[40] ^= 0x20;  // inside the payload of record 0
  WriteFile(log, bytes);
  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  ASSERT_EQ(loaded.size(), 1u);
  EXPECT_EQ(loaded[0].vehicle_id, "fine");
  ASSERT_EQ(warnings.size(), 1u);
  EXPECT_THAT(warnings[0], HasSubstr("'v' skipped: DATA_LOSS"));
  EXPECT_THAT(warnings[0], HasSubstr("record 0"));
  EXPECT_THAT(warnings[0], HasSubstr(fs::path(log).filename().string()));
  EXPECT_EQ(ReadFile(log), bytes);  // left as it is
}

TEST_F(PersistenceTest, EachSaveCompactsTheLogAndRemovesTheOldOne) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("v", *s).ok());
  const std::string first_log =
      FindFile(store->VehicleDir("v"), "log.", ".wal");
  for (int k = 1; k <= 3; ++k) {
    ASSERT_TRUE(UpdateAndLog(*store, "v", *s, k, 0.5 + 0.01 * k).ok());
  }
  EXPECT_GT(fs::file_size(first_log), 0u);
  // A capture starts the next log; until its write commits, both logs are
  // kept (a crash there replays the old snapshot, then both logs).
  absl::StatusOr<VehicleRecord> record = store->Capture("v", *s);
  ASSERT_TRUE(record.ok()) << record.status();
  ASSERT_TRUE(UpdateAndLog(*store, "v", *s, 4, 0.6).ok());
  EXPECT_TRUE(fs::exists(first_log));
  {
    // The crash: the old state.pb, two logs.
    const std::string copy = root_ + "/crashed";
    fs::copy(data_dir_, copy, fs::copy_options::recursive);
    absl::StatusOr<std::unique_ptr<VehicleStore>> other =
        VehicleStore::Open(copy);
    ASSERT_TRUE(other.ok()) << other.status();
    std::vector<std::string> warnings;
    absl::StatusOr<StoredVehicle> v =
        (*other)->Load("v", session::SessionConfig{}, &warnings);
    ASSERT_TRUE(v.ok()) << v.status();
    EXPECT_THAT(warnings, ::testing::IsEmpty());
    ExpectSameLogOdds(*s, *v->session);
  }
  ASSERT_TRUE(store->Write(*record).ok());
  EXPECT_FALSE(fs::exists(first_log));
  const std::vector<std::string> files = ListDir(store->VehicleDir("v"));
  EXPECT_EQ(files.size(), 5u) << ::testing::PrintToString(files);
  const std::string second_log =
      FindFile(store->VehicleDir("v"), "log.", ".wal");
  EXPECT_NE(second_log, first_log);
  EXPECT_GT(fs::file_size(second_log), 0u);  // update 4
  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 1u);
  ExpectSameLogOdds(*s, *loaded[0].session);
  // A save with nothing logged since: an empty log.
  ASSERT_TRUE(store->Save("v", *loaded[0].session).ok());
  EXPECT_EQ(fs::file_size(FindFile(store->VehicleDir("v"), "log.", ".wal")),
            0u);
}

TEST_F(PersistenceTest, TheBatchedPolicyWritesAtOnceAndSyncsWithinTheInterval) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  StoreOptions options;
  options.durability = Durability::kBatched;
  options.batch_interval = absl::Milliseconds(20);
  absl::StatusOr<std::unique_ptr<VehicleStore>> opened =
      VehicleStore::Open(data_dir_, options);
  ASSERT_TRUE(opened.ok()) << opened.status();
  std::unique_ptr<VehicleStore> store = *std::move(opened);
  ASSERT_TRUE(store->Save("v", *s).ok());
  const std::string log = FindFile(store->VehicleDir("v"), "log.", ".wal");
  const uint64_t syncs_before = store->log_syncs();
  for (int k = 1; k <= 3; ++k) {
    ASSERT_TRUE(UpdateAndLog(*store, "v", *s, k, 0.5 + 0.01 * k).ok());
  }
  // In the file (the page cache) when the append returns: what a process
  // crash keeps. A copy taken now stands for the disk after kill -9.
  const std::string copy = root_ + "/killed";
  fs::copy(data_dir_, copy, fs::copy_options::recursive);
  // The flusher syncs within a few intervals (bounded wait).
  const absl::Time deadline = absl::Now() + absl::Seconds(5);
  while (store->log_syncs() == syncs_before && absl::Now() < deadline) {
    absl::SleepFor(absl::Milliseconds(5));
  }
  EXPECT_GT(store->log_syncs(), syncs_before);
  EXPECT_LE(store->log_syncs() - syncs_before, 3u);  // batched, not per call
  absl::StatusOr<std::unique_ptr<VehicleStore>> other =
      VehicleStore::Open(copy);
  ASSERT_TRUE(other.ok()) << other.status();
  absl::StatusOr<StoredVehicle> v =
      (*other)->Load("v", session::SessionConfig{}, nullptr);
  ASSERT_TRUE(v.ok()) << v.status();
  ExpectSameLogOdds(*s, *v->session);
  // A zero interval is refused.
  options.batch_interval = absl::ZeroDuration();
  EXPECT_EQ(VehicleStore::Open(root_ + "/x", options).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(PersistenceTest, MarkForSnapshotMakesTheNextAppendASave) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("v", *s).ok());
  ASSERT_TRUE(UpdateAndLog(*store, "v", *s, 1, 0.5).ok());
  const std::string log = FindFile(store->VehicleDir("v"), "log.", ".wal");
  store->MarkForSnapshot("v");
  ASSERT_TRUE(UpdateAndLog(*store, "v", *s, 2, 0.51).ok());
  EXPECT_FALSE(fs::exists(log));  // compacted into a new snapshot
  EXPECT_EQ(fs::file_size(FindFile(store->VehicleDir("v"), "log.", ".wal")),
            0u);
  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  ASSERT_EQ(loaded.size(), 1u);
  ExpectSameLogOdds(*s, *loaded[0].session);
}

TEST_F(PersistenceTest, StoresShareADirectoryButEachVehicleHasOneHolder) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  StoreOptions options_a, options_b;
  options_a.holder = "replica-a";
  options_b.holder = "replica-b";
  absl::StatusOr<std::unique_ptr<VehicleStore>> a =
      VehicleStore::Open(data_dir_, options_a);
  absl::StatusOr<std::unique_ptr<VehicleStore>> b =
      VehicleStore::Open(data_dir_, options_b);
  ASSERT_TRUE(a.ok() && b.ok()) << a.status() << b.status();
  ASSERT_TRUE((*a)->Save("v", *s).ok());  // takes the lease
  EXPECT_TRUE((*a)->HoldsLease("v"));
  EXPECT_EQ(ReadFile((*a)->VehicleDir("v") + "/LEASE"), "replica-a\n");
  EXPECT_TRUE((*b)->IsStored("v"));
  EXPECT_FALSE((*b)->IsStored("nothing"));
  // b can neither load nor write it while a holds it.
  absl::StatusOr<StoredVehicle> held =
      (*b)->Load("v", session::SessionConfig{}, nullptr);
  ASSERT_EQ(held.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(std::string(held.status().message()), HasSubstr("'replica-a'"));
  EXPECT_EQ((*b)->Save("v", *s).code(), absl::StatusCode::kUnavailable);
  EXPECT_FALSE((*b)->HoldsLease("v"));
  std::vector<std::string> warnings;
  absl::StatusOr<std::vector<StoredVehicle>> all =
      (*b)->LoadAll(session::SessionConfig{}, &warnings);
  ASSERT_TRUE(all.ok());
  EXPECT_TRUE(all->empty());
  ASSERT_EQ(warnings.size(), 1u);
  EXPECT_THAT(warnings[0], HasSubstr("'replica-a'"));
  // An update a logged, then a gives it up: b loads it with that update.
  ASSERT_TRUE(UpdateAndLog(**a, "v", *s, 1, 0.5).ok());
  (*a)->ReleaseLease("v");
  EXPECT_FALSE((*a)->HoldsLease("v"));
  absl::StatusOr<StoredVehicle> moved =
      (*b)->Load("v", session::SessionConfig{}, nullptr);
  ASSERT_TRUE(moved.ok()) << moved.status();
  ExpectSameLogOdds(*s, *moved->session);
  EXPECT_EQ(ReadFile((*b)->VehicleDir("v") + "/LEASE"), "replica-b\n");
  // Now a cannot write (a record a captured before the release is refused
  // too: see Write), and a store that goes away releases its leases.
  EXPECT_EQ((*a)->Save("v", *s).code(), absl::StatusCode::kUnavailable);
  b->reset();
  EXPECT_TRUE((*a)->Load("v", session::SessionConfig{}, nullptr).ok());
  // Loading what is not stored: NotFound, and nothing is created.
  EXPECT_EQ(
      (*a)->Load("ghost", session::SessionConfig{}, nullptr).status().code(),
      absl::StatusCode::kNotFound);
  EXPECT_FALSE(fs::exists((*a)->VehicleDir("ghost")));

  EXPECT_EQ(VehicleStore::Open("").status().code(),
            absl::StatusCode::kInvalidArgument);
  // A data_dir that is a file.
  WriteFile(root_ + "/file", "x");
  EXPECT_FALSE(VehicleStore::Open(root_ + "/file").ok());
}

TEST_F(PersistenceTest, ARecordCapturedBeforeTheReleaseIsNotWritten) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<VehicleRecord> record = store->Capture("v", *s);
  ASSERT_TRUE(record.ok());
  store->ReleaseLease("v");
  EXPECT_EQ(store->Write(*record).code(), absl::StatusCode::kAborted);
  EXPECT_FALSE(store->IsStored("v"));
}

TEST_F(PersistenceTest, AFailedAppendIsUnavailableAndTheNextAppendSnapshots) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("v", *s).ok());
  ASSERT_TRUE(UpdateAndLog(*store, "v", *s, 1, 0.5).ok());
  const std::string log = FindFile(store->VehicleDir("v"), "log.", ".wal");
  const uint64_t size = fs::file_size(log);
  // Files of this process may not grow past the log's size: the next
  // append's write() fails (EFBIG; SIGXFSZ ignored), and so does the
  // snapshot the failure asks for.
  struct rlimit saved_limit;
  ASSERT_EQ(getrlimit(RLIMIT_FSIZE, &saved_limit), 0);
  void (*saved_handler)(int) = signal(SIGXFSZ, SIG_IGN);
  struct rlimit limit = saved_limit;
  limit.rlim_cur = size + 64;
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &limit), 0);
  const absl::Status failed = UpdateAndLog(*store, "v", *s, 2, 0.51);
  const absl::Status failed_again = UpdateAndLog(*store, "v", *s, 3, 0.52);
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &saved_limit), 0);
  signal(SIGXFSZ, saved_handler);
  EXPECT_EQ(failed.code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(std::string(failed.message()),
              HasSubstr("update applied but not durable"));
  EXPECT_EQ(failed_again.code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(fs::file_size(log), size);  // the partial record was cut off
  // Space again: the next append writes a snapshot (holding updates 2-4).
  ASSERT_TRUE(UpdateAndLog(*store, "v", *s, 4, 0.53).ok());
  EXPECT_FALSE(fs::exists(log));
  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 1u);
  ExpectSameLogOdds(*s, *loaded[0].session);
}

TEST_F(PersistenceTest, DepthImageRecordsReplayToTheSameMap) {
  std::unique_ptr<VehicleSession> s = MidFlight(PlannerMode::kFramework);
  ASSERT_NE(s, nullptr);
  std::unique_ptr<VehicleStore> store = OpenStore();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->Save("v", *s).ok());
  for (int k = 1; k <= 3; ++k) {
    v1::DepthImage image;
    image.mutable_intrinsics()->set_width(32);
    image.mutable_intrinsics()->set_height(24);
    image.mutable_intrinsics()->set_fx(20);
    image.mutable_intrinsics()->set_fy(20);
    image.mutable_intrinsics()->set_cx(16);
    image.mutable_intrinsics()->set_cy(12);
    image.set_encoding(v1::DEPTH_ENCODING_FLOAT32_M);
    std::string data;
    for (int i = 0; i < 32 * 24; ++i) {
      const float depth_m = 1.2f + 0.1f * k + 0.001f * (i % 32);
      data.append(reinterpret_cast<const char*>(&depth_m), sizeof(depth_m));
    }
    image.set_data(data);
    image.mutable_camera_pose()->mutable_position_m()->set_x(0.3 * k);
    image.mutable_camera_pose()->mutable_position_m()->set_z(1.0);
    image.mutable_camera_pose()->mutable_orientation()->set_w(1.0);
    OwnedSensorFrame frame;
    ASSERT_TRUE(ToSensorFrame(image, FrameLimits{}, &frame).ok());
    const map::Index3 origin = s->map().window().origin();
    const uint64_t revision = s->map().revision();
    ASSERT_TRUE(s->UpdateMap(frame.frame(), 0.5 + 0.01 * k).ok());
    EXPECT_GT(s->map().revision(), revision);
    ASSERT_TRUE(
        store->AppendMapUpdate("v", *s, 0.5 + 0.01 * k, origin, nullptr, &image)
            .ok());
  }
  std::vector<std::string> warnings;
  std::vector<StoredVehicle> loaded = Reload(&store, &warnings);
  EXPECT_THAT(warnings, ::testing::IsEmpty());
  ASSERT_EQ(loaded.size(), 1u);
  ExpectSameLogOdds(*s, *loaded[0].session);
  ExpectSameMap(*s, *loaded[0].session);
}

}  // namespace
}  // namespace blindspot::server
