// The flight loop's timing against exact expectations, with a scripted
// planner: a frame reaches the map sensor_latency_s after it was rendered
// (on the control grid), a plan takes effect plan_latency_s after it was
// asked for and the planner is busy until then, the state a plan is asked
// from is predicted for that instant, the IDEAL loop has neither delay, and
// collisions are judged on the flown path, not on the reference.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "core/sim/flight.h"
#include "core/sim/scenario.h"
#include "core/trajectory/polynomial7.h"

namespace blindspot::sim {
namespace {

using Eigen::Vector3d;
using ::testing::HasSubstr;
constexpr double kDt = 0.01;

// p(t) = p0 + v t + a t^2 / 2 over duration_s.
trajectory::PiecewiseTrajectory Parabola(const Vector3d& p0, const Vector3d& v,
                                         const Vector3d& a, double duration_s) {
  trajectory::Polynomial7::Coefficients c =
      trajectory::Polynomial7::Coefficients::Zero();
  c.col(0) = p0;
  c.col(1) = v;
  c.col(2) = 0.5 * a;
  trajectory::PiecewiseTrajectory traj;
  EXPECT_TRUE(traj.Append(trajectory::Polynomial7(c, duration_s)).ok());
  return traj;
}

struct Event {
  std::string kind;  // "map" or "step"
  double stamp_s;
  session::VehicleState state;  // steps
};

// Holds the vehicle where it starts until step `switch_at_step` (1-based),
// which hands out `next` from that step's stamp.
class ScriptedBackend : public PlannerBackend {
 public:
  ScriptedBackend(trajectory::PiecewiseTrajectory first, int switch_at_step,
                  trajectory::PiecewiseTrajectory next)
      : first_(std::move(first)),
        next_(std::move(next)),
        switch_at_step_(switch_at_step) {}

  absl::Status Create(const session::SessionConfig&) override {
    return absl::OkStatus();
  }
  absl::Status UpdateMap(const map::DepthImageView&, const Eigen::Isometry3d&,
                         double stamp_s) override {
    events.push_back({"map", stamp_s, {}});
    return absl::OkStatus();
  }
  absl::StatusOr<PlanAttempt> PlanInitial(const session::VehicleState& s,
                                          const Vector3d&) override {
    initial_state = s;
    active_ = first_;
    start_ = s.stamp_s;
    return PlanAttempt{};
  }
  absl::StatusOr<BackendStep> Step(const session::VehicleState& s) override {
    events.push_back({"step", s.stamp_s, s});
    if (++steps_ == switch_at_step_) {
      active_ = next_;
      start_ = s.stamp_s;
    }
    return BackendStep{};
  }
  const trajectory::PiecewiseTrajectory* active_trajectory() const override {
    return &active_;
  }
  double active_start_stamp_s() const override { return start_; }
  absl::StatusOr<session::SessionCounters> Counters() override {
    return session::SessionCounters{};
  }
  absl::StatusOr<std::vector<session::DecisionRecord>> LastDecisions(
      int) override {
    return std::vector<session::DecisionRecord>{};
  }
  absl::StatusOr<MapSlice> KnownMapSlice(double) override { return MapSlice{}; }
  absl::Status Close() override { return absl::OkStatus(); }

  std::vector<Event> events;
  session::VehicleState initial_state;

