// VehicleSession: one vehicle's planning state: its occupancy map, its
// configuration, the active trajectory, the live candidate set and the
// history of decisions. Its operations mirror the service's RPCs
// (UpdateMap, PlanInitial, ClassifyOcclusion, GetBestCandidate) plus Step,
// the whole cycle in one call (docs/DESIGN.md, "Data flow of one vehicle").
//
// Time is always the caller's: every call carries a stamp in seconds on the
// vehicle's clock; nothing here reads a wall clock, so the same calls with
// the same stamps give bit-identical results.
//
// Modes (docs/METHOD.md section 7), chosen in SessionConfig::mode:
//  - kOptimistic: the initial planner alone with EGO-Planner's replanning
//    cycle: replan from the active trajectory's state at the current time
//    when it collides with a known occupied cell, or after flying
//    replan_distance_m since the last plan (not near the goal; both
//    measured on the active trajectory at the current time); when a
//    replan fails with the collision closer than emergency_horizon_s, brake
//    to a stop (emergency stop) and plan again from rest.
//  - kConservative: the same with unknown cells treated as occupied.
//  - kFramework: the optimistic cycle plus sections 2-5: detection every
//    cycle; candidates when PARTIAL or FULL; on a collision before t_e the
//    switch takes precedence over a replan; while candidates are live the
//    replanning cycle goes on, and a new active trajectory (a replan, a
//    switch) discards them: the next set is made for the new one.
// With SessionConfig::initial_planner = kEgo the replanning cycle above is
// EGO-Planner's FSM instead (EgoFsmConfig, EgoCycle): the collision check
// covers the first 2/3 of the trajectory at 20 Hz, a failed replan keeps
// the old trajectory and retries every cycle, and with the collision less
// than 1 s ahead the vehicle holds its position until it has stopped; the
// framework switches only for a collision within that first 2/3 (the whole
// once past it), as EGO replans only for one there.
//
// Usage:
//   auto session = VehicleSession::Create(SessionConfig{});
//   (*session)->PlanInitial(state, goal);
//   for (...) {
//     absl::StatusOr<StepResult> step = (*session)->Step(&frame, state);
//     fly step->trajectory from step->trajectory_start_stamp_s
//   }
//
// Thread safety: thread-compatible. The server holds one lock per session.
#ifndef BLINDSPOT_CORE_SESSION_VEHICLE_SESSION_H_
#define BLINDSPOT_CORE_SESSION_VEHICLE_SESSION_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/initial/ego_planner.h"
#include "core/initial/initial_planner.h"
#include "core/map/occupancy_map.h"
#include "core/occlusion/blind_motion.h"
#include "core/occlusion/candidates.h"
#include "core/occlusion/detection.h"
#include "core/occlusion/occlusion_config.h"
#include "core/occlusion/switching.h"
#include "core/trajectory/piecewise_trajectory.h"

