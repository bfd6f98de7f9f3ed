#include "core/trajectory/uniform_bspline.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

namespace blindspot::trajectory {
namespace {

Eigen::Matrix3Xd RandomControlPoints(int n, std::mt19937& rng,
                                     double scale = 2.0) {
  std::uniform_real_distribution<double> dist(-scale, scale);
  Eigen::Matrix3Xd q(3, n);
  for (int i = 0; i < n; ++i) {
    for (int r = 0; r < 3; ++r) q(r, i) = dist(rng);
  }
  return q;
}

// Reference: the Cox-de Boor recursion for the basis function N_{i,p} on
// the knots u_k = (k - p) dt, written independently of de Boor's algorithm.
double CoxDeBoor(int i, int p, double t, double dt, int degree) {
  auto knot = [&](int k) { return (k - degree) * dt; };
  if (p == 0) return (knot(i) <= t && t < knot(i + 1)) ? 1.0 : 0.0;
  const double left = (t - knot(i)) / (knot(i + p) - knot(i)) *
                      CoxDeBoor(i, p - 1, t, dt, degree);
  const double right = (knot(i + p + 1) - t) / (knot(i + p + 1) - knot(i + 1)) *
                       CoxDeBoor(i + 1, p - 1, t, dt, degree);
  return left + right;
}

Eigen::Vector3d ReferencePosition(const Eigen::Matrix3Xd& q, double dt,
                                  int degree, double t) {
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  for (int i = 0; i < q.cols(); ++i) {
    sum += q.col(i) * CoxDeBoor(i, degree, t, dt, degree);
  }
  return sum;
}

TEST(UniformBsplineTest, DurationIsSpansTimesKnotSpan) {
  std::mt19937 rng(1);
  for (int degree = 1; degree <= 6; ++degree) {
    for (int n = degree + 1; n <= degree + 5; ++n) {
      UniformBspline s(RandomControlPoints(n, rng), 0.25, degree);
      EXPECT_DOUBLE_EQ(s.Duration(), (n - degree) * 0.25);
      EXPECT_EQ(s.degree(), degree);
      EXPECT_DOUBLE_EQ(s.knot_span_s(), 0.25);
    }
  }
}

TEST(UniformBsplineTest, DefaultDegreeIsCubic) {
  std::mt19937 rng(2);
  UniformBspline s(RandomControlPoints(6, rng), 0.1);
  EXPECT_EQ(s.degree(), 3);
  EXPECT_NEAR(s.Duration(), 0.3, 1e-15);
}

TEST(UniformBsplineTest, EmptySplineIsZero) {
  UniformBspline s;
  EXPECT_TRUE(s.empty());
  EXPECT_EQ(s.Duration(), 0.0);
  EXPECT_EQ(s.Position(0.3), Eigen::Vector3d::Zero());
  EXPECT_EQ(s.Velocity(0.0), Eigen::Vector3d::Zero());
  EXPECT_TRUE(s.DerivativeSpline().empty());
}

TEST(UniformBsplineTest, MatchesCoxDeBoorReferenceForDegrees1To9) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> frac(0.0, 1.0);
  for (int degree = 1; degree <= 9; ++degree) {  // 8, 9: dynamic buffer
    const int n = degree + 4;
    const double dt = 0.3;
    const Eigen::Matrix3Xd q = RandomControlPoints(n, rng);
    UniformBspline s(q, dt, degree);
    for (int trial = 0; trial < 20; ++trial) {
      const double t = frac(rng) * s.Duration() * 0.999999;
      EXPECT_LT((s.Position(t) - ReferencePosition(q, dt, degree, t)).norm(),
                1e-12)
          << "degree " << degree << " t " << t;
    }
  }
}

TEST(UniformBsplineTest, CubicKnotValuesMatchClosedForm) {
  std::mt19937 rng(4);
  const double dt = 0.4;
  const int n = 8;
  const Eigen::Matrix3Xd q = RandomControlPoints(n, rng);
  UniformBspline s(q, dt);
  // At the knot t = i dt (i = 0..n-3): the cubic uniform B-spline's
  // weights are (1, 4, 1) / 6 on Q_i, Q_{i+1}, Q_{i+2}; the velocity is the
  // central difference, the acceleration the second difference.
  for (int i = 0; i <= n - 3; ++i) {
    const double t = i * dt;
    const Eigen::Vector3d p = (q.col(i) + 4 * q.col(i + 1) + q.col(i + 2)) / 6;
    const Eigen::Vector3d v = (q.col(i + 2) - q.col(i)) / (2 * dt);
    const Eigen::Vector3d a =
        (q.col(i) - 2 * q.col(i + 1) + q.col(i + 2)) / (dt * dt);
    EXPECT_LT((s.Position(t) - p).norm(), 1e-12) << "knot " << i;
    EXPECT_LT((s.Velocity(t) - v).norm(), 1e-11) << "knot " << i;
    EXPECT_LT((s.Acceleration(t) - a).norm(), 1e-10) << "knot " << i;
  }
}

TEST(UniformBsplineTest, FiniteDifferencesOfPositionMatchDerivatives) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> within(0.1, 0.9);
  for (int degree = 1; degree <= 5; ++degree) {
    const double dt = 0.5;
    const int n = degree + 6;
    UniformBspline s(RandomControlPoints(n, rng), dt, degree);
    const int spans = n - degree;
    const double h = 1e-2 * dt;  // t +- 2h stays inside the span
    for (int trial = 0; trial < 30; ++trial) {
      const int span = static_cast<int>(rng() % spans);
      const double t = (span + within(rng)) * dt;
      const Eigen::Vector3d pm2 = s.Position(t - 2 * h);
      const Eigen::Vector3d pm1 = s.Position(t - h);
      const Eigen::Vector3d p0 = s.Position(t);
      const Eigen::Vector3d pp1 = s.Position(t + h);
      const Eigen::Vector3d pp2 = s.Position(t + 2 * h);
      const Eigen::Vector3d fd1 = (pp1 - pm1) / (2 * h);
      const Eigen::Vector3d fd2 = (pp1 - 2 * p0 + pm1) / (h * h);
      const Eigen::Vector3d fd3 =
          (pp2 - 2 * pp1 + 2 * pm1 - pm2) / (2 * h * h * h);
      // Scale of the k-th derivative: control point size / dt^k. Central
      // differences have O(h^2) truncation error, relative (h/dt)^2.
      const double scale1 = 4.0 / dt;
      const double scale2 = 8.0 / (dt * dt);
      const double scale3 = 16.0 / (dt * dt * dt);
      EXPECT_LT((s.Velocity(t) - fd1).norm(), 1e-3 * scale1)
          << "degree " << degree;
      if (degree >= 2) {
        EXPECT_LT((s.Acceleration(t) - fd2).norm(), 1e-3 * scale2)
            << "degree " << degree;
      }
      if (degree >= 3) {
        EXPECT_LT((s.Jerk(t) - fd3).norm(), 1e-3 * scale3)
            << "degree " << degree;
      }
    }
  }
}

