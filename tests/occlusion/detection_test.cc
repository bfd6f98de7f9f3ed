// Tests of sensor occlusion detection (Algorithm 1, docs/METHOD.md section 2,
// and the braking-safe t_c of eq. 12, section 3) on built maps. Expected
// values come from the scene geometry (circle arcs, straight lines, cell
// centres), never from the code under test.
#include "core/occlusion/detection.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>
#include <vector>

#include "core/map/occupancy_map.h"
#include "core/occlusion/occlusion_config.h"
#include "core/trajectory/analysis.h"
#include "core/trajectory/polynomial7.h"
#include "core/trajectory/trajectory.h"

namespace blindspot::occlusion {
namespace {

using Box = Eigen::AlignedBox3d;
using map::CellState;
using map::OccupancyMap;
using trajectory::Polynomial7;
using V3 = Eigen::Vector3d;

constexpr double kHeight = 1.05;  // flight altitude: a cell-centre row
constexpr double kPi = 3.14159265358979323846;

// A left turn at constant speed: east along y = 0 from (-straight_m, 0) to
// the origin, a counter-clockwise quarter circle of radius R about (0, R),
// then north along x = R for after_m. Exact in position, velocity and
// acceleration (higher derivatives are not used by detection). Test-only.
class CornerTurn : public trajectory::Trajectory {
 public:
  CornerTurn(double radius_m, double speed_mps, double straight_m,
             double after_m)
      : r_(radius_m), v_(speed_mps), straight_m_(straight_m) {
    t_arc_start_ = straight_m / speed_mps;
    t_arc_end_ = t_arc_start_ + 0.5 * kPi * radius_m / speed_mps;
    duration_ = t_arc_end_ + after_m / speed_mps;
  }

  double radius() const { return r_; }
  double speed() const { return v_; }
  double t_arc_start() const { return t_arc_start_; }
  double t_arc_end() const { return t_arc_end_; }
  // Angle turned at t (0 before the arc).
  double TurnAngle(double t) const {
    return std::clamp(t - t_arc_start_, 0.0, t_arc_end_ - t_arc_start_) * v_ /
           r_;
  }

  double Duration() const override { return duration_; }
  Eigen::Vector3d Derivative(double t, int k) const override {
    t = std::clamp(t, 0.0, duration_);
    if (t < t_arc_start_) {
      if (k == 0) return {-straight_m_ + v_ * t, 0.0, kHeight};
      if (k == 1) return {v_, 0.0, 0.0};
      return V3::Zero();
    }
    if (t <= t_arc_end_) {
      const double phi = TurnAngle(t);
      const double w = v_ / r_;
      if (k == 0) {
        return {r_ * std::sin(phi), r_ - r_ * std::cos(phi), kHeight};
      }
      if (k == 1) return {v_ * std::cos(phi), v_ * std::sin(phi), 0.0};
      if (k == 2) return {-v_ * w * std::sin(phi), v_ * w * std::cos(phi), 0.0};
      return V3::Zero();  // not used
    }
    if (k == 0) return {r_, r_ + v_ * (t - t_arc_end_), kHeight};
    if (k == 1) return {0.0, v_, 0.0};
    return V3::Zero();
  }

 private:
  double r_, v_, straight_m_;
  double t_arc_start_ = 0.0, t_arc_end_ = 0.0, duration_ = 0.0;
};

// p(t) = p0 + v t on [0, duration_s].
Polynomial7 Line(const V3& p0, const V3& v, double duration_s) {
  Polynomial7::Coefficients c = Polynomial7::Coefficients::Zero();
  c.col(0) = p0;
  c.col(1) = v;
  return Polynomial7(c, duration_s);
}

// A built map: `known` free, `occupied` boxes occupied, `unknown` boxes
// (re)set to unknown after `known`; every other cell stays unknown.
OccupancyMap MakeMap(const V3& window_center, const V3& window_size,
                     const std::vector<Box>& known,
                     const std::vector<Box>& unknown,
                     const std::vector<Box>& occupied) {
  map::OccupancyMapConfig config;
  config.window_size_m = window_size;
  OccupancyMap m(config);
  m.MoveWindowTo(window_center, /*force=*/true);
  for (const Box& b : known) m.SetRegion(b, CellState::kFree);
  for (const Box& b : unknown) m.SetRegion(b, CellState::kUnknown);
  for (const Box& b : occupied) m.SetRegion(b, CellState::kOccupied);
  return m;
}

// Whether the cell holding p has its centre in `box` (SetRegion's rule).
bool CellCentreIn(const OccupancyMap& m, const Box& box, const V3& p) {
  return box.contains(m.CenterOf(m.IndexOf(p)));
}

double AngleDeg(const V3& a, const V3& b) {
  return std::acos(std::clamp(a.normalized().dot(b.normalized()), -1.0, 1.0)) *
         180.0 / kPi;
}

// --- Corridor corner (partial occlusion) -------------------------------------

// A corner taken with a CornerTurn of radius R: the inner corner of a solid
// block (the building between the two corridor legs) lies on the turn's
// bisector, `clearance_m` inside the arc. The second leg beyond y_u =
// R (1 - cos 75 deg) is unknown (occluded by the block; any obstacle hidden
// there is, by definition, not in the map); everything else is known free.
// The vehicle is at the start of the trajectory, the goal at its end.
struct CornerScene {
  CornerScene(double radius_m, double clearance_m)
      : traj(radius_m, /*speed_mps=*/2.0, /*straight_m=*/2.0,
             /*after_m=*/3.0),
        map(Build(radius_m, clearance_m, &unknown_box)) {
    p_cur = traj.Position(0.0);
    p_goal = traj.Position(traj.Duration());
  }

