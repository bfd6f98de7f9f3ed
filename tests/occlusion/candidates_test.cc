// Tests of candidate generation (docs/METHOD.md section 3, eqs. 4-10) and
// evaluation (section 4, eqs. 11, 13, 14). Expected values are recomputed
// here from the equations (or by hand on tiny built maps), never taken from
// the code under test.
#include "core/occlusion/candidates.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "core/map/occupancy_map.h"
#include "core/occlusion/detection.h"
#include "core/occlusion/occlusion_config.h"
#include "core/trajectory/polynomial7.h"
#include "tests/initial/test_worlds.h"

namespace blindspot::occlusion {
namespace {

using Eigen::Vector3d;
using trajectory::Polynomial7;

constexpr double kPi = 3.14159265358979323846;
double Deg(double deg) { return deg * kPi / 180.0; }

// p(t) = p0 + v t + a t^2 / 2 on [0, duration].
Polynomial7 Quadratic(const Vector3d& p0, const Vector3d& v, const Vector3d& a,
                      double duration) {
  Polynomial7::Coefficients c = Polynomial7::Coefficients::Zero();
  c.col(0) = p0;
  c.col(1) = v;
  c.col(2) = 0.5 * a;
  return Polynomial7(c, duration);
}
Polynomial7 Line(const Vector3d& p0, const Vector3d& v, double duration) {
  return Quadratic(p0, v, Vector3d::Zero(), duration);
}

OcclusionResult Detection(OcclusionClass c, double t_e, const Vector3d& p_unk) {
  OcclusionResult r;
  r.occlusion_class = c;
  r.t_e = t_e;
  r.t_c = t_e;
  r.p_unk = p_unk;
  return r;
}

// Wraps an angle to (-pi, pi].
double Wrap(double a) { return std::atan2(std::sin(a), std::cos(a)); }

map::OccupancyMap UnboundedMap() {
  return map::OccupancyMap(map::OccupancyMapConfig{});
}

// ---------------------------------------------------------------------------
// Generation
// ---------------------------------------------------------------------------

// The active trajectory of most generation tests: straight along +x at
// 2 m/s from (0, 0, 1) for 5 s; t_e = 1 s, so p_e = (2, 0, 1), v_avg = 2.
class GenerationTest : public ::testing::Test {
 protected:
  const Vector3d p_unk_{4.0, 0.0, 1.0};
  const Vector3d p_goal_{10.0, 0.0, 1.0};
  const double speed_ = 2.0;
  const Polynomial7 active_ =
      Line(Vector3d(0.0, 0.0, 1.0), Vector3d(speed_, 0.0, 0.0), 5.0);
  const Vector3d p_e_{2.0, 0.0, 1.0};
  map::OccupancyMap map_ = UnboundedMap();
  OcclusionConfig config_;
};

TEST_F(GenerationTest, DefaultSplitGives24CandidatesInDocumentedOrder) {
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      map_, active_, Detection(OcclusionClass::kPartial, 1.0, p_unk_), p_goal_,
      std::nullopt, config_);
  ASSERT_TRUE(set.ok()) << set.status();
  ASSERT_EQ(set->candidates.size(), 24u);
  for (int k = 0; k < 24; ++k) {
    const Candidate& c = set->candidates[k];
    EXPECT_EQ(c.i, k % 8) << k;
    EXPECT_EQ(c.j, k / 8) << k;
    EXPECT_EQ(c.state, CandidateState::kLive) << k;
    EXPECT_EQ(c.drop_reason, DropReason::kNone) << k;
  }
  EXPECT_EQ(set->num_in_state(CandidateState::kLive), 24);
  EXPECT_EQ(set->created_for, OcclusionClass::kPartial);
  EXPECT_EQ(set->rules, OcclusionClass::kPartial);
  EXPECT_FALSE(set->fell_back_to_full_rules);
  EXPECT_FALSE(set->v_exp.has_value());
  EXPECT_DOUBLE_EQ(set->t_e, 1.0);
  EXPECT_TRUE(set->p_e.isApprox(p_e_, 1e-12));
  EXPECT_TRUE(set->p_goal.isApprox(p_goal_));
  EXPECT_TRUE(set->p_unk.isApprox(p_unk_));
}

TEST_F(GenerationTest, TerminalPointsOnSphereInsideFieldOfViewBothEdges) {
  const double heading = 0.7;
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      map_, active_, Detection(OcclusionClass::kPartial, 1.0, p_unk_), p_goal_,
      heading, config_);
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_DOUBLE_EQ(set->heading_rad, heading);
  const double r = 3.0;  // min(3, 0.9 * 6)
  const double theta_h = Deg(45.0);
  const double theta_v = Deg(20.0);
  std::vector<double> horizontal;
  std::vector<double> vertical;
  for (const Candidate& c : set->candidates) {
    const Vector3d rel = c.terminal_point - set->p_e;
    EXPECT_NEAR(rel.norm(), r, 1e-9);
    const double h = Wrap(std::atan2(rel.y(), rel.x()) - heading);
    const double e = std::atan2(rel.z(), std::hypot(rel.x(), rel.y()));
    EXPECT_LE(std::abs(h), theta_h + 1e-9);
    EXPECT_LE(std::abs(e), theta_v + 1e-9);
    EXPECT_NEAR(h, c.psi_rad, 1e-9);
    EXPECT_NEAR(e, c.phi_rad, 1e-9);
    // psi_i = -theta_h + i * (2 theta_h / 7), phi_j = -theta_v + j * theta_v.
    EXPECT_NEAR(h, -theta_h + c.i * 2.0 * theta_h / 7.0, 1e-9);
    EXPECT_NEAR(e, -theta_v + c.j * theta_v, 1e-9);
    horizontal.push_back(h);
    vertical.push_back(e);
  }
  EXPECT_NEAR(*std::min_element(horizontal.begin(), horizontal.end()), -theta_h,
              1e-9);
  EXPECT_NEAR(*std::max_element(horizontal.begin(), horizontal.end()), theta_h,
              1e-9);
  EXPECT_NEAR(*std::min_element(vertical.begin(), vertical.end()), -theta_v,
              1e-9);
  EXPECT_NEAR(*std::max_element(vertical.begin(), vertical.end()), theta_v,
              1e-9);
}

TEST_F(GenerationTest, HeadingDefaultsToYawOfVelocity) {
  // Along (1, 1, 0) at 2 m/s: the yaw of v_e is 45 deg.
  const Polynomial7 diagonal =
      Line(Vector3d(0, 0, 1), Vector3d(std::sqrt(2.0), std::sqrt(2.0), 0), 5);
  config_.candidates_horizontal = 5;
  config_.candidates_vertical = 1;
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      map_, diagonal, Detection(OcclusionClass::kPartial, 1.0, p_unk_),
      Vector3d(8, 8, 1), std::nullopt, config_);
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_NEAR(set->heading_rad, kPi / 4.0, 1e-12);
  // The middle candidate (psi = 0) points along the heading.
  const Vector3d rel = set->candidates[2].terminal_point - set->p_e;
  EXPECT_NEAR(rel.normalized().dot(Vector3d(1, 1, 0).normalized()), 1.0, 1e-12);
}

