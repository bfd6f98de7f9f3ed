#include "client/sim_backend.h"

#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <utility>

#include "absl/strings/str_cat.h"
#include "convert/convert.h"

namespace blindspot::sim {
namespace {

// The wire types (blindspot::sim::v1 is the simulator's own proto).
namespace api = ::blindspot::v1;

constexpr size_t kMaxNameChars = 64;

// The same code, the message prefixed with what was being done.
absl::Status Annotate(const absl::Status& status, const std::string& what) {
  if (status.ok()) return status;
  return absl::Status(status.code(),
                      absl::StrCat(what, ": ", status.message()));
}

// Codes the initial planner never returns (core/initial/plan_error.h and
// the session's state checks): they come from the transport or the server
// itself.
bool CannotBeThePlanner(absl::StatusCode code) {
  switch (code) {
    case absl::StatusCode::kInvalidArgument:
    case absl::StatusCode::kFailedPrecondition:
    case absl::StatusCode::kOutOfRange:
    case absl::StatusCode::kNotFound:
    case absl::StatusCode::kResourceExhausted:
    case absl::StatusCode::kAborted:
      return false;
    default:
      return true;
  }
}

}  // namespace

std::string SimVehicleId(const std::string& scenario_name,
                         session::PlannerMode mode, int64_t seed) {
  static std::atomic<uint64_t> next{0};
  std::string name = scenario_name.substr(0, kMaxNameChars);
  for (char& c : name) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') ||
                    (c >= '0' && c <= '9') || c == '.' || c == '_' || c == '-';
    if (!ok) c = '_';
  }
  return absl::StrCat("sim-", name, "-", session::PlannerModeName(mode), "-",
                      seed, "-", static_cast<int64_t>(getpid()), "-",
                      next.fetch_add(1));
}

RemoteBackend::RemoteBackend(Client& client, std::string vehicle_id,
                             RemoteBackendOptions options)
    : client_(client),
      vehicle_id_(std::move(vehicle_id)),
      options_(std::move(options)) {}

RemoteBackend::~RemoteBackend() {
  if (created_ && !closed_) {
    CallOptions call;
    call.deadline = options_.cleanup_deadline;
    // Best effort: the server may be gone.
    client_.DeleteVehicle(vehicle_id_, call).IgnoreError();
  }
}

CallOptions RemoteBackend::Call() const {
  CallOptions call;
  call.deadline = options_.call_deadline;
  return call;
}

absl::Status RemoteBackend::CheckOpen() const {
  if (closed_) {
    return absl::FailedPreconditionError(
        absl::StrCat("RemoteBackend ", vehicle_id_, ": already closed"));
  }
  if (!created_) {
    return absl::FailedPreconditionError(
        absl::StrCat("RemoteBackend ", vehicle_id_, ": Create not called"));
  }
  return absl::OkStatus();
}

absl::Status RemoteBackend::Create(const session::SessionConfig& config) {
  if (created_ || closed_) {
    return absl::FailedPreconditionError(
        absl::StrCat("RemoteBackend ", vehicle_id_, ": Create called twice"));
  }
  api::CreateVehicleRequest request;
  request.set_vehicle_id(vehicle_id_);
  *request.mutable_config() = convert::ToProto(config);
  absl::StatusOr<api::CreateVehicleResponse> response =
      client_.CreateVehicle(request, Call());
  const std::string what = absl::StrCat("CreateVehicle ", vehicle_id_);
  if (!response.ok()) return Annotate(response.status(), what);
  if (!response->created()) {
    // Someone else's vehicle (or a leftover of an earlier run): its map
    // and state are not this trial's, and it is not ours to delete.
    return absl::AlreadyExistsError(
        absl::StrCat(what, ": the vehicle exists already on the server"));
  }
  created_ = true;
  map_config_ = config.map;
  if (std::optional<std::string> field = convert::FirstDifference(
          request.config(), response->vehicle().config())) {
    return absl::FailedPreconditionError(
        absl::StrCat(what,
                     ": the server's effective config differs from "
                     "the trial's at config.",
                     *field));
  }
  return absl::OkStatus();
}

absl::Status RemoteBackend::UpdateMap(const map::DepthImageView& image,
                                      const Eigen::Isometry3d& T_world_camera,
                                      double stamp_s) {
  if (absl::Status s = CheckOpen(); !s.ok()) return s;
  api::UpdateMapRequest request;
  request.set_vehicle_id(vehicle_id_);
  request.set_stamp_s(stamp_s);
  *request.mutable_depth_image() = convert::ToProto(image, T_world_camera);
  absl::StatusOr<api::UpdateMapResponse> response =
      client_.UpdateMap(request, Call());
  return Annotate(response.status(),
                  absl::StrCat("UpdateMap at ", stamp_s, " s"));
}

absl::StatusOr<PlanAttempt> RemoteBackend::PlanInitial(
    const session::VehicleState& state, const Eigen::Vector3d& goal_world) {
  if (absl::Status s = CheckOpen(); !s.ok()) return s;
  api::PlanInitialRequest request;
  request.set_vehicle_id(vehicle_id_);
  *request.mutable_state() = convert::ToProto(state);
  *request.mutable_goal_m() = convert::ToProto(goal_world);
  absl::StatusOr<api::PlanInitialResponse> response =
      client_.PlanInitial(request, Call());
  const std::string what = absl::StrCat("PlanInitial at ", state.stamp_s, " s");
  if (!response.ok()) {
    if (CannotBeThePlanner(response.status().code())) {
      return Annotate(response.status(), what);
    }
    // NOT_FOUND and FAILED_PRECONDITION are also what the server says of
    // an unknown vehicle: make sure the vehicle is still there.
    api::GetVehicleRequest get;
    get.set_vehicle_id(vehicle_id_);
    if (absl::StatusOr<api::Vehicle> vehicle = client_.GetVehicle(get, Call());
        !vehicle.ok()) {
      return Annotate(response.status(),
                      absl::StrCat(what, " (and GetVehicle: ",
                                   vehicle.status().ToString(), ")"));
    }
    PlanAttempt attempt;
    attempt.planner_status = response.status();
    return attempt;
  }
  if (absl::Status s = SetActive(response->trajectory()); !s.ok()) {
    return Annotate(s, what);
  }
  return PlanAttempt{};
}

