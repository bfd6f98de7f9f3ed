// RemoteBackend: the simulator's planner on a blindspot server. It
// implements sim::PlannerBackend (core/sim/planner_backend.h) over
// blindspot::Client (client/client.h): one vehicle per trial, created with
// the trial's session configuration (server::ToProto of it, so the server
// runs the same parameters), fed depth images (UpdateMap) and asked one
// Step per planning cycle; the known map comes back at the end through
// ExportMap. The same scenario, planner and seed give the same report as
// the in-process SessionBackend (docs/SCENARIOS.md), except the measured
// compute times.
//
// Every server error ends the trial with the server's status (same code,
// the message prefixed with the call); nothing aborts. A failed initial
// plan is the planner's verdict (PLANNING_FAILURE), as in-process; it is
// told apart from a lost vehicle by asking the server for the vehicle.
//
// Usage:
//   ClientOptions client_options;
//   client_options.target = "127.0.0.1:50051";
//   auto client = Client::Connect(client_options);
//   sim::RemoteBackend backend(**client,
//       sim::SimVehicleId(scenario.name(), options.mode, seed));
//   absl::StatusOr<sim::TrialResult> r =
//       sim::FlyTrial(scenario, world, options, seed, backend);
//
// Thread safety: thread-compatible (one trial, one thread); several
// backends may share one Client.
#ifndef BLINDSPOT_CLIENT_SIM_BACKEND_H_
#define BLINDSPOT_CLIENT_SIM_BACKEND_H_

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/time/time.h"
#include "client/client.h"
#include "core/map/occupancy_map.h"
#include "core/session/vehicle_session.h"
#include "core/sim/planner_backend.h"
#include "core/trajectory/piecewise_trajectory.h"

namespace blindspot::sim {

// A vehicle id unique to one trial of this process:
// "sim-<scenario>-<planner>-<seed>-<pid>-<n>", n counting the ids made so
// far. Characters outside [A-Za-z0-9._-] in the scenario name become '_'
// and the name is cut to 64 characters, so the id is always valid
// (planner.proto: 1-128 characters).
std::string SimVehicleId(const std::string& scenario_name,
                         session::PlannerMode mode, int64_t seed);

struct RemoteBackendOptions {
  // Deadline of each planning call and of the map export (unset: the
  // client's default).
  std::optional<absl::Duration> call_deadline;
  // Deadline of the DeleteVehicle a destructor sends when Close() was not
  // called.
  absl::Duration cleanup_deadline = absl::Seconds(2);
};

class RemoteBackend : public PlannerBackend {
 public:
  // `client` must outlive the backend. `vehicle_id` must not exist on the
  // server (Create fails with ALREADY_EXISTS otherwise).
  RemoteBackend(Client& client, std::string vehicle_id,
                RemoteBackendOptions options = {});
  // Deletes the vehicle (best effort) when it was created and Close() was
  // not called.
  ~RemoteBackend() override;
  RemoteBackend(const RemoteBackend&) = delete;
  RemoteBackend& operator=(const RemoteBackend&) = delete;

  // CreateVehicle with ToProto(config). ALREADY_EXISTS when the id was
  // taken (also when the existing vehicle has the same config: its state
  // is not this trial's); FAILED_PRECONDITION when the server's effective
  // config differs from the one sent (naming the field).
  absl::Status Create(const session::SessionConfig& config) override;
  // UpdateMap with the image as the wire's depth image (float32 m or
  // uint16 mm, as the view holds) and the pose as a quaternion.
  absl::Status UpdateMap(const map::DepthImageView& image,
                         const Eigen::Isometry3d& T_world_camera,
                         double stamp_s) override;
  absl::StatusOr<PlanAttempt> PlanInitial(
      const session::VehicleState& state,
      const Eigen::Vector3d& goal_world) override;
  absl::StatusOr<BackendStep> Step(const session::VehicleState& state) override;
  const trajectory::PiecewiseTrajectory* active_trajectory() const override;
  double active_start_stamp_s() const override;
  // GetVehicle.
  absl::StatusOr<session::SessionCounters> Counters() override;
  absl::StatusOr<std::vector<session::DecisionRecord>> LastDecisions(
      int max_count) override;
  // ExportMap, loaded through a temporary .bt file with the vehicle's map
  // configuration.
  absl::StatusOr<MapSlice> KnownMapSlice(double z_m) override;
  // DeleteVehicle (when Create created it).
  absl::Status Close() override;

  const std::string& vehicle_id() const { return vehicle_id_; }

 private:
  CallOptions Call() const;
  absl::Status CheckOpen() const;
  // Makes `wire` the active trajectory unless it is the one held already.
  absl::Status SetActive(const ::blindspot::v1::Trajectory& wire);

  Client& client_;
  const std::string vehicle_id_;
  const RemoteBackendOptions options_;
  bool created_ = false;
  bool closed_ = false;
  map::OccupancyMapConfig map_config_;
  std::optional<trajectory::PiecewiseTrajectory> active_;
  double active_start_stamp_s_ = 0.0;
  uint64_t active_id_ = 0;
};

}  // namespace blindspot::sim

#endif  // BLINDSPOT_CLIENT_SIM_BACKEND_H_
