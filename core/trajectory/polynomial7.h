// Polynomial7: the closed-form minimum-snap 7th-order polynomial segment of
// docs/METHOD.md section 3 (paper eqs. 8-9). Per axis,
// P(t) = sum_{k=0..7} c_k t^k on [0, T], minimizing integral |P''''|^2 dt
// subject to P, P', P'' fixed at both ends. The two remaining degrees of
// freedom are closed by the problem's natural boundary conditions
// snap(0) = snap(T) = 0, so the optimum is the solution of one 8x8 linear
// system, solved in normalized time tau = t / T for conditioning. No
// iterative solver.
//
// Usage:
//   auto poly = Polynomial7::MinimumSnap(start, end, /*duration_s=*/1.2);
//   if (!poly.ok()) ...;
//   Eigen::Vector3d p = poly->Position(0.6);
#ifndef BLINDSPOT_CORE_TRAJECTORY_POLYNOMIAL7_H_
#define BLINDSPOT_CORE_TRAJECTORY_POLYNOMIAL7_H_

#include <Eigen/Core>

#include "absl/status/statusor.h"
#include "core/trajectory/trajectory.h"

namespace blindspot::trajectory {

class Polynomial7 : public Trajectory {
 public:
  using Coefficients = Eigen::Matrix<double, 3, 8>;  // row = axis, col = k

  Polynomial7() = default;  // zero polynomial of duration 0
  // From coefficients in seconds: row i, column k is c_k of axis i.
  // Precondition: duration_s >= 0.
  Polynomial7(const Coefficients& coefficients, double duration_s);

  // InvalidArgument when duration_s is not finite and > 0 or a boundary
  // value is not finite.
  static absl::StatusOr<Polynomial7> MinimumSnap(const BoundaryState& start,
                                                 const BoundaryState& end,
                                                 double duration_s);

  double Duration() const override { return duration_s_; }
  Eigen::Vector3d Derivative(double t, int k) const override;

  // Coefficients in seconds (c_k multiplies t^k).
  const Coefficients& coefficients() const { return coefficients_; }

  // integral_{t0}^{t1} |jerk(t)|^2 dt, exact (t0, t1 clamped to [0, T]).
  double IntegratedSquaredJerk(double t0, double t1) const;
  // integral_0^T |snap(t)|^2 dt, exact: the cost the segment minimizes.
  double SnapCost() const;

 private:
  Coefficients coefficients_ = Coefficients::Zero();
  double duration_s_ = 0.0;
};

}  // namespace blindspot::trajectory

#endif  // BLINDSPOT_CORE_TRAJECTORY_POLYNOMIAL7_H_