TEST(UniformBsplineTest, DerivativesAboveDegreeAreZero) {
  std::mt19937 rng(6);
  for (int degree = 1; degree <= 4; ++degree) {
    UniformBspline s(RandomControlPoints(degree + 3, rng), 0.2, degree);
    for (double t : {0.0, 0.13, s.Duration()}) {
      EXPECT_EQ(s.Derivative(t, degree + 1), Eigen::Vector3d::Zero());
      EXPECT_EQ(s.Derivative(t, degree + 3), Eigen::Vector3d::Zero());
    }
  }
  // The top derivative of a degree-p spline is constant within a span.
  UniformBspline cubic(RandomControlPoints(6, rng), 0.2, 3);
  EXPECT_LT((cubic.Jerk(0.21) - cubic.Jerk(0.39)).norm(), 1e-9);
}

TEST(UniformBsplineTest, DerivativeSplineAgreesWithDerivative) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> frac(0.0, 1.0);
  for (int degree = 1; degree <= 9; ++degree) {
    UniformBspline s(RandomControlPoints(degree + 5, rng), 0.15, degree);
    const UniformBspline ds = s.DerivativeSpline();
    EXPECT_EQ(ds.degree(), degree - 1);
    EXPECT_NEAR(ds.Duration(), s.Duration(), 1e-12);
    EXPECT_EQ(ds.control_points().cols(), s.control_points().cols() - 1);
    for (int trial = 0; trial < 20; ++trial) {
      const double t = frac(rng) * s.Duration();
      const double scale = s.Velocity(t).norm() + 1.0;
      EXPECT_LT((ds.Position(t) - s.Velocity(t)).norm(), 1e-12 * scale)
          << "degree " << degree;
      if (degree >= 2) {
        const UniformBspline dds = ds.DerivativeSpline();
        EXPECT_LT((dds.Position(t) - s.Acceleration(t)).norm(),
                  1e-12 * (s.Acceleration(t).norm() + 1.0));
        EXPECT_LT((ds.Velocity(t) - s.Acceleration(t)).norm(),
                  1e-12 * (s.Acceleration(t).norm() + 1.0));
      }
    }
  }
}

