#include "core/sim/flight.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <deque>
#include <optional>
#include <random>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/sim/depth_camera.h"
#include "core/sim/report.h"
#include "core/sim/scenario.h"
#include "core/sim/session_backend.h"
#include "core/sim/vehicle_model.h"

namespace blindspot::sim {
namespace {

using Eigen::Vector3d;
constexpr double kDegToRad = M_PI / 180.0;

const char* const kOutcomeNames[] = {"SUCCESS", "COLLISION", "TIMEOUT",
                                     "PLANNING_FAILURE"};

bool Planned(const BackendStep& step) {
  for (const session::DecisionRecord& d : step.decisions) {
    switch (d.kind) {
      case session::DecisionKind::kReplanCollision:
      case session::DecisionKind::kReplanPeriodic:
      case session::DecisionKind::kReplanFallback:
      case session::DecisionKind::kCandidatesCreated:
      case session::DecisionKind::kSwitch:
      case session::DecisionKind::kEmergencyStop:
        return true;
      default:
        break;
    }
  }
  return false;
}

FanSnapshot Snapshot(const occlusion::CandidateSet& set, double stamp) {
  FanSnapshot fan;
  fan.stamp_s = stamp;
  fan.occlusion_class = set.created_for;
  fan.p_e = set.p_e;
  fan.p_unk = set.p_unk;
  fan.v_exp = set.v_exp;
  const occlusion::Candidate* best = set.Best();
  for (size_t k = 0; k < set.candidates.size(); ++k) {
    const occlusion::Candidate& c = set.candidates[k];
    std::vector<Vector3d> path;
    const int n = std::max(1, static_cast<int>(std::ceil(c.duration_s / 0.05)));
    for (int i = 0; i <= n; ++i) {
      path.push_back(c.polynomial.Position(c.duration_s * i / n));
    }
    fan.paths.push_back(std::move(path));
    fan.states.push_back(c.state);
    if (&c == best) fan.best = static_cast<int>(k);
  }
  return fan;
}

}  // namespace

const char* OutcomeName(Outcome outcome) {
  return kOutcomeNames[static_cast<int>(outcome)];
}

session::SessionConfig SessionConfigFor(const v1::Scenario& s,
                                        const FlightOptions& options) {
  session::SessionConfig c;
  c.mode = options.mode;
  c.initial_planner = options.initial_planner;
  // The planner's bounds are where the vehicle's centre may be: the
  // flyable volume (capped at the altitude limit) shrunk by the inflation
  // radius, vehicle radius + safety margin, so the floor, the ceiling and
  // the edges of the world keep the margin every obstacle keeps
  // (docs/ALGORITHM-NOTES.md, "Bounds keep the safety margin").
  Eigen::AlignedBox3d bounds = ToEigen(s.bounds());
  bounds.max().z() = std::min(bounds.max().z(), s.limits().max_altitude());
  c.map.inflation_radius_m = s.vehicle_radius() + options.safety_margin_m;
  const Vector3d shrink = Vector3d::Constant(c.map.inflation_radius_m);
  c.map.bounds_m =
      Eigen::AlignedBox3d(bounds.min() + shrink, bounds.max() - shrink);
  c.map.max_range_m = s.sensor().range();
  // The camera's noise model sets the projective integration's band.
  c.map.depth_noise_std_m = s.sensor().depth_noise_std();
  c.map.depth_noise_quadratic_per_m = s.sensor().depth_noise_quadratic();
  c.planner.max_speed_mps = s.limits().max_speed();
  c.planner.max_accel_mps2 = s.limits().max_accel();
  c.occlusion.sensor_range_m = s.sensor().range();
  c.occlusion.sensor_hfov_deg = s.sensor().hfov_deg();
  c.occlusion.sensor_vfov_deg = s.sensor().vfov_deg();
  c.occlusion.max_accel_mps2 = s.limits().max_accel();
  c.occlusion.max_speed_mps = s.limits().max_speed();
  c.occlusion.max_altitude_m = s.limits().max_altitude();
  c.goal_tolerance_m = s.goal_tolerance_m();
  // Blind motion (docs/ALGORITHM-NOTES.md) with the vehicle's own yaw rate
  // and the loop's sensing delay; the IDEAL loop's camera turns with the
  // direction of flight at once, so nothing is ever behind it.
  const bool ideal = options.ideal_loop || s.loop() == v1::Scenario::IDEAL;
  c.blind_motion.enabled = !ideal;
  c.blind_motion.yaw_rate_max_deg_s = s.dynamics().yaw_rate_max_deg_s();
  c.blind_motion.perception_delay_s = s.sensor_latency_s();
  if (options.depth_integration) {
    c.map.depth_integration = *options.depth_integration;
  }
  if (options.partial_weights) {
    c.occlusion.partial_w_t = (*options.partial_weights)[0];
    c.occlusion.partial_w_g = (*options.partial_weights)[1];
    c.occlusion.partial_w_s = (*options.partial_weights)[2];
  }
  if (options.full_weights) {
    c.occlusion.full_w_t = (*options.full_weights)[0];
    c.occlusion.full_w_e = (*options.full_weights)[1];
    c.occlusion.full_w_s = (*options.full_weights)[2];
  }
  return c;
}

v1::LoopSettings LoopSettingsFor(const v1::Scenario& s,
                                 const FlightOptions& options) {
  v1::LoopSettings out;
  const bool ideal = options.ideal_loop || s.loop() == v1::Scenario::IDEAL;
  out.set_loop(ideal ? "IDEAL" : "REALISTIC");
  out.set_plan_latency(!ideal && options.measured_plan_latency ? "measured"
                                                               : "fixed");
  out.set_sensor_latency_s(ideal ? 0.0 : s.sensor_latency_s());
  out.set_plan_latency_s(ideal ? 0.0 : s.plan_latency_s());
  out.set_control_rate_hz(1.0 / options.control_dt_s);
  out.set_replan_rate_hz(options.replan_rate_hz);
  out.set_depth_noise_std(s.sensor().depth_noise_std());
  out.set_depth_noise_quadratic(s.sensor().depth_noise_quadratic());
  if (!ideal) *out.mutable_dynamics() = s.dynamics();
  out.set_known_world(options.known_world);
  return out;
}

namespace {

// The loop's settings, resolved once per trial.
struct LoopParams {
  bool ideal = false;
  bool measured_plan_latency = false;
  double sensor_latency_s = 0.0;
  double plan_latency_s = 0.0;
  VehicleModel::Config model;
};

LoopParams ResolveLoop(const v1::Scenario& s, const FlightOptions& options) {
  LoopParams lp;
  lp.ideal = options.ideal_loop || s.loop() == v1::Scenario::IDEAL;
  lp.model.ideal = lp.ideal;
  if (lp.ideal) return lp;
  lp.measured_plan_latency = options.measured_plan_latency;
  lp.sensor_latency_s = s.sensor_latency_s();
  lp.plan_latency_s = s.plan_latency_s();
  const v1::VehicleDynamics& d = s.dynamics();
  lp.model.position_gain_per_s2 = d.position_gain_per_s2();
  lp.model.velocity_gain_per_s = d.velocity_gain_per_s();
  lp.model.actuator_lag_s = d.actuator_lag_s();
  lp.model.accel_limit_mps2 = d.accel_limit_factor() * s.limits().max_accel();
  lp.model.yaw_rate_max_rad_s = d.yaw_rate_max_deg_s() * kDegToRad;
  lp.model.yaw_lookahead_s = d.yaw_lookahead_s();
  return lp;
}

// The trajectory the vehicle is flying: a copy of what the planner handed
// out, adopted when the plan takes effect. Before the first plan the
// vehicle holds its start position.
struct Reference {
  std::optional<trajectory::PiecewiseTrajectory> traj;
  double start_stamp_s = 0.0;
  Vector3d hold = Vector3d::Zero();

