#include "core/trajectory/uniform_bspline.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <utility>
#include <vector>

namespace blindspot::trajectory {
namespace {

// Degrees up to this use a stack buffer in Derivative(): no heap allocation
// per evaluation on the hot path. Higher degrees fall back to a vector.
constexpr int kMaxStackDegree = 7;

[[noreturn]] void Die(const char* message) {
  std::fprintf(stderr, "UniformBspline: precondition violated: %s\n", message);
  std::abort();
}

// De Boor's algorithm for a uniform B-spline of degree q on one span, in
// span units: d[0..q] are the q + 1 control points acting on the span and
// u in [0, 1] is the position within it. The knots of the local window are
// the integers -q+1 .. q relative to the span start, so the blending weight
// of level r at index i is alpha = (u + q - i) / (q + 1 - r). Overwrites d;
// the result is d[q].
Eigen::Vector3d DeBoorUniform(Eigen::Vector3d* d, int q, double u) {
  for (int r = 1; r <= q; ++r) {
    const double inv_width = 1.0 / static_cast<double>(q + 1 - r);
    for (int i = q; i >= r; --i) {
      const double alpha = (u + static_cast<double>(q - i)) * inv_width;
      d[i] = (1.0 - alpha) * d[i - 1] + alpha * d[i];
    }
  }
  return d[q];
}

}  // namespace

UniformBspline::UniformBspline(Eigen::Matrix3Xd control_points,
                               double knot_span_s, int degree)
    : control_points_(std::move(control_points)),
      knot_span_s_(knot_span_s),
      degree_(degree) {
  if (!(knot_span_s_ > 0.0) || !std::isfinite(knot_span_s_)) {
    Die("knot_span_s must be finite and > 0");
  }
  if (degree_ < 1) Die("degree must be >= 1");
  if (control_points_.cols() < degree_ + 1) {
    Die("need at least degree + 1 control points");
  }
}

double UniformBspline::Duration() const {
  if (empty()) return 0.0;
  return static_cast<double>(control_points_.cols() - degree_) * knot_span_s_;
}

Eigen::Vector3d UniformBspline::Evaluate(double t) const {
  return Derivative(t, 0);
}

Eigen::Vector3d UniformBspline::Derivative(double t, int k) const {
  if (k < 0) Die("derivative order k must be >= 0");
  if (empty() || k > degree_) return Eigen::Vector3d::Zero();
  if (std::isnan(t)) {
    return Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  }

  // Span lookup with clamping; t == Duration() falls in the last span.
  const int num_spans = static_cast<int>(control_points_.cols()) - degree_;
  const double x =
      std::clamp(t / knot_span_s_, 0.0, static_cast<double>(num_spans));
  const int span = std::min(static_cast<int>(x), num_spans - 1);
  const double u = x - static_cast<double>(span);

  const int p = degree_;
  std::array<Eigen::Vector3d, kMaxStackDegree + 1> stack_buffer;
  std::vector<Eigen::Vector3d> heap_buffer;
  Eigen::Vector3d* d = stack_buffer.data();
  if (p > kMaxStackDegree) {
    heap_buffer.resize(p + 1);
    d = heap_buffer.data();
  }
  for (int i = 0; i <= p; ++i) d[i] = control_points_.col(span + i);

  // k-th derivative: the control points of the derivative spline are the
  // scaled differences (Q_{i+1} - Q_i) / dt, applied k times (degree p - k).
  const double inv_dt = 1.0 / knot_span_s_;
  for (int m = 1; m <= k; ++m) {
    for (int i = 0; i <= p - m; ++i) d[i] = (d[i + 1] - d[i]) * inv_dt;
  }
  return DeBoorUniform(d, p - k, u);
}

UniformBspline UniformBspline::DerivativeSpline() const {
  if (degree_ < 1) Die("DerivativeSpline() needs degree >= 1");
  UniformBspline result;
  result.knot_span_s_ = knot_span_s_;
  result.degree_ = degree_ - 1;
  if (empty()) return result;
  const Eigen::Index n = control_points_.cols();
  // Built directly (not through the public constructor) so that the
  // derivative of a degree-1 spline, a piecewise-constant degree-0 spline,
  // is representable.
  result.control_points_ =
      (control_points_.rightCols(n - 1) - control_points_.leftCols(n - 1)) /
      knot_span_s_;
  return result;
}

}  // namespace blindspot::trajectory
