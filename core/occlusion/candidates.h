// Candidate trajectories into the unknown space (paper sections 3.3.1-3.3.2,
// docs/METHOD.md section 3) and their evaluation (section 4).
//
// Generation: from the state (p_e, v_e, a_e) of the active trajectory at
// t_e, terminal points p_ij on a sphere of radius r (eq. 5) over the
// sensor's field of view around its heading (eq. 4), terminal velocities
// from eqs. 6-7 with the partial or full lambdas, zero terminal
// acceleration, duration from eq. 10, and one closed-form minimum-snap
// Polynomial7 each (eqs. 8-9). Candidates outside the map bounds or above
// the altitude limit or beyond the vehicle's speed and acceleration limits
// are dropped at generation.
//
// Evaluation: every live candidate is sampled every evaluation_dt_s from
// its start against the map (inflated occupancy), giving its safety time
// t_u, state (primary, secondary, dropped) and the score terms of eqs. 11,
// 13 and 14. Call it again after every map update: it re-scores from the
// current map. When every PARTIAL candidate scores zero the set switches
// to the FULL rules (with an exploration vector computed at that moment).
//
// Times: candidate-local (0 = t_e on the active trajectory), seconds.
//
// Usage:
//   absl::StatusOr<CandidateSet> set =
//       GenerateCandidates(map, active, detection, p_goal, heading, config);
//   EvaluateCandidates(map, p_cur, config, &*set);
//   const Candidate* best = set->Best();
//
// Thread safety: pure functions of their arguments.
#ifndef BLINDSPOT_CORE_OCCLUSION_CANDIDATES_H_
#define BLINDSPOT_CORE_OCCLUSION_CANDIDATES_H_

#include <Eigen/Core>
#include <optional>
#include <vector>

#include "absl/status/statusor.h"
#include "core/map/occupancy_map.h"
#include "core/occlusion/detection.h"
#include "core/occlusion/occlusion_config.h"
#include "core/trajectory/polynomial7.h"
#include "core/trajectory/trajectory.h"

namespace blindspot::occlusion {

enum class CandidateState {
  kLive = 0,       // generated, not yet evaluated
  kPrimary = 1,    // no occupied sample before t_u
  kSecondary = 2,  // FULL rules: hits an obstacle but can brake before it
  kDropped = 3,    // out of bounds, or PARTIAL: hits an obstacle, or FULL:
                   // hits one without braking room; never revived
};
const char* CandidateStateName(CandidateState s);

// Why a candidate was dropped.
enum class DropReason {
  kNone = 0,
  kOutOfBounds,    // terminal point or a sample outside the map bounds
  kAboveAltitude,  // a sample above max_altitude_m
  kBeyondLimits,   // a sample faster than max_speed_mps or accelerating
                   // more than max_accel_mps2 in an axis
  kCollision,      // PARTIAL rules: an occupied sample
  kNoBrakingRoom,  // FULL rules: occupied sample without room to brake
};
// "OUT_OF_BOUNDS", "ABOVE_ALTITUDE", "BEYOND_LIMITS", "COLLISION",
// "NO_BRAKING_ROOM" ("NONE" for kNone).
const char* DropReasonName(DropReason r);

// The score terms of one candidate (docs/METHOD.md section 4), all in [0, 1].
struct CandidateScore {
  double t_u_s = 0.0;            // safety time (first unknown, end, or t_c,ij)
  double f_t = 0.0;              // safety t_u / T_d
  double f_g = 0.0;              // efficiency, PARTIAL rules
  double f_e = 0.0;              // efficiency, FULL rules (eq. 13)
  double f_s = 0.0;              // smoothness 1 / (1 + J / t_u)
  double jerk_integral = 0.0;    // J = integral_0^{t_u} |jerk|^2 dt
  double goal_distance_m = 0.0;  // d_ij = |P_ij(T_d) - p_goal|
  double total = 0.0;            // F, eq. 11 or eq. 14
};

struct Candidate {
  int i = 0;  // horizontal index, 0..N_psi (psi_i = -theta_h + i dsigma_h)
  int j = 0;  // vertical index, 0..N_phi
  double psi_rad = 0.0;  // angle relative to the heading
  double phi_rad = 0.0;  // elevation
  Eigen::Vector3d terminal_point = Eigen::Vector3d::Zero();     // p_ij
  Eigen::Vector3d terminal_velocity = Eigen::Vector3d::Zero();  // v_ij
  double duration_s = 0.0;                                      // T_d
  trajectory::Polynomial7 polynomial;  // P_ij on [0, T_d]
  CandidateState state = CandidateState::kLive;
  DropReason drop_reason = DropReason::kNone;
  // FULL rules: the local time of the first occupied sample, if any.
  std::optional<double> collision_time_s;
  CandidateScore score;
};

struct CandidateSet {
  // The class that created the set, and the rules scoring it now (PARTIAL
  // sets switch to FULL rules when every candidate scores zero).
  OcclusionClass created_for = OcclusionClass::kPartial;
  OcclusionClass rules = OcclusionClass::kPartial;
  bool fell_back_to_full_rules = false;
  // Start on the active trajectory (its local time) and the start state.
  double t_e = 0.0;
  Eigen::Vector3d p_e = Eigen::Vector3d::Zero();
  Eigen::Vector3d v_e = Eigen::Vector3d::Zero();
  Eigen::Vector3d a_e = Eigen::Vector3d::Zero();
  double heading_rad = 0.0;  // yaw the angles are relative to
  Eigen::Vector3d p_goal = Eigen::Vector3d::Zero();
  Eigen::Vector3d p_unk = Eigen::Vector3d::Zero();
  double radius_m = 0.0;   // r, eq. 5
  double v_avg_mps = 0.0;  // mean speed of T from p_e to the goal
  // FULL rules: the exploration vector used by f_e.
  std::optional<Eigen::Vector3d> v_exp;
  std::vector<Candidate> candidates;
  uint64_t evaluated_revision = 0;  // map revision of the last evaluation

  // Highest-scoring primary candidate, else highest-scoring secondary one,
  // else nullptr. Ties go to the lower index (deterministic).
  const Candidate* Best() const;
  int num_in_state(CandidateState s) const;
};

// Generates the candidate set for a PARTIAL or FULL detection (docs/METHOD.md
// section 3). `heading_rad` is the sensor's yaw (the vehicle's reported
// yaw, or the yaw of v_e when absent). InvalidArgument when `detection` is
// FREE or lacks t_e / p_unk; FailedPrecondition when v_avg is zero (the
// active trajectory does not move). Candidates outside the map bounds or
// above max_altitude_m are in the set, already dropped.
absl::StatusOr<CandidateSet> GenerateCandidates(
    const map::OccupancyMap& map, const trajectory::Trajectory& active,
    const OcclusionResult& detection, const Eigen::Vector3d& p_goal,
    std::optional<double> heading_rad, const OcclusionConfig& config);

// (Re-)evaluates every candidate not dropped against the current map, with
// the set's rules (docs/METHOD.md section 4), then applies the fallback to
// the FULL rules when every PARTIAL candidate scores zero (computing v_exp
// from p_cur, the set's goal and p_unk). Records map.revision().
void EvaluateCandidates(const map::OccupancyMap& map,
                        const Eigen::Vector3d& p_cur,
                        const OcclusionConfig& config, CandidateSet* set);

}  // namespace blindspot::occlusion

#endif  // BLINDSPOT_CORE_OCCLUSION_CANDIDATES_H_