  ReferenceSample At(double t) const {
    ReferenceSample r;
    if (!traj) {
      r.p = hold;
      return r;
    }
    const double local = t - start_stamp_s;
    r.p = traj->Position(local);
    if (local < traj->Duration()) {
      r.v = traj->Velocity(local);
      r.a = traj->Acceleration(local);
    }
    return r;
  }
  // The aim of the yaw: the reference `lookahead_s` ahead, or its end.
  Vector3d Aim(double t, double lookahead_s) const {
    if (!traj) return hold;
    const double local = t - start_stamp_s;
    return traj->Position(std::min(local + lookahead_s, traj->Duration()));
  }
};

// The first control step at or after t (a small tolerance keeps a time
// that is a whole number of steps on its step).
double OnGrid(double t, double dt) { return std::ceil(t / dt - 1e-6) * dt; }

// The loop of FlyTrial on a created backend.
absl::StatusOr<TrialResult> FlyCreated(const v1::Scenario& scenario,
                                       const World& world,
                                       const FlightOptions& options,
                                       int32_t seed, PlannerBackend& backend) {
  TrialResult result;
  TrialMetrics& m = result.metrics;
  m.seed = seed;
  if (options.known_world) {
    if (absl::Status s = backend.SeedKnownWorld(world); !s.ok()) return s;
  }
  std::mt19937_64 rng(static_cast<uint64_t>(seed));
  const LoopParams lp = ResolveLoop(scenario, options);

  // Start jitter: uniform in a disc of start_jitter_m in x-y.
  Vector3d start = ToEigen(scenario.start());
  {
    std::uniform_real_distribution<double> u(0.0, 1.0);
    const double r = scenario.start_jitter_m() * std::sqrt(u(rng));
    const double a = 2.0 * M_PI * u(rng);
    start += Vector3d(r * std::cos(a), r * std::sin(a), 0.0);
  }
  const Vector3d goal = ToEigen(scenario.goal());
  VehicleModelState start_state;
  start_state.p = start;
  start_state.yaw_rad = scenario.start_yaw_deg() * kDegToRad;
  VehicleModel vehicle(lp.model, start_state);
  const VehicleModelState& x = vehicle.state();

  const DepthCamera camera(
      DepthCamera::Config::FromScenario(scenario.sensor()));
  const double sensor_dt = 1.0 / scenario.sensor().rate_hz();
  const double replan_dt = 1.0 / options.replan_rate_hz;
  const double dt = options.control_dt_s;
  const double radius = scenario.vehicle_radius();
  const double clearance_cap = 10.0;

  // The state the planner is told about, predicted `ahead_s` from now
  // (constant acceleration), stamped now + ahead_s.
  auto state_at = [&](double t, double ahead_s) {
    session::VehicleState s;
    s.p = x.p + x.v * ahead_s + 0.5 * x.a * ahead_s * ahead_s;
    s.v = x.v + x.a * ahead_s;
    s.a = x.a;
    s.yaw_rad = x.yaw_rad;
    s.stamp_s = t + ahead_s;
    return s;
  };
  // Frames rendered and not yet fused: they reach the map at deliver_s
  // with their render stamp.
  struct InFlightFrame {
    double deliver_s;
    double stamp_s;
    DepthFrameData frame;
  };
  std::deque<InFlightFrame> in_flight;
  auto deliver_due = [&](double t) -> absl::Status {
    while (!in_flight.empty() && in_flight.front().deliver_s <= t + 1e-9) {
      const InFlightFrame& f = in_flight.front();
      if (absl::Status s = backend.UpdateMap(f.frame.View(),
                                             f.frame.T_world_camera, f.stamp_s);
          !s.ok()) {
        return s;
      }
      in_flight.pop_front();
    }
    return absl::OkStatus();
  };
  auto sense = [&](double t) -> absl::Status {
    in_flight.push_back(
        {OnGrid(t + lp.sensor_latency_s, dt), t,
         camera.Render(world, CameraPose(x.p, x.yaw_rad), &rng)});
    return deliver_due(t);
  };
  auto timed_ms = [](auto&& fn) {
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    return std::chrono::duration<double, std::milli>(
               std::chrono::steady_clock::now() - t0)
        .count();
  };
  // A plan asked for at t with compute time `ms` takes effect then.
  auto effect_time = [&](double t, double ms) {
    double latency = lp.plan_latency_s;
    if (lp.measured_plan_latency) latency = std::max(latency, ms * 1e-3);
    return OnGrid(t + latency, dt);
  };
  Reference flown;
  flown.hold = start;
  // The planner's newest trajectory, until it takes effect.
  std::optional<Reference> pending;
  double pending_effect_s = 0.0;
  auto take_plan = [&](double effect_s) {
    pending = Reference{*backend.active_trajectory(),
                        backend.active_start_stamp_s(), start};
    pending_effect_s = effect_s;
  };
  auto adopt_due = [&](double t) {
    if (pending && pending_effect_s <= t + 1e-9) {
      flown = *std::move(pending);
      pending.reset();
    }
  };
  double tracking_sum = 0.0;
  int64_t tracking_samples = 0;
  auto finish = [&](Outcome outcome, double t,
                    std::string detail) -> absl::StatusOr<TrialResult> {
    m.outcome = outcome;
    m.detail = std::move(detail);
    m.flight_time_s = t;
    m.tracking_error_mean_m =
        tracking_samples > 0 ? tracking_sum / tracking_samples : 0.0;
    absl::StatusOr<session::SessionCounters> c = backend.Counters();
    if (!c.ok()) return c.status();
    m.replans = c->replans;
    m.switches = c->switches;
    m.partial_occlusions = c->partial_occlusions;
    m.full_occlusions = c->full_occlusions;
    m.emergency_stops = c->emergency_stops;
    m.cannot_stop_before_unknown = c->cannot_stop_before_unknown;
    std::tie(m.replan_time_ms_mean, m.replan_time_ms_std) =
        MeanAndSampleStd(m.replan_times_ms);
    absl::StatusOr<std::vector<session::DecisionRecord>> last =
        backend.LastDecisions(options.last_decisions);
    if (!last.ok()) return last.status();
    for (const session::DecisionRecord& d : *last) {
      result.last_decisions.push_back(
          absl::StrFormat("%7.2f s  %-18s %s", d.stamp_s,
                          session::DecisionKindName(d.kind), d.detail));
    }
    if (options.record_trace) {
      absl::StatusOr<MapSlice> slice =
          backend.KnownMapSlice(ToEigen(scenario.start()).z());
      if (!slice.ok()) return slice.status();
      result.trace.known_map = *std::move(slice);
    }
    return std::move(result);
  };

  // t = 0: the vehicle hovers at the start with its camera on, so the view
  // from there is in the map before it plans; the initial plan is asked for
  // now, from the state predicted for when it takes effect.
  if (absl::Status s = backend.UpdateMap(
          camera.Render(world, CameraPose(x.p, x.yaw_rad), &rng).View(),
          CameraPose(x.p, x.yaw_rad), 0.0);
      !s.ok()) {
    return s;
  }
  absl::StatusOr<PlanAttempt> plan;
  const double initial_ms = timed_ms([&] {
    plan = backend.PlanInitial(state_at(0.0, lp.plan_latency_s), goal);
  });
  m.replan_times_ms.push_back(initial_ms);
  if (!plan.ok()) return plan.status();
  m.min_clearance_m = world.Distance(x.p, clearance_cap);
  if (!plan->planner_status.ok()) {
    return finish(Outcome::kPlanningFailure, 0.0,
                  absl::StrFormat("initial plan failed: %s",
                                  plan->planner_status.message()));
  }
  if (backend.active_trajectory() == nullptr) {
    return absl::InternalError(
        "the planner reported a plan but hands out no trajectory");
  }
  take_plan(effect_time(0.0, initial_ms));
  adopt_due(0.0);

  double next_sensor = sensor_dt, next_replan = replan_dt, next_trace = 0.0;
  double stuck_since = -1.0;
  int fan_of_active = -1;  // fan the active trajectory's candidates came from
  const int64_t steps =
      static_cast<int64_t>(std::ceil(scenario.timeout_s() / dt));
  for (int64_t k = 1; k <= steps; ++k) {
    const double t = k * dt;
    // Fly one control step toward the reference in effect.
    const Vector3d p_prev = x.p;
    vehicle.Step(dt, flown.At(t - dt), flown.At(t),
                 flown.Aim(t - dt, lp.model.yaw_lookahead_s));
    const Vector3d& p = x.p;
    const double tracking_error = (p - flown.At(t).p).norm();
    tracking_sum += tracking_error;
    ++tracking_samples;
    m.tracking_error_max_m = std::max(m.tracking_error_max_m, tracking_error);
    m.trajectory_length_m += (p - p_prev).norm();
    const double clearance = world.Distance(p, clearance_cap);
    m.min_clearance_m = std::min(m.min_clearance_m, clearance);
    if (options.record_trace && t >= next_trace - 1e-9) {
      result.trace.path.push_back({t, p, x.v.norm()});
      next_trace += options.trace_dt_s;
    }
    if (clearance < radius) {
      return finish(Outcome::kCollision, t,
                    absl::StrFormat("touched an obstacle at (%.2f, %.2f, %.2f)",
                                    p.x(), p.y(), p.z()));
    }
    // The bounds are the flyable volume: floor, ceiling and outer walls.
    if (world.bounds().exteriorDistance(p) > 0.0 ||
        (p - world.bounds().min()).minCoeff() < radius ||
        (world.bounds().max() - p).minCoeff() < radius) {
      return finish(
          Outcome::kCollision, t,
          absl::StrFormat("left the flyable bounds at (%.2f, %.2f, %.2f)",
                          p.x(), p.y(), p.z()));
    }
    if ((p - goal).norm() <= scenario.goal_tolerance_m()) {
      return finish(Outcome::kSuccess, t, "within goal tolerance");
    }
    // A plan asked for earlier takes effect now.
    adopt_due(t);
    if (absl::Status s = deliver_due(t); !s.ok()) return s;
    if (t >= next_sensor - 1e-9) {
      next_sensor += sensor_dt;
      if (absl::Status s = sense(t); !s.ok()) return s;
    }
    // A cycle is due, and the planner is not still computing the last one.
    if (t >= next_replan - 1e-9 && !pending) {
      next_replan += replan_dt;
      absl::StatusOr<BackendStep> step;
      const double ms = timed_ms(
          [&] { step = backend.Step(state_at(t, lp.plan_latency_s)); });
      if (!step.ok()) return step.status();
      if (backend.active_trajectory() == nullptr) {
        return absl::InternalError("the planner's step left no trajectory");
      }
      if (Planned(*step)) m.replan_times_ms.push_back(ms);
      take_plan(effect_time(t, ms));
      adopt_due(t);
      if (options.record_trace) {
        for (const session::DecisionRecord& d : step->decisions) {
          if (d.kind == session::DecisionKind::kCandidatesCreated &&
              step->created_candidates) {
            result.trace.fans.push_back(Snapshot(*step->created_candidates, t));
            fan_of_active = static_cast<int>(result.trace.fans.size()) - 1;
          }
          if (d.kind == session::DecisionKind::kSwitch && fan_of_active >= 0 &&
              step->switched_candidate_index) {
            result.trace.fans[fan_of_active].chosen =
                *step->switched_candidate_index;
          }
        }
      }
      // Stopped at the end of the trajectory short of the goal.
      const double end = backend.active_start_stamp_s() +
                         backend.active_trajectory()->Duration();
      if (t >= end) {
        if (stuck_since < 0.0) stuck_since = t;
        if (t - stuck_since >= options.stuck_timeout_s) {
          return finish(Outcome::kPlanningFailure, t,
                        absl::StrFormat("stopped %.1f s short of the goal "
                                        "with no trajectory to fly",
                                        t - stuck_since));
        }
      } else {
        stuck_since = -1.0;
      }
    }
  }
  return finish(
      Outcome::kTimeout, scenario.timeout_s(),
      absl::StrFormat("%.0f s of simulated time passed", scenario.timeout_s()));
}

}  // namespace

absl::StatusOr<TrialResult> FlyTrial(const v1::Scenario& scenario,
                                     const World& world,
                                     const FlightOptions& options, int32_t seed,
                                     PlannerBackend& backend) {
  if (!(options.replan_rate_hz > 0.0) || !(options.control_dt_s > 0.0) ||
      !(options.trace_dt_s > 0.0) || !(options.stuck_timeout_s > 0.0)) {
    return absl::InvalidArgumentError(
        "replan_rate_hz, control_dt_s, trace_dt_s and stuck_timeout_s must be "
        "> 0");
  }
  if (absl::Status s =
          VehicleModel::Validate(ResolveLoop(scenario, options).model);
      !s.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("scenario dynamics: ", s.message()));
  }
  if (absl::Status s = backend.Create(SessionConfigFor(scenario, options));
      !s.ok()) {
    return s;
  }
  absl::StatusOr<TrialResult> result =
      FlyCreated(scenario, world, options, seed, backend);
  // Release the vehicle whatever happened; a failure to release matters
  // only when the trial itself went through.
  const absl::Status closed = backend.Close();
  if (result.ok() && !closed.ok()) return closed;
  return result;
}

absl::StatusOr<TrialResult> FlyTrial(const v1::Scenario& scenario,
                                     const World& world,
                                     const FlightOptions& options,
                                     int32_t seed) {
  SessionBackend backend;
  return FlyTrial(scenario, world, options, seed, backend);
}

}  // namespace blindspot::sim
