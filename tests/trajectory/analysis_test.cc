#include "core/trajectory/analysis.h"

#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "core/trajectory/piecewise_trajectory.h"
#include "core/trajectory/polynomial7.h"
#include "core/trajectory/uniform_bspline.h"

namespace blindspot::trajectory {
namespace {

// A helix x = R cos(w t), y = R sin(w t), z = c t, exact in every
// derivative (c = 0: a circle of radius R). Test-only.
class Helix : public Trajectory {
 public:
  Helix(double radius_m, double omega_rad_s, double climb_mps,
        double duration_s)
      : r_(radius_m), w_(omega_rad_s), c_(climb_mps), duration_(duration_s) {}

  double Duration() const override { return duration_; }
  Eigen::Vector3d Derivative(double t, int k) const override {
    t = std::clamp(t, 0.0, duration_);
    // d^k/dt^k cos(wt) = w^k cos(wt + k pi/2), likewise for sin.
    const double phase = w_ * t + k * M_PI / 2;
    const double amp = r_ * std::pow(w_, k);
    const double z = k == 0 ? c_ * t : (k == 1 ? c_ : 0.0);
    return {amp * std::cos(phase), amp * std::sin(phase), z};
  }

 private:
  double r_, w_, c_, duration_;
};

Polynomial7 Line(const Eigen::Vector3d& p0, const Eigen::Vector3d& v,
                 double duration_s) {
  Polynomial7::Coefficients c = Polynomial7::Coefficients::Zero();
  c.col(0) = p0;
  c.col(1) = v;
  return Polynomial7(c, duration_s);
}

TEST(AnalysisTest, ArcLengthOfConstantSpeedLineIsSpeedTimesTime) {
  const Eigen::Vector3d v(1.2, -0.5, 0.3);
  const Polynomial7 line = Line(Eigen::Vector3d(1, 2, 3), v, 4.0);
  EXPECT_NEAR(ArcLength(line, 0.0, 4.0, 0.1), v.norm() * 4.0, 1e-12);
  // dt not dividing the interval: the last step ends at t1.
  EXPECT_NEAR(ArcLength(line, 0.35, 2.0, 0.3), v.norm() * 1.65, 1e-12);
  // Swapped and clamped.
  EXPECT_NEAR(ArcLength(line, 2.0, 0.35, 0.3), v.norm() * 1.65, 1e-12);
  EXPECT_NEAR(ArcLength(line, -3.0, 9.0, 0.7), v.norm() * 4.0, 1e-12);
  EXPECT_EQ(ArcLength(line, 1.0, 1.0, 0.1), 0.0);
  // A step longer than the interval is one chord.
  EXPECT_NEAR(ArcLength(line, 1.0, 1.5, 10.0), v.norm() * 0.5, 1e-12);
}

TEST(AnalysisTest, ArcLengthOfCircleIsTheChordSum) {
  const double r = 2.0;
  const double w = 0.8;
  const double duration = 2 * M_PI / w;  // one full turn
  const Helix circle(r, w, 0.0, duration);
  // Each chord of angle theta has length 2 R sin(theta / 2).
  const double dt = 0.05;
  const int full = static_cast<int>(std::floor(duration / dt));
  const double rest = duration - full * dt;
  const double chords =
      full * 2 * r * std::sin(w * dt / 2) + 2 * r * std::sin(w * rest / 2);
  EXPECT_NEAR(ArcLength(circle, 0.0, duration, dt), chords, 1e-9);
  EXPECT_NEAR(ArcLength(circle, 0.0, duration, 1e-3), 2 * M_PI * r, 1e-5);
}

TEST(AnalysisTest, ArcLengthOfPolynomialQuarterCircle) {
  // Taylor polynomials of degree 7 of R cos(t), R sin(t) on [0, pi/2]
  // approximate a quarter circle (error <= R (pi/2)^8 / 8! ~ 9e-4 R).
  const double r = 3.0;
  Polynomial7::Coefficients c = Polynomial7::Coefficients::Zero();
  double factorial = 1.0;
  for (int k = 0; k < 8; ++k) {
    if (k > 0) factorial *= k;
    const double sign_cos = (k % 4 == 0) ? 1 : (k % 4 == 2 ? -1 : 0);
    const double sign_sin = (k % 4 == 1) ? 1 : (k % 4 == 3 ? -1 : 0);
    c(0, k) = r * sign_cos / factorial;
    c(1, k) = r * sign_sin / factorial;
  }
  const Polynomial7 quarter(c, M_PI / 2);
  EXPECT_NEAR(ArcLength(quarter, 0.0, M_PI / 2, 1e-3), M_PI * r / 2, 5e-3 * r);
}

TEST(AnalysisTest, ArcLengthUsesTheDocumentedSamples) {
  BoundaryState s;
  BoundaryState e;
  e.p = Eigen::Vector3d(1.0, 2.0, -1.0);
  e.v = Eigen::Vector3d(0.0, 1.0, 1.0);
  const Polynomial7 poly = *Polynomial7::MinimumSnap(s, e, 2.0);
  // Samples 0.2, 0.9, 1.6, then 1.75 (the last step ends at t1).
  const std::vector<double> samples = {0.2, 0.9, 1.6, 1.75};
  double expected = 0.0;
  for (size_t i = 1; i < samples.size(); ++i) {
    expected +=
        (poly.Position(samples[i]) - poly.Position(samples[i - 1])).norm();
  }
  EXPECT_NEAR(ArcLength(poly, 0.2, 1.75, 0.7), expected, 1e-14);
  // When dt divides the interval, no near-duplicate sample is added.
  const std::vector<double> even = {0.0, 0.5, 1.0, 1.5};
  double expected_even = 0.0;
  for (size_t i = 1; i < even.size(); ++i) {
    expected_even +=
        (poly.Position(even[i]) - poly.Position(even[i - 1])).norm();
  }
  EXPECT_NEAR(ArcLength(poly, 0.0, 1.5, 0.5), expected_even, 1e-14);
}

TEST(AnalysisTest, CurvatureOfCircleIsInverseRadius) {
  for (double r : {0.5, 2.0, 10.0}) {
    for (double w : {0.3, 1.0, 4.0}) {
      const Helix circle(r, w, 0.0, 10.0);
      for (double t : {0.0, 1.1, 5.0, 10.0}) {
        EXPECT_NEAR(Curvature(circle, t), 1.0 / r, 1e-12 / r) << r << " " << w;
      }
      EXPECT_NEAR(MeanCurvature(circle, 0.0, 10.0, 0.1), 1.0 / r, 1e-12 / r);
    }
  }
}

TEST(AnalysisTest, CurvatureOfHelix) {
  // kappa = R / (R^2 + (c / w)^2) for x = R cos wt, y = R sin wt, z = c t.
  const double r = 1.5;
  const double w = 2.0;
  const double c = 1.0;
  const Helix helix(r, w, c, 5.0);
  const double pitch = c / w;
  EXPECT_NEAR(Curvature(helix, 2.3), r / (r * r + pitch * pitch), 1e-12);
}

TEST(AnalysisTest, CurvatureAtRestIsZero) {
  BoundaryState s;
  BoundaryState e;
  e.p = Eigen::Vector3d(1.0, 0.0, 0.0);
  const Polynomial7 poly = *Polynomial7::MinimumSnap(s, e, 1.0);
  EXPECT_EQ(Curvature(poly, 0.0), 0.0);  // v = 0, a = 0 exactly
  const Polynomial7 hover =
      Line(Eigen::Vector3d(1, 1, 1), Eigen::Vector3d::Zero(), 3.0);
  EXPECT_EQ(Curvature(hover, 1.0), 0.0);
  EXPECT_EQ(MeanCurvature(hover, 0.0, 3.0, 0.1), 0.0);
}

TEST(AnalysisTest, MeanCurvatureOfStraightLineIsZero) {
  const Polynomial7 line =
      Line(Eigen::Vector3d(0, 0, 1), Eigen::Vector3d(2.0, 1.0, 0.0), 5.0);
  EXPECT_EQ(MeanCurvature(line, 0.0, 5.0, 0.05), 0.0);
  // A rest-to-rest straight move accelerates and brakes but never turns.
  // (Near the ends |v| ~ t^3, so rounding in v x a is amplified by
  // |a| / |v|^2: the tolerance is far below any real turn, ~1/m.)
  BoundaryState s;
  BoundaryState e;
  e.p = Eigen::Vector3d(3.0, -1.0, 2.0);
  const Polynomial7 move = *Polynomial7::MinimumSnap(s, e, 2.0);
  EXPECT_LT(MeanCurvature(move, 0.0, 2.0, 0.01), 1e-6);
}

TEST(AnalysisTest, MeanCurvatureAveragesTheDocumentedSamples) {
  BoundaryState s;
  s.v = Eigen::Vector3d(1.0, 0.0, 0.0);
  BoundaryState e;
  e.p = Eigen::Vector3d(1.0, 1.0, 0.0);
  e.v = Eigen::Vector3d(0.0, 1.0, 0.5);
  const Polynomial7 turn = *Polynomial7::MinimumSnap(s, e, 1.5);
  // Samples 0.1, 0.5, 0.9, then 1.2 itself.
  const double expected = (Curvature(turn, 0.1) + Curvature(turn, 0.5) +
                           Curvature(turn, 0.9) + Curvature(turn, 1.2)) /
                          4.0;
  EXPECT_NEAR(MeanCurvature(turn, 0.1, 1.2, 0.4), expected, 1e-14);
  EXPECT_NEAR(MeanCurvature(turn, 1.2, 0.1, 0.4), expected, 1e-14);
  // Step dividing the interval: 0.0, 0.5, 1.0, 1.5 (four samples).
  const double even = (Curvature(turn, 0.0) + Curvature(turn, 0.5) +
                       Curvature(turn, 1.0) + Curvature(turn, 1.5)) /
                      4.0;
  EXPECT_NEAR(MeanCurvature(turn, 0.0, 1.5, 0.5), even, 1e-14);
  // 2.1 / 0.3 is 7.000000000000001 in floating point: still the eight
  // samples 0.0, 0.3, ..., 1.8, 2.1, without a near-duplicate of 2.1.
  const Polynomial7 longer = *Polynomial7::MinimumSnap(s, e, 2.5);
  double eight = Curvature(longer, 2.1);
  for (int i = 0; i <= 6; ++i) eight += Curvature(longer, 0.3 * i);
  EXPECT_NEAR(MeanCurvature(longer, 0.0, 2.1, 0.3), eight / 8.0, 1e-14);
  EXPECT_NEAR(MeanCurvature(turn, 0.7, 0.7, 0.1), Curvature(turn, 0.7), 1e-15);
}

TEST(AnalysisTest, JerkIntegralIsExactForCubic) {
  Polynomial7::Coefficients c = Polynomial7::Coefficients::Zero();
  c.col(1) = Eigen::Vector3d(1.0, 0.0, 0.0);
  c.col(3) = Eigen::Vector3d(0.5, -1.0, 2.0);  // jerk = 6 c3, constant
  const Polynomial7 cubic(c, 4.0);
  const double jerk_sq = 36.0 * c.col(3).squaredNorm();
  EXPECT_NEAR(IntegratedSquaredJerk(cubic, 0.5, 3.7, 0.3), jerk_sq * 3.2,
              1e-12 * jerk_sq);
  EXPECT_NEAR(IntegratedSquaredJerk(cubic, 3.7, 0.5, 10.0), jerk_sq * 3.2,
              1e-12 * jerk_sq);
  EXPECT_NEAR(IntegratedSquaredJerk(cubic, -1.0, 9.0, 0.5), jerk_sq * 4.0,
              1e-12 * jerk_sq);
  EXPECT_EQ(IntegratedSquaredJerk(cubic, 2.0, 2.0, 0.1), 0.0);
}

TEST(AnalysisTest, JerkIntegralIsExactForQuintic) {
  // x = t^5: jerk = 60 t^2, integral_0^T 3600 t^4 dt = 720 T^5, exact with
  // one step (the integrand has degree 4).
  Polynomial7::Coefficients c = Polynomial7::Coefficients::Zero();
  c(0, 5) = 1.0;
  const Polynomial7 quintic(c, 2.0);
  EXPECT_NEAR(IntegratedSquaredJerk(quintic, 0.0, 2.0, 5.0), 720.0 * 32.0,
              1e-9);
  EXPECT_NEAR(IntegratedSquaredJerk(quintic, 0.0, 2.0, 0.3), 720.0 * 32.0,
              1e-9);
}

TEST(AnalysisTest, JerkIntegralConvergesToExactForMinimumSnap) {
  BoundaryState s;
  s.v = Eigen::Vector3d(1.0, 0.5, 0.0);
  s.a = Eigen::Vector3d(0.0, 1.0, -0.5);
  BoundaryState e;
  e.p = Eigen::Vector3d(3.0, 1.0, 1.0);
  e.v = Eigen::Vector3d(0.0, 1.0, 0.0);
  const Polynomial7 poly = *Polynomial7::MinimumSnap(s, e, 2.5);
  const double exact = poly.IntegratedSquaredJerk(0.3, 2.2);
  EXPECT_NEAR(IntegratedSquaredJerk(poly, 0.3, 2.2, 0.01), exact, 1e-9 * exact);
}

TEST(AnalysisTest, WorksThroughPiecewiseTrajectory) {
  const Eigen::Vector3d v(1.0, 1.0, 0.0);
  const Polynomial7 a = Line(Eigen::Vector3d::Zero(), v, 1.0);
  const Polynomial7 b = Line(v, v, 2.0);
  PiecewiseTrajectory flown;
  ASSERT_TRUE(flown.Append(a).ok());
  ASSERT_TRUE(flown.Append(b).ok());
  EXPECT_NEAR(ArcLength(flown, 0.0, 3.0, 0.07), 3.0 * v.norm(), 1e-12);
  EXPECT_EQ(MeanCurvature(flown, 0.0, 3.0, 0.1), 0.0);
}

TEST(AnalysisDeathTest, NonPositiveStepAborts) {
  const Polynomial7 line =
      Line(Eigen::Vector3d::Zero(), Eigen::Vector3d(1, 0, 0), 1.0);
  EXPECT_DEATH(ArcLength(line, 0.0, 1.0, 0.0), "dt_s");
  EXPECT_DEATH(MeanCurvature(line, 0.0, 1.0, -0.1), "dt_s");
  EXPECT_DEATH(IntegratedSquaredJerk(line, 0.0, 1.0, std::nan("")), "dt_s");
}

}  // namespace
}  // namespace blindspot::trajectory
