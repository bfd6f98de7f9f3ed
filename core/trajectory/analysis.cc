#include "core/trajectory/analysis.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <tuple>
#include <utility>

namespace blindspot::trajectory {
namespace {

// The velocity below which curvature is reported as zero (docs/METHOD.md
// section 2: at rest the direction is undefined; a hover is not a turn).
constexpr double kRestSpeedMps = 1e-9;

// Sample times t0 + i dt within this fraction of a step of t1 are taken as
// t1 itself, so that rounding in t0 + i dt never adds a near-duplicate
// sample just before t1.
constexpr double kStepRoundingFraction = 1e-9;

void CheckStep(double dt_s, const char* function) {
  if (!(dt_s > 0.0)) {
    std::fprintf(stderr,
                 "trajectory::%s: precondition violated: dt_s must be > 0, "
                 "got %g\n",
                 function, dt_s);
    std::abort();
  }
}

// Orders and clamps [t0, t1] to [0, Duration()].
std::pair<double, double> Interval(const Trajectory& traj, double t0,
                                   double t1) {
  if (t0 > t1) std::swap(t0, t1);
  const double duration = traj.Duration();
  return {std::clamp(t0, 0.0, duration), std::clamp(t1, 0.0, duration)};
}

// The number of full steps before t1 in the sample sequence t0, t0 + dt,
// ..., t1: samples are t0 + i dt for i = 0..n-1, then t1.
std::int64_t NumStepsBefore(double t0, double t1, double dt_s) {
  const double steps = (t1 - t0) / dt_s - kStepRoundingFraction;
  return steps > 0.0 ? static_cast<std::int64_t>(std::ceil(steps)) : 0;
}

}  // namespace

double ArcLength(const Trajectory& traj, double t0, double t1, double dt_s) {
  CheckStep(dt_s, "ArcLength");
  std::tie(t0, t1) = Interval(traj, t0, t1);
  // docs/METHOD.md section 3, eq. 12: the sum of distances between
  // consecutive dt_s samples, the last step ending exactly at t1.
  const std::int64_t n = NumStepsBefore(t0, t1, dt_s);
  double length = 0.0;
  Eigen::Vector3d previous = traj.Position(t0);
  for (std::int64_t i = 1; i <= n; ++i) {
    const double t = i < n ? t0 + static_cast<double>(i) * dt_s : t1;
    const Eigen::Vector3d current = traj.Position(t);
    length += (current - previous).norm();
    previous = current;
  }
  return length;
}

double Curvature(const Trajectory& traj, double t) {
  // docs/METHOD.md section 2: kappa = |v x a| / |v|^3.
  const Eigen::Vector3d v = traj.Velocity(t);
  const double speed = v.norm();
  if (speed < kRestSpeedMps) return 0.0;
  const Eigen::Vector3d a = traj.Acceleration(t);
  return v.cross(a).norm() / (speed * speed * speed);
}

double MeanCurvature(const Trajectory& traj, double t0, double t1,
                     double dt_s) {
  CheckStep(dt_s, "MeanCurvature");
  std::tie(t0, t1) = Interval(traj, t0, t1);
  // docs/METHOD.md section 2: the average of kappa over the dt_s samples
  // t0, t0 + dt_s, ..., t1.
  const std::int64_t n = NumStepsBefore(t0, t1, dt_s);
  double sum = 0.0;
  for (std::int64_t i = 0; i < n; ++i) {
    sum += Curvature(traj, t0 + static_cast<double>(i) * dt_s);
  }
  sum += Curvature(traj, t1);
  return sum / static_cast<double>(n + 1);
}

double IntegratedSquaredJerk(const Trajectory& traj, double t0, double t1,
                             double dt_s) {
  CheckStep(dt_s, "IntegratedSquaredJerk");
  std::tie(t0, t1) = Interval(traj, t0, t1);
  if (!(t1 > t0)) return 0.0;
  // Composite Simpson's rule with one Richardson step per interval
  // (S_{h/2} + (S_{h/2} - S_h) / 15, i.e. Boole's rule): five samples per
  // step of length h <= dt_s, exact for integrands of degree <= 5, so for
  // |jerk|^2 of any polynomial of degree <= 5 within a step. Plain Simpson
  // would be exact only up to degree 4 in position.
  const std::int64_t steps = std::max<std::int64_t>(
      1, static_cast<std::int64_t>(
             std::ceil((t1 - t0) / dt_s - kStepRoundingFraction)));
  const double h = (t1 - t0) / static_cast<double>(steps);
  auto f = [&traj](double t) { return traj.Jerk(t).squaredNorm(); };
  double total = 0.0;
  double f_left = f(t0);
  for (std::int64_t i = 0; i < steps; ++i) {
    const double a = t0 + static_cast<double>(i) * h;
    const double b = i + 1 < steps ? a + h : t1;
    const double q = 0.25 * (b - a);
    const double f_right = f(b);
    total += (b - a) / 90.0 *
             (7.0 * f_left + 32.0 * f(a + q) + 12.0 * f(a + 2.0 * q) +
              32.0 * f(a + 3.0 * q) + 7.0 * f_right);
    f_left = f_right;
  }
  return total;
}

}  // namespace blindspot::trajectory