  static OccupancyMap Build(double r, double clearance, Box* unknown_box) {
    const double rho = (r - clearance) / std::sqrt(2.0);
    const V3 corner(rho, r - rho, 0.0);  // inner corner K
    const double y_u = r * (1.0 - std::cos(75.0 * kPi / 180.0));
    const Box block(V3(corner.x() - 4.0, corner.y(), 0.0),
                    V3(corner.x(), corner.y() + 2.0 * r + 4.0, 3.0));
    *unknown_box = Box(V3(corner.x(), y_u, 0.0),
                       V3(corner.x() + r + 3.0, 2.0 * r + 6.0, 3.0));
    const Box all(V3(-3.0, -2.0, 0.0), V3(r + 3.0, 2.0 * r + 6.0, 3.0));
    const V3 center = 0.5 * (all.min() + all.max());
    const V3 size = all.sizes() + V3(1.0, 1.0, 1.0);
    return MakeMap(center, size, {all}, {*unknown_box}, {block});
  }

  CornerTurn traj;
  Box unknown_box;
  OccupancyMap map;
  V3 p_cur, p_goal;
};

// The paper-side facts the scene must have before Algorithm 1 can be
// tested on it: an obstacle on L_cg and on L_cu.
void ExpectCornerPreconditions(const CornerScene& s, double t_unk) {
  EXPECT_TRUE(s.map.TraverseSegment(s.p_cur, s.p_goal, OccupancyMap::kRaw)
                  .first_occupied.has_value());
  EXPECT_TRUE(
      s.map.TraverseSegment(s.p_cur, s.traj.Position(t_unk), OccupancyMap::kRaw)
          .first_occupied.has_value());
}

// t_unk is the first dt_s sample of T from 0 whose cell is unknown
// (checked against the unknown box by SetRegion's cell-centre rule).
void ExpectFirstUnknownSample(const CornerScene& s, double t_unk, double dt_s) {
  const double k = t_unk / dt_s;
  ASSERT_NEAR(k, std::round(k), 1e-9) << "t_unk is not on the sample grid";
  EXPECT_TRUE(CellCentreIn(s.map, s.unknown_box, s.traj.Position(t_unk)));
  EXPECT_FALSE(
      CellCentreIn(s.map, s.unknown_box, s.traj.Position(t_unk - dt_s)));
}

// The expected t_c on a CornerTurn when p_unk and the whole walk back to
// t_c lie on the arc: a point turned back by alpha from p_unk is
// R (1 - cos alpha) from the tangent at p_unk, so t_c = t_unk - k dt for
// the first k with R (1 - cos(k w dt)) > phi_min, w = v / R.
double ExpectedPartialCriticalTime(const CornerTurn& traj, double t_unk,
                                   double dt_s, double phi_min) {
  const double r = traj.radius();
  const double w = traj.speed() / r;
  for (int k = 0;; ++k) {
    const double d = r * (1.0 - std::cos(k * w * dt_s));
    if (d > phi_min) {
      // Not a near tie, and the walk stayed on the arc.
      EXPECT_GT(std::abs(d - phi_min), 1e-6);
      EXPECT_GT(t_unk - k * dt_s, traj.t_arc_start());
      return t_unk - k * dt_s;
    }
  }
}

TEST(DetectionTest, SharpCornerIsPartialWithAnalyticCriticalTime) {
  const CornerScene s(/*radius_m=*/2.0, /*clearance_m=*/0.6);
  const OcclusionConfig config;
  const OcclusionResult r =
      ClassifyOcclusion(s.map, s.traj, 0.0, s.p_cur, s.p_goal, config);
  ASSERT_TRUE(r.t_unk.has_value());
  ExpectFirstUnknownSample(s, *r.t_unk, config.arc_sampling_dt_s);
  ExpectCornerPreconditions(s, *r.t_unk);
  // p_unk lies on the arc, past the walk-back angle.
  EXPECT_GT(*r.t_unk, s.traj.t_arc_start());
  EXPECT_LT(*r.t_unk, s.traj.t_arc_end());
  EXPECT_TRUE(r.p_unk->isApprox(s.traj.Position(*r.t_unk)));

  EXPECT_EQ(r.occlusion_class, OcclusionClass::kPartial);
  EXPECT_EQ(r.reason, DetectionReason::kPartialDetected);
  const double t_c =
      ExpectedPartialCriticalTime(s.traj, *r.t_unk, config.arc_sampling_dt_s,
                                  config.min_visibility_distance_m);
  ASSERT_TRUE(r.t_c.has_value());
  EXPECT_NEAR(*r.t_c, t_c, 1e-9);
  ASSERT_TRUE(r.t_e.has_value());
  EXPECT_NEAR(*r.t_e, t_c + config.t_m_s, 1e-9);
  // Every sample of [t_c, t_unk] is on the arc: curvature 1 / R.
  ASSERT_TRUE(r.mean_curvature_per_m.has_value());
  EXPECT_NEAR(*r.mean_curvature_per_m, 1.0 / s.traj.radius(), 1e-9);
  EXPECT_FALSE(r.exploration.has_value());
  EXPECT_FALSE(r.cannot_stop_before_unknown);
  EXPECT_EQ(r.t_cur, 0.0);
  EXPECT_EQ(r.p_cur, s.p_cur);
}

TEST(DetectionTest, SameCornerTakenGentlyIsFreeMildCurvature) {
  // Three times the radius, same clearance and the same occluded leg:
  // mean curvature 1/6 1/m < K_t = 0.25 1/m.
  const CornerScene s(/*radius_m=*/6.0, /*clearance_m=*/0.6);
  const OcclusionConfig config;
  ASSERT_LT(1.0 / s.traj.radius(), config.curvature_threshold_per_m);
  const OcclusionResult r =
      ClassifyOcclusion(s.map, s.traj, 0.0, s.p_cur, s.p_goal, config);
  ASSERT_TRUE(r.t_unk.has_value());
  ExpectFirstUnknownSample(s, *r.t_unk, config.arc_sampling_dt_s);
  ExpectCornerPreconditions(s, *r.t_unk);
  // The walk reaches phi_min on the arc (so the mean is exactly 1 / R).
  ExpectedPartialCriticalTime(s.traj, *r.t_unk, config.arc_sampling_dt_s,
                              config.min_visibility_distance_m);

  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFree);
  EXPECT_EQ(r.reason, DetectionReason::kMildCurvature);
  ASSERT_TRUE(r.mean_curvature_per_m.has_value());
  EXPECT_NEAR(*r.mean_curvature_per_m, 1.0 / s.traj.radius(), 1e-9);
  EXPECT_FALSE(r.t_c.has_value());
  EXPECT_FALSE(r.t_e.has_value());
}

TEST(DetectionTest, CurvatureThresholdBoundaryFlipsTheClass) {
  for (const double radius : {2.0, 6.0}) {
    SCOPED_TRACE(radius);
    const CornerScene s(radius, /*clearance_m=*/0.6);
    const double mean_curvature = 1.0 / radius;  // all samples on the arc
    OcclusionConfig config;
    config.curvature_threshold_per_m = mean_curvature * (1.0 - 1e-3);
    OcclusionResult r =
        ClassifyOcclusion(s.map, s.traj, 0.0, s.p_cur, s.p_goal, config);
    EXPECT_EQ(r.occlusion_class, OcclusionClass::kPartial);
    EXPECT_EQ(r.reason, DetectionReason::kPartialDetected);
    config.curvature_threshold_per_m = mean_curvature * (1.0 + 1e-3);
    r = ClassifyOcclusion(s.map, s.traj, 0.0, s.p_cur, s.p_goal, config);
    EXPECT_EQ(r.occlusion_class, OcclusionClass::kFree);
    EXPECT_EQ(r.reason, DetectionReason::kMildCurvature);
  }
}

TEST(DetectionTest, PartialCriticalTimeFollowsPhiMin) {
  // A larger phi_min moves t_c further back along the arc, as the analytic
  // R (1 - cos alpha) says.
  const CornerScene s(/*radius_m=*/2.0, /*clearance_m=*/0.6);
  for (const double phi_min : {0.2, 0.5, 0.8}) {
    SCOPED_TRACE(phi_min);
    OcclusionConfig config;
    config.min_visibility_distance_m = phi_min;
    const OcclusionResult r =
        ClassifyOcclusion(s.map, s.traj, 0.0, s.p_cur, s.p_goal, config);
    ASSERT_EQ(r.occlusion_class, OcclusionClass::kPartial);
    EXPECT_NEAR(*r.t_c,
                ExpectedPartialCriticalTime(s.traj, *r.t_unk,
                                            config.arc_sampling_dt_s, phi_min),
                1e-9);
  }
}

TEST(DetectionTest, StraightLineThroughAnObstacleNeverDiverges) {
  // T runs straight through a thin wall into the unknown: L_cu is blocked
  // (partial branch), but every p(t_i) lies on L_ta, d_i = 0.
  const V3 p0(0.05, 0.05, kHeight);
  const Polynomial7 traj = Line(p0, V3(2.0, 0.0, 0.0), 3.0);
  const OccupancyMap m =
      MakeMap(V3(3, 0, 1.5), V3(10, 6, 4), {Box(V3(-1, -2, 0), V3(4.0, 2, 3))},
              {}, {Box(V3(2.0, -2, 0), V3(2.2, 2, 3))});
  const OcclusionConfig config;
  const OcclusionResult r =
      ClassifyOcclusion(m, traj, 0.0, p0, traj.Position(3.0), config);
  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFree);
  EXPECT_EQ(r.reason, DetectionReason::kTangentNeverDiverges);
  ASSERT_TRUE(r.t_unk.has_value());
  // x = 0.05 + 2 t reaches the unknown x >= 4 at t > 1.975: sample 1.98.
  EXPECT_NEAR(*r.t_unk, 1.98, 1e-9);
  EXPECT_FALSE(r.mean_curvature_per_m.has_value());
  EXPECT_FALSE(r.t_c.has_value());
}