namespace blindspot::session {

enum class PlannerMode { kFramework = 0, kOptimistic = 1, kConservative = 2 };
const char* PlannerModeName(PlannerMode mode);  // "framework", ...
// InvalidArgument naming the accepted names.
absl::StatusOr<PlannerMode> ParsePlannerMode(const std::string& name);

// The initial planner under every mode (issue 15):
//  - kEgo: EGO-Planner as released (core/initial/ego_planner.h,
//    docs/EGO-PLANNER.md) with its replanning FSM (EgoFsmConfig): the
//    paper's framework runs on it and is compared with it;
//  - kGuided: blindspot's map-aware A*-guided planner
//    (core/initial/initial_planner.h) with the cycle of earlier versions.
enum class InitialPlannerKind { kEgo = 0, kGuided = 1 };
const char* InitialPlannerKindName(InitialPlannerKind kind);  // "ego", ...
// InvalidArgument naming the accepted names.
absl::StatusOr<InitialPlannerKind> ParseInitialPlannerKind(
    const std::string& name);

// EGO-Planner's replanning FSM (docs/EGO-PLANNER.md section 1; ego-planner
// bfda512 plan_manage/src/ego_replan_fsm.cpp, "FSM", and launch values of
// advanced_param.xml, "ADV"), used when initial_planner is kEgo. The
// periodic replan distance is SessionConfig::replan_distance_m (FSM:311-318,
// ADV:49: 1.5 m, the same rule).
struct EgoFsmConfig {
  // No periodic replan while the reference is this close to the goal,
  // metres (FSM:306-310, ADV:50 thresh_no_replan).
  double no_replan_goal_distance_m = 2.0;
  // The collision check covers the trajectory from now to this fraction of
  // its duration (to its end once past it) (FSM:386-392).
  double collision_check_fraction = 2.0 / 3.0;
  // Period of the collision check, seconds (FSM:37: 20 Hz).
  double collision_check_period_s = 0.05;
  // A failed collision replan with the collision closer than this (s of
  // flight) stops the vehicle (FSM:403-406, ADV:53 emergency_time_).
  double emergency_time_s = 1.0;
  // The emergency stop holds the current position this long, seconds
  // (MGR:274-285: 6 equal control points at 1 s spacing, a 3 s spline).
  double emergency_hold_s = 3.0;
  // After an emergency stop a new trajectory is planned from the vehicle's
  // state once its speed is below this, m/s (FSM:332-333).
  double resume_speed_mps = 0.1;
};

struct SessionConfig {
  PlannerMode mode = PlannerMode::kFramework;
  // kGuided by default: on the REALISTIC loop it is the better initial
  // planner for the framework and as a baseline (docs/RESULTS.md,
  // docs/ALGORITHM-NOTES.md "Initial planner"); kEgo is EGO as released.
  InitialPlannerKind initial_planner = InitialPlannerKind::kGuided;
  // With kEgo: the FSM's values. The EGO planner's own parameters are
  // EgoPlannerConfig's defaults (EGO's), with the limits, horizon and
  // control point spacing of `planner` below.
  EgoFsmConfig ego;
  // map.max_range_m must equal occlusion.sensor_range_m, and
  // planner.max_accel_mps2 must equal occlusion.max_accel_mps2, and
  // planner.max_speed_mps occlusion.max_speed_mps (one quantity each;
  // ValidateSessionConfig checks).
  map::OccupancyMapConfig map;
  // planner.astar.unknown_is_occupied is set by the mode (conservative).
  initial::InitialPlannerConfig planner;
  occlusion::OcclusionConfig occlusion;
  // The guided initial planner's speed into unknown space outside the
  // camera's field of view (core/occlusion/blind_motion.h).
  occlusion::BlindMotionConfig blind_motion;
  // Periodic replan after flying this far since the last plan, metres
  // (EGO-Planner: 1.5 m).
  double replan_distance_m = 1.5;
  // No periodic replan this close to the goal, metres.
  double no_replan_goal_distance_m = 1.5;
  // A failed replan with the collision closer than this (s of flight on
  // the active trajectory) triggers the emergency stop.
  double emergency_horizon_s = 1.0;
  // Shortest emergency stop tried, as a multiple of |v| / a_max (its
  // distance is |v| T / 2). The stop is the gentlest of durations from
  // 2 |v| / a_max down to this whose path is in the bounds and clear of
  // inflated occupancy; 1.0 is the distance of braking at a_max.
  double emergency_min_stop_factor = 1.0;
  // The goal counts as reached within this distance, metres.
  double goal_tolerance_m = 0.5;
  // Decisions kept in history() (older ones are dropped; counters keep
  // the totals).
  int history_limit = 1000;
};

// InvalidArgument naming the first offending field (including the fields of
// the map, planner and occlusion configurations).
absl::Status ValidateSessionConfig(const SessionConfig& config);

// The vehicle's state at a stamp, world frame.
struct VehicleState {
  Eigen::Vector3d p = Eigen::Vector3d::Zero();  // m
  Eigen::Vector3d v = Eigen::Vector3d::Zero();  // m/s
  Eigen::Vector3d a = Eigen::Vector3d::Zero();  // m/s^2
  std::optional<double> yaw_rad;                // sensor heading, if known
  double stamp_s = 0.0;                         // vehicle clock
};

// Sensor data borrowed for one call.
struct PointCloudFrame {
  const std::vector<Eigen::Vector3f>* points_world = nullptr;
  Eigen::Vector3d sensor_origin_world = Eigen::Vector3d::Zero();
};
struct DepthFrame {
  map::DepthImageView image;
  Eigen::Isometry3d T_world_camera = Eigen::Isometry3d::Identity();
};
using SensorFrame = std::variant<PointCloudFrame, DepthFrame>;

enum class DecisionKind {
  kPlanInitial = 0,    // PlanInitial
  kReplanCollision,    // active trajectory hit a known obstacle
  kReplanPeriodic,     // flew replan_distance_m since the last plan
  kReplanFallback,     // collision with no surviving candidate (section 5)
  kReplanFailed,       // a replan failed; the active trajectory is kept
  kEmergencyStop,      // replan failed with the collision imminent
  kCandidatesCreated,  // PARTIAL or FULL detected: candidate set created
  kSwitch,             // switched to a candidate + connector
  kDiscard,            // passed p_e without collision: candidates dropped
  kGoalReached,
};
const char* DecisionKindName(DecisionKind kind);

struct DecisionRecord {
  double stamp_s = 0.0;
  DecisionKind kind = DecisionKind::kPlanInitial;
  std::string detail;  // human-readable: why, and the figures
};

// Totals since the session was created.
struct SessionCounters {
  int plans = 0;  // successful initial plans, replans and connectors
  int replans = 0;
  int replan_failures = 0;
  int emergency_stops = 0;
  int partial_occlusions = 0;  // candidate sets created for PARTIAL
  int full_occlusions = 0;     // candidate sets created for FULL
  int cannot_stop_before_unknown = 0;
  int switches = 0;
  int discards = 0;
  int no_candidate_fallbacks = 0;
};

struct MapUpdateResult {
  map::InsertStats stats;
  uint64_t revision = 0;
  // First collision of the active trajectory ahead of the vehicle, as a
  // stamp, after this update.
  std::optional<double> active_collision_stamp_s;
  int candidates_rescored = 0;
};

struct PlanResult {
  initial::InitialPlan plan;
  double start_stamp_s = 0.0;
};

struct ClassifyResult {
  occlusion::OcclusionResult occlusion;  // times local to the trajectory
  double trajectory_start_stamp_s = 0.0;
  bool candidates_created = false;
  // Why no set was created for a PARTIAL/FULL class (e.g. one is live).
  std::string note;
};

struct CandidateDecision {
  // The set as evaluated for this decision (absent: none was live).
  std::optional<occlusion::CandidateSet> candidates;
  occlusion::SwitchKind kind = occlusion::SwitchKind::kKeep;
  std::optional<occlusion::SwitchDecision> decision;
  bool replanned = false;  // kNoCandidate led to a fallback replan
};

struct StepResult {
  // The trajectory to fly: local time t corresponds to stamp
  // trajectory_start_stamp_s + t.
  trajectory::PiecewiseTrajectory trajectory;
  double trajectory_start_stamp_s = 0.0;
  uint64_t trajectory_id = 0;  // changes whenever the trajectory does
  std::optional<MapUpdateResult> map_update;
  std::optional<occlusion::OcclusionResult> occlusion;
  std::optional<CandidateDecision> candidate_decision;
  std::vector<DecisionRecord> decisions;  // made during this step
  bool goal_reached = false;
};

// What persistence needs to bring a session back (with its config and
// map): the active trajectory, the live candidate set and everything the
// cycle remembers, so that the restored session's next call gives what the
// original's would have. The decision history is not kept (the counters
// are).
struct SessionSnapshot {
  struct ActiveTrajectory {
    trajectory::PiecewiseTrajectory trajectory;
    double start_stamp_s = 0.0;
    uint64_t id = 0;
    Eigen::Vector3d local_goal = Eigen::Vector3d::Zero();
    Eigen::Vector3d planned_from = Eigen::Vector3d::Zero();
    bool emergency_hold = false;  // an EGO emergency stop's position hold
    // A plan capped for blind motion: local time of its full-speed replan.
    std::optional<double> blind_release_local_s;
    bool emergency_stop = false;  // the optimistic cycle's braking stop
    // The initial planner kept a seed it could not optimize: no candidate
    // set is made on it (Active::unoptimized_fallback).
    bool unoptimized_fallback = false;
  };
  std::optional<ActiveTrajectory> active;
  std::optional<occlusion::CandidateSet> candidates;
  std::optional<Eigen::Vector3d> goal;
  std::optional<double> last_stamp_s;      // last state stamp
  std::optional<double> last_map_stamp_s;  // last map update stamp
  // initial_planner kEgo: the last collision check's stamp, and the EGO
  // planner's state (global reference, progress, previous trajectory).
  std::optional<double> last_collision_check_stamp_s;
  bool ego_replan_pending = false;  // a failed EGO replan retries
  std::optional<initial::EgoPlannerState> ego_planner;
  Eigen::Vector3d last_position = Eigen::Vector3d::Zero();
  uint64_t next_trajectory_id = 1;
  bool goal_reached = false;
  SessionCounters counters;
  // Where the map's window was (window().origin()): Restore places the
  // restored map's window there, so planning sees the same cells.
  std::optional<map::Index3> window_origin;
};

class VehicleSession {
 public:
  static absl::StatusOr<std::unique_ptr<VehicleSession>> Create(
      const SessionConfig& config);