 private:
  trajectory::PiecewiseTrajectory first_, next_, active_;
  double start_ = 0.0;
  int switch_at_step_;
  int steps_ = 0;
};

v1::Scenario OpenScenario() {
  v1::Scenario s;
  s.set_name("open");
  auto* b = s.mutable_bounds();
  b->mutable_min()->set_x(-20);
  b->mutable_min()->set_y(-20);
  b->mutable_min()->set_z(0);
  b->mutable_max()->set_x(20);
  b->mutable_max()->set_y(20);
  b->mutable_max()->set_z(3);
  s.mutable_start()->set_z(1.0);
  s.mutable_goal()->set_x(15.0);
  s.mutable_goal()->set_z(1.0);
  s.set_start_jitter_m(0.0);
  s.set_timeout_s(1.0);
  ApplyScenarioDefaults(&s);
  EXPECT_TRUE(ValidateScenario(s).ok());
  return s;
}

World OpenWorld(const v1::Scenario& s) {
  return World::FromBoxes(ToEigen(s.bounds()), {});
}

FlightOptions Options(double replan_rate_hz) {
  FlightOptions o;
  o.replan_rate_hz = replan_rate_hz;
  o.record_trace = false;
  return o;
}

trajectory::PiecewiseTrajectory Hold(const Vector3d& p) {
  return Parabola(p, Vector3d::Zero(), Vector3d::Zero(), 100.0);
}

// The loop time of a step: its stamp less the plan latency it predicts for.
double LoopTime(const Event& step, double plan_latency_s) {
  return step.stamp_s - plan_latency_s;
}

TEST(FlightLoopTest, AFrameReachesTheMapSensorLatencyLaterOnTheControlGrid) {
  const v1::Scenario s = OpenScenario();  // 0.033 s, 30 Hz frames
  const World world = OpenWorld(s);
  const Vector3d start = ToEigen(s.start());
  ScriptedBackend backend(Hold(start), -1, Hold(start));
  ASSERT_TRUE(FlyTrial(s, world, Options(100.0), 1, backend).ok());
  int checked = 0;
  for (size_t i = 1; i + 1 < backend.events.size(); ++i) {
    const Event& e = backend.events[i];
    if (e.kind != "map" || e.stamp_s == 0.0) continue;
    // Delivered at the first control step at or after stamp + 0.033, before
    // that step's planning cycle (a cycle every control step here).
    const double deliver = std::ceil((e.stamp_s + 0.033) / kDt - 1e-6) * kDt;
    ASSERT_EQ(backend.events[i - 1].kind, "step");
    ASSERT_EQ(backend.events[i + 1].kind, "step");
    EXPECT_NEAR(LoopTime(backend.events[i - 1], 0.010), deliver - kDt, 1e-9)
        << "frame stamped " << e.stamp_s;
    EXPECT_NEAR(LoopTime(backend.events[i + 1], 0.010), deliver, 1e-9)
        << "frame stamped " << e.stamp_s;
    ++checked;
  }
  EXPECT_GE(checked, 25);  // 30 Hz over 1 s
}

TEST(FlightLoopTest, TheIdealLoopFusesAFrameTheInstantItIsRendered) {
  v1::Scenario s = OpenScenario();
  s.set_loop(v1::Scenario::IDEAL);
  const World world = OpenWorld(s);
  const Vector3d start = ToEigen(s.start());
  ScriptedBackend backend(Hold(start), -1, Hold(start));
  ASSERT_TRUE(FlyTrial(s, world, Options(100.0), 1, backend).ok());
  int checked = 0;
  for (size_t i = 1; i < backend.events.size(); ++i) {
    const Event& e = backend.events[i];
    if (e.kind != "map") continue;
    ASSERT_EQ(backend.events[i - 1].kind, "step");
    // The cycle before ran one control step earlier; no plan latency.
    EXPECT_NEAR(backend.events[i - 1].stamp_s, e.stamp_s - kDt, 1e-9);
    ++checked;
  }
  EXPECT_GE(checked, 25);
  EXPECT_EQ(backend.initial_state.stamp_s, 0.0);
}

// Step 5 hands out a trajectory with a = 1 m/s^2 in x from its stamp: the
// vehicle's acceleration stays zero until the plan takes effect, and the
// planner is asked nothing while it computes.
void ExpectPlanTakesEffectAfter(double plan_latency_s) {
  v1::Scenario s = OpenScenario();
  s.set_plan_latency_s(plan_latency_s);
  const World world = OpenWorld(s);
  const Vector3d start = ToEigen(s.start());
  ScriptedBackend backend(
      Hold(start), 5,
      Parabola(start, Vector3d::Zero(), Vector3d(1.0, 0.0, 0.0), 10.0));
  ASSERT_TRUE(FlyTrial(s, world, Options(100.0), 1, backend).ok());
  std::vector<Event> steps;
  for (const Event& e : backend.events) {
    if (e.kind == "step") steps.push_back(e);
  }
  ASSERT_GT(steps.size(), 8u);
  // Every request is stamped plan_latency_s after the loop time it was made.
  // The fifth was at 0.05 s (the cycle is 100 Hz, but each waits for the
  // previous plan to take effect).
  const double asked = LoopTime(steps[4], plan_latency_s);
  const double effect = std::ceil((asked + plan_latency_s) / kDt - 1e-6) * kDt;
  // The next request comes when the plan has taken effect, from a vehicle
  // that has not yet felt it; the one after that feels it.
  EXPECT_NEAR(LoopTime(steps[5], plan_latency_s), effect, 1e-9);
  EXPECT_EQ(steps[5].state.a.norm(), 0.0);
  EXPECT_EQ(steps[5].state.v.norm(), 0.0);
  EXPECT_GT(steps[6].state.a.x(), 0.0);
  // The first plan, too, waited plan_latency_s and was stamped for then.
  EXPECT_NEAR(backend.initial_state.stamp_s, plan_latency_s, 1e-12);
}

TEST(FlightLoopTest, APlanTakesEffectPlanLatencyLater) {
  ExpectPlanTakesEffectAfter(0.010);
}

TEST(FlightLoopTest, ALongPlanLatencyKeepsThePlannerBusy) {
  ExpectPlanTakesEffectAfter(0.050);
}

TEST(FlightLoopTest, TheRequestCarriesTheStatePredictedForWhenThePlanStarts) {
  v1::Scenario s = OpenScenario();
  s.set_plan_latency_s(0.05);
  const World world = OpenWorld(s);
  const Vector3d start = ToEigen(s.start());
  // Accelerating from the start: the vehicle is moving when it asks again.
  ScriptedBackend backend(
      Parabola(start, Vector3d::Zero(), Vector3d(2.0, 0.0, 0.0), 10.0), -1,
      Hold(start));
  ASSERT_TRUE(FlyTrial(s, world, Options(10.0), 1, backend).ok());
  // Two consecutive requests 0.1 s apart: each carries p + v L + a L^2 / 2
  // of the vehicle at its loop time; so from one to the next the predicted
  // position moved by about v 0.1 s, and the stamps are 0.1 s apart.
  std::vector<Event> steps;
  for (const Event& e : backend.events) {
    if (e.kind == "step") steps.push_back(e);
  }
  ASSERT_GE(steps.size(), 5u);
  for (size_t i = 1; i < steps.size(); ++i) {
    EXPECT_NEAR(steps[i].stamp_s - steps[i - 1].stamp_s, 0.1, 1e-9);
  }
  // The prediction is ahead of a zero-latency one by v L + a L^2 / 2 > 0.
  const session::VehicleState& late = steps.back().state;
  EXPECT_GT(late.v.x(), 0.5);
  EXPECT_GT(late.p.x(), start.x());
}

TEST(FlightLoopTest, CollisionsAreJudgedOnTheFlownPathNotTheReference) {
  // The reference flies 3 m/s toward a wall and stops dead 0.4 m short of
  // touching it (centre 0.55 m from the wall, radius 0.15 m): the ideal
  // vehicle stops there; the real one cannot brake in time.
  v1::Scenario s = OpenScenario();
  s.set_timeout_s(5.0);
  const Vector3d start = ToEigen(s.start());
  const Vector3d stop = start + Vector3d(3.0, 0.0, 0.0);
  const Eigen::AlignedBox3d wall(Vector3d(stop.x() + 0.55, -5.0, 0.0),
                                 Vector3d(stop.x() + 0.75, 5.0, 3.0));
  const World world = World::FromBoxes(ToEigen(s.bounds()), {wall});
  auto fly = [&](bool ideal) {
    ScriptedBackend backend(
        Parabola(start, Vector3d(3.0, 0.0, 0.0), Vector3d::Zero(), 1.0), -1,
        Hold(start));
    FlightOptions o = Options(30.0);
    o.ideal_loop = ideal;
    absl::StatusOr<TrialResult> r = FlyTrial(s, world, o, 1, backend);
    EXPECT_TRUE(r.ok()) << r.status();
    return r.ok() ? r->metrics : TrialMetrics{};
  };
  const TrialMetrics ideal = fly(true);
  EXPECT_NE(ideal.outcome, Outcome::kCollision) << ideal.detail;
  EXPECT_EQ(ideal.tracking_error_max_m, 0.0);
  const TrialMetrics real = fly(false);
  EXPECT_EQ(real.outcome, Outcome::kCollision) << real.detail;
  EXPECT_GT(real.tracking_error_max_m, 0.1);
}

TEST(FlightLoopTest, LoopSettingsReportTheEffectiveValues) {
  v1::Scenario s = OpenScenario();
  FlightOptions o = Options(30.0);
  v1::LoopSettings real = LoopSettingsFor(s, o);
  EXPECT_EQ(real.loop(), "REALISTIC");
  EXPECT_EQ(real.plan_latency(), "fixed");
  EXPECT_EQ(real.sensor_latency_s(), 0.033);
  EXPECT_EQ(real.plan_latency_s(), 0.010);
  EXPECT_EQ(real.dynamics().position_gain_per_s2(), 16.0);
  EXPECT_EQ(real.depth_noise_quadratic(), 0.0025);
  o.ideal_loop = true;
  v1::LoopSettings ideal = LoopSettingsFor(s, o);
  EXPECT_EQ(ideal.loop(), "IDEAL");
  EXPECT_EQ(ideal.sensor_latency_s(), 0.0);
  EXPECT_EQ(ideal.plan_latency_s(), 0.0);
  EXPECT_FALSE(ideal.has_dynamics());
  EXPECT_FALSE(ideal.known_world());
  o.known_world = true;
  EXPECT_TRUE(LoopSettingsFor(s, o).known_world());
}

// Only a backend that can seed its map flies --known_world; the others say
// so before the flight instead of flying with a map that is not seeded.
TEST(FlightLoopTest, KnownWorldOnABackendThatCannotSeedIsUnimplemented) {
  const v1::Scenario s = OpenScenario();
  const Vector3d start = ToEigen(s.start());
  ScriptedBackend backend(Hold(start), -1, Hold(start));
  FlightOptions o = Options(30.0);
  o.known_world = true;
  absl::StatusOr<TrialResult> r = FlyTrial(s, OpenWorld(s), o, 1, backend);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), absl::StatusCode::kUnimplemented);
  EXPECT_THAT(r.status().message(), HasSubstr("known_world"));
}

