// Tests of the blind-motion rule (core/occlusion/blind_motion.h) on built
// maps with straight constant-speed trajectories: the entry point, t_see and
// the speed cap follow from the geometry, and the cap is the boundary of
// the safety condition it is derived from.
#include "core/occlusion/blind_motion.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <optional>
#include <string>

#include "core/map/occupancy_map.h"
#include "core/trajectory/trajectory.h"

namespace blindspot::occlusion {
namespace {

using Box = Eigen::AlignedBox3d;
using map::CellState;
using map::OccupancyMap;
using V3 = Eigen::Vector3d;

constexpr double kPi = 3.14159265358979323846;
constexpr double kAccel = 4.0;    // m/s^2
constexpr double kMargin = 0.25;  // inflation radius, m
constexpr double kDt = 0.02;      // sampling step, s
constexpr double kMaxSpeed = 5.0;
constexpr double kHfov = kPi / 2.0;  // 90 deg

// p0 + v t for t in [0, duration]. Test-only.
class Line : public trajectory::Trajectory {
 public:
  Line(const V3& p0, const V3& v, double duration_s)
      : p0_(p0), v_(v), duration_(duration_s) {}
  double Duration() const override { return duration_; }
  V3 Derivative(double t, int k) const override {
    t = std::clamp(t, 0.0, duration_);
    if (k == 0) return p0_ + v_ * t;
    if (k == 1) return v_;
    return V3::Zero();
  }