// Brakes uniformly to rest along +x: x = x0 + v0 t - v0 t^2 / (2 T), so
// v(T) = 0 exactly. Test-only.
class BrakingLine : public trajectory::Trajectory {
 public:
  BrakingLine(const V3& p0, double v0_mps, double duration_s)
      : p0_(p0), v0_(v0_mps), duration_(duration_s) {}
  double Duration() const override { return duration_; }
  Eigen::Vector3d Derivative(double t, int k) const override {
    t = std::clamp(t, 0.0, duration_);
    const double a = -v0_ / duration_;
    if (k == 0) return p0_ + V3(v0_ * t + 0.5 * a * t * t, 0.0, 0.0);
    if (k == 1) return V3(v0_ + a * t, 0.0, 0.0);
    if (k == 2) return V3(a, 0.0, 0.0);
    return V3::Zero();
  }

 private:
  V3 p0_;
  double v0_, duration_;
};

TEST(DetectionTest, TangentAtARestPointFollowsTheApproachDirection) {
  // T brakes to rest along x, ending just past x = 3 where the unknown
  // starts, so p_unk = p(Duration) with v(t_unk) = 0 exactly. The tangent
  // there is the approach direction (+x) and every p(t_i) lies on it:
  // never diverges. (Taking L_ta as the point p_unk instead would give
  // d_i > phi_min and a mild-curvature FREE.)
  const V3 p0(0.05, 0.05, kHeight);
  const BrakingLine traj(p0, 2.0, /*duration_s=*/2.950001);  // ends x 3+1e-6
  const OcclusionConfig config;
  const double dt = config.arc_sampling_dt_s;
  ASSERT_GT(traj.Position(traj.Duration()).x(), 3.0);
  ASSERT_LT(traj.Position(traj.Duration() - dt).x(), 3.0);
  ASSERT_EQ(traj.Velocity(traj.Duration()).norm(), 0.0);
  const OccupancyMap m =
      MakeMap(V3(3, 0, 1.5), V3(10, 6, 4), {Box(V3(-1, -2, 0), V3(3.0, 2, 3))},
              {}, {Box(V3(1.5, -2, 0), V3(1.7, 2, 3))});
  const OcclusionResult r =
      ClassifyOcclusion(m, traj, 0.0, p0, V3(6.05, 0.05, kHeight), config);
  ASSERT_TRUE(r.t_unk.has_value());
  EXPECT_DOUBLE_EQ(*r.t_unk, traj.Duration());
  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFree);
  EXPECT_EQ(r.reason, DetectionReason::kTangentNeverDiverges);
}