TEST_F(GenerationTest, HeadingIsZeroWhenStartingAtRest) {
  // At rest at t_e = 0, accelerating along +y afterwards.
  const Polynomial7 from_rest =
      Quadratic(Vector3d(0, 0, 1), Vector3d::Zero(), Vector3d(0, 1, 0), 4.0);
  config_.candidates_horizontal = 5;
  config_.candidates_vertical = 1;
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      map_, from_rest, Detection(OcclusionClass::kPartial, 0.0, p_unk_),
      p_goal_, std::nullopt, config_);
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_EQ(set->heading_rad, 0.0);
  const Vector3d rel = set->candidates[2].terminal_point - set->p_e;
  EXPECT_NEAR(rel.normalized().x(), 1.0, 1e-12);
}

TEST_F(GenerationTest, FiveByOneSplit) {
  config_.candidates_horizontal = 5;
  config_.candidates_vertical = 1;
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      map_, active_, Detection(OcclusionClass::kPartial, 1.0, p_unk_), p_goal_,
      0.0, config_);
  ASSERT_TRUE(set.ok()) << set.status();
  ASSERT_EQ(set->candidates.size(), 5u);
  const double expected_psi_deg[] = {-45.0, -22.5, 0.0, 22.5, 45.0};
  for (int k = 0; k < 5; ++k) {
    const Candidate& c = set->candidates[k];
    EXPECT_EQ(c.i, k);
    EXPECT_EQ(c.j, 0);
    EXPECT_NEAR(c.psi_rad, Deg(expected_psi_deg[k]), 1e-12);
    EXPECT_EQ(c.phi_rad, 0.0);
    const Vector3d expected =
        p_e_ + 3.0 * Vector3d(std::cos(Deg(expected_psi_deg[k])),
                              std::sin(Deg(expected_psi_deg[k])), 0.0);
    EXPECT_TRUE(c.terminal_point.isApprox(expected, 1e-12)) << k;
  }
}

TEST_F(GenerationTest, RadiusFollowsEq5InBothRegimes) {
  const OcclusionResult detection =
      Detection(OcclusionClass::kPartial, 1.0, p_unk_);
  // Far goal: 0.9 * 6 = 5.4 > r_max = 3 -> r = 3.
  absl::StatusOr<CandidateSet> far =
      GenerateCandidates(map_, active_, detection, p_goal_, 0.0, config_);
  ASSERT_TRUE(far.ok()) << far.status();
  EXPECT_NEAR(far->radius_m, 3.0, 1e-12);
  // Near goal: |p_goal - p_unk| = 2 -> r = 0.9 * 2 = 1.8 < 3.
  const Vector3d near_goal(6.0, 0.0, 1.0);
  absl::StatusOr<CandidateSet> near =
      GenerateCandidates(map_, active_, detection, near_goal, 0.0, config_);
  ASSERT_TRUE(near.ok()) << near.status();
  EXPECT_NEAR(near->radius_m, 1.8, 1e-12);
  for (const Candidate& c : near->candidates) {
    EXPECT_NEAR((c.terminal_point - near->p_e).norm(), 1.8, 1e-9);
  }
  // The cap itself is a parameter.
  config_.max_candidate_length_m = 1.0;
  absl::StatusOr<CandidateSet> capped =
      GenerateCandidates(map_, active_, detection, near_goal, 0.0, config_);
  ASSERT_TRUE(capped.ok()) << capped.status();
  EXPECT_NEAR(capped->radius_m, 1.0, 1e-12);
}

// eqs. 6-7 and 10, recomputed here.
void ExpectVelocitiesAndDurations(const CandidateSet& set, double v_avg,
                                  double lambda1, double lambda2,
                                  const Vector3d& p_goal, double r,
                                  double omega_d) {
  for (const Candidate& c : set.candidates) {
    const Vector3d u = lambda1 * (c.terminal_point - set.p_e).normalized() +
                       lambda2 * (p_goal - c.terminal_point).normalized();
    const Vector3d v = v_avg * u.normalized();
    EXPECT_TRUE(c.terminal_velocity.isApprox(v, 1e-9))
        << c.i << "," << c.j << ": " << c.terminal_velocity.transpose()
        << " vs " << v.transpose();
    EXPECT_NEAR(c.terminal_velocity.norm(), v_avg, 1e-9);
    EXPECT_NEAR(c.duration_s, omega_d * r / v_avg, 1e-12);
    EXPECT_NEAR(c.polynomial.Duration(), c.duration_s, 1e-12);
  }
}

TEST_F(GenerationTest, PartialVelocitiesAndDurationsFollowEqs6To10) {
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      map_, active_, Detection(OcclusionClass::kPartial, 1.0, p_unk_), p_goal_,
      0.3, config_);
  ASSERT_TRUE(set.ok()) << set.status();
  // Constant 2 m/s along a straight line: v_avg = 2 exactly.
  EXPECT_NEAR(set->v_avg_mps, speed_, 1e-9);
  ExpectVelocitiesAndDurations(*set, speed_, 0.5, 0.5, p_goal_, 3.0, 1.2);
  EXPECT_NEAR(set->candidates[0].duration_s, 1.8, 1e-12);  // 1.2 * 3 / 2
}

TEST_F(GenerationTest, FullDetectionUsesFullLambdasAndKeepsVExp) {
  OcclusionResult detection = Detection(OcclusionClass::kFull, 1.0, p_unk_);
  ExplorationGeometry geometry;
  geometry.p_occ = Vector3d(5.0, 0.0, 1.0);
  geometry.p_bou = Vector3d(5.0, 1.0, 1.0);
  geometry.v_exp = geometry.p_bou - geometry.p_occ;
  geometry.v_unk = p_unk_ - geometry.p_occ;
  detection.exploration = geometry;
  absl::StatusOr<CandidateSet> full =
      GenerateCandidates(map_, active_, detection, p_goal_, 0.3, config_);
  ASSERT_TRUE(full.ok()) << full.status();
  EXPECT_EQ(full->created_for, OcclusionClass::kFull);
  EXPECT_EQ(full->rules, OcclusionClass::kFull);
  ASSERT_TRUE(full->v_exp.has_value());
  EXPECT_TRUE(full->v_exp->isApprox(Vector3d(0, 1, 0)));
  ExpectVelocitiesAndDurations(*full, speed_, 0.8, 0.2, p_goal_, 3.0, 1.2);

  // The lambdas matter: an off-axis candidate's terminal velocity differs.
  absl::StatusOr<CandidateSet> partial = GenerateCandidates(
      map_, active_, Detection(OcclusionClass::kPartial, 1.0, p_unk_), p_goal_,
      0.3, config_);
  ASSERT_TRUE(partial.ok());
  EXPECT_GT((full->candidates[0].terminal_velocity -
             partial->candidates[0].terminal_velocity)
                .norm(),
            0.1);
}

