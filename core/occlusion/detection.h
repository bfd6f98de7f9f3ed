// Sensor occlusion detection, paper section 3.2, Algorithm 1 as
// reconstructed in docs/METHOD.md section 2 (with the braking-safe t_c of the
// full case, eq. 12, from section 3).
//
// All times are local times of the trajectory passed in (0 = its start).
// Segment tests ("an occupied cell lies on L") are 3D DDA traversals on the
// raw occupancy (OccupancyMap::TraverseSegment, kRaw); the first unknown
// point along T is found by sampling T every arc_sampling_dt_s.
//
// Usage:
//   OcclusionResult r =
//       ClassifyOcclusion(map, active, t_cur, p_cur, goal, config);
//   if (r.occlusion_class != OcclusionClass::kFree) ... r.t_c, r.t_e ...
//
// Thread safety: pure functions of their arguments.
#ifndef BLINDSPOT_CORE_OCCLUSION_DETECTION_H_
#define BLINDSPOT_CORE_OCCLUSION_DETECTION_H_

#include <Eigen/Core>
#include <optional>

#include "core/map/occupancy_map.h"
#include "core/occlusion/occlusion_config.h"
#include "core/trajectory/trajectory.h"

namespace blindspot::occlusion {

enum class OcclusionClass { kFree = 0, kPartial = 1, kFull = 2 };
const char* OcclusionClassName(OcclusionClass c);

// Which test decided the class (for FREE: why it fell back to FREE).
enum class DetectionReason {
  kNoUnknownAhead = 0,    // T has no unknown sample ahead: nothing runs
  kGoalLineClear,         // lines 2-4: no occupied cell on L_cg
  kPartialDetected,       // lines 6-12: tangent distance and K_t passed
  kMildCurvature,         // partial branch: mean curvature <= K_t
  kTangentNeverDiverges,  // partial branch: no t_i with d_i > phi_min
  kFullDetected,          // lines 15-20: C_t and R_t tests passed
  kDirectionMismatch,     // full branch: cosine distance >= C_t (eq. 2)
  kObstacleSmall,         // full branch: size ratio <= R_t (eq. 3)
  kNoBoundary,            // full branch: no occupied cell near p_unk
};
const char* DetectionReasonName(DetectionReason r);

// The geometry of the full-occlusion branch (Algorithm 1 lines 15-17).
struct ExplorationGeometry {
  Eigen::Vector3d p_occ;  // first occupied cell centre on L_cg from p_cur
  Eigen::Vector3d p_bou;  // occupied cell centre nearest to p_unk
  Eigen::Vector3d v_exp;  // p_bou - p_occ, the exploration vector
  Eigen::Vector3d v_unk;  // p_unk - p_occ
  double cosine_distance = 0.0;  // 1 - cos(v_exp, v_unk), eq. 2
  double size_ratio = 0.0;       // |v_exp| / |p_occ - p_cur|, eq. 3
};

// Everything detection found, returned as a value (docs/METHOD.md section 6).
struct OcclusionResult {
  OcclusionClass occlusion_class = OcclusionClass::kFree;
  DetectionReason reason = DetectionReason::kNoUnknownAhead;
  double t_cur = 0.0;
  Eigen::Vector3d p_cur = Eigen::Vector3d::Zero();
  // First unknown sample of T ahead of t_cur (absent: kNoUnknownAhead).
  std::optional<double> t_unk;
  std::optional<Eigen::Vector3d> p_unk;
  // Partial branch: the mean curvature over [t_c, t_unk] that was tested.
  std::optional<double> mean_curvature_per_m;
  // Full branch geometry (when the branch ran and found p_occ and p_bou).
  std::optional<ExplorationGeometry> exploration;
  // PARTIAL / FULL only: the critical time, and t_e = t_c + t_m.
  std::optional<double> t_c;
  std::optional<double> t_e;
  // FULL only: no t_i satisfies eq. 12, so the vehicle cannot brake to a
  // stop before p_unk; candidates are then generated from t_cur
  // (t_c = t_cur).
  bool cannot_stop_before_unknown = false;
};

// The first sample t in [t_from, Duration()] (step dt) whose cell is
// unknown, if any.
std::optional<double> FirstUnknownTime(const map::OccupancyMap& map,
                                       const trajectory::Trajectory& traj,
                                       double t_from, double dt_s);

// Algorithm 1 lines 15-17 and eqs. 2-3: p_occ, p_bou, v_exp and the two test
// values, or nullopt when L_cg has no occupied cell or no occupied cell lies
// within sensor_range_m of p_unk. Also used by the evaluation's fallback to
// the full rules (docs/METHOD.md section 4).
std::optional<ExplorationGeometry> ComputeExplorationGeometry(
    const map::OccupancyMap& map, const Eigen::Vector3d& p_cur,
    const Eigen::Vector3d& p_goal, const Eigen::Vector3d& p_unk,
    const OcclusionConfig& config);

// The braking-safe critical time of eq. 12: walking t_i from t_unk down to
// t_cur by dt_s, the first t_i with
//   arclength(T, t_i, t_unk) > |v(t_i)|^2 / (2 a_max);
// nullopt when none satisfies it.
std::optional<double> BrakingSafeCriticalTime(
    const trajectory::Trajectory& traj, double t_cur, double t_unk,
    const OcclusionConfig& config);

// Algorithm 1 on the active trajectory `traj` at local time t_cur, with
// the vehicle at p_cur (its reported position; normally
// traj.Position(t_cur)), toward the local goal p_goal.
OcclusionResult ClassifyOcclusion(const map::OccupancyMap& map,
                                  const trajectory::Trajectory& traj,
                                  double t_cur, const Eigen::Vector3d& p_cur,
                                  const Eigen::Vector3d& p_goal,
                                  const OcclusionConfig& config);

}  // namespace blindspot::occlusion

#endif  // BLINDSPOT_CORE_OCCLUSION_DETECTION_H_
