#include "core/initial/guide_speed_profile.h"

#include <cmath>
#include <vector>

#include "gtest/gtest.h"

namespace blindspot::initial {
namespace {

using Eigen::Vector3d;

// The tabulated profile is exact on arcs of constant acceleration; a step
// holding a kink (cruise meets a ramp) errs by less than one step's time.
constexpr double kTimeTol = 2e-3;

TEST(GuideSpeedProfile, AStraightGuideIsTheTrapezoid) {
  // 10 m from rest to rest at 2 m/s, 1 m/s^2: 2 s up (2 m), 6 m cruise
  // (3 s), 2 s down: 7 s. No interior vertex, so the corner speed is unused.
  const GuideSpeedProfile p({Vector3d(0, 0, 1), Vector3d(10, 0, 1)}, 0.0, 2.0,
                            0.1, 0.5, 1.0);
  EXPECT_NEAR(p.Length(), 10.0, 1e-12);
  EXPECT_NEAR(p.Duration(), 7.0, kTimeTol);
  EXPECT_NEAR(p.Distance(1.0), 0.5, 1e-3);  // s = a t^2 / 2
  EXPECT_NEAR(p.Distance(3.5), 5.0, 1e-3);  // mid cruise
  EXPECT_NEAR(p.Distance(6.0), 9.5, 1e-3);  // 1 s before rest
  EXPECT_DOUBLE_EQ(p.Distance(100.0), 10.0);
  EXPECT_DOUBLE_EQ(p.Distance(-1.0), 0.0);
  EXPECT_NEAR(p.SpeedAt(5.0), 2.0, 1e-9);
}

TEST(GuideSpeedProfile, SlowOnlyWithinTheZoneOfEachCorner) {
  // Two 10 m legs meeting at a right angle; 4 m/s, 2 m/s^2, 0.5 m/s within
  // 0.3 m of the corner at s = 10. Leg 1: up to 4 m/s in 2 s (4 m), cruise
  // to s = 10 - 0.3 - (16 - 0.25) / 4 = 5.7625 (0.440625 s), brake to
  // 0.5 m/s (1.75 s), the zone at 0.5 m/s (1.2 s); leg 2 mirrors it.
  const std::vector<Vector3d> guide = {Vector3d(0, 0, 1), Vector3d(10, 0, 1),
                                       Vector3d(10, 10, 1)};
  const GuideSpeedProfile p(guide, 0.0, 4.0, 0.5, 0.3, 2.0);
  EXPECT_NEAR(p.Length(), 20.0, 1e-12);
  EXPECT_NEAR(p.Duration(), 2 * (2.0 + 0.440625 + 1.75) + 1.2, kTimeTol);
  EXPECT_NEAR(p.SpeedAt(10.0), 0.5, 1e-9);
  EXPECT_NEAR(p.SpeedAt(9.75), 0.5, 1e-9);
  EXPECT_NEAR(p.SpeedAt(10.25), 0.5, 1e-9);
  EXPECT_NEAR(p.SpeedAt(5.0), 4.0, 1e-9);
  EXPECT_NEAR(p.SpeedAt(15.0), 4.0, 1e-9);
  // A uniform 0.5 m/s would take 20 m / 0.5 m/s = 40 s.
  EXPECT_LT(p.Duration(), 10.0);
}

TEST(GuideSpeedProfile, NeverChangesSpeedFasterThanItsAcceleration) {
  const std::vector<Vector3d> guide = {
      Vector3d(0, 0, 1), Vector3d(1.0, 0, 1), Vector3d(1.0, 1.5, 1),
      Vector3d(4.0, 1.5, 1), Vector3d(4.2, 3.0, 1)};
  const double a = 3.0;
  const GuideSpeedProfile p(guide, 1.0, 4.0, 0.4, 0.12, a);
  const double ds = GuideSpeedProfile::kStepM / 4;
  for (double s = 0.0; s + ds <= p.Length(); s += ds) {
    const double v0 = p.SpeedAt(s), v1 = p.SpeedAt(s + ds);
    EXPECT_LE(std::abs(v1 * v1 - v0 * v0) / (2 * ds), a * (1 + 1e-9)) << s;
    EXPECT_LE(v0, 4.0 + 1e-12);
  }
  EXPECT_NEAR(p.SpeedAt(p.Length()), 0.0, 1e-12);
  // Distance is the integral of the speed: monotone, and its rate is the
  // speed at the distance reached.
  double last = 0.0;
  for (double t = 0.01; t < p.Duration(); t += 0.01) {
    const double s = p.Distance(t);
    EXPECT_GE(s, last);
    const double rate = (p.Distance(t + 1e-4) - p.Distance(t - 1e-4)) / 2e-4;
    EXPECT_NEAR(rate, p.SpeedAt(s), 0.02) << t;
    last = s;
  }
  EXPECT_NEAR(p.Distance(p.Duration()), p.Length(), 1e-12);
}

TEST(GuideSpeedProfile, AFasterStartBrakesAtItsAcceleration) {
  // 3 m/s at the start, a corner 0.5 m ahead asking for 0.25 m/s: the
  // profile cannot meet it and brakes at a from the start instead.
  const double a = 2.0;
  const GuideSpeedProfile p(
      {Vector3d(0, 0, 1), Vector3d(0.5, 0, 1), Vector3d(0.5, 5, 1)}, 3.0, 4.0,
      0.25, 0.1, a);
  EXPECT_NEAR(p.SpeedAt(0.0), 3.0, 1e-12);
  for (double s = 0.0; s <= 0.5; s += 0.05) {
    EXPECT_NEAR(p.SpeedAt(s), std::sqrt(9.0 - 2 * a * s), 1e-6) << s;
  }
}

TEST(GuideSpeedProfile, ADegenerateGuideTakesNoTime) {
  const GuideSpeedProfile p({Vector3d(1, 1, 1), Vector3d(1, 1, 1)}, 0.0, 2.0,
                            0.5, 0.1, 1.0);
  EXPECT_DOUBLE_EQ(p.Length(), 0.0);
  EXPECT_DOUBLE_EQ(p.Duration(), 0.0);
  EXPECT_DOUBLE_EQ(p.Distance(1.0), 0.0);
}

}  // namespace
}  // namespace blindspot::initial