// --- Wall across the path (full occlusion)
// ------------------------------------

// The vehicle at p0 faces a wall 3 m ahead, of which the sensor has seen the
// part |y| <= 2.6 (5.2 m wide, more than d_s R_t = 2 m); the free space in
// front of it is known, everything else unknown. The goal is straight
// behind the wall; T is a straight line at 2 m/s toward the wall's left end
// (direction (0.6, 0.8)), leaving the known space at y = 2.6.
struct WallScene {
  static constexpr double kSpeed = 2.0;
  WallScene()
      : p0(0.05, 0.05, kHeight),
        v(kSpeed * V3(0.6, 0.8, 0.0)),
        traj(Line(p0, v, 3.0)),
        p_goal(8.05, 0.05, kHeight),
        wall(V3(3.0, -2.6, 0.0), V3(3.2, 2.6, 2.5)),
        map(MakeMap(V3(3, 0, 1.5), V3(14, 10, 4),
                    {Box(V3(-1.0, -2.6, 0.0), V3(3.0, 2.6, 2.5))}, {},
                    {wall})) {}

  V3 p0, v;
  Polynomial7 traj;
  V3 p_goal;
  Box wall;
  OccupancyMap map;
};

// The first dt grid sample where 0.05 + 1.6 t >= 2.6 (the unknown starts
// at the cell boundary y = 2.6).
double WallSceneUnknownTime(double dt_s) {
  const int k = static_cast<int>(std::ceil((2.6 - 0.05) / (0.8 * 2.0) / dt_s));
  return k * dt_s;
}

TEST(DetectionTest, WideWallIsFullWithExplorationVectorAtTheVisibleEdge) {
  const WallScene s;
  const OcclusionConfig config;
  ASSERT_GT(s.wall.sizes().y(),
            config.sensor_range_m * config.size_ratio_threshold);
  const OcclusionResult r =
      ClassifyOcclusion(s.map, s.traj, 0.0, s.p0, s.p_goal, config);
  ASSERT_TRUE(r.t_unk.has_value());
  const double t_unk = WallSceneUnknownTime(config.arc_sampling_dt_s);
  EXPECT_NEAR(*r.t_unk, t_unk, 1e-9);
  const V3 p_unk = s.p0 + s.v * t_unk;
  EXPECT_TRUE(r.p_unk->isApprox(p_unk, 1e-12));

  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFull);
  EXPECT_EQ(r.reason, DetectionReason::kFullDetected);
  ASSERT_TRUE(r.exploration.has_value());
  const ExplorationGeometry& g = *r.exploration;
  // p_occ: the first wall cell on the line y = 0.05 to the goal.
  EXPECT_TRUE(g.p_occ.isApprox(V3(3.05, 0.05, kHeight), 1e-9));
  // p_bou: the wall cell nearest p_unk, at the wall's left end.
  EXPECT_TRUE(g.p_bou.isApprox(V3(3.05, 2.55, kHeight), 1e-9));
  EXPECT_TRUE(g.v_exp.isApprox(g.p_bou - g.p_occ));
  EXPECT_TRUE(g.v_unk.isApprox(p_unk - g.p_occ));
  // v_exp points from p_occ at the visible edge (the wall's end nearest
  // p_unk), not at its other end.
  const V3 visible_edge(3.1, 2.6, kHeight);
  const V3 other_edge(3.1, -2.6, kHeight);
  EXPECT_LT(AngleDeg(g.v_exp, visible_edge - g.p_occ), 3.0);
  EXPECT_GT(AngleDeg(g.v_exp, other_edge - g.p_occ), 90.0);
  // Eqs. 2-3 from the analytic vectors.
  const V3 v_exp(0.0, 2.5, 0.0);
  const V3 v_unk = p_unk - V3(3.05, 0.05, kHeight);
  EXPECT_NEAR(g.cosine_distance,
              1.0 - v_exp.dot(v_unk) / (v_exp.norm() * v_unk.norm()), 1e-9);
  EXPECT_NEAR(g.size_ratio, 2.5 / 3.0, 1e-9);

  // Eq. 12 on a constant-speed line: first k with s k dt > s^2 / (2 a),
  // i.e. k dt > s / (2 a) = 0.25 s -> k = 13.
  const double dt = config.arc_sampling_dt_s;
  const double stop_time = WallScene::kSpeed / (2.0 * config.max_accel_mps2);
  const int k = static_cast<int>(std::floor(stop_time / dt)) + 1;
  ASSERT_GT(std::abs(stop_time / dt - std::round(stop_time / dt)), 1e-6);
  ASSERT_TRUE(r.t_c.has_value());
  EXPECT_NEAR(*r.t_c, t_unk - k * dt, 1e-9);
  EXPECT_NEAR(*r.t_e, t_unk - k * dt + config.t_m_s, 1e-9);
  EXPECT_FALSE(r.cannot_stop_before_unknown);
  EXPECT_FALSE(r.mean_curvature_per_m.has_value());
}