absl::StatusOr<BackendStep> RemoteBackend::Step(
    const session::VehicleState& state) {
  if (absl::Status s = CheckOpen(); !s.ok()) return s;
  api::StepRequest request;
  request.set_vehicle_id(vehicle_id_);
  *request.mutable_state() = convert::ToProto(state);
  absl::StatusOr<api::StepResponse> response = client_.Step(request, Call());
  const std::string what = absl::StrCat("Step at ", state.stamp_s, " s");
  if (!response.ok()) return Annotate(response.status(), what);

  BackendStep out;
  bool created = false;
  for (const api::Decision& d : response->decisions()) {
    out.decisions.push_back(convert::FromProto(d));
    created |=
        out.decisions.back().kind == session::DecisionKind::kCandidatesCreated;
  }
  if (created && response->has_candidates()) {
    absl::StatusOr<occlusion::CandidateSet> set =
        convert::FromProto(response->candidates(), "candidates");
    if (!set.ok()) {
      return absl::InternalError(
          absl::StrCat(what, ": the server sent a malformed candidate set: ",
                       set.status().message()));
    }
    out.created_candidates = *std::move(set);
  }
  if (response->has_decision() &&
      response->decision().kind() == api::SWITCH_KIND_SWITCH) {
    out.switched_candidate_index = response->decision().candidate_index();
  }
  if (absl::Status s = SetActive(response->trajectory()); !s.ok()) {
    return Annotate(s, what);
  }
  return out;
}

absl::Status RemoteBackend::SetActive(const api::Trajectory& wire) {
  if (active_ && wire.trajectory_id() == active_id_ &&
      wire.start_stamp_s() == active_start_stamp_s_) {
    return absl::OkStatus();
  }
  absl::StatusOr<trajectory::PiecewiseTrajectory> trajectory =
      convert::FromProto(wire, "trajectory");
  if (!trajectory.ok()) {
    return absl::InternalError(
        absl::StrCat("the server sent a malformed trajectory: ",
                     trajectory.status().message()));
  }
  active_ = *std::move(trajectory);
  active_start_stamp_s_ = wire.start_stamp_s();
  active_id_ = wire.trajectory_id();
  return absl::OkStatus();
}

const trajectory::PiecewiseTrajectory* RemoteBackend::active_trajectory()
    const {
  return active_ ? &*active_ : nullptr;
}

double RemoteBackend::active_start_stamp_s() const {
  return active_ ? active_start_stamp_s_ : 0.0;
}

absl::StatusOr<session::SessionCounters> RemoteBackend::Counters() {
  if (absl::Status s = CheckOpen(); !s.ok()) return s;
  api::GetVehicleRequest request;
  request.set_vehicle_id(vehicle_id_);
  absl::StatusOr<api::Vehicle> vehicle = client_.GetVehicle(request, Call());
  if (!vehicle.ok()) {
    return Annotate(vehicle.status(), absl::StrCat("GetVehicle ", vehicle_id_));
  }
  return convert::FromProto(vehicle->status().counters());
}

absl::StatusOr<std::vector<session::DecisionRecord>>
RemoteBackend::LastDecisions(int max_count) {
  if (absl::Status s = CheckOpen(); !s.ok()) return s;
  std::vector<session::DecisionRecord> out;
  if (max_count <= 0) return out;
  api::GetVehicleRequest request;
  request.set_vehicle_id(vehicle_id_);
  request.set_history_limit(max_count);
  absl::StatusOr<api::Vehicle> vehicle = client_.GetVehicle(request, Call());
  if (!vehicle.ok()) {
    return Annotate(vehicle.status(), absl::StrCat("GetVehicle ", vehicle_id_));
  }
  for (const api::Decision& d : vehicle->history()) {
    out.push_back(convert::FromProto(d));
  }
  return out;
}

absl::StatusOr<MapSlice> RemoteBackend::KnownMapSlice(double z_m) {
  if (absl::Status s = CheckOpen(); !s.ok()) return s;
  const std::string what = absl::StrCat("ExportMap ", vehicle_id_);
  absl::StatusOr<std::string> bt = client_.ExportMap(vehicle_id_, Call());
  if (!bt.ok()) return Annotate(bt.status(), what);

  absl::StatusOr<map::OccupancyMap> loaded =
      map::OccupancyMap::FromBtBytes(*bt, map_config_);
  if (!loaded.ok()) return Annotate(loaded.status(), what);
  return SliceOf(*loaded, map_config_.bounds_m, z_m);
}

absl::Status RemoteBackend::Close() {
  if (closed_) {
    return absl::FailedPreconditionError(
        absl::StrCat("RemoteBackend ", vehicle_id_, ": already closed"));
  }
  closed_ = true;
  if (!created_) return absl::OkStatus();
  return Annotate(client_.DeleteVehicle(vehicle_id_, Call()),
                  absl::StrCat("DeleteVehicle ", vehicle_id_));
}

}  // namespace blindspot::sim