// The planner's bounds keep the inflation radius (vehicle radius + safety
// margin) from the floor, the ceiling (capped at the altitude limit) and
// the outer edges, as from every obstacle.
TEST(FlightLoopTest, PlannerBoundsKeepTheInflationRadiusFromTheWorldEdges) {
  v1::Scenario s = OpenScenario();  // bounds -20..20 x, y; 0..3 z
  s.set_vehicle_radius(0.2);
  s.mutable_limits()->set_max_altitude(2.5);
  FlightOptions o = Options(30.0);
  o.safety_margin_m = 0.15;
  const session::SessionConfig c = SessionConfigFor(s, o);
  EXPECT_DOUBLE_EQ(c.map.inflation_radius_m, 0.35);
  EXPECT_TRUE(c.map.bounds_m.min().isApprox(Vector3d(-19.65, -19.65, 0.35)))
      << c.map.bounds_m.min().transpose();
  EXPECT_TRUE(c.map.bounds_m.max().isApprox(Vector3d(19.65, 19.65, 2.15)))
      << c.map.bounds_m.max().transpose();
}

// --partial_weights / --full_weights reach the session's occlusion config;
// unset, the defaults stay.
TEST(FlightLoopTest, ScoreWeightOptionsReachTheSessionConfig) {
  const v1::Scenario s = OpenScenario();
  FlightOptions o = Options(30.0);
  const occlusion::OcclusionConfig defaults;
  session::SessionConfig c = SessionConfigFor(s, o);
  EXPECT_EQ(c.occlusion.full_w_e, defaults.full_w_e);
  EXPECT_EQ(c.occlusion.partial_w_g, defaults.partial_w_g);
  o.partial_weights = std::array<double, 3>{0.1, 0.2, 0.3};
  o.full_weights = std::array<double, 3>{2.0, 0.0, 10.0};
  c = SessionConfigFor(s, o);
  EXPECT_EQ(c.occlusion.partial_w_t, 0.1);
  EXPECT_EQ(c.occlusion.partial_w_g, 0.2);
  EXPECT_EQ(c.occlusion.partial_w_s, 0.3);
  EXPECT_EQ(c.occlusion.full_w_t, 2.0);
  EXPECT_EQ(c.occlusion.full_w_e, 0.0);
  EXPECT_EQ(c.occlusion.full_w_s, 10.0);
}