TEST(DetectionTest, ExplorationGeometryMatchesClassification) {
  const WallScene s;
  const OcclusionConfig config;
  const OcclusionResult r =
      ClassifyOcclusion(s.map, s.traj, 0.0, s.p0, s.p_goal, config);
  ASSERT_TRUE(r.exploration.has_value());
  const std::optional<ExplorationGeometry> g =
      ComputeExplorationGeometry(s.map, s.p0, s.p_goal, *r.p_unk, config);
  ASSERT_TRUE(g.has_value());
  EXPECT_EQ(g->p_occ, r.exploration->p_occ);
  EXPECT_EQ(g->p_bou, r.exploration->p_bou);
  EXPECT_EQ(g->cosine_distance, r.exploration->cosine_distance);
  EXPECT_EQ(g->size_ratio, r.exploration->size_ratio);
  // No occupied cell on L_cg: no geometry.
  EXPECT_FALSE(ComputeExplorationGeometry(s.map, s.p0, V3(0.05, -2.0, kHeight),
                                          *r.p_unk, config)
                   .has_value());
}

TEST(DetectionTest, FullWithoutBrakingRoomStartsAtTCur) {
  // a_max = 0.5: stopping from 2 m/s takes 4 m, more than the 3.2 m of T
  // before p_unk, so no t_i satisfies eq. 12.
  const WallScene s;
  OcclusionConfig config;
  config.max_accel_mps2 = 0.5;
  const double t_cur = 0.0;
  const OcclusionResult r =
      ClassifyOcclusion(s.map, s.traj, t_cur, s.p0, s.p_goal, config);
  ASSERT_EQ(r.occlusion_class, OcclusionClass::kFull);
  ASSERT_LT(
      WallScene::kSpeed * *r.t_unk,
      WallScene::kSpeed * WallScene::kSpeed / (2.0 * config.max_accel_mps2));
  EXPECT_TRUE(r.cannot_stop_before_unknown);
  EXPECT_EQ(r.t_c, t_cur);
  EXPECT_NEAR(*r.t_e, t_cur + config.t_m_s, 1e-12);
}

TEST(DetectionTest, CosineDistanceThresholdBoundaryFlipsTheClass) {
  const WallScene s;
  OcclusionConfig config;
  const OcclusionResult base =
      ClassifyOcclusion(s.map, s.traj, 0.0, s.p0, s.p_goal, config);
  ASSERT_TRUE(base.exploration.has_value());
  // The test value from the returned points, by eq. 2.
  const V3 v_exp = base.exploration->p_bou - base.exploration->p_occ;
  const V3 v_unk = *base.p_unk - base.exploration->p_occ;
  const double cd = 1.0 - v_exp.dot(v_unk) / (v_exp.norm() * v_unk.norm());
  config.cosine_distance_threshold = cd * (1.0 + 1e-3);
  OcclusionResult r =
      ClassifyOcclusion(s.map, s.traj, 0.0, s.p0, s.p_goal, config);
  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFull);
  EXPECT_EQ(r.reason, DetectionReason::kFullDetected);
  config.cosine_distance_threshold = cd * (1.0 - 1e-3);
  r = ClassifyOcclusion(s.map, s.traj, 0.0, s.p0, s.p_goal, config);
  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFree);
  EXPECT_EQ(r.reason, DetectionReason::kDirectionMismatch);
  EXPECT_FALSE(r.t_c.has_value());
  EXPECT_TRUE(r.exploration.has_value());
  // C_t is tested first: with R_t failing too the reason stays C_t's.
  config.size_ratio_threshold = 100.0;
  r = ClassifyOcclusion(s.map, s.traj, 0.0, s.p0, s.p_goal, config);
  EXPECT_EQ(r.reason, DetectionReason::kDirectionMismatch);
}