TEST(UniformBsplineTest, EqualControlPointsGiveConstantCurve) {
  const Eigen::Vector3d c(1.5, -2.0, 0.75);
  for (int degree = 1; degree <= 8; ++degree) {
    Eigen::Matrix3Xd q(3, degree + 4);
    q.colwise() = c;
    UniformBspline s(q, 0.2, degree);
    for (int i = 0; i <= 40; ++i) {
      const double t = s.Duration() * i / 40.0;
      EXPECT_LT((s.Position(t) - c).norm(), 1e-13) << "degree " << degree;
      EXPECT_LT(s.Velocity(t).norm(), 1e-12) << "degree " << degree;
    }
  }
}

TEST(UniformBsplineTest, EquallySpacedLineGivesConstantVelocity) {
  const Eigen::Vector3d origin(0.5, 1.0, -1.0);
  const Eigen::Vector3d spacing(0.3, -0.2, 0.1);
  const double dt = 0.25;
  for (int degree = 1; degree <= 9; ++degree) {
    Eigen::Matrix3Xd q(3, degree + 5);
    for (int i = 0; i < q.cols(); ++i) q.col(i) = origin + i * spacing;
    UniformBspline s(q, dt, degree);
    for (int i = 0; i <= 50; ++i) {
      const double t = s.Duration() * i / 50.0;
      // Linear precision: P(t) = sum Q_i N_i(t) with Q_i affine in i equals
      // the same affine map at the Greville abscissa: i = t/dt + (p-1)/2.
      const Eigen::Vector3d p =
          origin + (t / dt + 0.5 * (degree - 1)) * spacing;
      EXPECT_LT((s.Position(t) - p).norm(), 1e-12) << "degree " << degree;
      EXPECT_LT((s.Velocity(t) - spacing / dt).norm(), 1e-12)
          << "degree " << degree;
      if (degree >= 2) {
        EXPECT_LT(s.Acceleration(t).norm(), 1e-10) << "degree " << degree;
      }
    }
  }
}

TEST(UniformBsplineTest, ClampsTimeAndUsesLastSpanAtTheEnd) {
  std::mt19937 rng(8);
  const int n = 7;
  const double dt = 0.2;
  const Eigen::Matrix3Xd q = RandomControlPoints(n, rng);
  UniformBspline s(q, dt);
  const double d = s.Duration();
  EXPECT_EQ(s.Position(-3.0), s.Position(0.0));
  EXPECT_EQ(s.Position(d + 5.0), s.Position(d));
  EXPECT_EQ(s.Jerk(d + 5.0), s.Jerk(d));
  // At t = Duration the curve is the closed form of the last knot.
  const Eigen::Vector3d end =
      (q.col(n - 3) + 4 * q.col(n - 2) + q.col(n - 1)) / 6;
  EXPECT_LT((s.Position(d) - end).norm(), 1e-12);
  // Jerk at the end comes from the last span (constant within it).
  EXPECT_LT((s.Jerk(d) - s.Jerk(d - 0.5 * dt)).norm(), 1e-9);
}

TEST(UniformBsplineTest, NanTimeGivesNan) {
  std::mt19937 rng(9);
  UniformBspline s(RandomControlPoints(5, rng), 0.2);
  EXPECT_TRUE(s.Position(std::nan("")).array().isNaN().all());
}

TEST(UniformBsplineDeathTest, PreconditionViolationsAbort) {
  Eigen::Matrix3Xd q = Eigen::Matrix3Xd::Zero(3, 3);
  EXPECT_DEATH(UniformBspline(q, 0.1, 3), "control points");
  EXPECT_DEATH(UniformBspline(q, 0.0, 2), "knot_span_s");
  EXPECT_DEATH(UniformBspline(q, -1.0, 2), "knot_span_s");
  EXPECT_DEATH(UniformBspline(q, 0.1, 0), "degree");
  UniformBspline ok(q, 0.1, 2);
  EXPECT_DEATH(ok.Derivative(0.0, -1), "k must be >= 0");
}

}  // namespace
}  // namespace blindspot::trajectory
