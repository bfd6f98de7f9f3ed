#include "core/sim/session_backend.h"

#include <algorithm>
#include <utility>

#include "core/map/pose_wire.h"
#include "core/sim/map_truth.h"

namespace blindspot::sim {

absl::Status SessionBackend::CheckCreated() const {
  if (closed_) {
    return absl::FailedPreconditionError("SessionBackend: already closed");
  }
  if (session_ == nullptr) {
    return absl::FailedPreconditionError("SessionBackend: Create not called");
  }
  return absl::OkStatus();
}

absl::Status SessionBackend::Create(const session::SessionConfig& config) {
  if (session_ != nullptr || closed_) {
    return absl::FailedPreconditionError("SessionBackend: Create called twice");
  }
  absl::StatusOr<std::unique_ptr<session::VehicleSession>> created =
      session::VehicleSession::Create(config);
  if (!created.ok()) return created.status();
  session_ = *std::move(created);
  return absl::OkStatus();
}

absl::Status SessionBackend::UpdateMap(const map::DepthImageView& image,
                                       const Eigen::Isometry3d& T_world_camera,
                                       double stamp_s) {
  if (absl::Status s = CheckCreated(); !s.ok()) return s;
  const session::SensorFrame frame =
      session::DepthFrame{image, map::WireRoundTrip(T_world_camera)};
  return session_->UpdateMap(frame, stamp_s).status();
}

absl::StatusOr<PlanAttempt> SessionBackend::PlanInitial(
    const session::VehicleState& state, const Eigen::Vector3d& goal_world) {
  if (absl::Status s = CheckCreated(); !s.ok()) return s;
  PlanAttempt attempt;
  attempt.planner_status = session_->PlanInitial(state, goal_world).status();
  return attempt;
}

absl::StatusOr<BackendStep> SessionBackend::Step(
    const session::VehicleState& state) {
  if (absl::Status s = CheckCreated(); !s.ok()) return s;
  absl::StatusOr<session::StepResult> step = session_->Step(nullptr, state);
  if (!step.ok()) return step.status();
  BackendStep out;
  out.decisions = std::move(step->decisions);
  for (const session::DecisionRecord& d : out.decisions) {
    if (d.kind == session::DecisionKind::kCandidatesCreated &&
        session_->candidates()) {
      out.created_candidates = *session_->candidates();
      break;
    }
  }
  if (step->candidate_decision && step->candidate_decision->decision &&
      step->candidate_decision->kind == occlusion::SwitchKind::kSwitch) {
    out.switched_candidate_index =
        step->candidate_decision->decision->candidate_index;
  }
  return out;
}

const trajectory::PiecewiseTrajectory* SessionBackend::active_trajectory()
    const {
  return session_ ? session_->active_trajectory() : nullptr;
}

double SessionBackend::active_start_stamp_s() const {
  return session_ ? session_->active_start_stamp_s() : 0.0;
}

absl::StatusOr<session::SessionCounters> SessionBackend::Counters() {
  if (absl::Status s = CheckCreated(); !s.ok()) return s;
  return session_->counters();
}

absl::StatusOr<std::vector<session::DecisionRecord>>
SessionBackend::LastDecisions(int max_count) {
  if (absl::Status s = CheckCreated(); !s.ok()) return s;
  const auto& history = session_->history();
  const size_t keep = std::min<size_t>(
      history.size(), static_cast<size_t>(std::max(0, max_count)));
  return std::vector<session::DecisionRecord>(history.end() - keep,
                                              history.end());
}

absl::StatusOr<MapSlice> SessionBackend::KnownMapSlice(double z_m) {
  if (absl::Status s = CheckCreated(); !s.ok()) return s;
  return SliceOf(session_->map(), session_->map().config().bounds_m, z_m);
}

absl::Status SessionBackend::SeedKnownWorld(const World& world) {
  if (absl::Status s = CheckCreated(); !s.ok()) return s;
  SeedMapWithWorld(world, &session_->mutable_map());
  return absl::OkStatus();
}

absl::Status SessionBackend::Close() {
  if (absl::Status s = CheckCreated(); !s.ok()) return s;
  session_.reset();
  closed_ = true;
  return absl::OkStatus();
}

}  // namespace blindspot::sim