TEST(FlightLoopTest, LoopFieldsOutOfRangeAreRejectedNamingTheField) {
  struct Case {
    std::string json_tail;
    std::string field;
  };
  const std::string head =
      R"({"bounds": {"min": {"x": 0, "y": 0, "z": 0},
                     "max": {"x": 5, "y": 5, "z": 3}},
          "start": {"x": 1, "y": 1, "z": 1}, "goal": {"x": 4, "y": 4, "z": 1},)";
  for (const Case& c :
       std::vector<Case>{{R"("sensor_latency_s": -0.01})", "sensor_latency_s"},
                         {R"("plan_latency_s": 2.0})", "plan_latency_s"},
                         {R"("dynamics": {"actuator_lag_s": -1}})",
                          "dynamics.actuator_lag_s"},
                         {R"("dynamics": {"accel_limit_factor": 0}})",
                          "dynamics.accel_limit_factor"},
                         {R"("dynamics": {"yaw_rate_max_deg_s": -5}})",
                          "dynamics.yaw_rate_max_deg_s"},
                         {R"("sensor": {"depth_noise_quadratic": -0.1}})",
                          "sensor.depth_noise_quadratic"},
                         {R"("loop": "SOMETIMES"})", "loop"}}) {
    absl::StatusOr<v1::Scenario> s = ParseScenarioJson(head + c.json_tail, "t");
    ASSERT_FALSE(s.ok()) << c.json_tail;
    EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(s.status().message().find(c.field), std::string::npos)
        << s.status();
  }
  absl::StatusOr<v1::Scenario> ideal =
      ParseScenarioJson(head + R"("loop": "IDEAL"})", "t");
  ASSERT_TRUE(ideal.ok()) << ideal.status();
  EXPECT_EQ(ideal->loop(), v1::Scenario::IDEAL);
  absl::StatusOr<v1::Scenario> plain =
      ParseScenarioJson(head + R"("trials": 1})", "t");
  ASSERT_TRUE(plain.ok()) << plain.status();
  EXPECT_EQ(plain->loop(), v1::Scenario::REALISTIC);
  EXPECT_EQ(plain->sensor().depth_noise_std(), 0.005);
}

}  // namespace
}  // namespace blindspot::sim