  // A session from a snapshot (persistence): `map` must have been built
  // with config.map (InvalidArgument otherwise); the snapshot's trajectory
  // id must be below its next_trajectory_id.
  static absl::StatusOr<std::unique_ptr<VehicleSession>> Restore(
      const SessionConfig& config, map::OccupancyMap map,
      const SessionSnapshot& snapshot);
  SessionSnapshot Snapshot() const;

  const SessionConfig& config() const { return config_; }

  // Replaces the planner, occlusion and cycle parameters. The map section
  // must equal the current one (FailedPrecondition naming "map" otherwise);
  // InvalidArgument as ValidateSessionConfig. Live candidates are dropped
  // (they were scored with the old parameters); the active trajectory is
  // kept. Nothing changes on error.
  absl::Status Reconfigure(const SessionConfig& config);

  // Replaces the map (e.g. with an imported .bt), which must have been
  // built with config().map (InvalidArgument otherwise); its window is put
  // where the current one is and its revision continues the current one's. Live
  // candidates are dropped; the active trajectory is kept.
  absl::Status ReplaceMap(map::OccupancyMap map);
  const map::OccupancyMap& map() const { return map_; }
  map::OccupancyMap& mutable_map() { return map_; }
  // A map update leaves its share of the write-back of cells that left the
  // window owed (map::OccupancyMap::set_write_back_in_insert): whoever can
  // run it off the update's critical path does (the server, after its
  // reply, unless a planning call of the vehicle waits); otherwise the next
  // update runs it first. The map's content is the same either way.
  bool MapWriteBackOwed() const { return map_.WriteBackOwed(); }
  void WriteBackMap() { map_.WriteBackOwedCells(); }

