// Execution and switching, paper section 3.3.4, docs/METHOD.md section 5.
//
// While the vehicle has not reached p_e (t_cur < t_e) the part of the active
// trajectory ahead of it is checked for collision (inflated occupancy)
// after every map update. When it collides beyond t_e, the best candidate
// replaces the active trajectory beyond t_e (a collision before t_e lies on
// the prefix every candidate keeps: no candidate, the caller replans): a
// primary whole, a secondary cut at t_c,ij - t_q; the initial planner plans a
// connector from the candidate's end state to the goal; the result is prefix +
// candidate + connector, continuous in p, v, a at both joins.
//
// Times are local to the active trajectory unless stated.
//
// Thread safety: pure functions, except that the planner passed in is used
// (not thread-safe itself).
#ifndef BLINDSPOT_CORE_OCCLUSION_SWITCHING_H_
#define BLINDSPOT_CORE_OCCLUSION_SWITCHING_H_

#include <Eigen/Core>
#include <limits>
#include <optional>
#include <vector>

#include "absl/status/statusor.h"
#include "core/initial/initial_planner.h"
#include "core/map/occupancy_map.h"
#include "core/occlusion/candidates.h"
#include "core/occlusion/occlusion_config.h"
#include "core/trajectory/piecewise_trajectory.h"

namespace blindspot::occlusion {

// How a trajectory whose point at t_from lies inside inflation is judged.
enum class InflatedStart {
  // It may leave (OccupancyMap::EscapeFloorM): no collision while it
  // moves away inside that inflation without crossing a raw occupied
  // cell. The guided planner's and the framework's rule.
  kMayLeave,
  // A collision at t_from: EGO-Planner's check, which tests the inflated
  // map from t_cur on, the first sample included (ego_replan_fsm.cpp
  // checkCollisionCallback, FSM:389-395).
  kCollides,
};

// First local time in [t_from, Duration()] at which `traj` enters inflated
// occupancy: samples every dt_s, the chords between samples traversed cell
// by cell (no gaps). nullopt when collision-free. A point at t_from inside
// inflation: see InflatedStart; a raw occupied one collides at t_from.
std::optional<double> FirstCollisionAhead(
    const map::OccupancyMap& map, const trajectory::Trajectory& traj,
    double t_from, double dt_s,
    InflatedStart inflated_start = InflatedStart::kMayLeave);

enum class SwitchKind {
  kKeep = 0,         // no collision ahead (or only beyond check_end): keep
                     // flying T
  kSwitch = 1,       // T collides: switched to a candidate + connector
  kDiscard = 2,      // the vehicle passed t_e with no collision: candidates
                     // are discarded, T is kept
  kNoCandidate = 3,  // T collides and no candidate (or connector) survives,
                     // or T collides before t_e, where the candidates
                     // branch off (collision_before_branch): the caller
                     // falls back to a replan from its state
};
const char* SwitchKindName(SwitchKind k);

struct SwitchDecision {
  SwitchKind kind = SwitchKind::kKeep;
  // Local time on T of its first collision ahead of the vehicle, if any.
  std::optional<double> collision_time;
  // kNoCandidate: the collision lies on T before t_e, on the part every
  // candidate shares, so no candidate avoids it.
  bool collision_before_branch = false;
  // kSwitch: the chosen candidate (index into the set) and how much of it
  // is flown (T_d for a primary, t_c,ij - t_q for a secondary).
  int candidate_index = -1;
  bool secondary = false;
  double candidate_flown_s = 0.0;
  // kSwitch: the new active trajectory, on T's local time axis:
  // T[0, t_e] + candidate[0, candidate_flown_s] + connector.
  trajectory::PiecewiseTrajectory trajectory;
  // kSwitch: the connector's plan (local goal, A* and optimizer figures).
  std::optional<initial::InitialPlan> connector;
  // Candidates tried in score order whose connector could not be planned,
  // with the planner's error.
  std::vector<std::pair<int, absl::Status>> rejected;
  // kNoCandidate after config.max_failed_connectors connectors failed in
  // the planner proper: the primaries and secondaries left untried.
  int untried_candidates = 0;
};

// The decision of section 5 for a vehicle at local time t_cur on `active`,
// with the evaluated candidate set `set` (EvaluateCandidates already run on
// the current map). `planner` plans the connector from the candidate's end
// state to p_goal on `map`. Candidates are tried in order of score
// (primaries first, then secondaries); the first whose connector plans is
// taken. The search stops after config.max_failed_connectors connectors
// failed in the planner proper (a rejected start, initial::IsStartRejection,
// does not count: the planner finds it before any search), so a switch
// costs at most that many full plans. A collision after local time
// check_end is not acted on (kKeep, collision_time set): on the ego initial
// planner check_end is the end of EGO's collision check window, so the
// framework switches only on what EGO itself would replan for
// (docs/ALGORITHM-NOTES.md, "On EGO a switch waits for EGO's collision
// check").
SwitchDecision DecideSwitch(
    const map::OccupancyMap& map, const trajectory::PiecewiseTrajectory& active,
    double t_cur, const CandidateSet& set, const Eigen::Vector3d& p_goal,
    initial::InitialPlanner& planner, const OcclusionConfig& config,
    double check_end = std::numeric_limits<double>::infinity());

}  // namespace blindspot::occlusion

#endif  // BLINDSPOT_CORE_OCCLUSION_SWITCHING_H_
