// SessionBackend: the simulator's in-process planner, a
// session::VehicleSession behind the PlannerBackend interface
// (core/sim/planner_backend.h). The camera pose goes through
// map::WireRoundTrip before every map update, exactly as a server sees the
// pose a client sends, so in-process and remote flights fuse bit-identical
// maps.
//
// Usage:
//   SessionBackend backend;
//   absl::StatusOr<TrialResult> r =
//       FlyTrial(scenario, world, options, seed, backend);
//
// Thread safety: thread-compatible.
#ifndef BLINDSPOT_CORE_SIM_SESSION_BACKEND_H_
#define BLINDSPOT_CORE_SIM_SESSION_BACKEND_H_

#include <memory>
#include <vector>

#include "core/sim/planner_backend.h"

namespace blindspot::sim {

class SessionBackend : public PlannerBackend {
 public:
  SessionBackend() = default;

  // InvalidArgument for an invalid config; FailedPrecondition when called
  // twice.
  absl::Status Create(const session::SessionConfig& config) override;
  // FailedPrecondition before Create (likewise for the other calls);
  // otherwise the session's status.
  absl::Status UpdateMap(const map::DepthImageView& image,
                         const Eigen::Isometry3d& T_world_camera,
                         double stamp_s) override;
  absl::StatusOr<PlanAttempt> PlanInitial(
      const session::VehicleState& state,
      const Eigen::Vector3d& goal_world) override;
  absl::StatusOr<BackendStep> Step(const session::VehicleState& state) override;
  const trajectory::PiecewiseTrajectory* active_trajectory() const override;
  double active_start_stamp_s() const override;
  absl::StatusOr<session::SessionCounters> Counters() override;
  absl::StatusOr<std::vector<session::DecisionRecord>> LastDecisions(
      int max_count) override;
  absl::StatusOr<MapSlice> KnownMapSlice(double z_m) override;
  absl::Status SeedKnownWorld(const World& world) override;
  absl::Status Close() override;

  // The session (null before Create and after Close), for tests.
  const session::VehicleSession* session() const { return session_.get(); }

 private:
  absl::Status CheckCreated() const;

  std::unique_ptr<session::VehicleSession> session_;
  bool closed_ = false;
};

}  // namespace blindspot::sim

#endif  // BLINDSPOT_CORE_SIM_SESSION_BACKEND_H_