TEST(DetectionTest, SizeRatioThresholdBoundaryFlipsTheClass) {
  const WallScene s;
  OcclusionConfig config;
  const OcclusionResult base =
      ClassifyOcclusion(s.map, s.traj, 0.0, s.p0, s.p_goal, config);
  ASSERT_TRUE(base.exploration.has_value());
  // The test value from the returned points, by eq. 3.
  const double ratio =
      (base.exploration->p_bou - base.exploration->p_occ).norm() /
      (base.exploration->p_occ - s.p0).norm();
  config.size_ratio_threshold = ratio * (1.0 - 1e-3);
  OcclusionResult r =
      ClassifyOcclusion(s.map, s.traj, 0.0, s.p0, s.p_goal, config);
  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFull);
  config.size_ratio_threshold = ratio * (1.0 + 1e-3);
  r = ClassifyOcclusion(s.map, s.traj, 0.0, s.p0, s.p_goal, config);
  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFree);
  EXPECT_EQ(r.reason, DetectionReason::kObstacleSmall);
  EXPECT_FALSE(r.t_c.has_value());
}

TEST(DetectionTest, NoOccupiedCellWithinSensorRangeOfPUnkIsNoBoundary) {
  // The nearest wall cell is about 1.08 m from p_unk.
  const WallScene s;
  OcclusionConfig config;
  config.sensor_range_m = 0.5;
  const OcclusionResult r =
      ClassifyOcclusion(s.map, s.traj, 0.0, s.p0, s.p_goal, config);
  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFree);
  EXPECT_EQ(r.reason, DetectionReason::kNoBoundary);
  EXPECT_FALSE(r.exploration.has_value());
  EXPECT_FALSE(
      ComputeExplorationGeometry(s.map, s.p0, s.p_goal, *r.p_unk, config)
          .has_value());
}

TEST(DetectionTest, SmallPillarAtTheEdgeOfSensingIsFreeObstacleSmall) {
  // Known space up to x = 4 (the sensor range); a 0.2 x 0.4 m pillar at
  // its edge on the line to the goal. T passes the pillar at y ~ 0.47 and
  // leaves the known space at x = 4: L_cu is clear, the full branch runs,
  // and the pillar is small: |v_exp| / |p_occ - p_cur| ~ 0.06 < R_t.
  const V3 p0(0.05, 0.05, kHeight);
  const V3 p_goal(8.05, 0.05, kHeight);
  const V3 v = 2.0 * V3(8.0, 0.9, 0.0).normalized();
  const Polynomial7 traj = Line(p0, v, 3.0);
  const OccupancyMap m = MakeMap(V3(3, 0, 1.5), V3(12, 8, 4),
                                 {Box(V3(-1, -3, 0), V3(4.0, 3, 2.5))}, {},
                                 {Box(V3(3.8, -0.1, 0), V3(4.0, 0.3, 2.5))});
  const OcclusionConfig config;
  const OcclusionResult r = ClassifyOcclusion(m, traj, 0.0, p0, p_goal, config);
  ASSERT_TRUE(r.t_unk.has_value());
  // First sample with 0.05 + v_x t >= 4.0.
  const double dt = config.arc_sampling_dt_s;
  EXPECT_NEAR(*r.t_unk, std::ceil((4.0 - 0.05) / v.x() / dt) * dt, 1e-9);
  EXPECT_FALSE(m.TraverseSegment(p0, *r.p_unk, OccupancyMap::kRaw)
                   .first_occupied.has_value());

  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFree);
  EXPECT_EQ(r.reason, DetectionReason::kObstacleSmall);
  ASSERT_TRUE(r.exploration.has_value());
  const ExplorationGeometry& g = *r.exploration;
  EXPECT_TRUE(g.p_occ.isApprox(V3(3.85, 0.05, kHeight), 1e-9));
  EXPECT_TRUE(g.p_bou.isApprox(V3(3.95, 0.25, kHeight), 1e-9));
  EXPECT_NEAR(g.size_ratio, std::hypot(0.1, 0.2) / 3.8, 1e-9);
  // The direction test passed; only the size test failed.
  EXPECT_LT(g.cosine_distance, config.cosine_distance_threshold);
  EXPECT_FALSE(r.t_c.has_value());
  EXPECT_FALSE(r.t_e.has_value());
}

// --- Open space
// ----------------------------------------------------------------

TEST(DetectionTest, OpenKnownSpaceHasNoUnknownAhead) {
  const V3 p0(0.05, 0.05, kHeight);
  const Polynomial7 traj = Line(p0, V3(1.5, 0.5, 0.0), 2.0);
  const OccupancyMap m = MakeMap(V3(2, 0, 1.5), V3(10, 8, 4),
                                 {Box(V3(-1, -3, 0), V3(5, 3, 3))}, {}, {});
  const OcclusionConfig config;
  const OcclusionResult r =
      ClassifyOcclusion(m, traj, 0.0, p0, traj.Position(2.0), config);
  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFree);
  EXPECT_EQ(r.reason, DetectionReason::kNoUnknownAhead);
  EXPECT_FALSE(r.t_unk.has_value());
  EXPECT_FALSE(r.p_unk.has_value());
  EXPECT_FALSE(r.t_c.has_value());
}

TEST(DetectionTest, OpenSpaceWithUnknownAheadIsGoalLineClear) {
  // Known up to x = 2, unknown beyond, no obstacle anywhere.
  const V3 p0(0.05, 0.05, kHeight);
  const Polynomial7 traj = Line(p0, V3(1.0, 0.0, 0.0), 4.0);
  const OccupancyMap m = MakeMap(V3(2, 0, 1.5), V3(10, 8, 4),
                                 {Box(V3(-1, -3, 0), V3(2.0, 3, 3))}, {}, {});
  const OcclusionConfig config;
  const OcclusionResult r =
      ClassifyOcclusion(m, traj, 0.0, p0, traj.Position(4.0), config);
  EXPECT_EQ(r.occlusion_class, OcclusionClass::kFree);
  EXPECT_EQ(r.reason, DetectionReason::kGoalLineClear);
  ASSERT_TRUE(r.t_unk.has_value());
  EXPECT_NEAR(*r.t_unk, 1.96, 1e-9);
  EXPECT_FALSE(r.exploration.has_value());
}

