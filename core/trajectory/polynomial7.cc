#include "core/trajectory/polynomial7.h"

#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"

namespace blindspot::trajectory {
namespace {

constexpr int kNumCoefficients = 8;  // degree 7
using Matrix8d = Eigen::Matrix<double, kNumCoefficients, kNumCoefficients>;

[[noreturn]] void Die(const char* message) {
  std::fprintf(stderr, "Polynomial7: precondition violated: %s\n", message);
  std::abort();
}

// Falling factorial n! / (n - k)! (the factor of t^(n-k) in the k-th
// derivative of t^n); zero when k > n.
constexpr double FallingFactorial(int n, int k) {
  if (k > n) return 0.0;
  double f = 1.0;
  for (int i = 0; i < k; ++i) f *= static_cast<double>(n - i);
  return f;
}

// The boundary-condition matrix in normalized time tau = t / T, for the
// unknown normalized coefficients c'_0..c'_7 (docs/METHOD.md section 3,
// eqs. 8-9). Rows: P, P', P'', P'''' at tau = 0, then the same at tau = 1.
//
// Why P''''(0) = P''''(1) = 0: the segment minimizes J = int_0^T (P'''')^2
// dt with P, P', P'' fixed at both ends. For a variation dP,
//   dJ / 2 = int P'''' dP'''' dt
//          = [P'''' dP''' - P^(5) dP'' + P^(6) dP' - P^(7) dP]_0^T
//            + int P^(8) dP dt
// (integrating by parts four times). The interior term must vanish for
// every dP: P^(8) = 0, so the optimum is a degree-7 polynomial
// (Euler-Lagrange). dP, dP', dP'' vanish at the ends (fixed values), but
// dP''' is free there, so the remaining boundary term vanishes for every
// admissible variation only if P''''(0) = P''''(T) = 0: the natural
// boundary conditions. Six fixed values plus two natural conditions give
// eight equations for eight coefficients. J is a strictly convex quadratic
// on this affine set, so the stationary point is the global minimum.
//
// The matrix does not depend on T in normalized time, so it is inverted
// once (thread-safe: function-local static initialization) and reused.
const Matrix8d& NormalizedBoundaryInverse() {
  static const Matrix8d inverse = [] {
    constexpr int kOrders[4] = {0, 1, 2, 4};
    Matrix8d a = Matrix8d::Zero();
    for (int row = 0; row < 4; ++row) {
      const int d = kOrders[row];
      // At tau = 0 only the k = d term survives: d! c'_d.
      a(row, d) = FallingFactorial(d, d);
      // At tau = 1 every power contributes k! / (k - d)!.
      for (int k = d; k < kNumCoefficients; ++k) {
        a(row + 4, k) = FallingFactorial(k, d);
      }
    }
    return Matrix8d(a.fullPivLu().inverse());
  }();
  return inverse;
}

bool AllFinite(const Eigen::Vector3d& v) { return v.allFinite(); }

absl::Status CheckFinite(const Eigen::Vector3d& v, const char* name) {
  if (AllFinite(v)) return absl::OkStatus();
  return absl::InvalidArgumentError(
      absl::StrCat("MinimumSnap: ", name, " must be finite, got (", v.x(), ", ",
                   v.y(), ", ", v.z(), ")"));
}

// integral_{t0}^{t1} |P^(order)(t)|^2 dt for the per-axis polynomials with
// coefficients c (row = axis, column = power), exactly: the derivative has
// coefficients d_m = c_{m+order} (m+order)!/m!, its square has coefficients
// q_n = sum_{a+b=n} d_a d_b, and each power integrates in closed form.
// Evaluated in normalized time tau = t / T over [t0 / T, t1 / T], where
// all coefficients have the scale of the boundary values, and scaled back:
// d^order/dt^order = T^-order d^order/dtau^order and dt = T dtau.
double IntegratedSquaredDerivative(const Polynomial7::Coefficients& c_s,
                                   double duration_s, int order, double t0,
                                   double t1) {
  const int m_count = kNumCoefficients - order;  // terms of the derivative
  if (m_count <= 0 || !(t1 > t0) || !(duration_s > 0.0)) return 0.0;
  Polynomial7::Coefficients c;
  double power = 1.0;
  for (int k = 0; k < kNumCoefficients; ++k) {
    c.col(k) = c_s.col(k) * power;
    power *= duration_s;
  }
  t0 /= duration_s;
  t1 /= duration_s;
  double total = 0.0;
  for (int axis = 0; axis < 3; ++axis) {
    double d[kNumCoefficients] = {};
    for (int m = 0; m < m_count; ++m) {
      d[m] = c(axis, m + order) * FallingFactorial(m + order, order);
    }
    // Powers t^(n+1) for n = 0..2(m_count-1), accumulated incrementally.
    double p0 = t0;
    double p1 = t1;
    for (int n = 0; n <= 2 * (m_count - 1); ++n) {
      double q = 0.0;
      for (int a = std::max(0, n - (m_count - 1));
           a <= std::min(n, m_count - 1); ++a) {
        q += d[a] * d[n - a];
      }
      total += q * (p1 - p0) / static_cast<double>(n + 1);
      p0 *= t0;
      p1 *= t1;
    }
  }
  return total * std::pow(duration_s, 1 - 2 * order);
}

}  // namespace

Polynomial7::Polynomial7(const Coefficients& coefficients, double duration_s)
    : coefficients_(coefficients), duration_s_(duration_s) {
  if (!(duration_s_ >= 0.0) || !std::isfinite(duration_s_)) {
    Die("duration_s must be finite and >= 0");
  }
}

absl::StatusOr<Polynomial7> Polynomial7::MinimumSnap(const BoundaryState& start,
                                                     const BoundaryState& end,
                                                     double duration_s) {
  if (!std::isfinite(duration_s) || !(duration_s > 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "MinimumSnap: duration_s must be finite and > 0, got ", duration_s));
  }
  for (const auto& [v, name] :
       {std::pair<const Eigen::Vector3d&, const char*>{start.p, "start.p"},
        {start.v, "start.v"},
        {start.a, "start.a"},
        {end.p, "end.p"},
        {end.v, "end.v"},
        {end.a, "end.a"}}) {
    if (absl::Status s = CheckFinite(v, name); !s.ok()) return s;
  }