  // Fuses sensor data (moving the window to the sensor first), then
  // re-checks the active trajectory and re-scores live candidates. No
  // decision is applied here. InvalidArgument for bad data,
  // FailedPrecondition when stamp_s is before the previous update's (nothing
  // changed).
  absl::StatusOr<MapUpdateResult> UpdateMap(const SensorFrame& frame,
                                            double stamp_s);

  // Plans from the reported state to `goal_world` and makes it the active
  // trajectory (starting at state.stamp_s); discards candidates. OutOfRange
  // when the goal is outside config().map.bounds_m (when set). Planner
  // errors are returned as they are (plan_error.h); the previous active
  // trajectory is then kept.
  absl::StatusOr<PlanResult> PlanInitial(const VehicleState& state,
                                         const Eigen::Vector3d& goal_world);

  // Algorithm 1 on the active trajectory at the state's stamp; in framework
  // mode creates (and evaluates) the candidate set when PARTIAL or FULL
  // and none is live. FailedPrecondition without an active trajectory.
  absl::StatusOr<ClassifyResult> ClassifyOcclusion(const VehicleState& state);

  // Framework mode: evaluates the live candidates and applies the switching
  // decision of section 5 (switch, keep, discard, or fallback replan).
  // Without a live set: kind kKeep, no candidates. FailedPrecondition in the
  // other modes or without an active trajectory.
  absl::StatusOr<CandidateDecision> GetBestCandidate(const VehicleState& state);