TEST_F(GenerationTest, PolynomialMeetsBoundaryConditions) {
  // Accelerating and curving, so v_e and a_e are nontrivial.
  const Polynomial7 curved = Quadratic(
      Vector3d(0, 0, 1), Vector3d(1.5, 0.3, 0.0), Vector3d(0.2, 0.4, 0.1), 4.0);
  const double t_e = 1.0;
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      map_, curved, Detection(OcclusionClass::kPartial, t_e, p_unk_), p_goal_,
      std::nullopt, config_);
  ASSERT_TRUE(set.ok()) << set.status();
  const Vector3d p_e = curved.Position(t_e);
  const Vector3d v_e = curved.Velocity(t_e);
  const Vector3d a_e = curved.Acceleration(t_e);
  EXPECT_TRUE(set->p_e.isApprox(p_e, 1e-12));
  EXPECT_TRUE(set->v_e.isApprox(v_e, 1e-12));
  EXPECT_TRUE(set->a_e.isApprox(a_e, 1e-12));
  EXPECT_NEAR(set->heading_rad, std::atan2(v_e.y(), v_e.x()), 1e-12);
  // v_avg = arc length / time from t_e to the end; the arc length here by
  // a fine midpoint quadrature of |v| (the code sums 0.02 s chords, which
  // differ by far less than the tolerance on this gentle curve).
  const int steps = 30000;
  const double h = (4.0 - t_e) / steps;
  double arc = 0.0;
  for (int k = 0; k < steps; ++k) {
    arc += curved.Velocity(t_e + (k + 0.5) * h).norm() * h;
  }
  const double v_avg = arc / (4.0 - t_e);
  EXPECT_NEAR(set->v_avg_mps, v_avg, 1e-4);
  for (const Candidate& c : set->candidates) {
    const Polynomial7& p = c.polynomial;
    const double t_d = c.duration_s;
    EXPECT_LT((p.Position(0) - p_e).norm(), 1e-9);
    EXPECT_LT((p.Velocity(0) - v_e).norm(), 1e-9);
    EXPECT_LT((p.Acceleration(0) - a_e).norm(), 1e-8);
    EXPECT_LT((p.Position(t_d) - c.terminal_point).norm(), 1e-9);
    EXPECT_LT((p.Velocity(t_d) - c.terminal_velocity).norm(), 1e-8);
    EXPECT_LT(p.Acceleration(t_d).norm(), 1e-7);
  }
}

TEST_F(GenerationTest, OutOfBoundsCandidatesAreDroppedAtGeneration) {
  map::OccupancyMapConfig map_config;
  map_config.bounds_m =
      Eigen::AlignedBox3d(Vector3d(-2.0, -1.2, -1.0), Vector3d(6.0, 1.2, 3.0));
  map::OccupancyMap bounded(map_config);
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      bounded, active_, Detection(OcclusionClass::kPartial, 1.0, p_unk_),
      p_goal_, 0.0, config_);
  ASSERT_TRUE(set.ok()) << set.status();
  ASSERT_EQ(set->candidates.size(), 24u);
  int dropped = 0;
  for (const Candidate& c : set->candidates) {
    // |y| of the terminal point = 3 cos(phi) |sin(psi)|: 1.99..2.12 for
    // psi = +-45 deg and 1.50..1.60 for +-32.1 deg (outside |y| <= 1.2);
    // at most 0.99 for |psi| <= 19.3 deg.
    const double y_end = 3.0 * std::cos(c.phi_rad) * std::sin(c.psi_rad);
    if (std::abs(y_end) > 1.2) {
      EXPECT_EQ(c.state, CandidateState::kDropped) << c.i << "," << c.j;
      EXPECT_EQ(c.drop_reason, DropReason::kOutOfBounds);
      EXPECT_EQ(c.score.total, 0.0);
      ++dropped;
    } else {
      // Well inside along the whole curve, so it must stay.
      double max_abs_y = 0.0;
      for (double t = 0.0; t <= c.duration_s; t += 0.005) {
        max_abs_y = std::max(max_abs_y, std::abs(c.polynomial.Position(t).y()));
      }
      ASSERT_LT(max_abs_y, 1.1);
      EXPECT_EQ(c.state, CandidateState::kLive) << c.i << "," << c.j;
    }
  }
  EXPECT_EQ(dropped, 12);  // i in {0, 1, 6, 7}, every j
  EXPECT_EQ(set->num_in_state(CandidateState::kDropped), 12);
}

TEST_F(GenerationTest, CandidatesAboveAltitudeLimitAreDropped) {
  config_.max_altitude_m = 1.5;
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      map_, active_, Detection(OcclusionClass::kPartial, 1.0, p_unk_), p_goal_,
      0.0, config_);
  ASSERT_TRUE(set.ok()) << set.status();
  for (const Candidate& c : set->candidates) {
    if (c.j == 2) {
      // Terminal altitude 1 + 3 sin(20 deg) = 2.03 > 1.5.
      EXPECT_EQ(c.state, CandidateState::kDropped);
      EXPECT_EQ(c.drop_reason, DropReason::kAboveAltitude);
    } else {
      // Level (z == 1 throughout) or descending.
      double max_z = -std::numeric_limits<double>::infinity();
      for (double t = 0.0; t <= c.duration_s; t += 0.005) {
        max_z = std::max(max_z, c.polynomial.Position(t).z());
      }
      ASSERT_LT(max_z, 1.4);
      EXPECT_EQ(c.state, CandidateState::kLive);
    }
  }
}

// The peak per-axis |v| and |a| over a candidate's evaluation samples (every
// evaluation_dt_s from 0, and T_d).
std::pair<double, double> PeakSpeedAndAccel(const Candidate& c, double dt) {
  double v = 0.0, a = 0.0;
  auto at = [&](double t) {
    v = std::max(v, c.polynomial.Velocity(t).cwiseAbs().maxCoeff());
    a = std::max(a, c.polynomial.Acceleration(t).cwiseAbs().maxCoeff());
  };
  for (int k = 0; k * dt < c.duration_s; ++k) at(k * dt);
  at(c.duration_s);
  return {v, a};
}