// --- FirstUnknownTime
// ------------------------------------------------------------

class FirstUnknownTimeTest : public ::testing::Test {
 protected:
  // x = 0.05 + t along y = 0.05; known free for x < 2 (cell boundary),
  // unknown from x = 2 on.
  FirstUnknownTimeTest()
      : p0_(0.05, 0.05, kHeight),
        map_(MakeMap(V3(2, 0, 1.5), V3(10, 6, 4),
                     {Box(V3(-1, -2, 0), V3(2.0, 2, 3))}, {}, {})) {}

  Polynomial7 LineFor(double duration_s) const {
    return Line(p0_, V3(1.0, 0.0, 0.0), duration_s);
  }
  // First sample t_from + k dt with x >= 2 (x never lands on 2 here).
  static double Expected(double t_from, double dt) {
    return t_from + std::ceil((2.0 - 0.05 - t_from) / dt) * dt;
  }

  V3 p0_;
  OccupancyMap map_;
};

TEST_F(FirstUnknownTimeTest, FirstSampleInsideTheUnknownRegion) {
  const Polynomial7 traj = LineFor(4.0);
  std::optional<double> t = FirstUnknownTime(map_, traj, 0.0, 0.02);
  ASSERT_TRUE(t.has_value());
  EXPECT_NEAR(*t, Expected(0.0, 0.02), 1e-12);
  EXPECT_NEAR(*t, 1.96, 1e-12);  // x = 2.01; the sample before is at 1.99
  t = FirstUnknownTime(map_, traj, 0.013, 0.02);
  ASSERT_TRUE(t.has_value());
  EXPECT_NEAR(*t, Expected(0.013, 0.02), 1e-12);
  EXPECT_NEAR(*t, 1.953, 1e-12);
  t = FirstUnknownTime(map_, traj, 0.0, 0.3);
  ASSERT_TRUE(t.has_value());
  EXPECT_NEAR(*t, 2.1, 1e-12);  // samples 0, 0.3, ..., 1.8 (x 1.85), 2.1
}

TEST_F(FirstUnknownTimeTest, TheEndOfTheTrajectoryIsSampled) {
  // Grid samples up to 1.94 (x = 1.99) are known; only the end, t = 1.955
  // (x = 2.005), is unknown.
  const Polynomial7 traj = LineFor(1.955);
  const std::optional<double> t = FirstUnknownTime(map_, traj, 0.0, 0.02);
  ASSERT_TRUE(t.has_value());
  EXPECT_DOUBLE_EQ(*t, 1.955);
}

TEST_F(FirstUnknownTimeTest, NoneWhenTheTrajectoryStaysKnown) {
  EXPECT_FALSE(FirstUnknownTime(map_, LineFor(1.9), 0.0, 0.02).has_value());
  // Starting past the end: nothing to sample.
  EXPECT_FALSE(FirstUnknownTime(map_, LineFor(4.0), 4.5, 0.02).has_value());
}

TEST_F(FirstUnknownTimeTest, StartingInsideTheUnknownGivesTFrom) {
  const std::optional<double> t =
      FirstUnknownTime(map_, LineFor(4.0), 2.5, 0.02);
  ASSERT_TRUE(t.has_value());
  EXPECT_DOUBLE_EQ(*t, 2.5);
}

// --- Eq. 12
// -----------------------------------------------------------------------

TEST(BrakingSafeCriticalTimeTest, ConstantSpeedLineIsAnalytic) {
  // Arc length of a line is s (t_unk - t_i); eq. 12 holds from the first
  // grid t_i with t_unk - t_i > s / (2 a_max).
  const double s = 3.0;
  const Polynomial7 traj = Line(V3(0, 0, 1), V3(0.0, s, 0.0), 3.0);
  OcclusionConfig config;  // a_max = 4: s / (2 a) = 0.375 s
  const double dt = config.arc_sampling_dt_s;
  const double stop_time = s / (2.0 * config.max_accel_mps2);
  const int k = static_cast<int>(std::floor(stop_time / dt)) + 1;  // 19
  ASSERT_GT(std::abs(stop_time / dt - std::round(stop_time / dt)), 1e-6);
  for (const double t_unk : {1.5, 2.0, 2.97}) {
    SCOPED_TRACE(t_unk);
    const std::optional<double> t_c =
        BrakingSafeCriticalTime(traj, 0.0, t_unk, config);
    ASSERT_TRUE(t_c.has_value());
    EXPECT_NEAR(*t_c, t_unk - k * dt, 1e-9);
  }
}

TEST(BrakingSafeCriticalTimeTest, NoneWhenTooCloseToTheUnknown) {
  const double s = 3.0;
  const Polynomial7 traj = Line(V3(0, 0, 1), V3(s, 0.0, 0.0), 3.0);
  const OcclusionConfig config;  // stop takes 0.375 s of travel
  EXPECT_FALSE(BrakingSafeCriticalTime(traj, 1.2, 1.5, config).has_value());
  EXPECT_FALSE(BrakingSafeCriticalTime(traj, 1.5, 1.5, config).has_value());
}

