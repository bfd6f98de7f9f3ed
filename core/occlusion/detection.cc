// Sensor occlusion detection: Algorithm 1 of the paper as restated in
// /work/shared/docs/METHOD.md section 2 (lines 71-106 of that file), with the
// braking-safe critical time of the full case from section 3 (eq. 12,
// lines 110-120).
//
// Choices where docs/METHOD.md is silent (also listed in docs/):
//  - Sample grids. FirstUnknownTime samples t_from + k dt (k = 0, 1, ...,
//    each time computed as t_from + k * dt, never accumulated) and always
//    Duration() itself last. t_from < 0 is taken as 0; t_from > Duration()
//    has no sample (nullopt). The backward walks of the partial branch and
//    of eq. 12 visit t_unk - k dt (k = 0, 1, ...) while that is above
//    t_cur, and then t_cur itself as the last sample, so t_cur is always
//    tested even when t_unk - t_cur is not a multiple of dt. A grid time
//    within a rounding fraction (1e-9) of a step of the end is merged into
//    the end, as in trajectory/analysis.cc.
//  - Both walks start at k = 0, i.e. t_i = t_unk. There d_i = 0 and the arc
//    length is 0, so that sample never fires for phi_min > 0, a_max > 0.
//  - Partial branch: only the first t_i with d_i > phi_min is tested
//    against K_t (docs/METHOD.md lines 86-89). The mean curvature there is
//    recorded in mean_curvature_per_m whether it passes or not.
//  - Tangent line L_ta at a rest point: when |v(t_unk)| < 1e-9 m/s the
//    tangent direction is undefined; the direction of the chord from the
//    previous backward sample to p_unk is used instead (the limit of the
//    tangent direction of a curve arriving at rest). When that chord has
//    zero length too, L_ta degenerates to the point p_unk and d_i is the
//    distance to p_unk.
//  - Full branch, zero-length vectors: when |v_exp| or |v_unk| is zero the
//    cosine is undefined; cosine_distance is stored as 2 (the largest
//    cosine distance) and the C_t test counts as failed whatever C_t is.
//    When |p_occ - p_cur| is zero the size ratio is stored as 0 and the R_t
//    test counts as failed.
//  - Full branch order: C_t (eq. 2) is tested before R_t (eq. 3); when both
//    fail the reason is kDirectionMismatch.
//  - p_occ is the centre of the first raw-occupied cell of the DDA walk
//    along L_cg (the paper's "intersection point" at cell resolution).
//  - eq. 12 with no solution (cannot_stop_before_unknown): t_c = t_cur
//    (t_cur clamped to [0, Duration()]), t_e = t_c + t_m.
//  - t_e = t_c + t_m is not clamped to Duration(); the candidate generator
//    clamps it.
//  - Non-finite p_cur or p_goal: TraverseSegment sees no cell, so L_cg is
//    "clear" and the class is FREE (kGoalLineClear).
//
// Preconditions: dt_s > 0 (config.arc_sampling_dt_s for ClassifyOcclusion);
// otherwise the process aborts with a message, as trajectory::ArcLength
// does. Cost: O(Duration / dt) map lookups for the unknown search, plus
// O((t_unk - t_cur) / dt) trajectory evaluations for each backward walk,
// plus three DDA segment walks and one ball search of radius d_s.
#include "core/occlusion/detection.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>

#include "core/trajectory/analysis.h"

namespace blindspot::occlusion {
namespace {

using map::CellState;
using map::OccupancyMap;
using trajectory::Trajectory;

// Grid times within this fraction of a step of the end of a walk are taken
// as the end itself (numerical rounding, not a planning threshold).
constexpr double kStepRoundingFraction = 1e-9;

// Below this speed the tangent direction at p_unk is undefined (the same
// rest speed as trajectory::Curvature).
constexpr double kRestSpeedMps = 1e-9;

// Largest possible cosine distance 1 - cos: stored when the cosine is
// undefined (a zero-length vector).
constexpr double kMaxCosineDistance = 2.0;

void CheckStep(double dt_s, const char* function) {
  if (!(dt_s > 0.0) || !std::isfinite(dt_s)) {
    std::fprintf(stderr,
                 "occlusion::%s: precondition violated: dt_s must be finite "
                 "and > 0, got %g\n",
                 function, dt_s);
    std::abort();
  }
}

// Number of whole steps of length dt_s that fit strictly inside
// [from, to] (a step ending within the rounding fraction of `to` is not
// counted): 0 when to <= from.
std::int64_t NumStepsBefore(double from, double to, double dt_s) {
  const double steps = (to - from) / dt_s - kStepRoundingFraction;
  return steps > 0.0 ? static_cast<std::int64_t>(std::ceil(steps)) : 0;
}

// The backward walk of docs/METHOD.md lines 84 and 111: t_unk, t_unk - dt,
// ..., while above t_cur, then t_cur. Sample k in [0, size()).
class BackwardWalk {
 public:
  BackwardWalk(double t_cur, double t_unk, double dt_s)
      : t_cur_(t_cur),
        t_unk_(t_unk),
        dt_s_(dt_s),
        grid_samples_(t_unk > t_cur ? NumStepsBefore(t_cur, t_unk, dt_s) : 0) {}