  // Right-hand sides in normalized time (docs/METHOD.md section 3, eqs. 8-9):
  // d/dtau = T d/dt, so P'(tau) = v T and P''(tau) = a T^2.
  const double t = duration_s;
  const double t2 = t * t;
  Eigen::Matrix<double, kNumCoefficients, 3> rhs =
      Eigen::Matrix<double, kNumCoefficients, 3>::Zero();
  rhs.row(0) = start.p.transpose();
  rhs.row(1) = (start.v * t).transpose();
  rhs.row(2) = (start.a * t2).transpose();
  // row 3: snap(0) = 0
  rhs.row(4) = end.p.transpose();
  rhs.row(5) = (end.v * t).transpose();
  rhs.row(6) = (end.a * t2).transpose();
  // row 7: snap(1) = 0
  const Eigen::Matrix<double, kNumCoefficients, 3> normalized =
      NormalizedBoundaryInverse() * rhs;

  // Back to seconds: c'_k tau^k = c'_k (t / T)^k, so c_k = c'_k / T^k.
  Coefficients coefficients;
  double scale = 1.0;
  for (int k = 0; k < kNumCoefficients; ++k) {
    coefficients.col(k) = normalized.row(k).transpose() * scale;
    scale /= t;
  }
  return Polynomial7(coefficients, duration_s);
}

Eigen::Vector3d Polynomial7::Derivative(double t, int k) const {
  if (k < 0) Die("derivative order k must be >= 0");
  if (k >= kNumCoefficients) return Eigen::Vector3d::Zero();
  if (std::isnan(t)) {
    return Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  }
  t = std::clamp(t, 0.0, duration_s_);
  // Horner on the k-th derivative's coefficients c_n n!/(n-k)!, n = k..7.
  Eigen::Vector3d acc = Eigen::Vector3d::Zero();
  for (int n = kNumCoefficients - 1; n >= k; --n) {
    acc = acc * t + coefficients_.col(n) * FallingFactorial(n, k);
  }
  return acc;
}

double Polynomial7::IntegratedSquaredJerk(double t0, double t1) const {
  if (t0 > t1) std::swap(t0, t1);
  t0 = std::clamp(t0, 0.0, duration_s_);
  t1 = std::clamp(t1, 0.0, duration_s_);
  return IntegratedSquaredDerivative(coefficients_, duration_s_, 3, t0, t1);
}

double Polynomial7::SnapCost() const {
  return IntegratedSquaredDerivative(coefficients_, duration_s_, 4, 0.0,
                                     duration_s_);
}

}  // namespace blindspot::trajectory
