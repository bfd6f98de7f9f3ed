// Candidate generation (docs/METHOD.md section 3, paper eqs. 4-10) and
// evaluation (section 4, eqs. 11, 13, 14).
//
// Choices where docs/METHOD.md is silent:
//  - Candidate order: index k = j * (N_psi + 1) + i (vertical index j outer,
//    horizontal index i inner), so candidates[k].i / .j give the angles.
//  - With one sample in a direction (N = 0) its angle is 0 (straight ahead
//    / level); otherwise both edges -theta and +theta are sampled.
//  - Heading: the caller's yaw if given, else atan2(v_e.y, v_e.x); 0 rad
//    when |v_e| is (numerically) zero.
//  - r = 0 (p_goal == p_unk) gives no candidate at all: FailedPrecondition,
//    as for v_avg = 0 (T_d would be 0).
//  - eq. 6: when p_ij coincides with p_goal the second term is left out;
//    when the two terms cancel (u_ij = 0) the terminal velocity points
//    along p_ij - p_e.
//  - Generation drop precedence: a candidate with a point outside the map
//    bounds is kOutOfBounds even if another point is also above
//    max_altitude_m; "above" means z > max_altitude_m.
//  - Sampling: t = 0, dt, 2 dt, ... and always T_d itself last (a step
//    within a rounding fraction of T_d is merged into T_d).
//  - Evaluation of one sample: the inflated-occupancy test comes before the
//    unknown test (an unknown cell next to an obstacle counts as occupied).
//  - Dropped candidates have every score term 0; the efficiency term of the
//    rules not in force (f_e under PARTIAL, f_g under FULL) is 0.
//  - f_e when v_exp is absent or of zero length, or p_ij == p_e: the cosine
//    is taken as 0, so f_e = 1/2 (no preference).
//  - Fallback to the FULL rules: tried when the rules are PARTIAL, the set
//    is not empty and no candidate has a positive total. When
//    ComputeExplorationGeometry gives nullopt the set keeps the PARTIAL
//    rules (every total 0, fell_back_to_full_rules false); the next
//    evaluation tries again. Candidates revived by the fallback are those
//    dropped with kCollision; out-of-bounds and altitude drops stay.
#include "core/occlusion/candidates.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "core/trajectory/analysis.h"