  // Grid samples t_unk - k dt for k < grid_samples_, then t_cur (when
  // t_unk <= t_cur the only sample is t_unk itself).
  std::int64_t size() const { return grid_samples_ + 1; }
  bool IsGrid(std::int64_t k) const { return k < grid_samples_; }
  double Time(std::int64_t k) const {
    if (k == 0) return t_unk_;
    return IsGrid(k) ? t_unk_ - static_cast<double>(k) * dt_s_ : t_cur_;
  }

 private:
  double t_cur_;
  double t_unk_;
  double dt_s_;
  std::int64_t grid_samples_;
};

// Algorithm 1 lines 16-19 and eqs. 2-3 from p_occ (line 15) on.
std::optional<ExplorationGeometry> GeometryFromOccupied(
    const OccupancyMap& map, const Eigen::Vector3d& p_cur,
    const Eigen::Vector3d& p_occ, const Eigen::Vector3d& p_unk,
    const OcclusionConfig& config) {
  // Line 16: the occupied cell nearest to p_unk within the sensor range.
  const std::optional<Eigen::Vector3d> p_bou =
      map.NearestOccupied(p_unk, config.sensor_range_m);
  if (!p_bou) return std::nullopt;
  ExplorationGeometry g;
  g.p_occ = p_occ;
  g.p_bou = *p_bou;
  // Line 17.
  g.v_exp = g.p_bou - g.p_occ;
  g.v_unk = p_unk - g.p_occ;
  // Eq. 2: 1 - v_exp . v_unk / (|v_exp| |v_unk|).
  const double norms = g.v_exp.norm() * g.v_unk.norm();
  g.cosine_distance =
      norms > 0.0 ? 1.0 - g.v_exp.dot(g.v_unk) / norms : kMaxCosineDistance;
  // Eq. 3: |v_exp| / |p_occ - p_cur|.
  const double occ_distance = (g.p_occ - p_cur).norm();
  g.size_ratio = occ_distance > 0.0 ? g.v_exp.norm() / occ_distance : 0.0;
  return g;
}

// Eq. 2 with the zero-length guard: the cosine must be defined.
bool DirectionTestPasses(const ExplorationGeometry& g,
                         const OcclusionConfig& config) {
  const bool defined = g.v_exp.norm() > 0.0 && g.v_unk.norm() > 0.0;
  return defined && g.cosine_distance < config.cosine_distance_threshold;
}

// Eq. 3 with the zero-length guard: p_occ must differ from p_cur.
bool SizeTestPasses(const ExplorationGeometry& g, const Eigen::Vector3d& p_cur,
                    const OcclusionConfig& config) {
  const bool defined = (g.p_occ - p_cur).norm() > 0.0;
  return defined && g.size_ratio > config.size_ratio_threshold;
}

// Distance from p to the tangent line L_ta through p_unk with unit
// direction `u` (u == 0: the distance to the point p_unk).
double DistanceToTangent(const Eigen::Vector3d& p, const Eigen::Vector3d& p_unk,
                         const Eigen::Vector3d& u) {
  const Eigen::Vector3d d = p - p_unk;
  return (d - d.dot(u) * u).norm();
}

// Algorithm 1 lines 7-12 (docs/METHOD.md lines 83-90), filling `r`.
void ClassifyPartial(const Trajectory& traj, double t_cur,
                     const OcclusionConfig& config, OcclusionResult* r) {
  const double dt_s = config.arc_sampling_dt_s;
  const double t_unk = *r->t_unk;
  const Eigen::Vector3d& p_unk = *r->p_unk;
  const BackwardWalk walk(t_cur, t_unk, dt_s);

  // Line 7: L_ta through p_unk along v(t_unk).
  Eigen::Vector3d u = traj.Velocity(t_unk);
  if (u.norm() < kRestSpeedMps) {
    // At rest: the chord from the previous backward sample (see top).
    u = walk.size() > 1 ? Eigen::Vector3d(p_unk - traj.Position(walk.Time(1)))
                        : Eigen::Vector3d::Zero();
  }
  const double u_norm = u.norm();
  u = u_norm > 0.0 ? Eigen::Vector3d(u / u_norm)
                   : Eigen::Vector3d(Eigen::Vector3d::Zero());

  // Lines 8-12: the first t_i (walking back from t_unk) with d_i > phi_min
  // decides.
  for (std::int64_t k = 0; k < walk.size(); ++k) {
    const double t_i = walk.Time(k);
    const double d_i = DistanceToTangent(traj.Position(t_i), p_unk, u);
    if (!(d_i > config.min_visibility_distance_m)) continue;
    const double mean_curvature =
        trajectory::MeanCurvature(traj, t_i, t_unk, dt_s);
    r->mean_curvature_per_m = mean_curvature;
    if (mean_curvature > config.curvature_threshold_per_m) {
      r->occlusion_class = OcclusionClass::kPartial;
      r->reason = DetectionReason::kPartialDetected;
      r->t_c = t_i;
      r->t_e = t_i + config.t_m_s;
    } else {
      r->reason = DetectionReason::kMildCurvature;  // mild: no threat
    }
    return;
  }
  r->reason = DetectionReason::kTangentNeverDiverges;  // line 90
}

}  // namespace

const char* OcclusionClassName(OcclusionClass c) {
  switch (c) {
    case OcclusionClass::kFree:
      return "FREE";
    case OcclusionClass::kPartial:
      return "PARTIAL";
    case OcclusionClass::kFull:
      return "FULL";
  }
  return "INVALID";
}

const char* DetectionReasonName(DetectionReason r) {
  switch (r) {
    case DetectionReason::kNoUnknownAhead:
      return "NO_UNKNOWN_AHEAD";
    case DetectionReason::kGoalLineClear:
      return "GOAL_LINE_CLEAR";
    case DetectionReason::kPartialDetected:
      return "PARTIAL_DETECTED";
    case DetectionReason::kMildCurvature:
      return "MILD_CURVATURE";
    case DetectionReason::kTangentNeverDiverges:
      return "TANGENT_NEVER_DIVERGES";
    case DetectionReason::kFullDetected:
      return "FULL_DETECTED";
    case DetectionReason::kDirectionMismatch:
      return "DIRECTION_MISMATCH";
    case DetectionReason::kObstacleSmall:
      return "OBSTACLE_SMALL";
    case DetectionReason::kNoBoundary:
      return "NO_BOUNDARY";
  }
  return "INVALID";
}

std::optional<double> FirstUnknownTime(const OccupancyMap& map,
                                       const Trajectory& traj, double t_from,
                                       double dt_s) {
  CheckStep(dt_s, "FirstUnknownTime");
  // docs/METHOD.md line 73: walk along T from t_cur; the first sample time
  // whose cell is unknown.
  const double duration = traj.Duration();
  t_from = std::max(t_from, 0.0);
  if (!(t_from <= duration)) return std::nullopt;
  const std::int64_t n = NumStepsBefore(t_from, duration, dt_s);
  for (std::int64_t k = 0; k <= n; ++k) {
    const double t = k < n ? t_from + static_cast<double>(k) * dt_s : duration;
    if (map.State(traj.Position(t)) == CellState::kUnknown) return t;
  }
  return std::nullopt;
}

std::optional<ExplorationGeometry> ComputeExplorationGeometry(
    const OccupancyMap& map, const Eigen::Vector3d& p_cur,
    const Eigen::Vector3d& p_goal, const Eigen::Vector3d& p_unk,
    const OcclusionConfig& config) {
  // Algorithm 1 line 15 (docs/METHOD.md line 92): the first occupied cell
  // along L_cg from p_cur.
  const map::SegmentTraversal cg =
      map.TraverseSegment(p_cur, p_goal, OccupancyMap::kRaw);
  if (!cg.first_occupied) return std::nullopt;
  return GeometryFromOccupied(map, p_cur, map.CenterOf(cg.first_occupied->cell),
                              p_unk, config);
}

std::optional<double> BrakingSafeCriticalTime(const Trajectory& traj,
                                              double t_cur, double t_unk,
                                              const OcclusionConfig& config) {
  const double dt_s = config.arc_sampling_dt_s;
  CheckStep(dt_s, "BrakingSafeCriticalTime");
  // docs/METHOD.md lines 110-120, eq. 12: walking t_i from t_unk down to
  // t_cur, the first t_i with
  //   arclength(T, t_i, t_unk) > |v(t_i)|^2 / (2 a_max).
  // On the grid the arc length grows by one chord per step (the same sum
  // of chords as trajectory::ArcLength(traj, t_i, t_unk, dt_s)); the last
  // sample t_cur, off the grid in general, uses ArcLength itself.
  const BackwardWalk walk(t_cur, t_unk, dt_s);
  const double two_a_max = 2.0 * config.max_accel_mps2;
  double arc_length = 0.0;
  Eigen::Vector3d previous = traj.Position(t_unk);
  for (std::int64_t k = 0; k < walk.size(); ++k) {
    const double t_i = walk.Time(k);
    if (k > 0) {
      if (walk.IsGrid(k)) {
        const Eigen::Vector3d current = traj.Position(t_i);
        arc_length += (previous - current).norm();
        previous = current;
      } else {
        arc_length = trajectory::ArcLength(traj, t_i, t_unk, dt_s);
      }
    }
    const double braking_distance =
        traj.Velocity(t_i).squaredNorm() / two_a_max;
    if (arc_length > braking_distance) return t_i;
  }
  return std::nullopt;
}

OcclusionResult ClassifyOcclusion(const OccupancyMap& map,
                                  const Trajectory& traj, double t_cur,
                                  const Eigen::Vector3d& p_cur,
                                  const Eigen::Vector3d& p_goal,
                                  const OcclusionConfig& config) {
  OcclusionResult r;
  r.t_cur = t_cur;
  r.p_cur = p_cur;
  const double dt_s = config.arc_sampling_dt_s;
  CheckStep(dt_s, "ClassifyOcclusion");
  // The walks run on the trajectory's own time axis.
  const double t_now = std::clamp(t_cur, 0.0, traj.Duration());

  // docs/METHOD.md lines 73-75: the first unknown sample ahead; none ->
  // FREE and nothing else runs.
  r.t_unk = FirstUnknownTime(map, traj, t_cur, dt_s);
  if (!r.t_unk) {
    r.reason = DetectionReason::kNoUnknownAhead;
    return r;
  }
  r.p_unk = traj.Position(*r.t_unk);

  // Lines 2-4 (docs/METHOD.md lines 79-80): no occupied cell on L_cg -> FREE.
  const map::SegmentTraversal cg =
      map.TraverseSegment(p_cur, p_goal, OccupancyMap::kRaw);
  if (!cg.first_occupied) {
    r.reason = DetectionReason::kGoalLineClear;
    return r;
  }

  // Lines 5-6 (docs/METHOD.md lines 81-82): an occupied cell on L_cu ->
  // partial branch.
  const map::SegmentTraversal cu =
      map.TraverseSegment(p_cur, *r.p_unk, OccupancyMap::kRaw);
  if (cu.first_occupied) {
    ClassifyPartial(traj, t_now, config, &r);
    return r;
  }

  // Lines 15-21 (docs/METHOD.md lines 91-99): full branch.
  r.exploration = GeometryFromOccupied(
      map, p_cur, map.CenterOf(cg.first_occupied->cell), *r.p_unk, config);
  if (!r.exploration) {
    r.reason = DetectionReason::kNoBoundary;
    return r;
  }
  if (!DirectionTestPasses(*r.exploration, config)) {
    r.reason = DetectionReason::kDirectionMismatch;  // eq. 2 failed
    return r;
  }
  if (!SizeTestPasses(*r.exploration, p_cur, config)) {
    r.reason = DetectionReason::kObstacleSmall;  // eq. 3 failed
    return r;
  }
  r.occlusion_class = OcclusionClass::kFull;
  r.reason = DetectionReason::kFullDetected;
  // docs/METHOD.md lines 111-120: t_c from eq. 12, or t_cur when the vehicle
  // cannot stop before p_unk.
  const std::optional<double> t_c =
      BrakingSafeCriticalTime(traj, t_now, *r.t_unk, config);
  r.cannot_stop_before_unknown = !t_c.has_value();
  r.t_c = t_c.value_or(t_now);
  r.t_e = *r.t_c + config.t_m_s;
  return r;
}

}  // namespace blindspot::occlusion