TEST_F(GenerationTest, CandidatesBeyondTheSpeedOrAccelerationLimitAreDropped) {
  // Limits no candidate reaches, then each limit at the median of the
  // candidates' peaks: exactly those above it are dropped, for that reason.
  config_.max_speed_mps = 1e3;
  config_.max_accel_mps2 = 1e3;
  absl::StatusOr<CandidateSet> free = GenerateCandidates(
      map_, active_, Detection(OcclusionClass::kPartial, 1.0, p_unk_), p_goal_,
      0.0, config_);
  ASSERT_TRUE(free.ok()) << free.status();
  std::vector<double> speeds, accels;
  for (const Candidate& c : free->candidates) {
    ASSERT_EQ(c.state, CandidateState::kLive);
    const auto [v, a] = PeakSpeedAndAccel(c, config_.evaluation_dt_s);
    speeds.push_back(v);
    accels.push_back(a);
  }
  auto median = [](std::vector<double> x) {
    std::sort(x.begin(), x.end());
    return x[x.size() / 2];
  };
  for (const bool speed : {true, false}) {
    OcclusionConfig config = config_;
    (speed ? config.max_speed_mps : config.max_accel_mps2) =
        median(speed ? speeds : accels);
    absl::StatusOr<CandidateSet> set = GenerateCandidates(
        map_, active_, Detection(OcclusionClass::kPartial, 1.0, p_unk_),
        p_goal_, 0.0, config);
    ASSERT_TRUE(set.ok()) << set.status();
    ASSERT_EQ(set->candidates.size(), free->candidates.size());
    int dropped = 0;
    for (size_t k = 0; k < set->candidates.size(); ++k) {
      const Candidate& c = set->candidates[k];
      ASSERT_EQ(c.duration_s, free->candidates[k].duration_s);
      const bool beyond = speed ? speeds[k] > config.max_speed_mps
                                : accels[k] > config.max_accel_mps2;
      EXPECT_EQ(c.state,
                beyond ? CandidateState::kDropped : CandidateState::kLive)
          << k;
      EXPECT_EQ(c.drop_reason,
                beyond ? DropReason::kBeyondLimits : DropReason::kNone)
          << k;
      dropped += beyond;
    }
    EXPECT_GT(dropped, 0) << "test premise: the peaks differ";
    EXPECT_LT(dropped, static_cast<int>(set->candidates.size()));
  }
}

TEST_F(GenerationTest, SampleAboveAltitudeDropsEvenWithLowTerminalPoint) {
  // Climbing at 1 m/s at t_e: the level candidates (terminal z = 1) still
  // overshoot upward on the way.
  const Polynomial7 climbing =
      Line(Vector3d(0, 0, 1), Vector3d(2.0, 0.0, 1.0), 5.0);
  config_.max_altitude_m = 1.2;
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      map_, climbing, Detection(OcclusionClass::kPartial, 0.0, p_unk_), p_goal_,
      0.0, config_);
  ASSERT_TRUE(set.ok()) << set.status();
  int checked = 0;
  for (const Candidate& c : set->candidates) {
    if (c.j != 1) continue;
    ASSERT_NEAR(c.terminal_point.z(), 1.0, 1e-12);
    double max_z = -std::numeric_limits<double>::infinity();
    for (int k = 0; k * config_.evaluation_dt_s <= c.duration_s; ++k) {
      max_z = std::max(max_z,
                       c.polynomial.Position(k * config_.evaluation_dt_s).z());
    }
    ASSERT_GT(max_z, 1.2 + 0.02) << "test premise: the curve overshoots";
    EXPECT_EQ(c.state, CandidateState::kDropped);
    EXPECT_EQ(c.drop_reason, DropReason::kAboveAltitude);
    ++checked;
  }
  EXPECT_EQ(checked, 8);
}

TEST_F(GenerationTest, RejectsBadDetectionsAndStationaryTrajectories) {
  OcclusionResult free_detection =
      Detection(OcclusionClass::kFree, 1.0, p_unk_);
  EXPECT_EQ(
      GenerateCandidates(map_, active_, free_detection, p_goal_, 0.0, config_)
          .status()
          .code(),
      absl::StatusCode::kInvalidArgument);
  OcclusionResult no_t_e = Detection(OcclusionClass::kPartial, 1.0, p_unk_);
  no_t_e.t_e.reset();
  EXPECT_EQ(GenerateCandidates(map_, active_, no_t_e, p_goal_, 0.0, config_)
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
  OcclusionResult no_p_unk = Detection(OcclusionClass::kFull, 1.0, p_unk_);
  no_p_unk.p_unk.reset();
  EXPECT_EQ(GenerateCandidates(map_, active_, no_p_unk, p_goal_, 0.0, config_)
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);

  const Polynomial7 hovering = Line(Vector3d(0, 0, 1), Vector3d::Zero(), 5.0);
  EXPECT_EQ(GenerateCandidates(map_, hovering,
                               Detection(OcclusionClass::kPartial, 1.0, p_unk_),
                               p_goal_, 0.0, config_)
                .status()
                .code(),
            absl::StatusCode::kFailedPrecondition);
  // t_e past the end is clamped to the end: no time left -> v_avg undefined.
  EXPECT_EQ(GenerateCandidates(map_, active_,
                               Detection(OcclusionClass::kPartial, 9.0, p_unk_),
                               p_goal_, 0.0, config_)
                .status()
                .code(),
            absl::StatusCode::kFailedPrecondition);
}

TEST_F(GenerationTest, NegativeStartTimeIsClampedToZero) {
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      map_, active_, Detection(OcclusionClass::kPartial, -0.5, p_unk_), p_goal_,
      0.0, config_);
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_EQ(set->t_e, 0.0);
  EXPECT_TRUE(set->p_e.isApprox(Vector3d(0, 0, 1)));
}

// ---------------------------------------------------------------------------
// Evaluation on a tiny built map (0.1 m cells, no inflation).
// ---------------------------------------------------------------------------
//
// Straight lanes along +x at z = 0.05, each at a cell-centre y. Every lane
// starts at x = 0.01, so the 0.02 s samples of a 1 m/s candidate fall at
// x = 0.01 + 0.02 k, never on a cell boundary:
//   lane A (y =  0.05): unknown cells for x in [1.0, 1.5]  -> t_u = 1.00 s
//   lane B (y =  0.45): occupied cells for x in [2.0, 2.2] -> t_c = 2.00 s
//   lane C (y = -0.35): occupied cells for x in [2.0, 2.2] -> at 5 m/s the
//                       samples are x = 0.01 + 0.1 k: t_c = 0.40 s
//   lane D (y =  0.85): free
//   lane E (y = -0.75): free
//   lane G (y = -1.15): occupied cells for x in [1.0, 1.2]
constexpr double kZ = 0.05;
constexpr double kX0 = 0.01;
constexpr double kLaneA = 0.05;
constexpr double kLaneB = 0.45;
constexpr double kLaneC = -0.35;
constexpr double kLaneD = 0.85;
constexpr double kLaneE = -0.75;
constexpr double kLaneG = -1.15;