namespace blindspot::occlusion {
namespace {

using trajectory::BoundaryState;
using trajectory::Polynomial7;

// Numerical guards, not tunable thresholds: lengths (m), speeds (m/s) and
// durations (s) at or below these are treated as zero.
constexpr double kZeroLengthM = 1e-9;
constexpr double kZeroSpeedMps = 1e-9;
constexpr double kZeroDurationS = 1e-9;
// A sample step k * dt within this fraction of a step of T_d is merged into
// T_d (same convention as trajectory::ArcLength).
constexpr double kStepRoundingFraction = 1e-9;

constexpr double kPi = 3.14159265358979323846;
double DegToRad(double deg) { return deg * kPi / 180.0; }

// Unit vector of v, or zero when v is (numerically) zero.
Eigen::Vector3d UnitOrZero(const Eigen::Vector3d& v) {
  const double n = v.norm();
  return n > kZeroLengthM ? Eigen::Vector3d(v / n) : Eigen::Vector3d::Zero();
}

// The number of full steps of dt before duration: the samples are k * dt for
// k = 0..n-1, then `duration` itself (sample n).
int64_t NumStepsBefore(double duration, double dt) {
  const double steps = duration / dt - kStepRoundingFraction;
  return steps > 0.0 ? static_cast<int64_t>(std::ceil(steps)) : 0;
}

double SampleTime(int64_t k, int64_t n, double duration, double dt) {
  return k < n ? static_cast<double>(k) * dt : duration;
}

// Angle of sample `index` of `count` over [-half_angle, +half_angle], both
// edges included (docs/METHOD.md section 3: N = count - 1, dsigma = 2 theta /
// N); a single sample is at 0.
double SampleAngle(int index, int count, double half_angle_rad) {
  if (count <= 1) return 0.0;
  const double step = 2.0 * half_angle_rad / static_cast<double>(count - 1);
  return -half_angle_rad + static_cast<double>(index) * step;
}

// P(t) by Horner on the coefficients, inline for the per-sample loops
// (the same operations as Polynomial7::Position, so the same value).
// Precondition: t in [0, T_d].
Eigen::Vector3d PositionAt(const Polynomial7::Coefficients& c, double t) {
  Eigen::Vector3d p = c.col(7);
  for (int k = 6; k >= 0; --k) p = p * t + c.col(k);
  return p;
}

// Why a candidate must be dropped at generation, if at all. The cells
// inside the map bounds form a box of indices and IndexOf is monotonic per
// axis, so every sample is in bounds exactly when the cells of the
// per-axis minimum and maximum of the samples are.
DropReason GenerationDropReason(const map::OccupancyMap& map,
                                const Candidate& c,
                                const OcclusionConfig& config) {
  const Polynomial7::Coefficients& coefficients = c.polynomial.coefficients();
  Eigen::Vector3d lo = c.terminal_point;
  Eigen::Vector3d hi = c.terminal_point;
  const double dt = config.evaluation_dt_s;
  const int64_t n = NumStepsBefore(c.duration_s, dt);
  for (int64_t k = 0; k <= n; ++k) {
    const Eigen::Vector3d p =
        PositionAt(coefficients, SampleTime(k, n, c.duration_s, dt));
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  // Unbounded map (empty box): never out of bounds.
  if (!map.config().bounds_m.isEmpty() &&
      !(map.InBounds(map.IndexOf(lo)) && map.InBounds(map.IndexOf(hi)))) {
    return DropReason::kOutOfBounds;
  }
  if (hi.z() > config.max_altitude_m) return DropReason::kAboveAltitude;
  // The initial planner's per-axis limits on the same samples: a candidate
  // the vehicle cannot fly is not a way out (docs/ALGORITHM-NOTES.md,
  // "Candidates within the limits").
  for (int64_t k = 0; k <= n; ++k) {
    const double t = SampleTime(k, n, c.duration_s, dt);
    if (c.polynomial.Velocity(t).cwiseAbs().maxCoeff() > config.max_speed_mps ||
        c.polynomial.Acceleration(t).cwiseAbs().maxCoeff() >
            config.max_accel_mps2) {
      return DropReason::kBeyondLimits;
    }
  }
  return DropReason::kNone;
}

// The two cell queries of one evaluation sample, reading the dense window
// inline where the inflation sphere lies inside it (the map's exact queries
// elsewhere).
struct SampleCell {
  bool inflated_occupied = false;
  bool unknown = false;
};
SampleCell QueryCell(const map::OccupancyMap& map, const map::Index3& cell) {
  const map::LocalWindow& window = map.window();
  SampleCell result;
  if (window.ContainsWithMargin(cell, window.inflation_cells())) {
    result.inflated_occupied = window.InflatedAt(cell);
    result.unknown = !result.inflated_occupied &&
                     window.StateAt(cell) == map::CellState::kUnknown;
  } else {
    result.inflated_occupied = map.IsInflatedOccupied(cell);
    result.unknown = !result.inflated_occupied &&
                     map.State(cell) == map::CellState::kUnknown;
  }
  return result;
}

void Drop(DropReason reason, Candidate* c) {
  c->state = CandidateState::kDropped;
  c->drop_reason = reason;
  c->score = CandidateScore{};
}

// eq. 13: (1 + cos(v_exp, p_ij - p_e)) / 2; the cosine is 0 when either
// vector is degenerate or v_exp is absent.
double ExplorationScore(const std::optional<Eigen::Vector3d>& v_exp,
                        const Eigen::Vector3d& direction) {
  double cosine = 0.0;
  if (v_exp.has_value() && v_exp->norm() > kZeroLengthM &&
      direction.norm() > kZeroLengthM) {
    cosine = std::clamp(
        v_exp->dot(direction) / (v_exp->norm() * direction.norm()), -1.0, 1.0);
  }
  return 0.5 * (1.0 + cosine);
}

// Samples one candidate against the map with the set's rules (docs/METHOD.md
// section 4) and fills its state, t_u, f_t, f_s, J, d_ij and (FULL) f_e. The
// total is left to the caller (f_g needs every candidate). Precondition: not
// dropped.
void EvaluateOne(const map::OccupancyMap& map, const OcclusionConfig& config,
                 const CandidateSet& set, Candidate* c) {
  const bool full = set.rules == OcclusionClass::kFull;
  const double duration = c->duration_s;
  const double dt = config.evaluation_dt_s;
  const int64_t n = NumStepsBefore(duration, dt);
  c->collision_time_s.reset();
  c->score = CandidateScore{};
  double t_u = duration;  // the end, unless stopped earlier
  bool occupied = false;
  // Consecutive samples often share a cell; a repeated cell was free (the
  // walk stops at the first occupied or unknown one), so it is skipped.
  map::Index3 previous_cell = map::Index3::Zero();
  for (int64_t k = 0; k <= n; ++k) {
    const double t = SampleTime(k, n, duration, dt);
    const map::Index3 index =
        map.IndexOf(PositionAt(c->polynomial.coefficients(), t));
    if (k > 0 && index == previous_cell) continue;
    previous_cell = index;
    const SampleCell cell = QueryCell(map, index);
    if (cell.inflated_occupied) {
      if (!full) {
        // PARTIAL: score 0, dropped for good.
        Drop(DropReason::kCollision, c);
        return;
      }
      // FULL: secondary when the arc length up to t_c,ij exceeds the
      // braking distance |P'(t_c,ij)|^2 / (2 a_max) (eq. 12 applied to
      // P_ij), else dropped.
      c->collision_time_s = t;
      const double arc = trajectory::ArcLength(c->polynomial, 0.0, t,
                                               config.arc_sampling_dt_s);
      const double speed = c->polynomial.Velocity(t).norm();
      if (!(arc > speed * speed / (2.0 * config.max_accel_mps2))) {
        Drop(DropReason::kNoBrakingRoom, c);
        return;
      }
      t_u = t;
      occupied = true;
      break;
    }
    if (cell.unknown) {
      t_u = t;  // first unknown sample
      break;
    }
  }
  c->state = occupied ? CandidateState::kSecondary : CandidateState::kPrimary;
  c->drop_reason = DropReason::kNone;
  CandidateScore& s = c->score;
  s.t_u_s = t_u;
  s.f_t = duration > 0.0 ? t_u / duration : 0.0;  // safety
  if (t_u > 0.0) {
    s.jerk_integral = c->polynomial.IntegratedSquaredJerk(0.0, t_u);
    s.f_s = 1.0 / (1.0 + s.jerk_integral / t_u);  // smoothness
  }
  s.goal_distance_m = (c->polynomial.Position(duration) - set.p_goal).norm();
  if (full) s.f_e = ExplorationScore(set.v_exp, c->terminal_point - set.p_e);
}

// One evaluation pass over every candidate not dropped, with the set's
// current rules, then the totals (eq. 11 or eq. 14).
void EvaluatePass(const map::OccupancyMap& map, const OcclusionConfig& config,
                  CandidateSet* set) {
  for (Candidate& c : set->candidates) {
    if (c.state == CandidateState::kDropped) continue;
    EvaluateOne(map, config, *set, &c);
  }
  if (set->rules == OcclusionClass::kFull) {
    for (Candidate& c : set->candidates) {
      if (c.state == CandidateState::kDropped) continue;
      CandidateScore& s = c.score;
      s.total = config.full_w_t * s.f_t + config.full_w_e * s.f_e +
                config.full_w_s * s.f_s;  // eq. 14
    }
    return;
  }
  // PARTIAL: f_g normalizes d_ij over the candidates still standing.
  bool any = false;
  double d_min = 0.0;
  double d_max = 0.0;
  for (const Candidate& c : set->candidates) {
    if (c.state == CandidateState::kDropped) continue;
    const double d = c.score.goal_distance_m;
    d_min = any ? std::min(d_min, d) : d;
    d_max = any ? std::max(d_max, d) : d;
    any = true;
  }
  const double spread = d_max - d_min;
  for (Candidate& c : set->candidates) {
    if (c.state == CandidateState::kDropped) continue;
    CandidateScore& s = c.score;
    s.f_g = spread > 0.0 ? (d_max - s.goal_distance_m) / spread : 1.0;
    s.total = config.partial_w_t * s.f_t + config.partial_w_g * s.f_g +
              config.partial_w_s * s.f_s;  // eq. 11
  }
}

}  // namespace

const char* CandidateStateName(CandidateState s) {
  switch (s) {
    case CandidateState::kLive:
      return "LIVE";
    case CandidateState::kPrimary:
      return "PRIMARY";
    case CandidateState::kSecondary:
      return "SECONDARY";
    case CandidateState::kDropped:
      return "DROPPED";
  }
  return "UNKNOWN";
}

const char* DropReasonName(DropReason r) {
  switch (r) {
    case DropReason::kNone:
      return "NONE";
    case DropReason::kOutOfBounds:
      return "OUT_OF_BOUNDS";
    case DropReason::kAboveAltitude:
      return "ABOVE_ALTITUDE";
    case DropReason::kBeyondLimits:
      return "BEYOND_LIMITS";
    case DropReason::kCollision:
      return "COLLISION";
    case DropReason::kNoBrakingRoom:
      return "NO_BRAKING_ROOM";
  }
  return "UNKNOWN";
}

const Candidate* CandidateSet::Best() const {
  for (CandidateState wanted :
       {CandidateState::kPrimary, CandidateState::kSecondary}) {
    const Candidate* best = nullptr;
    for (const Candidate& c : candidates) {
      if (c.state != wanted) continue;
      // Strictly greater: ties keep the lower index.
      if (best == nullptr || c.score.total > best->score.total) best = &c;
    }
    if (best != nullptr) return best;
  }
  return nullptr;
}

int CandidateSet::num_in_state(CandidateState s) const {
  return static_cast<int>(
      std::count_if(candidates.begin(), candidates.end(),
                    [s](const Candidate& c) { return c.state == s; }));
}

absl::StatusOr<CandidateSet> GenerateCandidates(
    const map::OccupancyMap& map, const trajectory::Trajectory& active,
    const OcclusionResult& detection, const Eigen::Vector3d& p_goal,
    std::optional<double> heading_rad, const OcclusionConfig& config) {
  if (detection.occlusion_class == OcclusionClass::kFree) {
    return absl::InvalidArgumentError(
        "GenerateCandidates: detection is FREE; candidates exist only for "
        "PARTIAL or FULL occlusion");
  }
  if (!detection.t_e.has_value() || !detection.p_unk.has_value()) {
    return absl::InvalidArgumentError(
        "GenerateCandidates: detection lacks t_e or p_unk");
  }
  if (absl::Status s = ValidateOcclusionConfig(config); !s.ok()) return s;

  CandidateSet set;
  set.created_for = detection.occlusion_class;
  set.rules = detection.occlusion_class;
  const double duration = active.Duration();
  set.t_e = std::clamp(*detection.t_e, 0.0, duration);
  const BoundaryState start = active.StateAt(set.t_e);
  set.p_e = start.p;
  set.v_e = start.v;
  set.a_e = start.a;
  set.p_goal = p_goal;
  set.p_unk = *detection.p_unk;
  if (set.created_for == OcclusionClass::kFull &&
      detection.exploration.has_value()) {
    set.v_exp = detection.exploration->v_exp;
  }
  if (heading_rad.has_value()) {
    set.heading_rad = *heading_rad;
  } else if (set.v_e.norm() > kZeroSpeedMps) {
    set.heading_rad = std::atan2(set.v_e.y(), set.v_e.x());
  }

  // v_avg: mean speed of T from p_e to its end, the local goal.
  const double remaining = duration - set.t_e;
  if (!(remaining > kZeroDurationS)) {
    return absl::FailedPreconditionError(
        absl::StrCat("GenerateCandidates: t_e = ", set.t_e,
                     " s leaves no time on the active trajectory (duration ",
                     duration, " s)"));
  }
  set.v_avg_mps = trajectory::ArcLength(active, set.t_e, duration,
                                        config.arc_sampling_dt_s) /
                  remaining;
  if (!(set.v_avg_mps > kZeroSpeedMps)) {
    return absl::FailedPreconditionError(
        "GenerateCandidates: the active trajectory does not move after t_e "
        "(v_avg = 0)");
  }
  // eq. 5: r = min(r_max, omega_alpha |p_goal - p_unk|).
  set.radius_m =
      std::min(config.max_candidate_length_m,
               config.sampling_length_scale * (p_goal - set.p_unk).norm());
  if (!(set.radius_m > kZeroLengthM)) {
    return absl::FailedPreconditionError(
        "GenerateCandidates: r = 0 (p_goal coincides with p_unk)");
  }
  // eq. 10: T_d = omega_d r / v_avg, the same for every candidate.
  const double t_d = config.duration_scale * set.radius_m / set.v_avg_mps;
  const bool partial = set.created_for == OcclusionClass::kPartial;
  const double lambda1 = partial ? config.partial_lambda1 : config.full_lambda1;
  const double lambda2 = partial ? config.partial_lambda2 : config.full_lambda2;
  const Eigen::Matrix3d r_yaw =
      Eigen::AngleAxisd(set.heading_rad, Eigen::Vector3d::UnitZ())
          .toRotationMatrix();
  const double theta_h = DegToRad(config.half_angle_horizontal_deg);
  const double theta_v = DegToRad(config.half_angle_vertical_deg);
  const int n_h = config.candidates_horizontal;
  const int n_v = config.candidates_vertical;

  set.candidates.reserve(static_cast<size_t>(n_h) * static_cast<size_t>(n_v));
  for (int j = 0; j < n_v; ++j) {    // phi_j = -theta_v + j dsigma_v
    for (int i = 0; i < n_h; ++i) {  // psi_i = -theta_h + i dsigma_h
      Candidate c;
      c.i = i;
      c.j = j;
      c.psi_rad = SampleAngle(i, n_h, theta_h);
      c.phi_rad = SampleAngle(j, n_v, theta_v);
      // eq. 4.
      const Eigen::Vector3d direction(std::cos(c.phi_rad) * std::cos(c.psi_rad),
                                      std::cos(c.phi_rad) * std::sin(c.psi_rad),
                                      std::sin(c.phi_rad));
      c.terminal_point = set.p_e + set.radius_m * (r_yaw * direction);
      // eqs. 6-7.
      const Eigen::Vector3d outward = UnitOrZero(c.terminal_point - set.p_e);
      Eigen::Vector3d u = lambda1 * outward;
      if ((p_goal - c.terminal_point).norm() > kZeroLengthM) {
        u += lambda2 * UnitOrZero(p_goal - c.terminal_point);
      }
      const Eigen::Vector3d u_dir =
          u.norm() > kZeroLengthM ? Eigen::Vector3d(u.normalized()) : outward;
      c.terminal_velocity = set.v_avg_mps * u_dir;
      c.duration_s = t_d;
      // eqs. 8-9: closed-form minimum snap, zero terminal acceleration.
      BoundaryState end;
      end.p = c.terminal_point;
      end.v = c.terminal_velocity;
      end.a = Eigen::Vector3d::Zero();
      absl::StatusOr<Polynomial7> poly =
          Polynomial7::MinimumSnap(start, end, t_d);
      if (!poly.ok()) return poly.status();
      c.polynomial = *std::move(poly);
      const DropReason reason = GenerationDropReason(map, c, config);
      if (reason != DropReason::kNone) Drop(reason, &c);
      set.candidates.push_back(std::move(c));
    }
  }
  set.evaluated_revision = 0;
  return set;
}

void EvaluateCandidates(const map::OccupancyMap& map,
                        const Eigen::Vector3d& p_cur,
                        const OcclusionConfig& config, CandidateSet* set) {
  if (set == nullptr) return;
  EvaluatePass(map, config, set);
  // Fallback (section 4): every PARTIAL candidate scores zero -> the FULL
  // rules, with v_exp from Algorithm 1's full branch computed now.
  const bool all_zero =
      std::none_of(set->candidates.begin(), set->candidates.end(),
                   [](const Candidate& c) { return c.score.total > 0.0; });
  if (set->rules == OcclusionClass::kPartial && !set->candidates.empty() &&
      all_zero) {
    const std::optional<ExplorationGeometry> geometry =
        ComputeExplorationGeometry(map, p_cur, set->p_goal, set->p_unk, config);
    if (geometry.has_value()) {
      set->rules = OcclusionClass::kFull;
      set->fell_back_to_full_rules = true;
      set->v_exp = geometry->v_exp;
      for (Candidate& c : set->candidates) {
        if (c.state == CandidateState::kDropped &&
            c.drop_reason == DropReason::kCollision) {
          c.state = CandidateState::kLive;
          c.drop_reason = DropReason::kNone;
        }
      }
      EvaluatePass(map, config, set);
    }
  }
  set->evaluated_revision = map.revision();
}

}  // namespace blindspot::occlusion
