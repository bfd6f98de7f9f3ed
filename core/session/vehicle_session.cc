#include "core/session/vehicle_session.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/initial/plan_error.h"

namespace blindspot::session {
namespace {

using Eigen::Vector3d;
using trajectory::BoundaryState;
using trajectory::PiecewiseTrajectory;

absl::Status Prefixed(const absl::Status& s, const char* prefix) {
  if (s.ok()) return s;
  return absl::Status(s.code(), absl::StrCat(prefix, s.message()));
}

std::string Fmt(const Vector3d& v) {
  return absl::StrFormat("(%.2f, %.2f, %.2f)", v.x(), v.y(), v.z());
}

// "to local goal (x, y, z)", and where it lies when the window held no way.
std::string LocalGoalText(const initial::InitialPlan& plan) {
  return absl::StrCat("to local goal ", Fmt(plan.local_goal),
                      plan.border_goal ? " on the window's border" : "");
}

PiecewiseTrajectory Single(const trajectory::UniformBspline& spline) {
  PiecewiseTrajectory t;
  // A single segment has no join to check.
  t.Append(spline).IgnoreError();
  return t;
}

}  // namespace

const char* PlannerModeName(PlannerMode mode) {
  switch (mode) {
    case PlannerMode::kFramework:
      return "framework";
    case PlannerMode::kOptimistic:
      return "optimistic";
    case PlannerMode::kConservative:
      return "conservative";
  }
  return "unknown";
}

absl::StatusOr<PlannerMode> ParsePlannerMode(const std::string& name) {
  for (PlannerMode m : {PlannerMode::kFramework, PlannerMode::kOptimistic,
                        PlannerMode::kConservative}) {
    if (name == PlannerModeName(m)) return m;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("planner mode '", name,
                   "' is not one of framework, optimistic, conservative"));
}

const char* InitialPlannerKindName(InitialPlannerKind kind) {
  switch (kind) {
    case InitialPlannerKind::kEgo:
      return "ego";
    case InitialPlannerKind::kGuided:
      return "guided";
  }
  return "unknown";
}

absl::StatusOr<InitialPlannerKind> ParseInitialPlannerKind(
    const std::string& name) {
  for (InitialPlannerKind k :
       {InitialPlannerKind::kEgo, InitialPlannerKind::kGuided}) {
    if (name == InitialPlannerKindName(k)) return k;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("initial planner '", name, "' is not one of ego, guided"));
}

namespace {

// The EGO planner's configuration for a session: EGO's values, with the
// session's limits, horizon and control point spacing.
initial::EgoPlannerConfig EgoConfigFor(const SessionConfig& c) {
  initial::EgoPlannerConfig e;
  e.max_speed_mps = c.planner.max_speed_mps;
  e.max_accel_mps2 = c.planner.max_accel_mps2;
  e.planning_horizon_m = c.planner.planning_horizon_m;
  e.control_point_spacing_m = c.planner.control_point_spacing_m;
  return e;
}

}  // namespace

const char* DecisionKindName(DecisionKind kind) {
  switch (kind) {
    case DecisionKind::kPlanInitial:
      return "PLAN_INITIAL";
    case DecisionKind::kReplanCollision:
      return "REPLAN_COLLISION";
    case DecisionKind::kReplanPeriodic:
      return "REPLAN_PERIODIC";
    case DecisionKind::kReplanFallback:
      return "REPLAN_FALLBACK";
    case DecisionKind::kReplanFailed:
      return "REPLAN_FAILED";
    case DecisionKind::kEmergencyStop:
      return "EMERGENCY_STOP";
    case DecisionKind::kCandidatesCreated:
      return "CANDIDATES_CREATED";
    case DecisionKind::kSwitch:
      return "SWITCH";
    case DecisionKind::kDiscard:
      return "DISCARD";
    case DecisionKind::kGoalReached:
      return "GOAL_REACHED";
  }
  return "UNKNOWN";
}

absl::Status ValidateSessionConfig(const SessionConfig& c) {
  if (absl::Status s = map::OccupancyMap::ValidateConfig(c.map); !s.ok()) {
    return Prefixed(s, "map.");
  }
  if (absl::Status s = initial::ValidateInitialPlannerConfig(c.planner);
      !s.ok()) {
    return Prefixed(s, "planner.");
  }
  if (absl::Status s = occlusion::ValidateOcclusionConfig(c.occlusion);
      !s.ok()) {
    return Prefixed(s, "occlusion.");
  }
  if (absl::Status s = occlusion::ValidateBlindMotionConfig(c.blind_motion);
      !s.ok()) {
    return s;
  }
  // One quantity held by two parts of the config: the copies must agree.
  struct SameQuantity {
    double a;
    const char* a_name;
    double b;
    const char* b_name;
    const char* what;
  };
  for (const SameQuantity& q :
       {SameQuantity{c.map.max_range_m, "map.max_range_m",
                     c.occlusion.sensor_range_m, "occlusion.sensor_range_m",
                     "the sensor range d_s"},
        SameQuantity{c.planner.max_accel_mps2, "planner.max_accel_mps2",
                     c.occlusion.max_accel_mps2, "occlusion.max_accel_mps2",
                     "a_max"},
        SameQuantity{c.planner.max_speed_mps, "planner.max_speed_mps",
                     c.occlusion.max_speed_mps, "occlusion.max_speed_mps",
                     "the speed limit per axis"}}) {
    if (q.a != q.b) {
      return absl::InvalidArgumentError(
          absl::StrCat(q.a_name, " (", q.a, ") must equal ", q.b_name, " (",
                       q.b, "): both are ", q.what));
    }
  }
  using Field = std::pair<double, const char*>;
  for (const Field& f : {Field{c.replan_distance_m, "replan_distance_m"},
                         Field{c.emergency_horizon_s, "emergency_horizon_s"},
                         Field{c.goal_tolerance_m, "goal_tolerance_m"}}) {
    if (!(f.first > 0.0) || !std::isfinite(f.first)) {
      return absl::InvalidArgumentError(
          absl::StrCat(f.second, " must be finite and > 0, got ", f.first));
    }
  }
  if (!(c.emergency_min_stop_factor > 0.0 &&
        c.emergency_min_stop_factor <= 2.0)) {
    return absl::InvalidArgumentError(
        "emergency_min_stop_factor must be in (0, 2]");
  }
  if (!(c.no_replan_goal_distance_m >= 0.0)) {
    return absl::InvalidArgumentError("no_replan_goal_distance_m must be >= 0");
  }
  if (c.initial_planner != InitialPlannerKind::kEgo &&
      c.initial_planner != InitialPlannerKind::kGuided) {
    return absl::InvalidArgumentError(
        "initial_planner must be kEgo or kGuided");
  }
  if (absl::Status s = initial::ValidateEgoPlannerConfig(EgoConfigFor(c));
      !s.ok()) {
    return Prefixed(s, "planner (as the EGO planner's).");
  }
  for (const Field& f :
       {Field{c.ego.no_replan_goal_distance_m, "ego.no_replan_goal_distance_m"},
        Field{c.ego.emergency_time_s, "ego.emergency_time_s"},
        Field{c.ego.resume_speed_mps, "ego.resume_speed_mps"}}) {
    if (!(f.first >= 0.0) || !std::isfinite(f.first)) {
      return absl::InvalidArgumentError(
          absl::StrCat(f.second, " must be finite and >= 0, got ", f.first));
    }
  }
  if (!(c.ego.collision_check_fraction > 0.0 &&
        c.ego.collision_check_fraction <= 1.0)) {
    return absl::InvalidArgumentError(
        "ego.collision_check_fraction must be in (0, 1]");
  }
  for (const Field& f :
       {Field{c.ego.collision_check_period_s, "ego.collision_check_period_s"},
        Field{c.ego.emergency_hold_s, "ego.emergency_hold_s"}}) {
    if (!(f.first > 0.0) || !std::isfinite(f.first)) {
      return absl::InvalidArgumentError(
          absl::StrCat(f.second, " must be finite and > 0, got ", f.first));
    }
  }
  if (c.history_limit < 0) {
    return absl::InvalidArgumentError("history_limit must be >= 0");
  }
  return absl::OkStatus();
}

namespace {

bool SameMapConfig(const map::OccupancyMapConfig& a,
                   const map::OccupancyMapConfig& b) {
  return a.resolution_m == b.resolution_m &&
         a.window_size_m == b.window_size_m &&
         a.window_recenter_distance_m == b.window_recenter_distance_m &&
         a.prob_hit == b.prob_hit && a.prob_miss == b.prob_miss &&
         a.clamping_min == b.clamping_min && a.clamping_max == b.clamping_max &&
         a.occupancy_threshold == b.occupancy_threshold &&
         a.max_range_m == b.max_range_m &&
         a.inflation_radius_m == b.inflation_radius_m &&
         a.free_ray_stop_after_seen_cells == b.free_ray_stop_after_seen_cells &&
         a.deferred_write_back_cells_per_insert ==
             b.deferred_write_back_cells_per_insert &&
         a.depth_integration == b.depth_integration &&
         a.depth_noise_std_m == b.depth_noise_std_m &&
         a.depth_noise_quadratic_per_m == b.depth_noise_quadratic_per_m &&
         a.bounds_m.min() == b.bounds_m.min() &&
         a.bounds_m.max() == b.bounds_m.max();
}

// The config as the session runs it: the mode decides unknown cells, and
// the conservative mode plans with the guided planner (EGO's map has no
// unknown-as-occupied option: docs/EGO-PLANNER.md section 4).
SessionConfig Effective(const SessionConfig& config) {
  SessionConfig c = config;
  c.planner.astar.unknown_is_occupied = c.mode == PlannerMode::kConservative;
  if (c.mode == PlannerMode::kConservative) {
    c.initial_planner = InitialPlannerKind::kGuided;
  }
  return c;
}

}  // namespace

absl::StatusOr<std::unique_ptr<VehicleSession>> VehicleSession::Create(
    const SessionConfig& config) {
  if (absl::Status s = ValidateSessionConfig(config); !s.ok()) return s;
  const SessionConfig c = Effective(config);
  map::OccupancyMap map(c.map);
  return std::unique_ptr<VehicleSession>(new VehicleSession(c, std::move(map)));
}

absl::StatusOr<std::unique_ptr<VehicleSession>> VehicleSession::Restore(
    const SessionConfig& config, map::OccupancyMap map,
    const SessionSnapshot& snapshot) {
  if (absl::Status s = ValidateSessionConfig(config); !s.ok()) return s;
  if (!SameMapConfig(map.config(), config.map)) {
    return absl::InvalidArgumentError(
        "Restore: the map was not built with config.map");
  }
  if (snapshot.active && snapshot.active->id >= snapshot.next_trajectory_id) {
    return absl::InvalidArgumentError(absl::StrCat(
        "Restore: active trajectory id ", snapshot.active->id,
        " is not below next_trajectory_id ", snapshot.next_trajectory_id));
  }
  if (snapshot.candidates && !snapshot.active) {
    return absl::InvalidArgumentError(
        "Restore: a candidate set needs its active trajectory");
  }
  if (snapshot.active && !snapshot.goal) {
    return absl::InvalidArgumentError(
        "Restore: an active trajectory needs its goal");
  }
  auto session = std::unique_ptr<VehicleSession>(
      new VehicleSession(Effective(config), std::move(map)));
  if (snapshot.active) {
    const SessionSnapshot::ActiveTrajectory& a = *snapshot.active;
    session->active_ = Active{a.trajectory,
                              a.start_stamp_s,
                              a.id,
                              a.local_goal,
                              a.planned_from,
                              a.emergency_hold,
                              a.blind_release_local_s,
                              a.emergency_stop,
                              a.unoptimized_fallback};
  }
  if (snapshot.ego_planner && session->ego_planner_) {
    if (absl::Status s =
            session->ego_planner_->RestoreState(*snapshot.ego_planner);
        !s.ok()) {
      return Prefixed(s, "Restore: ego_planner: ");
    }
  }
  session->last_collision_check_stamp_s_ =
      snapshot.last_collision_check_stamp_s;
  session->ego_replan_pending_ = snapshot.ego_replan_pending;
  session->candidates_ = snapshot.candidates;
  session->goal_ = snapshot.goal;
  session->last_stamp_s_ = snapshot.last_stamp_s;
  session->last_map_stamp_s_ = snapshot.last_map_stamp_s;
  session->last_position_ = snapshot.last_position;
  session->next_trajectory_id_ = snapshot.next_trajectory_id;
  session->goal_reached_ = snapshot.goal_reached;
  session->counters_ = snapshot.counters;
  if (snapshot.window_origin) {
    session->map_.SetWindowOrigin(*snapshot.window_origin);
  }
  return session;
}

SessionSnapshot VehicleSession::Snapshot() const {
  SessionSnapshot s;
  if (active_) {
    s.active = SessionSnapshot::ActiveTrajectory{active_->trajectory,
                                                 active_->start_stamp_s,
                                                 active_->id,
                                                 active_->local_goal,
                                                 active_->planned_from,
                                                 active_->emergency_hold,
                                                 active_->blind_release_local_s,
                                                 active_->emergency_stop,
                                                 active_->unoptimized_fallback};
  }
  if (ego_planner_) s.ego_planner = ego_planner_->State();
  s.last_collision_check_stamp_s = last_collision_check_stamp_s_;
  s.ego_replan_pending = ego_replan_pending_;
  s.candidates = candidates_;
  s.goal = goal_;
  s.last_stamp_s = last_stamp_s_;
  s.last_map_stamp_s = last_map_stamp_s_;
  s.last_position = last_position_;
  s.next_trajectory_id = next_trajectory_id_;
  s.goal_reached = goal_reached_;
  s.counters = counters_;
  s.window_origin = map_.window().origin();
  return s;
}

absl::Status VehicleSession::Reconfigure(const SessionConfig& config) {
  if (absl::Status s = ValidateSessionConfig(config); !s.ok()) return s;
  if (!SameMapConfig(config.map, config_.map)) {
    return absl::FailedPreconditionError(
        "map: the map configuration is fixed once the vehicle exists");
  }
  config_ = Effective(config);
  MakePlanner();
  candidates_.reset();
  while (static_cast<int>(history_.size()) > config_.history_limit) {
    history_.pop_front();
  }
  return absl::OkStatus();
}

absl::Status VehicleSession::ReplaceMap(map::OccupancyMap map) {
  if (!SameMapConfig(map.config(), config_.map)) {
    return absl::InvalidArgumentError(
        "ReplaceMap: the map was not built with config().map");
  }
  map.SetWindowOrigin(map_.window().origin());
  map.AdvanceRevision(map_.revision() + 1);
  map_ = std::move(map);
  map_.set_write_back_in_insert(false);
  candidates_.reset();
  return absl::OkStatus();
}

VehicleSession::VehicleSession(const SessionConfig& config,
                               map::OccupancyMap map)
    : config_(config), map_(std::move(map)) {
  map_.set_write_back_in_insert(false);  // see WriteBackMap()
  MakePlanner();
}

void VehicleSession::MakePlanner() {
  ego_planner_ = nullptr;
  guided_planner_ = nullptr;  // planner_ is replaced below
  last_collision_check_stamp_s_.reset();
  ego_replan_pending_ = false;
  if (config_.initial_planner == InitialPlannerKind::kEgo) {
    auto ego = std::make_unique<initial::EgoPlanner>(EgoConfigFor(config_));
    ego_planner_ = ego.get();
    planner_ = std::move(ego);
  } else {
    auto guided =
        std::make_unique<initial::AstarBsplinePlanner>(config_.planner);
    guided_planner_ = guided.get();
    planner_ = std::move(guided);
  }
}

absl::StatusOr<initial::InitialPlan> VehicleSession::PlanToGoal(
    const BoundaryState& start, const Vector3d& goal,
    std::optional<double> yaw_rad, std::optional<double>* release_local_s,
    std::string* note, const trajectory::Trajectory* flown, double flown_t_s) {
  release_local_s->reset();
  absl::StatusOr<initial::InitialPlan> plan =
      flown != nullptr && ego_planner_ != nullptr
          ? ego_planner_->PlanAlong(map_, start, goal, *flown, flown_t_s)
          : planner_->Plan(map_, start, goal);
  if (!plan.ok() || guided_planner_ == nullptr || !yaw_rad ||
      !config_.blind_motion.enabled ||
      config_.mode == PlannerMode::kConservative) {
    return plan;
  }
  const double hfov_rad = config_.occlusion.sensor_hfov_deg * M_PI / 180.0;
  auto blind_entry = [&](const initial::InitialPlan& p) {
    return occlusion::FindBlindEntry(
        map_, p.trajectory, start.p, *yaw_rad, hfov_rad,
        config_.planner.max_accel_mps2, config_.map.inflation_radius_m,
        config_.occlusion.evaluation_dt_s, config_.planner.max_speed_mps,
        config_.blind_motion);
  };
  const std::optional<occlusion::BlindEntry> entry = blind_entry(*plan);
  if (!entry || entry->safe) return plan;
  // The optimizer smooths the capped speed profile (its peak rises above
  // the cruise speed), so the capped plan is checked again and its cruise
  // lowered until it is braking-safe or at min_speed_mps.
  constexpr int kMaxCappings = 4;
  const double floor_mps = std::min(config_.blind_motion.min_speed_mps,
                                    config_.planner.max_speed_mps);
  double cruise_mps = entry->speed_cap_mps;
  absl::StatusOr<initial::InitialPlan> capped;
  std::optional<occlusion::BlindEntry> capped_entry;
  for (int i = 0; i < kMaxCappings; ++i) {
    absl::StatusOr<initial::InitialPlan> p =
        guided_planner_->PlanAtSpeed(map_, start, goal, cruise_mps);
    if (!p.ok()) {
      if (i == 0) capped = p.status();  // later: keep the last capped plan
      break;
    }
    capped = std::move(p);
    capped_entry = blind_entry(*capped);
    if (!capped_entry || capped_entry->safe || cruise_mps <= floor_mps) break;
    // The cruise the entry's condition asks for, scaled by how far the
    // plan's speed at t_see overshoots it.
    const double v_see =
        capped->trajectory.Velocity(capped_entry->t_see).norm();
    const double scale =
        v_see > 0.0 ? std::min(1.0, capped_entry->speed_cap_mps / v_see) : 1.0;
    cruise_mps =
        std::max(floor_mps, std::min(0.8 * cruise_mps, cruise_mps * scale));
  }
  if (!capped.ok()) {
    *note = absl::StrFormat(
        "; enters blind space at %s (t_see %.2f s) too fast, a plan at "
        "%.2f m/s failed (%s)",
        Fmt(entry->p_u), entry->t_see, cruise_mps, capped.status().message());
    return plan;
  }
  const occlusion::BlindEntry& e = capped_entry ? *capped_entry : *entry;
  *release_local_s = e.t_see;
  *note = absl::StrFormat(
      "; cruise %.2f m/s: enters blind space at %s %.0f deg outside the "
      "field of view, seen at t_see %.2f s%s",
      cruise_mps, Fmt(e.p_u), e.outside_fov_rad * 180.0 / M_PI, e.t_see,
      e.safe ? "" : " (not braking-safe at the lowest cruise)");
  return capped;
}

absl::Status VehicleSession::CheckState(const VehicleState& s) const {
  if (!s.p.allFinite())
    return absl::InvalidArgumentError("state.p must be finite");
  if (!s.v.allFinite())
    return absl::InvalidArgumentError("state.v must be finite");
  if (!s.a.allFinite())
    return absl::InvalidArgumentError("state.a must be finite");
  if (s.yaw_rad && !std::isfinite(*s.yaw_rad)) {
    return absl::InvalidArgumentError("state.yaw_rad must be finite");
  }
  if (!std::isfinite(s.stamp_s)) {
    return absl::InvalidArgumentError("state.stamp_s must be finite");
  }
  if (last_stamp_s_ && s.stamp_s < *last_stamp_s_) {
    return absl::FailedPreconditionError(
        absl::StrCat("state.stamp_s (", s.stamp_s,
                     ") is before the previous state's stamp (", *last_stamp_s_,
                     "): stamps must not go backwards"));
  }
  return absl::OkStatus();
}

double VehicleSession::LocalTime(double stamp_s) const {
  if (!active_) return 0.0;
  return std::clamp(stamp_s - active_->start_stamp_s, 0.0,
                    active_->trajectory.Duration());
}

void VehicleSession::Record(double stamp_s, DecisionKind kind,
                            std::string detail,
                            std::vector<DecisionRecord>* step_log) {
  DecisionRecord r{stamp_s, kind, std::move(detail)};
  if (step_log) step_log->push_back(r);
  if (config_.history_limit == 0) return;
  history_.push_back(std::move(r));
  while (static_cast<int>(history_.size()) > config_.history_limit) {
    history_.pop_front();
  }
}

void VehicleSession::SetActive(PiecewiseTrajectory traj, double start_stamp_s,
                               const Vector3d& local_goal,
                               const Vector3d& planned_from,
                               bool emergency_hold) {
  active_ = Active{std::move(traj),
                   start_stamp_s,
                   next_trajectory_id_++,
                   local_goal,
                   planned_from,
                   emergency_hold,
                   std::nullopt,
                   /*emergency_stop=*/false};
  candidates_.reset();
}

absl::StatusOr<MapUpdateResult> VehicleSession::UpdateMap(
    const SensorFrame& frame, double stamp_s) {
  if (!std::isfinite(stamp_s)) {
    return absl::InvalidArgumentError("stamp_s must be finite");
  }
  if (last_map_stamp_s_ && stamp_s < *last_map_stamp_s_) {
    return absl::FailedPreconditionError(absl::StrCat(
        "stamp_s (", stamp_s, ") is before the previous map update's stamp (",
        *last_map_stamp_s_, "): stamps must not go backwards"));
  }
  absl::StatusOr<map::InsertStats> stats;
  if (const auto* cloud = std::get_if<PointCloudFrame>(&frame)) {
    if (cloud->points_world == nullptr) {
      return absl::InvalidArgumentError("point cloud frame has no points");
    }
    map_.MoveWindowTo(cloud->sensor_origin_world);
    stats =
        map_.InsertPointCloud(*cloud->points_world, cloud->sensor_origin_world);
  } else {
    const auto& depth = std::get<DepthFrame>(frame);
    map_.MoveWindowTo(depth.T_world_camera.translation());
    stats = map_.InsertDepthImage(depth.image, depth.T_world_camera);
  }
  if (!stats.ok()) return stats.status();
  last_map_stamp_s_ = stamp_s;
  MapUpdateResult result;
  result.stats = *stats;
  result.revision = map_.revision();
  if (active_) {
    const double t =
        LocalTime(std::max(stamp_s, last_stamp_s_.value_or(stamp_s)));
    std::optional<double> hit = occlusion::FirstCollisionAhead(
        map_, active_->trajectory, t, config_.occlusion.evaluation_dt_s,
        ego_planner_ ? occlusion::InflatedStart::kCollides
                     : occlusion::InflatedStart::kMayLeave);
    if (hit) result.active_collision_stamp_s = active_->start_stamp_s + *hit;
  }
  if (candidates_) {
    occlusion::EvaluateCandidates(map_, last_position_, config_.occlusion,
                                  &*candidates_);
    result.candidates_rescored =
        static_cast<int>(candidates_->candidates.size());
  }
  return result;
}

absl::StatusOr<PlanResult> VehicleSession::PlanInitial(
    const VehicleState& state, const Vector3d& goal_world) {
  if (absl::Status s = CheckState(state); !s.ok()) return s;
  if (!goal_world.allFinite()) {
    return absl::InvalidArgumentError("goal must be finite");
  }
  const Eigen::AlignedBox3d& bounds = config_.map.bounds_m;
  if (!bounds.isEmpty() && !bounds.contains(goal_world)) {
    return absl::OutOfRangeError(
        absl::StrCat("goal ", Fmt(goal_world), " is outside the map bounds ",
                     Fmt(bounds.min()), " - ", Fmt(bounds.max())));
  }
  map_.MoveWindowTo(state.p);
  const BoundaryState start{state.p, state.v, state.a};
  if (ego_planner_) {
    // EGO plans its global reference when it is given a goal (FSM:120).
    if (absl::Status s = ego_planner_->SetGlobalReference(start, goal_world);
        !s.ok()) {
      return s;
    }
  }
  std::optional<double> release_local_s;
  std::string note;
  absl::StatusOr<initial::InitialPlan> plan =
      PlanToGoal(start, goal_world, state.yaw_rad, &release_local_s, &note);
  if (!plan.ok()) return plan.status();
  last_collision_check_stamp_s_.reset();
  ego_replan_pending_ = false;
  last_stamp_s_ = state.stamp_s;
  last_position_ = state.p;
  goal_ = goal_world;
  goal_reached_ = false;
  SetActive(Single(plan->trajectory), state.stamp_s, plan->local_goal, state.p);
  active_->blind_release_local_s = release_local_s;
  active_->unoptimized_fallback = plan->unoptimized_fallbacks > 0;
  ++counters_.plans;
  Record(state.stamp_s, DecisionKind::kPlanInitial,
         absl::StrCat(LocalGoalText(*plan), ", ",
                      absl::StrFormat("%.2f s", plan->trajectory.Duration()),
                      note),
         nullptr);
  return PlanResult{*std::move(plan), state.stamp_s};
}

ClassifyResult VehicleSession::Classify(const VehicleState& state,
                                        std::vector<DecisionRecord>* log) {
  ClassifyResult result;
  const double t_cur = LocalTime(state.stamp_s);
  result.trajectory_start_stamp_s = active_->start_stamp_s;
  result.occlusion =
      occlusion::ClassifyOcclusion(map_, active_->trajectory, t_cur, state.p,
                                   active_->local_goal, config_.occlusion);
  const occlusion::OcclusionResult& det = result.occlusion;
  if (det.occlusion_class == occlusion::OcclusionClass::kFree) return result;
  if (config_.mode != PlannerMode::kFramework) {
    result.note = absl::StrCat("mode ", PlannerModeName(config_.mode),
                               " creates no candidates");
    return result;
  }
  if (candidates_) {
    result.note = "a candidate set is live for the active trajectory";
    return result;
  }
  if (active_->unoptimized_fallback) {
    // eq. 10 takes v_avg (and so T_d and v_ij) from the active trajectory.
    // An unoptimized fallback's pace is its re-timing's (one start kink
    // stretches the whole spline, docs/ALGORITHM-NOTES.md "A slow seed is
    // optimized"), not the initial planner's, and a primary is flown whole
    // at it, past the planner's own next replan; the initial planner's
    // cycle replaces such a plan as in the optimistic mode.
    result.note =
        "no candidates: the active trajectory is an unoptimized fallback";
    return result;
  }
  absl::StatusOr<occlusion::CandidateSet> set = occlusion::GenerateCandidates(
      map_, active_->trajectory, det, active_->local_goal, state.yaw_rad,
      config_.occlusion);
  if (!set.ok()) {
    result.note = absl::StrCat("no candidates: ", set.status().message());
    return result;
  }
  occlusion::EvaluateCandidates(map_, state.p, config_.occlusion, &*set);
  const bool full = det.occlusion_class == occlusion::OcclusionClass::kFull;
  ++(full ? counters_.full_occlusions : counters_.partial_occlusions);
  if (det.cannot_stop_before_unknown) ++counters_.cannot_stop_before_unknown;
  // The dropped candidates by reason, in DropReason order.
  constexpr int kReasons =
      static_cast<int>(occlusion::DropReason::kNoBrakingRoom) + 1;
  std::array<int, kReasons> by_reason{};
  for (const occlusion::Candidate& c : set->candidates) {
    if (c.state == occlusion::CandidateState::kDropped) {
      ++by_reason[static_cast<int>(c.drop_reason)];
    }
  }
  std::string dropped;
  for (int r = 1; r < kReasons; ++r) {  // kNone is not a reason to drop
    if (by_reason[r] == 0) continue;
    absl::StrAppend(
        &dropped, dropped.empty() ? "; dropped " : ", ", by_reason[r], " ",
        occlusion::DropReasonName(static_cast<occlusion::DropReason>(r)));
  }
  Record(
      state.stamp_s, DecisionKind::kCandidatesCreated,
      absl::StrFormat(
          "%s: t_unk %.2f s, t_e %.2f s, %d primary, %d "
          "secondary of %d%s%s",
          occlusion::OcclusionClassName(det.occlusion_class),
          det.t_unk.value_or(0.0), set->t_e,
          set->num_in_state(occlusion::CandidateState::kPrimary),
          set->num_in_state(occlusion::CandidateState::kSecondary),
          static_cast<int>(set->candidates.size()), dropped,
          det.cannot_stop_before_unknown ? "; cannot stop before p_unk" : ""),
      log);
  candidates_ = *std::move(set);
  result.candidates_created = true;
  return result;
}

absl::StatusOr<ClassifyResult> VehicleSession::ClassifyOcclusion(
    const VehicleState& state) {
  if (absl::Status s = CheckState(state); !s.ok()) return s;
  if (!active_) {
    return absl::FailedPreconditionError(
        "no active trajectory: call PlanInitial first");
  }
  last_stamp_s_ = state.stamp_s;
  last_position_ = state.p;
  return Classify(state, nullptr);
}

CandidateDecision VehicleSession::Decide(const VehicleState& state,
                                         std::vector<DecisionRecord>* log) {
  CandidateDecision out;
  if (!candidates_) return out;
  if (candidates_->evaluated_revision != map_.revision()) {
    occlusion::EvaluateCandidates(map_, state.p, config_.occlusion,
                                  &*candidates_);
  }
  out.candidates = *candidates_;
  const double t_cur = LocalTime(state.stamp_s);
  // The connectors are planned from the candidates' ends, states the
  // vehicle is not in: on EGO each leaves its memory (reference, progress
  // along it, failure count, previous plan, generator) as its own replans
  // left it.
  initial::HypotheticalEgoPlanner hypothetical_ego(ego_planner_);
  initial::InitialPlanner& connector_planner =
      ego_planner_ != nullptr ? hypothetical_ego : *planner_;
  // On EGO a collision beyond what its check covers does not switch: EGO
  // alone flies on there and its periodic replan replaces the trajectory,
  // and the candidates with it (docs/ALGORITHM-NOTES.md, "On EGO a switch
  // waits for EGO's collision check"). The guided cycle checks the whole.
  const double check_end = ego_planner_ != nullptr
                               ? EgoCheckEnd(t_cur)
                               : std::numeric_limits<double>::infinity();
  occlusion::SwitchDecision d = occlusion::DecideSwitch(
      map_, active_->trajectory, t_cur, *candidates_, *goal_, connector_planner,
      config_.occlusion, check_end);
  out.kind = d.kind;
  switch (d.kind) {
    case occlusion::SwitchKind::kKeep:
      break;
    case occlusion::SwitchKind::kSwitch: {
      const occlusion::Candidate& c =
          candidates_->candidates[d.candidate_index];
      Record(state.stamp_s, DecisionKind::kSwitch,
             absl::StrFormat(
                 "collision at t=%.2f s on the trajectory (%.2f s "
                 "ahead); candidate %d (%s, F=%.3f) flown %.2f s, "
                 "then a connector to %s",
                 d.collision_time.value_or(0.0),
                 d.collision_time.value_or(t_cur) - t_cur, d.candidate_index,
                 d.secondary ? "secondary" : "primary", c.score.total,
                 d.candidate_flown_s, Fmt(d.connector->local_goal)),
             log);
      ++counters_.switches;
      ++counters_.plans;
      // Same time axis: the switched trajectory keeps T[0, t_e] as prefix.
      SetActive(d.trajectory, active_->start_stamp_s, d.connector->local_goal,
                state.p);
      // Its connector is most of what eq. 10's v_avg measures on it.
      active_->unoptimized_fallback = d.connector->unoptimized_fallbacks > 0;
      break;
    }
    case occlusion::SwitchKind::kDiscard:
      ++counters_.discards;
      Record(state.stamp_s, DecisionKind::kDiscard,
             absl::StrFormat("passed p_e (t_e %.2f s) with no collision",
                             candidates_->t_e),
             log);
      candidates_.reset();
      break;
    case occlusion::SwitchKind::kNoCandidate:
      ++counters_.no_candidate_fallbacks;
      candidates_.reset();
      out.replanned =
          Replan(state, DecisionKind::kReplanFallback, d.collision_time, log);
      break;
  }
  out.decision = std::move(d);
  return out;
}

absl::StatusOr<CandidateDecision> VehicleSession::GetBestCandidate(
    const VehicleState& state) {
  if (absl::Status s = CheckState(state); !s.ok()) return s;
  if (config_.mode != PlannerMode::kFramework) {
    return absl::FailedPreconditionError(
        absl::StrCat("mode ", PlannerModeName(config_.mode),
                     " has no candidates; only framework does"));
  }
  if (!active_) {
    return absl::FailedPreconditionError(
        "no active trajectory: call PlanInitial first");
  }
  last_stamp_s_ = state.stamp_s;
  last_position_ = state.p;
  return Decide(state, nullptr);
}

BoundaryState VehicleSession::PlanFrom(const VehicleState& state) const {
  // EGO-Planner replans from the state on the active trajectory at the
  // current time, so the new trajectory joins the flown one smoothly;
  // beyond its end, from the reported state.
  const bool on_traj =
      state.stamp_s - active_->start_stamp_s <= active_->trajectory.Duration();
  return on_traj ? active_->trajectory.StateAt(LocalTime(state.stamp_s))
                 : BoundaryState{state.p, state.v, state.a};
}

bool VehicleSession::Replan(const VehicleState& state, DecisionKind why,
                            std::optional<double> collision_local_s,
                            std::vector<DecisionRecord>* log,
                            std::optional<BoundaryState> from) {
  const double t_cur = LocalTime(state.stamp_s);
  const BoundaryState start = from ? *from : PlanFrom(state);
  map_.MoveWindowTo(start.p);
  std::optional<double> release_local_s;
  std::string note;
  // EGO takes its first guess from the trajectory being flown (its
  // planFromCurrentTraj, docs/EGO-PLANNER.md 1.5, 2.2(B)); after a switch
  // that is the candidate and its connector, not EGO's last plan, and the
  // connector (planned from the candidate's end) is not where the vehicle
  // is. Only a switch makes an active trajectory of several segments (the
  // prefix to t_e, the candidate, the connector); EGO's own plans and its
  // position hold are one. Past the trajectory's end t_cur is its end (EGO
  // clamps the same way, UB:64).
  const bool along_flown = ego_planner_ != nullptr && !from &&
                           active_->trajectory.num_segments() > 1;
  absl::StatusOr<initial::InitialPlan> plan =
      PlanToGoal(start, *goal_, state.yaw_rad, &release_local_s, &note,
                 along_flown ? &active_->trajectory : nullptr, t_cur);
  ego_replan_pending_ = ego_planner_ != nullptr && !plan.ok();
  if (plan.ok()) {
    ++counters_.replans;
    ++counters_.plans;
    Record(state.stamp_s, why,
           absl::StrCat("from ", Fmt(start.p), " ", LocalGoalText(*plan), note,
                        plan->initial_guess.empty() ? "" : "; first guess: ",
                        plan->initial_guess),
           log);
    SetActive(Single(plan->trajectory), state.stamp_s, plan->local_goal,
              start.p);
    active_->blind_release_local_s = release_local_s;
    active_->unoptimized_fallback = plan->unoptimized_fallbacks > 0;
    return true;
  }
  ++counters_.replan_failures;
  Record(state.stamp_s, DecisionKind::kReplanFailed,
         absl::StrCat(DecisionKindName(why), ": ", plan.status().message()),
         log);
  if (ego_planner_) {
    // EGO: stop only when the collision is near; else fly on and retry.
    if (collision_local_s &&
        *collision_local_s - t_cur < config_.ego.emergency_time_s) {
      ego_replan_pending_ = false;
      EgoEmergencyHold(state, log);
    }
    return false;
  }
  if (collision_local_s &&
      *collision_local_s - t_cur < config_.emergency_horizon_s) {
    EmergencyStop(state, log);
  }
  return false;
}

void VehicleSession::EgoEmergencyHold(const VehicleState& state,
                                      std::vector<DecisionRecord>* log) {
  // EGO holds the current (odometry) position: a trajectory at rest there;
  // the vehicle's controller does the braking (MGR:274-285).
  trajectory::Polynomial7::Coefficients c =
      trajectory::Polynomial7::Coefficients::Zero();
  c.col(0) = state.p;
  PiecewiseTrajectory traj;
  traj.Append(trajectory::Polynomial7(c, config_.ego.emergency_hold_s))
      .IgnoreError();  // first segment: no join
  ++counters_.emergency_stops;
  Record(
      state.stamp_s, DecisionKind::kEmergencyStop,
      absl::StrFormat("holding %s from %.2f m/s", Fmt(state.p), state.v.norm()),
      log);
  SetActive(std::move(traj), state.stamp_s, state.p, state.p,
            /*emergency_hold=*/true);
}

double VehicleSession::EgoCheckEnd(double t_cur) const {
  const double duration = active_->trajectory.Duration();
  const double t_part = config_.ego.collision_check_fraction * duration;
  return t_cur < t_part ? t_part : duration;
}

void VehicleSession::EgoCycle(const VehicleState& state,
                              std::vector<DecisionRecord>* log) {
  const EgoFsmConfig& fsm = config_.ego;
  const double t_cur = LocalTime(state.stamp_s);
  const double duration = active_->trajectory.Duration();
  // EMERGENCY_STOP: a new trajectory from the vehicle's state once it has
  // (nearly) stopped (FSM:323-338, GEN_NEW_TRAJ FSM:243-271: odometry p and
  // v, zero acceleration).
  if (active_->emergency_hold) {
    if (state.v.norm() < fsm.resume_speed_mps) {
      Replan(state, DecisionKind::kReplanPeriodic, std::nullopt, log,
             BoundaryState{state.p, state.v, Vector3d::Zero()});
    }
    return;
  }
  // The collision check at its rate, over the first part of the
  // trajectory (FSM:377-418).
  if (!last_collision_check_stamp_s_ ||
      state.stamp_s - *last_collision_check_stamp_s_ >=
          fsm.collision_check_period_s - 1e-9) {
    last_collision_check_stamp_s_ = state.stamp_s;
    const double t_end = EgoCheckEnd(t_cur);
    const std::optional<double> hit = occlusion::FirstCollisionAhead(
        map_, active_->trajectory, t_cur, config_.occlusion.evaluation_dt_s,
        occlusion::InflatedStart::kCollides);
    if (hit && *hit <= t_end) {
      Replan(state, DecisionKind::kReplanCollision, hit, log);
      return;
    }
  }
  // REPLAN_TRAJ: a failed replan is retried every cycle.
  if (ego_replan_pending_) {
    Replan(state, DecisionKind::kReplanPeriodic, std::nullopt, log);
    return;
  }
  // EXEC_TRAJ (FSM:288-321), on the reference at t_cur.
  const Vector3d on_trajectory = active_->trajectory.Position(t_cur);
  if (t_cur > duration - 0.01) {
    // EGO waits for a new goal here; short of ours, plan on.
    Replan(state, DecisionKind::kReplanPeriodic, std::nullopt, log);
  } else if ((on_trajectory - *goal_).norm() < fsm.no_replan_goal_distance_m) {
    return;
  } else if ((on_trajectory - active_->planned_from).norm() >=
             config_.replan_distance_m) {
    Replan(state, DecisionKind::kReplanPeriodic, std::nullopt, log);
  }
}

void VehicleSession::EmergencyStop(const VehicleState& state,
                                   std::vector<DecisionRecord>* log) {
  // Brake along the current direction at a constant deceleration |v| / T
  // over T, covering |v| T / 2: by default T = 2 |v| / a_max, half of
  // a_max (docs/METHOD.md section 7). A minimum-snap stop of the same T and
  // distance peaks at ~2.2 |v| / T, and its shortest (T = |v| / a_max)
  // asked more than the vehicle can give (docs/ALGORITHM-NOTES.md,
  // "Emergency stop").
  const BoundaryState start = PlanFrom(state);
  const double speed = start.v.norm();
  const double a_max = config_.planner.max_accel_mps2;
  // The gentlest stop whose path stays inside the bounds and out of
  // inflated occupancy: durations from 2 |v| / a_max down to
  // emergency_min_stop_factor |v| / a_max (each covering |v| T / 2); if
  // none is clear, the shortest.
  const double min_duration = config_.occlusion.evaluation_dt_s;
  trajectory::Polynomial7 brake;  // set by the first try
  double duration = 0.0;
  Vector3d stop = start.p;
  constexpr int kTries = 5;
  for (int i = 0; i < kTries; ++i) {
    const double factor =
        2.0 - (2.0 - config_.emergency_min_stop_factor) * i / (kTries - 1);
    const double T = std::max(factor * speed / a_max, min_duration);
    const Vector3d end = start.p + start.v * (0.5 * T);
    // p(t) = p0 + v0 t - v0 t^2 / (2 T): v(T) = 0, p(T) = end.
    trajectory::Polynomial7::Coefficients c =
        trajectory::Polynomial7::Coefficients::Zero();
    c.col(0) = start.p;
    c.col(1) = start.v;
    c.col(2) = -start.v / (2.0 * T);
    brake = trajectory::Polynomial7(c, T);
    duration = T;
    stop = end;
    PiecewiseTrajectory probe;
    probe.Append(brake).IgnoreError();
    const bool in_bounds = map_.InBounds(map_.IndexOf(end));
    if (in_bounds && !occlusion::FirstCollisionAhead(
                         map_, probe, 0.0, config_.occlusion.evaluation_dt_s)) {
      break;
    }
  }
  // An emergency stop already braking toward a stop point no farther
  // (within kSameStopM: planned again from its own state, a constant-
  // deceleration stop of the same factor ends where it does) is kept
  // (docs/ALGORITHM-NOTES.md, "Emergency stop").
  constexpr double kSameStopM = 1e-3;
  if (active_ && active_->emergency_stop &&
      (active_->local_goal - start.p).norm() <=
          (stop - start.p).norm() + kSameStopM) {
    return;
  }
  PiecewiseTrajectory traj;
  traj.Append(brake).IgnoreError();  // first segment: no join
  ++counters_.emergency_stops;
  Record(state.stamp_s, DecisionKind::kEmergencyStop,
         absl::StrFormat("braking from %.2f m/s over %.2f s to %s", speed,
                         duration, Fmt(stop)),
         log);
  SetActive(std::move(traj), state.stamp_s, stop, start.p);
  active_->emergency_stop = true;
}

absl::Status VehicleSession::CheckStep(const VehicleState& state) const {
  if (absl::Status s = CheckState(state); !s.ok()) return s;
  if (!active_ || !goal_) {
    return absl::FailedPreconditionError(
        "no active trajectory: call PlanInitial first");
  }
  return absl::OkStatus();
}

absl::StatusOr<MapUpdateResult> VehicleSession::UpdateMapForStep(
    const SensorFrame& frame, const VehicleState& state) {
  if (absl::Status s = CheckStep(state); !s.ok()) return s;
  return UpdateMap(frame, state.stamp_s);
}

absl::StatusOr<StepResult> VehicleSession::Step(const SensorFrame* frame,
                                                const VehicleState& state) {
  StepResult result;
  if (frame) {
    absl::StatusOr<MapUpdateResult> update = UpdateMapForStep(*frame, state);
    if (!update.ok()) return update.status();
    result.map_update = *update;
  } else if (absl::Status s = CheckStep(state); !s.ok()) {
    return s;
  }
  last_stamp_s_ = state.stamp_s;
  last_position_ = state.p;
  std::vector<DecisionRecord>* log = &result.decisions;

  const double to_goal = (state.p - *goal_).norm();
  if (!goal_reached_ && to_goal <= config_.goal_tolerance_m) {
    goal_reached_ = true;
    candidates_.reset();
    Record(state.stamp_s, DecisionKind::kGoalReached,
           absl::StrFormat("%.2f m from the goal", to_goal), log);
  }
  if (!goal_reached_) {
    const bool framework = config_.mode == PlannerMode::kFramework;
    bool handled = false;
    if (framework && candidates_) {
      result.candidate_decision = Decide(state, log);
      // A switch or the fallback replan made this step's trajectory. Keep
      // and discard: the initial planner's cycle goes on as without
      // candidates, and a trajectory it replaces takes the set with it
      // (SetActive); the set is then made anew below for the new one
      // (docs/ALGORITHM-NOTES.md, "Candidates do not hold back replans").
      const occlusion::SwitchKind kind = result.candidate_decision->kind;
      handled = kind == occlusion::SwitchKind::kSwitch ||
                kind == occlusion::SwitchKind::kNoCandidate;
    }
    if (!handled && ego_planner_) {
      EgoCycle(state, log);
    } else if (!handled) {
      const double t_cur = LocalTime(state.stamp_s);
      // A keep or discard has just checked this trajectory from t_cur on
      // this map; its answer is this cycle's.
      const std::optional<double> hit =
          result.candidate_decision && result.candidate_decision->decision
              ? result.candidate_decision->decision->collision_time
              : occlusion::FirstCollisionAhead(
                    map_, active_->trajectory, t_cur,
                    config_.occlusion.evaluation_dt_s);
      const bool ended = state.stamp_s - active_->start_stamp_s >=
                         active_->trajectory.Duration();
      // Progress and the distance to the goal are measured on the active
      // trajectory at the current time, as EGO-Planner's replan rule does
      // (its EXEC_TRAJ state evaluates the trajectory at t_cur): a vehicle
      // that lags its trajectory (open-loop clients, tracking error) would
      // otherwise trigger a replan from the same trajectory every cycle.
      // With perfect tracking both are the reported position.
      const Vector3d on_trajectory = active_->trajectory.Position(t_cur);
      const bool near_goal =
          (on_trajectory - *goal_).norm() <= config_.no_replan_goal_distance_m;
      const bool blind_released = active_->blind_release_local_s &&
                                  t_cur >= *active_->blind_release_local_s;
      if (hit) {
        Replan(state, DecisionKind::kReplanCollision, hit, log);
      } else if (ended || blind_released) {
        Replan(state, DecisionKind::kReplanPeriodic, std::nullopt, log);
      } else if (!near_goal && (on_trajectory - active_->planned_from).norm() >=
                                   config_.replan_distance_m) {
        Replan(state, DecisionKind::kReplanPeriodic, std::nullopt, log);
      }
    }
    if (framework && !candidates_) {
      result.occlusion = Classify(state, log).occlusion;
    }
  }
  result.goal_reached = goal_reached_;
  result.trajectory = active_->trajectory;
  result.trajectory_start_stamp_s = active_->start_stamp_s;
  result.trajectory_id = active_->id;
  return result;
}

}  // namespace blindspot::session
