// UniformBspline: a clamped-free uniform B-spline of any degree p >= 1 in 3D
// (degree 3 by default), the initial planner's trajectory representation.
//
// With n control points Q_0..Q_{n-1} and knot span dt seconds, the knots are
// u_k = (k - p) * dt, k = 0..n+p, and the curve is defined on
// [u_p, u_n] = [0, (n - p) * dt]: Duration() = (n - p) * dt. Requires
// n >= p + 1.
//
// Derivatives are B-splines themselves: the derivative of degree p with
// control points Q_i has degree p - 1 and control points
// (Q_{i+1} - Q_i) / dt on the same knot span.
//
// Usage:
//   Eigen::Matrix3Xd ctrl(3, 6); ...
//   UniformBspline spline(ctrl, /*knot_span_s=*/0.1);     // cubic
//   Eigen::Vector3d v = spline.Velocity(0.25);
//   UniformBspline vel = spline.DerivativeSpline();       // degree 2
#ifndef BLINDSPOT_CORE_TRAJECTORY_UNIFORM_BSPLINE_H_
#define BLINDSPOT_CORE_TRAJECTORY_UNIFORM_BSPLINE_H_

#include <Eigen/Core>

#include "core/trajectory/trajectory.h"

namespace blindspot::trajectory {

class UniformBspline : public Trajectory {
 public:
  UniformBspline() = default;  // empty: Duration() 0, Derivative() zero
  // Preconditions: knot_span_s > 0, degree >= 1,
  // control_points.cols() >= degree + 1 (aborts otherwise).
  UniformBspline(Eigen::Matrix3Xd control_points, double knot_span_s,
                 int degree = 3);

  double Duration() const override;
  Eigen::Vector3d Derivative(double t, int k) const override;

  // The derivative as a spline of degree - 1. Precondition: degree >= 1.
  UniformBspline DerivativeSpline() const;

  int degree() const { return degree_; }
  double knot_span_s() const { return knot_span_s_; }
  const Eigen::Matrix3Xd& control_points() const { return control_points_; }
  bool empty() const { return control_points_.cols() == 0; }

 private:
  // De Boor evaluation of the curve itself (no derivative) at local time t.
  Eigen::Vector3d Evaluate(double t) const;

  Eigen::Matrix3Xd control_points_;
  double knot_span_s_ = 1.0;
  int degree_ = 3;
};

}  // namespace blindspot::trajectory

#endif  // BLINDSPOT_CORE_TRAJECTORY_UNIFORM_BSPLINE_H_