  // One cycle: optional map update, then the mode's cycle (docs/METHOD.md
  // section 7). FailedPrecondition before the first PlanInitial.
  // Step(&frame, state) is UpdateMapForStep(frame, state) followed by
  // Step(nullptr, state) (without the map update in the result).
  absl::StatusOr<StepResult> Step(const SensorFrame* frame,
                                  const VehicleState& state);

  // The first half of a Step that carries a frame: the checks Step makes
  // (the state, an active trajectory), then the map update at
  // state.stamp_s. Nothing changes when a check fails. For callers that
  // work between the two halves (a server checks its deadline there);
  // Step(nullptr, state) completes the step.
  absl::StatusOr<MapUpdateResult> UpdateMapForStep(const SensorFrame& frame,
                                                   const VehicleState& state);

  bool has_active() const { return active_.has_value(); }
  const trajectory::PiecewiseTrajectory* active_trajectory() const {
    return active_ ? &active_->trajectory : nullptr;
  }
  double active_start_stamp_s() const {
    return active_ ? active_->start_stamp_s : 0.0;
  }
  uint64_t active_id() const { return active_ ? active_->id : 0; }
  const std::optional<occlusion::CandidateSet>& candidates() const {
    return candidates_;
  }
  const std::optional<Eigen::Vector3d>& goal() const { return goal_; }
  const std::deque<DecisionRecord>& history() const { return history_; }
  const SessionCounters& counters() const { return counters_; }
  // Stamp of the last accepted state (PlanInitial, Classify, Best, Step).
  const std::optional<double>& last_stamp_s() const { return last_stamp_s_; }
  bool goal_reached() const { return goal_reached_; }

 private:
  struct Active {
    trajectory::PiecewiseTrajectory trajectory;
    double start_stamp_s = 0.0;
    uint64_t id = 0;
    Eigen::Vector3d local_goal = Eigen::Vector3d::Zero();
    Eigen::Vector3d planned_from = Eigen::Vector3d::Zero();  // p at plan time
    bool emergency_hold = false;  // an EGO emergency stop's position hold
    // A plan capped for blind motion: its local time at which the camera
    // can see the entry point, when the cycle replans at full speed.
    std::optional<double> blind_release_local_s;
    bool emergency_stop = false;  // EmergencyStop's braking trajectory
    // The initial planner kept a seed it could not optimize (unsmoothed
    // and re-timed as a whole) in any of its rounds, for the plan or for a
    // switch's connector: its pace is the fallback's, so no candidate set
    // is made on it (eq. 10 would copy that pace;
    // docs/ALGORITHM-NOTES.md, "No candidates on an unoptimized fallback").
    bool unoptimized_fallback = false;
  };

  VehicleSession(const SessionConfig& config, map::OccupancyMap map);