Eigen::AlignedBox3d LaneBox(double y, double x0, double x1) {
  return Eigen::AlignedBox3d(Vector3d(x0, y - 0.05, 0.0),
                             Vector3d(x1, y + 0.05, 0.1));
}

map::OccupancyMap LaneWorld() {
  map::OccupancyMap m = testing::MakeKnownWorld(
      Eigen::AlignedBox3d(Vector3d(-1, -2, -1), Vector3d(5, 2, 1)),
      {LaneBox(kLaneB, 2.0, 2.2), LaneBox(kLaneC, 2.0, 2.2),
       LaneBox(kLaneG, 1.0, 1.2)},
      Vector3d(2, 0, 0), /*inflation_m=*/0.0);
  m.SetRegion(LaneBox(kLaneA, 1.0, 1.5), map::CellState::kUnknown);
  return m;
}

// A candidate along one lane: x = x0 + speed t, plus c3 t^3 on z.
Candidate LaneCandidate(double y, double speed, double duration,
                        double z_cubic = 0.0) {
  Polynomial7::Coefficients coefficients = Polynomial7::Coefficients::Zero();
  coefficients.col(0) = Vector3d(kX0, y, kZ);
  coefficients(0, 1) = speed;
  coefficients(2, 3) = z_cubic;
  Candidate c;
  c.polynomial = Polynomial7(coefficients, duration);
  c.duration_s = duration;
  c.terminal_point = c.polynomial.Position(duration);
  c.terminal_velocity = c.polynomial.Velocity(duration);
  return c;
}

CandidateSet HandSet(OcclusionClass rules, std::vector<Candidate> candidates) {
  CandidateSet set;
  set.created_for = rules;
  set.rules = rules;
  set.p_e = Vector3d(kX0, kLaneA, kZ);
  set.p_goal = Vector3d(4.0, kLaneA, kZ);
  set.p_unk = Vector3d(1.01, kLaneA, kZ);
  for (int k = 0; k < static_cast<int>(candidates.size()); ++k) {
    candidates[k].i = k;
  }
  set.candidates = std::move(candidates);
  return set;
}

double Cosine(const Vector3d& a, const Vector3d& b) {
  return a.dot(b) / (a.norm() * b.norm());
}

TEST(EvaluationTest, LaneWorldMatchesItsDescription) {
  const map::OccupancyMap m = LaneWorld();
  EXPECT_EQ(m.State(Vector3d(0.99, kLaneA, kZ)), map::CellState::kFree);
  EXPECT_EQ(m.State(Vector3d(1.01, kLaneA, kZ)), map::CellState::kUnknown);
  EXPECT_EQ(m.State(Vector3d(1.51, kLaneA, kZ)), map::CellState::kFree);
  EXPECT_FALSE(m.IsInflatedOccupied(Vector3d(1.99, kLaneB, kZ)));
  EXPECT_TRUE(m.IsInflatedOccupied(Vector3d(2.01, kLaneB, kZ)));
  EXPECT_TRUE(m.IsInflatedOccupied(Vector3d(2.01, kLaneC, kZ)));
  EXPECT_FALSE(m.IsInflatedOccupied(Vector3d(2.01, kLaneD, kZ)));
}

TEST(EvaluationTest, FullRulesPrimarySecondaryAndDroppedByHand) {
  const map::OccupancyMap m = LaneWorld();
  OcclusionConfig config;
  // A: primary, z cubic 0.01 t^3 (jerk 0.06 m/s^3), unknown at t_u = 1.
  // B: 1 m/s, obstacle at t = 2: arc 2 m > 1^2 / (2 * 4) -> secondary.
  // C: 5 m/s, obstacle at t = 0.4: arc 2 m <= 5^2 / 8 = 3.125 -> dropped.
  CandidateSet set =
      HandSet(OcclusionClass::kFull, {LaneCandidate(kLaneA, 1.0, 2.0, 0.01),
                                      LaneCandidate(kLaneB, 1.0, 3.0),
                                      LaneCandidate(kLaneC, 5.0, 1.0)});
  const Vector3d v_exp(1.0, 1.0, 0.0);
  set.v_exp = v_exp;
  EvaluateCandidates(m, set.p_e, config, &set);
  EXPECT_EQ(set.evaluated_revision, m.revision());
  EXPECT_EQ(set.rules, OcclusionClass::kFull);
  EXPECT_FALSE(set.fell_back_to_full_rules);

  const Candidate& a = set.candidates[0];
  ASSERT_EQ(a.state, CandidateState::kPrimary);
  EXPECT_FALSE(a.collision_time_s.has_value());
  EXPECT_NEAR(a.score.t_u_s, 1.0, 1e-12);
  EXPECT_NEAR(a.score.f_t, 0.5, 1e-12);
  // J = int_0^1 (6 * 0.01)^2 dt = 0.0036.
  EXPECT_NEAR(a.score.jerk_integral, 0.0036, 1e-12);
  EXPECT_NEAR(a.score.f_s, 1.0 / (1.0 + 0.0036), 1e-12);
  // p_ij - p_e = (2, 0, 0.08).
  const double f_e_a = (1.0 + Cosine(v_exp, Vector3d(2.0, 0.0, 0.08))) / 2.0;
  EXPECT_NEAR(a.score.f_e, f_e_a, 1e-12);
  EXPECT_EQ(a.score.f_g, 0.0);
  EXPECT_NEAR(a.score.total, 1.0 * 0.5 + 0.5 * f_e_a + 0.5 / (1.0 + 0.0036),
              1e-12);

  const Candidate& b = set.candidates[1];
  ASSERT_EQ(b.state, CandidateState::kSecondary);
  ASSERT_TRUE(b.collision_time_s.has_value());
  EXPECT_NEAR(*b.collision_time_s, 2.0, 1e-12);
  EXPECT_NEAR(b.score.t_u_s, 2.0, 1e-12);
  EXPECT_NEAR(b.score.f_t, 2.0 / 3.0, 1e-12);
  EXPECT_NEAR(b.score.jerk_integral, 0.0, 1e-15);
  EXPECT_NEAR(b.score.f_s, 1.0, 1e-12);
  // p_ij - p_e = (3, 0.4, 0).
  const double f_e_b = (1.0 + Cosine(v_exp, Vector3d(3.0, 0.4, 0.0))) / 2.0;
  EXPECT_NEAR(b.score.f_e, f_e_b, 1e-12);
  EXPECT_NEAR(b.score.total, 2.0 / 3.0 + 0.5 * f_e_b + 0.5, 1e-12);

  const Candidate& c = set.candidates[2];
  EXPECT_EQ(c.state, CandidateState::kDropped);
  EXPECT_EQ(c.drop_reason, DropReason::kNoBrakingRoom);
  ASSERT_TRUE(c.collision_time_s.has_value());
  EXPECT_NEAR(*c.collision_time_s, 0.4, 1e-12);
  EXPECT_EQ(c.score.total, 0.0);
  EXPECT_EQ(c.score.f_t, 0.0);

  // The secondary scores higher, but a primary exists: Best() picks it.
  ASSERT_GT(b.score.total, a.score.total);
  EXPECT_EQ(set.Best(), &set.candidates[0]);
  EXPECT_EQ(set.num_in_state(CandidateState::kPrimary), 1);
  EXPECT_EQ(set.num_in_state(CandidateState::kSecondary), 1);
  EXPECT_EQ(set.num_in_state(CandidateState::kDropped), 1);
}