TEST(BrakingSafeCriticalTimeTest, TCurItselfIsTheLastSample) {
  // t_unk - t_cur = 0.385 s is not a multiple of dt. The grid reaches
  // t_unk - 0.38 s, short of the 0.383 s stopping time; t_cur, 0.385 s
  // back, satisfies eq. 12.
  const double s = 3.0;
  const Polynomial7 traj = Line(V3(0, 0, 1), V3(s, 0.0, 0.0), 3.0);
  OcclusionConfig config;
  config.max_accel_mps2 = s / (2.0 * 0.383);
  const std::optional<double> t_c =
      BrakingSafeCriticalTime(traj, 0.005, 0.39, config);
  ASSERT_TRUE(t_c.has_value());
  EXPECT_DOUBLE_EQ(*t_c, 0.005);
}

TEST(BrakingSafeCriticalTimeTest,
     CurvedDeceleratingTrajectoryMatchesTheDefinition) {
  // A decelerating curve: brute force eq. 12 with ArcLength on the grid.
  trajectory::BoundaryState start, end;
  start.p = V3(0, 0, 1);
  start.v = V3(4, 0, 0);
  end.p = V3(4, 3, 1);
  end.v = V3(0, 0.5, 0);
  const absl::StatusOr<Polynomial7> traj =
      Polynomial7::MinimumSnap(start, end, 2.5);
  ASSERT_TRUE(traj.ok());
  OcclusionConfig config;
  const double dt = config.arc_sampling_dt_s;
  for (const double t_unk : {1.0, 1.6, 2.2}) {
    SCOPED_TRACE(t_unk);
    std::optional<double> expected;
    for (int k = 0; t_unk - k * dt >= 0.0; ++k) {
      const double t_i = t_unk - k * dt;
      const double arc = trajectory::ArcLength(*traj, t_i, t_unk, dt);
      const double brake =
          traj->Velocity(t_i).squaredNorm() / (2.0 * config.max_accel_mps2);
      if (arc > brake) {
        ASSERT_GT(arc - brake, 1e-9);  // no near tie
        expected = t_i;
        break;
      }
    }
    ASSERT_TRUE(expected.has_value());
    const std::optional<double> t_c =
        BrakingSafeCriticalTime(*traj, 0.0, t_unk, config);
    ASSERT_TRUE(t_c.has_value());
    EXPECT_NEAR(*t_c, *expected, 1e-9);
  }
}

// --- Names and determinism
// ---------------------------------------------------------

TEST(DetectionTest, Names) {
  EXPECT_STREQ(OcclusionClassName(OcclusionClass::kFree), "FREE");
  EXPECT_STREQ(OcclusionClassName(OcclusionClass::kPartial), "PARTIAL");
  EXPECT_STREQ(OcclusionClassName(OcclusionClass::kFull), "FULL");
  EXPECT_STREQ(DetectionReasonName(DetectionReason::kNoUnknownAhead),
               "NO_UNKNOWN_AHEAD");
  EXPECT_STREQ(DetectionReasonName(DetectionReason::kGoalLineClear),
               "GOAL_LINE_CLEAR");
  EXPECT_STREQ(DetectionReasonName(DetectionReason::kPartialDetected),
               "PARTIAL_DETECTED");
  EXPECT_STREQ(DetectionReasonName(DetectionReason::kMildCurvature),
               "MILD_CURVATURE");
  EXPECT_STREQ(DetectionReasonName(DetectionReason::kTangentNeverDiverges),
               "TANGENT_NEVER_DIVERGES");
  EXPECT_STREQ(DetectionReasonName(DetectionReason::kFullDetected),
               "FULL_DETECTED");
  EXPECT_STREQ(DetectionReasonName(DetectionReason::kDirectionMismatch),
               "DIRECTION_MISMATCH");
  EXPECT_STREQ(DetectionReasonName(DetectionReason::kObstacleSmall),
               "OBSTACLE_SMALL");
  EXPECT_STREQ(DetectionReasonName(DetectionReason::kNoBoundary),
               "NO_BOUNDARY");
}

TEST(DetectionTest, RepeatedCallsGiveBitwiseIdenticalResults) {
  const CornerScene corner(2.0, 0.6);
  const WallScene wall;
  const OcclusionConfig config;
  for (int scene = 0; scene < 2; ++scene) {
    auto run = [&] {
      return scene == 0 ? ClassifyOcclusion(corner.map, corner.traj, 0.0,
                                            corner.p_cur, corner.p_goal, config)
                        : ClassifyOcclusion(wall.map, wall.traj, 0.0, wall.p0,
                                            wall.p_goal, config);
    };
    const OcclusionResult a = run();
    const OcclusionResult b = run();
    EXPECT_EQ(a.occlusion_class, b.occlusion_class);
    EXPECT_EQ(a.reason, b.reason);
    EXPECT_EQ(a.t_unk, b.t_unk);
    EXPECT_EQ(a.p_unk, b.p_unk);
    EXPECT_EQ(a.t_c, b.t_c);
    EXPECT_EQ(a.t_e, b.t_e);
    EXPECT_EQ(a.mean_curvature_per_m, b.mean_curvature_per_m);
    EXPECT_EQ(a.exploration.has_value(), b.exploration.has_value());
    if (a.exploration && b.exploration) {
      EXPECT_EQ(a.exploration->v_exp, b.exploration->v_exp);
      EXPECT_EQ(a.exploration->cosine_distance, b.exploration->cosine_distance);
    }
  }
}

}  // namespace
}  // namespace blindspot::occlusion
