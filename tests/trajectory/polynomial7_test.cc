#include "core/trajectory/polynomial7.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>

namespace blindspot::trajectory {
namespace {

using ::testing::HasSubstr;

struct Case {
  BoundaryState start;
  BoundaryState end;
  double duration_s;
  double scale;  // typical magnitude of positions, for tolerances
};

// Random boundary conditions over durations 0.1..10 s (log-uniform) and
// position magnitudes 0.01..100 m, with velocities and accelerations of a
// matching scale for the duration.
Case RandomCase(std::mt19937& rng) {
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::uniform_real_distribution<double> log_t(std::log(0.1), std::log(10.0));
  std::uniform_real_distribution<double> log_l(std::log(0.01), std::log(100.0));
  Case c;
  c.duration_s = std::exp(log_t(rng));
  c.scale = std::exp(log_l(rng));
  const double t = c.duration_s;
  auto random_vector = [&](double magnitude) -> Eigen::Vector3d {
    return Eigen::Vector3d(unit(rng), unit(rng), unit(rng)) * magnitude;
  };
  c.start.p = random_vector(c.scale);
  c.start.v = random_vector(c.scale / t);
  c.start.a = random_vector(c.scale / (t * t));
  c.end.p = random_vector(c.scale);
  c.end.v = random_vector(c.scale / t);
  c.end.a = random_vector(c.scale / (t * t));
  return c;
}

// Numerical integral of |P^(k)|^2 over [t0, t1] by composite Gauss-Legendre
// (5 points per panel, many panels): an independent reference.
double NumericalSquaredIntegral(const Polynomial7& poly, int k, double t0,
                                double t1, int panels = 2000) {
  static const double kNodes[5] = {0.0, -0.5384693101056831, 0.5384693101056831,
                                   -0.9061798459386640, 0.9061798459386640};
  static const double kWeights[5] = {0.5688888888888889, 0.4786286704993665,
                                     0.4786286704993665, 0.2369268850561891,
                                     0.2369268850561891};
  const double h = (t1 - t0) / panels;
  double total = 0.0;
  for (int i = 0; i < panels; ++i) {
    const double mid = t0 + (i + 0.5) * h;
    for (int j = 0; j < 5; ++j) {
      total += 0.5 * h * kWeights[j] *
               poly.Derivative(mid + 0.5 * h * kNodes[j], k).squaredNorm();
    }
  }
  return total;
}

// Coefficients (per axis, in seconds) of t^3 (t - T)^3 (alpha + beta t):
// t^3 (t - T)^3 = t^6 - 3T t^5 + 3T^2 t^4 - T^3 t^3. Such a polynomial has
// zero position, velocity and acceleration at t = 0 and t = T.
Polynomial7::Coefficients NullSpacePolynomial(const Eigen::Vector3d& alpha,
                                              const Eigen::Vector3d& beta,
                                              double t) {
  const double base[7] = {0, 0, 0, -t * t * t, 3 * t * t, -3 * t, 1};
  Polynomial7::Coefficients c = Polynomial7::Coefficients::Zero();
  for (int k = 3; k <= 6; ++k) {
    c.col(k) += alpha * base[k];
    c.col(k + 1) += beta * base[k];
  }
  return c;
}

TEST(Polynomial7Test, MeetsBoundaryConditionsOnRandomCases) {
  std::mt19937 rng(11);
  for (int trial = 0; trial < 200; ++trial) {
    const Case c = RandomCase(rng);
    auto poly = Polynomial7::MinimumSnap(c.start, c.end, c.duration_s);
    ASSERT_TRUE(poly.ok()) << poly.status();
    const double t = c.duration_s;
    EXPECT_DOUBLE_EQ(poly->Duration(), t);
    const double tol_p = 1e-9 * std::max(1.0, c.scale);
    const double tol_v = 1e-9 * std::max(1.0, c.scale / t);
    const double tol_a = 1e-9 * std::max(1.0, c.scale / (t * t));
    EXPECT_LT((poly->Position(0) - c.start.p).norm(), tol_p) << trial;
    EXPECT_LT((poly->Velocity(0) - c.start.v).norm(), tol_v) << trial;
    EXPECT_LT((poly->Acceleration(0) - c.start.a).norm(), tol_a) << trial;
    EXPECT_LT((poly->Position(t) - c.end.p).norm(), tol_p) << trial;
    EXPECT_LT((poly->Velocity(t) - c.end.v).norm(), tol_v) << trial;
    EXPECT_LT((poly->Acceleration(t) - c.end.a).norm(), tol_a) << trial;
  }
}

TEST(Polynomial7Test, BoundaryConditionsMetToAbsolute1e9AtUnitScale) {
  std::mt19937 rng(12);
  std::uniform_real_distribution<double> unit(-3.0, 3.0);
  for (double t : {0.1, 0.5, 1.0, 2.0, 5.0, 10.0}) {
    BoundaryState s{{unit(rng), unit(rng), unit(rng)},
                    {unit(rng), unit(rng), unit(rng)},
                    {unit(rng), unit(rng), unit(rng)}};
    BoundaryState e{{unit(rng), unit(rng), unit(rng)},
                    {unit(rng), unit(rng), unit(rng)},
                    {unit(rng), unit(rng), unit(rng)}};
    auto poly = Polynomial7::MinimumSnap(s, e, t);
    ASSERT_TRUE(poly.ok());
    EXPECT_LT((poly->StateAt(0).p - s.p).norm(), 1e-9);
    EXPECT_LT((poly->StateAt(0).v - s.v).norm(), 1e-9);
    EXPECT_LT((poly->StateAt(0).a - s.a).norm(), 1e-9);
    EXPECT_LT((poly->StateAt(t).p - e.p).norm(), 1e-9) << t;
    EXPECT_LT((poly->StateAt(t).v - e.v).norm(), 1e-9) << t;
    EXPECT_LT((poly->StateAt(t).a - e.a).norm(), 1e-9) << t;
  }
}

TEST(Polynomial7Test, SnapVanishesAtBothEnds) {
  std::mt19937 rng(13);
  for (int trial = 0; trial < 200; ++trial) {
    const Case c = RandomCase(rng);
    auto poly = Polynomial7::MinimumSnap(c.start, c.end, c.duration_s);
    ASSERT_TRUE(poly.ok());
    const double t = c.duration_s;
    // Snap's natural scale for this case: position scale / T^4.
    const double snap_scale = c.scale / std::pow(t, 4);
    EXPECT_LT(poly->Derivative(0.0, 4).norm(), 1e-10 * snap_scale) << trial;
    EXPECT_LT(poly->Derivative(t, 4).norm(), 1e-10 * snap_scale) << trial;
    // And it is not trivially zero everywhere: the snap at mid-time is of
    // the order of the scale unless the case is degenerate.
    EXPECT_GT(poly->SnapCost(), 0.0);
  }
}

TEST(Polynomial7Test, OptimumBeatsEveryPerturbationWithSameBoundaries) {
  std::mt19937 rng(14);
  std::normal_distribution<double> normal(0.0, 1.0);
  for (int trial = 0; trial < 50; ++trial) {
    const Case c = RandomCase(rng);
    auto poly = Polynomial7::MinimumSnap(c.start, c.end, c.duration_s);
    ASSERT_TRUE(poly.ok());
    const double t = c.duration_s;
    const double optimum = poly->SnapCost();
    for (int j = 0; j < 40; ++j) {
      // Perturbation magnitudes comparable to the case: alpha ~ L / T^6,
      // beta ~ L / T^7, scaled from tiny to large.
      const double size = std::pow(10.0, -3.0 + 4.0 * (j % 5) / 4.0);
      const Eigen::Vector3d alpha =
          size * c.scale / std::pow(t, 6) *
          Eigen::Vector3d(normal(rng), normal(rng), normal(rng));
      const Eigen::Vector3d beta =
          size * c.scale / std::pow(t, 7) *
          Eigen::Vector3d(normal(rng), normal(rng), normal(rng));
      const Polynomial7::Coefficients delta =
          NullSpacePolynomial(alpha, beta, t);
      const Polynomial7 perturbed(poly->coefficients() + delta, t);
      const Polynomial7 delta_only(delta, t);
      // The perturbed polynomial meets the same boundary conditions.
      const double tol = 1e-8 * (c.scale + size * c.scale);
      ASSERT_LT((perturbed.Position(t) - c.end.p).norm(), tol);
      ASSERT_LT(((perturbed.Velocity(t) - c.end.v) * t).norm(), tol);
      ASSERT_LT(((perturbed.Acceleration(t) - c.end.a) * t * t).norm(), tol);
      const double cost = perturbed.SnapCost();
      EXPECT_LE(optimum, cost * (1.0 + 1e-12)) << trial << " " << j;
      // Optimality means the optimum's snap is orthogonal to every
      // admissible variation, so the cost splits exactly:
      // J(opt + delta) = J(opt) + J(delta).
      const double expected = optimum + delta_only.SnapCost();
      EXPECT_NEAR(cost, expected, 1e-8 * expected) << trial << " " << j;
    }
  }
}

TEST(Polynomial7Test, RestToRestStraightMoveIsSymmetric) {
  for (double t : {0.3, 1.0, 4.0}) {
    BoundaryState s;
    s.p = Eigen::Vector3d(1.0, 2.0, 3.0);
    BoundaryState e;
    e.p = Eigen::Vector3d(4.0, -2.0, 3.5);
    auto poly = Polynomial7::MinimumSnap(s, e, t);
    ASSERT_TRUE(poly.ok());
    const Eigen::Vector3d mid = 0.5 * (s.p + e.p);
    EXPECT_LT((poly->Position(0.5 * t) - mid).norm(), 1e-12);
    const Eigen::Vector3d dir = (e.p - s.p).normalized();
    for (int i = 0; i <= 20; ++i) {
      const double ti = t * i / 20.0;
      // p(t) + p(T - t) = p0 + p1, v(t) = v(T - t), on the straight line.
      EXPECT_LT(
          (poly->Position(ti) + poly->Position(t - ti) - s.p - e.p).norm(),
          1e-11);
      EXPECT_LT((poly->Velocity(ti) - poly->Velocity(t - ti)).norm(),
                1e-10 / t);
      const Eigen::Vector3d offset = poly->Position(ti) - s.p;
      EXPECT_LT((offset - offset.dot(dir) * dir).norm(), 1e-12);
      EXPECT_GE(poly->Velocity(ti).dot(dir), -1e-12);  // never backs up
    }
  }
}

TEST(Polynomial7Test, RestToRestKnownProfile) {
  // 1D, 0 -> 1 in T = 1 with v = a = 0 and snap = 0 at both ends: by
  // symmetry P(tau) - 1/2 is odd about tau = 1/2. Writing s = tau - 1/2,
  // P = 1/2 + b1 s + b3 s^3 + b5 s^5 + b7 s^7 with P(1/2) = 1/2,
  // P'(1/2) = 0, P''(1/2) = 0, P''''(1/2) = 0 gives (solved by hand)
  // b1 = 35/32, b3 = -35/8, b5 = 21/2, b7 = -10.
  BoundaryState s;
  BoundaryState e;
  e.p = Eigen::Vector3d(1.0, 0.0, 0.0);
  auto poly = Polynomial7::MinimumSnap(s, e, 1.0);
  ASSERT_TRUE(poly.ok());
  for (int i = 0; i <= 10; ++i) {
    const double tau = i / 10.0;
    const double x = tau - 0.5;
    const double p = 0.5 + 63.0 / 32.0 * x - 49.0 / 8.0 * std::pow(x, 3) +
                     21.0 / 2.0 * std::pow(x, 5) - 6.0 * std::pow(x, 7);
    EXPECT_NEAR(poly->Position(tau).x(), p, 1e-12) << tau;
  }
}

TEST(Polynomial7Test, IntegratedSquaredJerkMatchesNumericalIntegration) {
  std::mt19937 rng(15);
  std::uniform_real_distribution<double> frac(0.0, 1.0);
  for (int trial = 0; trial < 30; ++trial) {
    const Case c = RandomCase(rng);
    auto poly = Polynomial7::MinimumSnap(c.start, c.end, c.duration_s);
    ASSERT_TRUE(poly.ok());
    const double t = c.duration_s;
    const double full = NumericalSquaredIntegral(*poly, 3, 0.0, t);
    EXPECT_NEAR(poly->IntegratedSquaredJerk(0.0, t), full, 1e-9 * full);
    double a = frac(rng) * t;
    double b = frac(rng) * t;
    const double part =
        NumericalSquaredIntegral(*poly, 3, std::min(a, b), std::max(a, b));
    EXPECT_NEAR(poly->IntegratedSquaredJerk(a, b), part, 1e-9 * full);
    EXPECT_NEAR(poly->IntegratedSquaredJerk(b, a), part, 1e-9 * full);
    // Clamped to [0, T].
    EXPECT_NEAR(poly->IntegratedSquaredJerk(-5.0, t + 5.0), full, 1e-9 * full);
    const double snap = NumericalSquaredIntegral(*poly, 4, 0.0, t);
    EXPECT_NEAR(poly->SnapCost(), snap, 1e-9 * snap);
  }
}

TEST(Polynomial7Test, DerivativeByHornerMatchesMonomials) {
  Polynomial7::Coefficients c;
  for (int r = 0; r < 3; ++r) {
    for (int k = 0; k < 8; ++k) c(r, k) = (r + 1) * 0.1 * (k + 1) - 0.3 * k;
  }
  const Polynomial7 poly(c, 2.0);
  const double t = 1.3;
  for (int order = 0; order <= 9; ++order) {
    Eigen::Vector3d expected = Eigen::Vector3d::Zero();
    for (int k = order; k < 8; ++k) {
      double factor = 1.0;
      for (int i = 0; i < order; ++i) factor *= (k - i);
      expected += c.col(k) * factor * std::pow(t, k - order);
    }
    EXPECT_LT((poly.Derivative(t, order) - expected).norm(),
              1e-12 * (1.0 + expected.norm()))
        << order;
  }
  EXPECT_EQ(poly.Position(-1.0), poly.Position(0.0));
  EXPECT_EQ(poly.Position(9.0), poly.Position(2.0));
}

TEST(Polynomial7Test, ConstantJerkCubicHasExactJerkIntegral) {
  Polynomial7::Coefficients c = Polynomial7::Coefficients::Zero();
  c.col(3) = Eigen::Vector3d(1.0, -2.0, 0.5);  // jerk = 6 c3
  const Polynomial7 poly(c, 3.0);
  const double jerk_sq = 36.0 * c.col(3).squaredNorm();
  EXPECT_NEAR(poly.IntegratedSquaredJerk(0.5, 2.0), jerk_sq * 1.5,
              1e-12 * jerk_sq);
  EXPECT_EQ(poly.SnapCost(), 0.0);
}

TEST(Polynomial7Test, BadDurationsAreInvalidArgument) {
  const BoundaryState s;
  BoundaryState e;
  e.p = Eigen::Vector3d(1, 0, 0);
  for (double t : {0.0, -1.0, std::numeric_limits<double>::quiet_NaN(),
                   std::numeric_limits<double>::infinity(),
                   -std::numeric_limits<double>::infinity()}) {
    auto poly = Polynomial7::MinimumSnap(s, e, t);
    ASSERT_FALSE(poly.ok()) << t;
    EXPECT_EQ(poly.status().code(), absl::StatusCode::kInvalidArgument) << t;
    EXPECT_THAT(poly.status().message(), HasSubstr("duration_s")) << t;
  }
}

TEST(Polynomial7Test, NonFiniteBoundaryValuesAreInvalidArgumentNamingField) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  struct Bad {
    const char* field;
    void (*corrupt)(BoundaryState&, BoundaryState&, double);
  };
  const Bad bads[] = {
      {"start.p",
       [](BoundaryState& s, BoundaryState&, double x) { s.p.x() = x; }},
      {"start.v",
       [](BoundaryState& s, BoundaryState&, double x) { s.v.y() = x; }},
      {"start.a",
       [](BoundaryState& s, BoundaryState&, double x) { s.a.z() = x; }},
      {"end.p",
       [](BoundaryState&, BoundaryState& e, double x) { e.p.y() = x; }},
      {"end.v",
       [](BoundaryState&, BoundaryState& e, double x) { e.v.z() = x; }},
      {"end.a",
       [](BoundaryState&, BoundaryState& e, double x) { e.a.x() = x; }},
  };
  for (const Bad& bad : bads) {
    for (double x : {nan, inf}) {
      BoundaryState s;
      BoundaryState e;
      bad.corrupt(s, e, x);
      auto poly = Polynomial7::MinimumSnap(s, e, 1.0);
      ASSERT_FALSE(poly.ok()) << bad.field;
      EXPECT_EQ(poly.status().code(), absl::StatusCode::kInvalidArgument);
      EXPECT_THAT(poly.status().message(), HasSubstr(bad.field));
    }
  }
}

TEST(Polynomial7Test, DefaultIsZeroOfDurationZero) {
  const Polynomial7 poly;
  EXPECT_EQ(poly.Duration(), 0.0);
  EXPECT_EQ(poly.Position(1.0), Eigen::Vector3d::Zero());
  EXPECT_EQ(poly.SnapCost(), 0.0);
}

TEST(Polynomial7DeathTest, NegativeDurationAborts) {
  EXPECT_DEATH(Polynomial7(Polynomial7::Coefficients::Zero(), -1.0),
               "duration_s");
}

}  // namespace
}  // namespace blindspot::trajectory