TEST(EvaluationTest, PartialRulesDropCollisionsAndNormalizeGoalDistance) {
  const map::OccupancyMap m = LaneWorld();
  OcclusionConfig config;
  // G: T = 0.995 s; only the last sample (t = T_d, x = 1.005) is occupied.
  CandidateSet set = HandSet(
      OcclusionClass::kPartial,
      {LaneCandidate(kLaneA, 1.0, 2.0, 0.01), LaneCandidate(kLaneB, 1.0, 3.0),
       LaneCandidate(kLaneD, 1.0, 1.5), LaneCandidate(kLaneE, 1.0, 1.0),
       LaneCandidate(kLaneG, 1.0, 0.995)});
  EvaluateCandidates(m, set.p_e, config, &set);
  EXPECT_EQ(set.rules, OcclusionClass::kPartial);
  EXPECT_FALSE(set.fell_back_to_full_rules);

  for (int k : {1, 4}) {
    const Candidate& dropped = set.candidates[k];
    EXPECT_EQ(dropped.state, CandidateState::kDropped) << k;
    EXPECT_EQ(dropped.drop_reason, DropReason::kCollision) << k;
    EXPECT_EQ(dropped.score.total, 0.0);
    EXPECT_EQ(dropped.score.f_t, 0.0);
    EXPECT_EQ(dropped.score.f_g, 0.0);
    EXPECT_EQ(dropped.score.f_s, 0.0);
    EXPECT_EQ(dropped.score.t_u_s, 0.0);
  }
  const Vector3d goal = set.p_goal;
  // d_ij of the three standing candidates (B, closest to the goal, is
  // dropped and must not enter d_min).
  const double d_a = (Vector3d(2.01, kLaneA, 0.13) - goal).norm();
  const double d_d = (Vector3d(1.51, kLaneD, kZ) - goal).norm();
  const double d_e = (Vector3d(1.01, kLaneE, kZ) - goal).norm();
  const double d_min = d_a;
  const double d_max = d_e;
  ASSERT_LT(d_a, d_d);
  ASSERT_LT(d_d, d_e);
  const double expected_f_g[] = {1.0, 0.0, (d_max - d_d) / (d_max - d_min),
                                 0.0};
  const double expected_f_t[] = {0.5, 0.0, 1.0, 1.0};
  const double expected_f_s[] = {1.0 / 1.0036, 0.0, 1.0, 1.0};
  const double expected_d[] = {d_a, 0.0, d_d, d_e};
  for (int k : {0, 2, 3}) {
    const Candidate& c = set.candidates[k];
    EXPECT_EQ(c.state, CandidateState::kPrimary) << k;
    EXPECT_NEAR(c.score.goal_distance_m, expected_d[k], 1e-12) << k;
    EXPECT_NEAR(c.score.f_g, expected_f_g[k], 1e-12) << k;
    EXPECT_NEAR(c.score.f_t, expected_f_t[k], 1e-12) << k;
    EXPECT_NEAR(c.score.f_s, expected_f_s[k], 1e-12) << k;
    EXPECT_EQ(c.score.f_e, 0.0) << k;
    EXPECT_NEAR(
        c.score.total,
        0.5 * expected_f_t[k] + 1.0 * expected_f_g[k] + 0.5 * expected_f_s[k],
        1e-12)
        << k;
  }
  // A: 0.25 + 1 + 0.498; D: 0.5 + 0.435 + 0.5; E: 0.5 + 0 + 0.5.
  EXPECT_EQ(set.Best(), &set.candidates[0]);
}

TEST(EvaluationTest, CollisionsUseInflatedOccupancy) {
  // Obstacle cells at y centre 0.15 for x in [1.0, 1.2]; inflation 0.15 m
  // reaches the lane at y = 0.05 (0.1 m away) but not y = 0.45 (0.3 m).
  const map::OccupancyMap m = testing::MakeKnownWorld(
      Eigen::AlignedBox3d(Vector3d(-1, -2, -1), Vector3d(5, 2, 1)),
      {LaneBox(0.15, 1.0, 1.2)}, Vector3d(2, 0, 0), /*inflation_m=*/0.15);
  ASSERT_EQ(m.State(Vector3d(1.01, kLaneA, kZ)), map::CellState::kFree);
  CandidateSet set = HandSet(
      OcclusionClass::kPartial,
      {LaneCandidate(kLaneA, 1.0, 1.5), LaneCandidate(kLaneB, 1.0, 1.5)});
  EvaluateCandidates(m, set.p_e, OcclusionConfig{}, &set);
  EXPECT_EQ(set.candidates[0].state, CandidateState::kDropped);
  EXPECT_EQ(set.candidates[0].drop_reason, DropReason::kCollision);
  EXPECT_EQ(set.candidates[1].state, CandidateState::kPrimary);
  EXPECT_NEAR(set.candidates[1].score.t_u_s, 1.5, 1e-12);
}

TEST(EvaluationTest, EqualGoalDistancesGiveFullEfficiency) {
  const map::OccupancyMap m = LaneWorld();
  CandidateSet set =
      HandSet(OcclusionClass::kPartial, {LaneCandidate(kLaneD, 1.0, 1.5)});
  EvaluateCandidates(m, set.p_e, OcclusionConfig{}, &set);
  ASSERT_EQ(set.candidates[0].state, CandidateState::kPrimary);
  EXPECT_EQ(set.candidates[0].score.f_g, 1.0);  // d_max == d_min
  EXPECT_NEAR(set.candidates[0].score.total, 0.5 + 1.0 + 0.5, 1e-12);
}

// A wall across every lane: x in [2.0, 2.2], y in [-1, 1], all heights.
map::OccupancyMap WallWorld() {
  return testing::MakeKnownWorld(
      Eigen::AlignedBox3d(Vector3d(-1, -2, -1), Vector3d(5, 2, 1)),
      {Eigen::AlignedBox3d(Vector3d(2.0, -1.0, -1.0), Vector3d(2.2, 1.0, 1.0))},
      Vector3d(2, 0, 0), /*inflation_m=*/0.0);
}

