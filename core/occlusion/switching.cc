#include "core/occlusion/switching.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "absl/strings/str_cat.h"
#include "core/initial/plan_error.h"

namespace blindspot::occlusion {

using Eigen::Vector3d;

const char* SwitchKindName(SwitchKind k) {
  switch (k) {
    case SwitchKind::kKeep:
      return "KEEP";
    case SwitchKind::kSwitch:
      return "SWITCH";
    case SwitchKind::kDiscard:
      return "DISCARD";
    case SwitchKind::kNoCandidate:
      return "NO_CANDIDATE";
  }
  return "UNKNOWN";
}

std::optional<double> FirstCollisionAhead(const map::OccupancyMap& map,
                                          const trajectory::Trajectory& traj,
                                          double t_from, double dt_s,
                                          InflatedStart inflated_start) {
  const double duration = traj.Duration();
  t_from = std::clamp(t_from, 0.0, duration);
  Vector3d a = traj.Position(t_from);
  // From a point inside inflation (not a raw occupied cell) the trajectory
  // may leave it: while it stays in inflation it must cross no raw
  // occupied cell and come no nearer one than it has been, less the
  // rounding allowance (EscapeFloorM of every sample so far: the initial
  // planner's own rule, BsplineOptimizer::FirstCollision); once out,
  // entering inflation again is a collision.
  bool leading = map.IsInflatedOccupied(a);
  if (leading && (inflated_start == InflatedStart::kCollides ||
                  map.State(a) == map::CellState::kOccupied)) {
    return t_from;
  }
  double lead_floor = leading ? map.EscapeFloorM(a) : 0.0;
  const int steps = static_cast<int>(std::ceil((duration - t_from) / dt_s));
  double t_prev = t_from;
  for (int k = 1; k <= steps; ++k) {
    const double t = std::min(duration, t_from + k * dt_s);
    const Vector3d b = traj.Position(t);
    if (leading) {
      switch (map.StepEscape(a, b, &lead_floor)) {
        case map::OccupancyMap::EscapeStep::kViolates:
          return t_prev;
        case map::OccupancyMap::EscapeStep::kLeaves:
          leading = false;  // this step leaves the start's inflation
          break;
        case map::OccupancyMap::EscapeStep::kStays:
          break;
      }
      a = b;
      t_prev = t;
      continue;
    }
    const map::SegmentTraversal tr =
        map.TraverseSegment(a, b, map::OccupancyMap::kInflated);
    if (tr.first_occupied) {
      // Where the chord enters the occupied cell, as a time.
      return t_prev + tr.first_occupied->fraction * (t - t_prev);
    }
    a = b;
    t_prev = t;
  }
  return std::nullopt;
}

SwitchDecision DecideSwitch(const map::OccupancyMap& map,
                            const trajectory::PiecewiseTrajectory& active,
                            double t_cur, const CandidateSet& set,
                            const Vector3d& p_goal,
                            initial::InitialPlanner& planner,
                            const OcclusionConfig& config, double check_end) {
  SwitchDecision decision;
  if (t_cur >= set.t_e) {
    // Section 5: the vehicle reached p_e. Whatever the map says now, the
    // candidates branch from a point behind it.
    decision.kind = SwitchKind::kDiscard;
    decision.collision_time =
        FirstCollisionAhead(map, active, t_cur, config.evaluation_dt_s);
    return decision;
  }
  decision.collision_time =
      FirstCollisionAhead(map, active, t_cur, config.evaluation_dt_s);
  if (!decision.collision_time || *decision.collision_time > check_end) {
    decision.kind = SwitchKind::kKeep;
    return decision;
  }
  if (*decision.collision_time <= set.t_e) {
    // Every candidate keeps T[0, t_e]: switching keeps the collision
    // (docs/ALGORITHM-NOTES.md, "A switch never keeps a collision").
    decision.kind = SwitchKind::kNoCandidate;
    decision.collision_before_branch = true;
    return decision;
  }

  // Candidates in order of preference: primaries by score, then
  // secondaries by score; ties to the lower index.
  std::vector<int> order;
  for (int k = 0; k < static_cast<int>(set.candidates.size()); ++k) {
    const CandidateState s = set.candidates[k].state;
    if (s == CandidateState::kPrimary || s == CandidateState::kSecondary) {
      order.push_back(k);
    }
  }
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
    const Candidate& ca = set.candidates[a];
    const Candidate& cb = set.candidates[b];
    const bool pa = ca.state == CandidateState::kPrimary;
    const bool pb = cb.state == CandidateState::kPrimary;
    if (pa != pb) return pa;
    return ca.score.total > cb.score.total;
  });

  const trajectory::PiecewiseTrajectory prefix = active.Truncated(set.t_e);
  int failed_plans = 0;
  for (size_t rank = 0; rank < order.size(); ++rank) {
    if (failed_plans >= config.max_failed_connectors) {
      decision.untried_candidates = static_cast<int>(order.size() - rank);
      break;
    }
    const int k = order[rank];
    const Candidate& c = set.candidates[k];
    const bool secondary = c.state == CandidateState::kSecondary;
    // A secondary is flown up to its effective end t_m,ij = t_c,ij - t_q.
    const double flown =
        secondary ? (c.collision_time_s ? *c.collision_time_s : c.score.t_u_s) -
                        config.t_q_s
                  : c.duration_s;
    if (!(flown > 0.0)) {
      decision.rejected.push_back(
          {k, absl::FailedPreconditionError(
                  "secondary candidate's effective end t_c,ij - t_q is not "
                  "after its start")});
      continue;
    }
    const trajectory::Polynomial7 piece(c.polynomial.coefficients(), flown);
    const trajectory::BoundaryState end = piece.StateAt(flown);
    absl::StatusOr<initial::InitialPlan> connector =
        planner.Plan(map, end, p_goal);
    if (!connector.ok()) {
      // Only a plan that was searched and optimized counts (a rejected
      // start costs microseconds).
      const std::optional<initial::PlanError> error =
          initial::GetPlanError(connector.status());
      if (!error || !initial::IsStartRejection(*error)) ++failed_plans;
      decision.rejected.push_back({k, connector.status()});
      continue;
    }
    trajectory::PiecewiseTrajectory switched = prefix;
    absl::Status joined = switched.Append(piece);
    if (joined.ok()) joined = switched.Append(connector->trajectory);
    if (!joined.ok()) {
      decision.rejected.push_back({k, joined});
      continue;
    }
    decision.kind = SwitchKind::kSwitch;
    decision.candidate_index = k;
    decision.secondary = secondary;
    decision.candidate_flown_s = flown;
    decision.trajectory = std::move(switched);
    decision.connector = std::move(*connector);
    return decision;
  }
  decision.kind = SwitchKind::kNoCandidate;
  return decision;
}

}  // namespace blindspot::occlusion