 private:
  V3 p0_, v_;
  double duration_;
};

// Known free for x in [0, 6], y in [-3, 3]; everything else unknown.
OccupancyMap FreeAheadMap() {
  map::OccupancyMapConfig config;
  config.window_size_m = V3(16, 12, 4);
  OccupancyMap m(config);
  m.MoveWindowTo(V3(1, 0, 1.5), /*force=*/true);
  m.SetRegion(Box(V3(0, -3, 0), V3(6, 3, 3)), CellState::kFree);
  return m;
}

const V3 kCamera(1.0, 0.0, 1.025);  // a cell-centre row

std::optional<BlindEntry> Find(const OccupancyMap& m, const Line& line,
                               double yaw_rad,
                               const BlindMotionConfig& c = {}) {
  return FindBlindEntry(m, line, kCamera, yaw_rad, kHfov, kAccel, kMargin, kDt,
                        kMaxSpeed, c);
}

// The cruise speed at which a constant-speed approach to an entry s_u away
// (along the path) is exactly braking-safe at t_see: the positive root of
// s_u - margin = v t_see + v^2 / (2 a).
double BoundarySpeed(double s_u, double t_see) {
  const double d = s_u - kMargin;
  return kAccel * (std::sqrt(t_see * t_see + 2.0 * d / kAccel) - t_see);
}

TEST(BlindMotionTest, FlyingAheadIntoUnknownIsNotBlind) {
  const OccupancyMap m = FreeAheadMap();
  // East at 5 m/s past x = 6 (unknown, but in front of the camera).
  EXPECT_FALSE(Find(m, Line(kCamera, V3(5, 0, 0), 2.0), 0.0).has_value());
}

TEST(BlindMotionTest, BackwardEntryTurnsTheCameraHalfARoundBeforeItSees) {
  const OccupancyMap m = FreeAheadMap();
  // West at 2 m/s: unknown from x < 0, straight behind the camera.
  const std::optional<BlindEntry> e =
      Find(m, Line(kCamera, V3(-2, 0, 0), 2.0), 0.0);
  ASSERT_TRUE(e.has_value());
  // First sample in a cell with centre at x < 0: x <= -0.0 within a cell.
  EXPECT_LT(e->p_u.x(), 0.0);
  EXPECT_GE(e->p_u.x(), -0.05 - 2.0 * kDt);
  EXPECT_NEAR(e->s_u, kCamera.x() - e->p_u.x(), 1e-9);
  EXPECT_NEAR(e->outside_fov_rad, kPi - kHfov / 2.0, 1e-9);
  const BlindMotionConfig c;
  EXPECT_NEAR(e->t_see,
              c.perception_delay_s + (3.0 * kPi / 4.0) / kPi,  // 180 deg/s
              1e-9);
  // Reached at ~0.5 s, seen at ~0.78 s: unsafe, capped at the boundary.
  EXPECT_FALSE(e->safe);
  EXPECT_NEAR(e->speed_cap_mps, BoundarySpeed(e->s_u, e->t_see), 1e-9);
  EXPECT_GT(e->speed_cap_mps, c.min_speed_mps);
  EXPECT_LT(e->speed_cap_mps, 2.0);
}

TEST(BlindMotionTest, TheCapIsTheBoundaryOfTheSafetyCondition) {
  const OccupancyMap m = FreeAheadMap();
  const std::optional<BlindEntry> fast =
      Find(m, Line(kCamera, V3(-2, 0, 0), 2.0), 0.0);
  ASSERT_TRUE(fast.has_value());
  const double cap = fast->speed_cap_mps;
  // The same line a little below and above the cap (the entry and t_see are
  // the same; the sampled entry moves by at most one sample).
  const std::optional<BlindEntry> below =
      Find(m, Line(kCamera, V3(-0.9 * cap, 0, 0), 10.0), 0.0);
  const std::optional<BlindEntry> above =
      Find(m, Line(kCamera, V3(-1.1 * cap, 0, 0), 10.0), 0.0);
  ASSERT_TRUE(below.has_value());
  ASSERT_TRUE(above.has_value());
  EXPECT_TRUE(below->safe);
  EXPECT_FALSE(above->safe);
}

TEST(BlindMotionTest, SidewaysEntryNeedsAQuarterOfTheTurn) {
  const OccupancyMap m = FreeAheadMap();
  // North at 3 m/s: unknown beyond y = 3, bearing 90 deg from yaw 0.
  const std::optional<BlindEntry> e =
      Find(m, Line(kCamera, V3(0, 3, 0), 2.0), 0.0);
  ASSERT_TRUE(e.has_value());
  EXPECT_GE(e->p_u.y(), 3.0);  // the cell from y = 3 has its centre outside
  EXPECT_NEAR(e->outside_fov_rad, kPi / 4.0, 1e-9);
  const BlindMotionConfig c;
  EXPECT_NEAR(e->t_see, c.perception_delay_s + 0.25, 1e-9);
  // s_u ~3 m: at 3 m/s the vehicle is 0.85 m along at t_see and needs
  // 1.125 m to brake, 3 - 0.25 - 0.85 > 1.125: safe.
  EXPECT_TRUE(e->safe);
  // Facing the motion, nothing is blind.
  EXPECT_FALSE(Find(m, Line(kCamera, V3(0, 3, 0), 2.0), kPi / 2).has_value());
}

TEST(BlindMotionTest, AnEntryWithinTheMarginCreepsAtTheMinimumSpeed) {
  map::OccupancyMapConfig config;
  config.window_size_m = V3(16, 12, 4);
  OccupancyMap m(config);
  m.MoveWindowTo(V3(1, 0, 1.5), /*force=*/true);
  // Free only for x >= 0.9: the unknown starts 0.1 m behind the camera.
  m.SetRegion(Box(V3(0.9, -3, 0), V3(6, 3, 3)), CellState::kFree);
  const std::optional<BlindEntry> e =
      Find(m, Line(kCamera, V3(-1, 0, 0), 2.0), 0.0);
  ASSERT_TRUE(e.has_value());
  EXPECT_FALSE(e->safe);
  EXPECT_EQ(e->speed_cap_mps, BlindMotionConfig{}.min_speed_mps);
}

TEST(BlindMotionTest, ValidateNamesTheField) {
  BlindMotionConfig c;
  EXPECT_TRUE(ValidateBlindMotionConfig(c).ok());
  c.yaw_rate_max_deg_s = 0.0;
  EXPECT_THAT(std::string(ValidateBlindMotionConfig(c).message()),
              ::testing::StartsWith("blind_motion.yaw_rate_max_deg_s"));
  c = {};
  c.perception_delay_s = -0.1;
  EXPECT_THAT(std::string(ValidateBlindMotionConfig(c).message()),
              ::testing::StartsWith("blind_motion.perception_delay_s"));
  c = {};
  c.min_speed_mps = std::nan("");
  EXPECT_EQ(ValidateBlindMotionConfig(c).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(ValidateBlindMotionConfig(c).message()),
              ::testing::StartsWith("blind_motion.min_speed_mps"));
}

}  // namespace
}  // namespace blindspot::occlusion