TEST(EvaluationTest, AllPartialCandidatesBlockedFallsBackToFullRules) {
  const map::OccupancyMap m = WallWorld();
  OcclusionConfig config;
  Candidate out_of_bounds = LaneCandidate(kLaneD, 1.0, 3.0);
  out_of_bounds.state = CandidateState::kDropped;
  out_of_bounds.drop_reason = DropReason::kOutOfBounds;
  Candidate too_high = LaneCandidate(kLaneE, 1.0, 3.0);
  too_high.state = CandidateState::kDropped;
  too_high.drop_reason = DropReason::kAboveAltitude;
  CandidateSet set =
      HandSet(OcclusionClass::kPartial,
              {LaneCandidate(kLaneB, 1.0, 3.0), LaneCandidate(kLaneC, 5.0, 1.0),
               out_of_bounds, too_high});
  set.p_unk = Vector3d(2.6, 1.4, kZ);  // behind the wall's +y edge
  const Vector3d p_cur = set.p_e;

  const std::optional<ExplorationGeometry> geometry =
      ComputeExplorationGeometry(m, p_cur, set.p_goal, set.p_unk, config);
  ASSERT_TRUE(geometry.has_value()) << "test premise: L_cg hits the wall";
  ASSERT_GT(geometry->v_exp.norm(), 0.0);

  EvaluateCandidates(m, p_cur, config, &set);
  EXPECT_EQ(set.created_for, OcclusionClass::kPartial);
  EXPECT_EQ(set.rules, OcclusionClass::kFull);
  EXPECT_TRUE(set.fell_back_to_full_rules);
  ASSERT_TRUE(set.v_exp.has_value());
  EXPECT_TRUE(set.v_exp->isApprox(geometry->v_exp, 1e-12));

  // B has braking room before the wall: secondary, scored by eq. 14.
  const Candidate& b = set.candidates[0];
  ASSERT_EQ(b.state, CandidateState::kSecondary);
  EXPECT_NEAR(*b.collision_time_s, 2.0, 1e-12);
  EXPECT_NEAR(b.score.f_t, 2.0 / 3.0, 1e-12);
  const double f_e =
      (1.0 + Cosine(geometry->v_exp, b.terminal_point - set.p_e)) / 2.0;
  EXPECT_NEAR(b.score.f_e, f_e, 1e-12);
  EXPECT_NEAR(b.score.total, 2.0 / 3.0 + 0.5 * f_e + 0.5 * 1.0, 1e-12);
  // C: no braking room at 5 m/s.
  EXPECT_EQ(set.candidates[1].state, CandidateState::kDropped);
  EXPECT_EQ(set.candidates[1].drop_reason, DropReason::kNoBrakingRoom);
  // Generation drops are not revived.
  EXPECT_EQ(set.candidates[2].state, CandidateState::kDropped);
  EXPECT_EQ(set.candidates[2].drop_reason, DropReason::kOutOfBounds);
  EXPECT_EQ(set.candidates[3].state, CandidateState::kDropped);
  EXPECT_EQ(set.candidates[3].drop_reason, DropReason::kAboveAltitude);
  EXPECT_EQ(set.Best(), &set.candidates[0]);
}

TEST(EvaluationTest, FallbackWithoutExplorationGeometryKeepsPartialRules) {
  const map::OccupancyMap m = WallWorld();
  OcclusionConfig config;
  CandidateSet set =
      HandSet(OcclusionClass::kPartial, {LaneCandidate(kLaneB, 1.0, 3.0)});
  // The goal lies south, with nothing on the line to it: no v_exp.
  set.p_goal = Vector3d(kX0, -1.85, kZ);
  ASSERT_FALSE(
      ComputeExplorationGeometry(m, set.p_e, set.p_goal, set.p_unk, config)
          .has_value());
  EvaluateCandidates(m, set.p_e, config, &set);
  EXPECT_EQ(set.rules, OcclusionClass::kPartial);
  EXPECT_FALSE(set.fell_back_to_full_rules);
  EXPECT_FALSE(set.v_exp.has_value());
  EXPECT_EQ(set.candidates[0].state, CandidateState::kDropped);
  EXPECT_EQ(set.candidates[0].score.total, 0.0);
  EXPECT_EQ(set.Best(), nullptr);
}

TEST(EvaluationTest, ReEvaluationFollowsTheMap) {
  map::OccupancyMap m = LaneWorld();
  OcclusionConfig config;
  CandidateSet set = HandSet(
      OcclusionClass::kPartial,
      {LaneCandidate(kLaneA, 1.0, 2.0, 0.01), LaneCandidate(kLaneD, 1.0, 1.5)});
  EvaluateCandidates(m, set.p_e, config, &set);
  ASSERT_EQ(set.candidates[0].state, CandidateState::kPrimary);
  ASSERT_EQ(set.candidates[1].state, CandidateState::kPrimary);
  EXPECT_NEAR(set.candidates[0].score.t_u_s, 1.0, 1e-12);
  const uint64_t first_revision = set.evaluated_revision;

  // An obstacle appears on lane D: its primary is dropped.
  m.SetRegion(LaneBox(kLaneD, 1.0, 1.2), map::CellState::kOccupied);
  EvaluateCandidates(m, set.p_e, config, &set);
  EXPECT_GT(set.evaluated_revision, first_revision);
  EXPECT_EQ(set.evaluated_revision, m.revision());
  EXPECT_EQ(set.candidates[1].state, CandidateState::kDropped);
  EXPECT_EQ(set.candidates[1].drop_reason, DropReason::kCollision);
  // Alone now: d_max == d_min -> f_g = 1.
  EXPECT_EQ(set.candidates[0].score.f_g, 1.0);

  // Lane A's unknown cells become known free: t_u grows to T_d.
  m.SetRegion(LaneBox(kLaneA, 1.0, 1.5), map::CellState::kFree);
  // The obstacle on lane D disappears again: the drop is for good.
  m.SetRegion(LaneBox(kLaneD, 1.0, 1.2), map::CellState::kFree);
  EvaluateCandidates(m, set.p_e, config, &set);
  EXPECT_EQ(set.candidates[0].state, CandidateState::kPrimary);
  EXPECT_NEAR(set.candidates[0].score.t_u_s, 2.0, 1e-12);
  EXPECT_NEAR(set.candidates[0].score.f_t, 1.0, 1e-12);
  // J over the whole [0, 2]: (0.06)^2 * 2.
  EXPECT_NEAR(set.candidates[0].score.jerk_integral, 0.0072, 1e-12);
  EXPECT_EQ(set.candidates[1].state, CandidateState::kDropped);
  EXPECT_EQ(set.rules, OcclusionClass::kPartial);
}

