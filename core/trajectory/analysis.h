// Measures of a trajectory used by occlusion detection, candidate evaluation
// and the reports (docs/METHOD.md sections 2-4). All times are the
// trajectory's local times; t0 > t1 is swapped; both are clamped to
// [0, Duration()].
#ifndef BLINDSPOT_CORE_TRAJECTORY_ANALYSIS_H_
#define BLINDSPOT_CORE_TRAJECTORY_ANALYSIS_H_

#include "core/trajectory/trajectory.h"

namespace blindspot::trajectory {

// Arc length over [t0, t1], metres: the sum of distances between
// consecutive samples t0, t0 + dt_s, ..., ending exactly at t1
// (docs/METHOD.md section 3, eq. 12). Precondition: dt_s > 0.
double ArcLength(const Trajectory& traj, double t0, double t1, double dt_s);

// Curvature of the space curve at t, 1/m: |v x a| / |v|^3
// (docs/METHOD.md section 2). Zero where |v| < 1e-9 (at rest the direction is
// undefined; a hover is not a turn).
double Curvature(const Trajectory& traj, double t);

// Mean curvature over [t0, t1], 1/m: the average of Curvature() over the
// samples t0, t0 + dt_s, ..., t1 (the last sample is t1 itself).
// Precondition: dt_s > 0.
double MeanCurvature(const Trajectory& traj, double t0, double t1, double dt_s);

// integral_{t0}^{t1} |jerk|^2 dt, (m/s^3)^2 s, by composite Simpson's rule
// with steps no longer than dt_s (exact for polynomial segments of degree
// <= 5 per step; use Polynomial7::IntegratedSquaredJerk for the exact value
// of a 7th-order segment).
double IntegratedSquaredJerk(const Trajectory& traj, double t0, double t1,
                             double dt_s);

}  // namespace blindspot::trajectory

#endif  // BLINDSPOT_CORE_TRAJECTORY_ANALYSIS_H_