  absl::Status CheckState(const VehicleState& state) const;
  // CheckState, and an active trajectory with its goal (FailedPrecondition).
  absl::Status CheckStep(const VehicleState& state) const;
  double LocalTime(double stamp_s) const;
  void Record(double stamp_s, DecisionKind kind, std::string detail,
              std::vector<DecisionRecord>* step_log);
  void SetActive(trajectory::PiecewiseTrajectory traj, double start_stamp_s,
                 const Eigen::Vector3d& local_goal,
                 const Eigen::Vector3d& planned_from,
                 bool emergency_hold = false);
  // Replans from the active trajectory's state at the stamp (or the
  // reported state when beyond its end); on failure applies the emergency
  // stop rule. Returns whether a new trajectory is active.
  bool Replan(const VehicleState& state, DecisionKind why,
              std::optional<double> collision_local_s,
              std::vector<DecisionRecord>* step_log,
              std::optional<trajectory::BoundaryState> from = std::nullopt);
  // The state a replan or stop starts from (see Replan).
  trajectory::BoundaryState PlanFrom(const VehicleState& state) const;
  void EmergencyStop(const VehicleState& state,
                     std::vector<DecisionRecord>* step_log);
  // EGO's emergency stop: hold the current position (FSM:468-502).
  void EgoEmergencyHold(const VehicleState& state,
                        std::vector<DecisionRecord>* step_log);
  // EGO's cycle (EgoFsmConfig) after the framework's decision.
  void EgoCycle(const VehicleState& state,
                std::vector<DecisionRecord>* step_log);
  // The end (local time) of the part of the active trajectory EGO's
  // collision check covers at local time t_cur (FSM:386-392).
  double EgoCheckEnd(double t_cur) const;
  // The planner for config_ (planner_, ego_planner_).
  void MakePlanner();
  // The initial planner's plan from `start` to `goal`. With the guided
  // planner, blind_motion enabled, a mode that takes unknown as free and a
  // known yaw, a plan that enters blind space unsafely is planned again at
  // the capped cruise speed (blind_motion.h); then *release_local_s is the
  // capped plan's t_see and *note says why.
  absl::StatusOr<initial::InitialPlan> PlanToGoal(
      const trajectory::BoundaryState& start, const Eigen::Vector3d& goal,
      std::optional<double> yaw_rad, std::optional<double>* release_local_s,
      std::string* note, const trajectory::Trajectory* flown = nullptr,
      double flown_t_s = 0.0);
  ClassifyResult Classify(const VehicleState& state,
                          std::vector<DecisionRecord>* step_log);
  CandidateDecision Decide(const VehicleState& state,
                           std::vector<DecisionRecord>* step_log);

  SessionConfig config_;
  map::OccupancyMap map_;
  // The initial planner of config_.initial_planner; ego_planner_ is the
  // same object when it is the EGO planner (null otherwise).
  std::unique_ptr<initial::InitialPlanner> planner_;
  initial::EgoPlanner* ego_planner_ = nullptr;
  initial::AstarBsplinePlanner* guided_planner_ = nullptr;
  std::optional<double> last_collision_check_stamp_s_;
  // EGO's REPLAN_TRAJ state: a replan failed and the old trajectory is
  // flown; every cycle retries (FSM:273-286).
  bool ego_replan_pending_ = false;
  std::optional<Active> active_;
  std::optional<occlusion::CandidateSet> candidates_;
  std::optional<Eigen::Vector3d> goal_;
  std::optional<double> last_stamp_s_;
  std::optional<double> last_map_stamp_s_;
  Eigen::Vector3d last_position_ = Eigen::Vector3d::Zero();
  uint64_t next_trajectory_id_ = 1;
  bool goal_reached_ = false;
  std::deque<DecisionRecord> history_;
  SessionCounters counters_;
};

}  // namespace blindspot::session

#endif  // BLINDSPOT_CORE_SESSION_VEHICLE_SESSION_H_