TEST(EvaluationTest, FullRulesPrimaryTurnsSecondaryAndBack) {
  map::OccupancyMap m = LaneWorld();
  OcclusionConfig config;
  CandidateSet set =
      HandSet(OcclusionClass::kFull, {LaneCandidate(kLaneD, 1.0, 1.5)});
  set.v_exp = Vector3d(1, 0, 0);
  EvaluateCandidates(m, set.p_e, config, &set);
  ASSERT_EQ(set.candidates[0].state, CandidateState::kPrimary);
  m.SetRegion(LaneBox(kLaneD, 1.0, 1.2), map::CellState::kOccupied);
  EvaluateCandidates(m, set.p_e, config, &set);
  ASSERT_EQ(set.candidates[0].state, CandidateState::kSecondary);
  EXPECT_NEAR(*set.candidates[0].collision_time_s, 1.0, 1e-12);
  EXPECT_NEAR(set.candidates[0].score.f_t, 1.0 / 1.5, 1e-12);
  m.SetRegion(LaneBox(kLaneD, 1.0, 1.2), map::CellState::kFree);
  EvaluateCandidates(m, set.p_e, config, &set);
  EXPECT_EQ(set.candidates[0].state, CandidateState::kPrimary);
  EXPECT_FALSE(set.candidates[0].collision_time_s.has_value());
  EXPECT_NEAR(set.candidates[0].score.f_t, 1.0, 1e-12);
}

TEST(CandidateSetTest, BestBreaksTiesTowardLowerIndexAndHandlesEmpty) {
  CandidateSet set;
  EXPECT_EQ(set.Best(), nullptr);
  set.candidates.resize(4);
  for (Candidate& c : set.candidates) c.state = CandidateState::kDropped;
  EXPECT_EQ(set.Best(), nullptr);
  set.candidates[1].state = CandidateState::kSecondary;
  set.candidates[1].score.total = 0.7;
  set.candidates[3].state = CandidateState::kSecondary;
  set.candidates[3].score.total = 0.9;
  EXPECT_EQ(set.Best(), &set.candidates[3]);
  set.candidates[0].state = CandidateState::kPrimary;
  set.candidates[0].score.total = 0.4;
  set.candidates[2].state = CandidateState::kPrimary;
  set.candidates[2].score.total = 0.4;
  EXPECT_EQ(set.Best(), &set.candidates[0]);
  EXPECT_EQ(set.num_in_state(CandidateState::kPrimary), 2);
  EXPECT_EQ(set.num_in_state(CandidateState::kSecondary), 2);
  EXPECT_EQ(set.num_in_state(CandidateState::kLive), 0);
}

TEST(CandidateSetTest, StateNames) {
  EXPECT_STREQ(CandidateStateName(CandidateState::kLive), "LIVE");
  EXPECT_STREQ(CandidateStateName(CandidateState::kPrimary), "PRIMARY");
  EXPECT_STREQ(CandidateStateName(CandidateState::kSecondary), "SECONDARY");
  EXPECT_STREQ(CandidateStateName(CandidateState::kDropped), "DROPPED");
  EXPECT_STREQ(DropReasonName(DropReason::kNone), "NONE");
  EXPECT_STREQ(DropReasonName(DropReason::kOutOfBounds), "OUT_OF_BOUNDS");
  EXPECT_STREQ(DropReasonName(DropReason::kAboveAltitude), "ABOVE_ALTITUDE");
  EXPECT_STREQ(DropReasonName(DropReason::kBeyondLimits), "BEYOND_LIMITS");
  EXPECT_STREQ(DropReasonName(DropReason::kCollision), "COLLISION");
  EXPECT_STREQ(DropReasonName(DropReason::kNoBrakingRoom), "NO_BRAKING_ROOM");
}

// Generation then evaluation on a built world: a wall ahead on the right,
// unknown space beyond x = 3.3.
TEST(GenerateAndEvaluateTest, ScoresAreConsistentOnABuiltWorld) {
  map::OccupancyMap m = testing::MakeKnownWorld(
      Eigen::AlignedBox3d(Vector3d(-1, -3, 0), Vector3d(8, 3, 3)),
      {Eigen::AlignedBox3d(Vector3d(2.5, -3.0, 0.0), Vector3d(3.0, -0.5, 3.0))},
      Vector3d(3, 0, 1.5));
  m.SetRegion(Eigen::AlignedBox3d(Vector3d(3.3, -3, 0), Vector3d(8, 3, 3)),
              map::CellState::kUnknown);
  OcclusionConfig config;
  const Polynomial7 active = Line(Vector3d(0, 0, 1.5), Vector3d(2, 0, 0), 3.5);
  absl::StatusOr<CandidateSet> set = GenerateCandidates(
      m, active,
      Detection(OcclusionClass::kPartial, 0.5, Vector3d(3.35, 0, 1.5)),
      Vector3d(7, 0, 1.5), std::nullopt, config);
  ASSERT_TRUE(set.ok()) << set.status();
  EvaluateCandidates(m, set->p_e, config, &*set);
  EXPECT_EQ(set->evaluated_revision, m.revision());
  int primaries = 0;
  for (const Candidate& c : set->candidates) {
    EXPECT_NE(c.state, CandidateState::kLive);
    EXPECT_NE(c.state, CandidateState::kSecondary);  // PARTIAL rules
    const CandidateScore& s = c.score;
    for (double f : {s.f_t, s.f_g, s.f_s}) {
      EXPECT_GE(f, 0.0);
      EXPECT_LE(f, 1.0);
    }
    if (c.state != CandidateState::kPrimary) continue;
    ++primaries;
    EXPECT_GT(s.t_u_s, 0.0);
    EXPECT_LE(s.t_u_s, c.duration_s);
    EXPECT_NEAR(s.f_t, s.t_u_s / c.duration_s, 1e-12);
    EXPECT_NEAR(s.jerk_integral,
                c.polynomial.IntegratedSquaredJerk(0.0, s.t_u_s), 1e-9);
    EXPECT_NEAR(s.f_s, 1.0 / (1.0 + s.jerk_integral / s.t_u_s), 1e-12);
    EXPECT_NEAR(s.total, 0.5 * s.f_t + 1.0 * s.f_g + 0.5 * s.f_s, 1e-12);
  }
  // The right-hand candidates head into the wall (y <= -0.5, x in [2.5, 3]).
  EXPECT_GT(set->num_in_state(CandidateState::kDropped), 0);
  EXPECT_GT(primaries, 0);
  const Candidate* best = set->Best();
  ASSERT_NE(best, nullptr);
  EXPECT_EQ(best->state, CandidateState::kPrimary);
  for (const Candidate& c : set->candidates) {
    if (c.state == CandidateState::kPrimary) {
      EXPECT_LE(c.score.total, best->score.total);
    }
  }
}

}  // namespace
}  // namespace blindspot::occlusion
