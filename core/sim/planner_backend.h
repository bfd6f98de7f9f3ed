// PlannerBackend: the planner as the simulator's flight loop (FlyTrial) sees
// it, so that one loop flies either the in-process session
// (SessionBackend, core/sim/session_backend.h) or a remote server
// (RemoteBackend, client/sim_backend.h) and both give the same report for
// the same scenario, planner and seed (docs/SCENARIOS.md).
//
// It holds exactly what the loop needs: create the vehicle for a session
// configuration, fuse a depth frame, plan from a state to the goal, run one
// planning cycle, the trajectory to fly, and at the end the counters, the
// last decisions and a slice of the known map for the plot.
//
// Two kinds of failure are kept apart. The planner's verdicts (an initial
// plan that cannot be found) are values: PlanAttempt::planner_status. A
// status returned by a backend method is a failure of the backend itself
// (a dead server, an unknown vehicle, bad data): it ends the trial with
// that status.
//
// Usage (what FlyTrial does):
//   SessionBackend backend;
//   absl::Status s = backend.Create(SessionConfigFor(scenario, options));
//   s = backend.UpdateMap(frame.View(), frame.T_world_camera, /*stamp_s=*/0);
//   absl::StatusOr<PlanAttempt> plan = backend.PlanInitial(state, goal);
//   absl::StatusOr<BackendStep> step = backend.Step(state);
//   fly *backend.active_trajectory() from backend.active_start_stamp_s()
//   backend.Close();
//
// Thread safety: implementations are thread-compatible (one trial, one
// thread).
#ifndef BLINDSPOT_CORE_SIM_PLANNER_BACKEND_H_
#define BLINDSPOT_CORE_SIM_PLANNER_BACKEND_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <optional>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/map/occupancy_map.h"
#include "core/occlusion/candidates.h"
#include "core/session/vehicle_session.h"
#include "core/sim/trial.h"
#include "core/sim/world.h"
#include "core/trajectory/piecewise_trajectory.h"

namespace blindspot::sim {

// What PlanInitial decided.
struct PlanAttempt {
  // OK: the plan is the active trajectory. Otherwise the planner's error
  // (code and message as the session returns them); the trial then ends
  // with PLANNING_FAILURE.
  absl::Status planner_status;
};

// What one planning cycle did, as far as the loop needs it.
struct BackendStep {
  // The decisions made during the step, in order.
  std::vector<session::DecisionRecord> decisions;
  // The live candidate set after the step, when the step created one (a
  // kCandidatesCreated decision); absent otherwise.
  std::optional<occlusion::CandidateSet> created_candidates;
  // The index of the candidate switched to, when the step's candidate
  // decision switched.
  std::optional<int> switched_candidate_index;
};

class PlannerBackend {
 public:
  virtual ~PlannerBackend() = default;

  // Creates the vehicle for `config`. Called once, first.
  virtual absl::Status Create(const session::SessionConfig& config) = 0;

  // Fuses one depth frame (borrowed for the call) seen from T_world_camera
  // (optical frame) at stamp_s. The pose is used as the receiver of the
  // wire sees it (map::WireRoundTrip), so that every backend fuses the
  // same map.
  virtual absl::Status UpdateMap(const map::DepthImageView& image,
                                 const Eigen::Isometry3d& T_world_camera,
                                 double stamp_s) = 0;

  // Plans from `state` to `goal_world`; on success the plan is the active
  // trajectory from state.stamp_s.
  virtual absl::StatusOr<PlanAttempt> PlanInitial(
      const session::VehicleState& state,
      const Eigen::Vector3d& goal_world) = 0;

  // One planning cycle at the state's stamp, without sensor data (frames
  // go through UpdateMap).
  virtual absl::StatusOr<BackendStep> Step(
      const session::VehicleState& state) = 0;

  // The trajectory to fly (null before the first successful plan): local
  // time t is stamp active_start_stamp_s() + t. Valid until the next
  // non-const call.
  virtual const trajectory::PiecewiseTrajectory* active_trajectory() const = 0;
  virtual double active_start_stamp_s() const = 0;

  // Totals since Create.
  virtual absl::StatusOr<session::SessionCounters> Counters() = 0;
  // The most recent `max_count` decisions, oldest first.
  virtual absl::StatusOr<std::vector<session::DecisionRecord>> LastDecisions(
      int max_count) = 0;
  // The horizontal slice at height z_m of the known map over the map's
  // bounds (SliceOf).
  virtual absl::StatusOr<MapSlice> KnownMapSlice(double z_m) = 0;

  // Writes the world's truth into the vehicle's map (SeedMapWithWorld,
  // core/sim/map_truth.h) before the flight: the --known_world bound. Only
  // an in-process map can be seeded; this default says so (Unimplemented).
  virtual absl::Status SeedKnownWorld(const World& world);

  // Releases the vehicle (the remote one is deleted). Called once, last;
  // the backend is unusable afterwards.
  virtual absl::Status Close() = 0;
};

// The slice of `map` at height z_m over `bounds` (its cell grid, corners
// included), each cell's map::CellState. Cost: one State() per cell.
MapSlice SliceOf(const map::OccupancyMap& map,
                 const Eigen::AlignedBox3d& bounds, double z_m);

}  // namespace blindspot::sim

#endif  // BLINDSPOT_CORE_SIM_PLANNER_BACKEND_H_
