#include "core/sim/flight.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <random>

#include "absl/strings/str_format.h"
#include "core/sim/depth_camera.h"
#include "core/sim/report.h"
#include "core/sim/scenario.h"
#include "core/sim/session_backend.h"

namespace blindspot::sim {
namespace {

using Eigen::Vector3d;
constexpr double kDegToRad = M_PI / 180.0;
// Decisions kept in TrialResult::last_decisions.
constexpr int kLastDecisions = 12;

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
  // The planner's bounds are where the vehicle's centre may be: the
  // flyable volume shrunk by the vehicle radius, capped at the altitude
  // limit.
  Eigen::AlignedBox3d bounds = ToEigen(s.bounds());
  bounds.max().z() = std::min(bounds.max().z(), s.limits().max_altitude());
  const Vector3d shrink = Vector3d::Constant(s.vehicle_radius());
  c.map.bounds_m =
      Eigen::AlignedBox3d(bounds.min() + shrink, bounds.max() - shrink);
  c.map.inflation_radius_m = s.vehicle_radius() + options.safety_margin_m;
  c.map.max_range_m = s.sensor().range();
  c.planner.max_speed_mps = s.limits().max_speed();
  c.planner.max_accel_mps2 = s.limits().max_accel();
  c.occlusion.sensor_range_m = s.sensor().range();
  c.occlusion.sensor_hfov_deg = s.sensor().hfov_deg();
  c.occlusion.sensor_vfov_deg = s.sensor().vfov_deg();
  c.occlusion.max_accel_mps2 = s.limits().max_accel();
  c.occlusion.max_altitude_m = s.limits().max_altitude();
  c.goal_tolerance_m = s.goal_tolerance_m();
  return c;
}

namespace {

// The loop of FlyTrial on a created backend.
absl::StatusOr<TrialResult> FlyCreated(const v1::Scenario& scenario,
                                       const World& world,
                                       const FlightOptions& options,
                                       int32_t seed, PlannerBackend& backend) {
  TrialResult result;
  TrialMetrics& m = result.metrics;
  m.seed = seed;
  std::mt19937_64 rng(static_cast<uint64_t>(seed));

  // Start jitter: uniform in a disc of start_jitter_m in x-y.
  Vector3d p = ToEigen(scenario.start());
  {
    std::uniform_real_distribution<double> u(0.0, 1.0);
    const double r = scenario.start_jitter_m() * std::sqrt(u(rng));
    const double a = 2.0 * M_PI * u(rng);
    p += Vector3d(r * std::cos(a), r * std::sin(a), 0.0);
  }
  const Vector3d goal = ToEigen(scenario.goal());
  double yaw = scenario.start_yaw_deg() * kDegToRad;
  Vector3d v = Vector3d::Zero(), a = Vector3d::Zero();

  const DepthCamera camera(
      DepthCamera::Config::FromScenario(scenario.sensor()));
  const double sensor_dt = 1.0 / scenario.sensor().rate_hz();
  const double replan_dt = 1.0 / options.replan_rate_hz;
  const double dt = options.control_dt_s;
  const double radius = scenario.vehicle_radius();
  const double clearance_cap = 10.0;

  auto state_at = [&](double t) {
    session::VehicleState s;
    s.p = p;
    s.v = v;
    s.a = a;
    s.yaw_rad = yaw;
    s.stamp_s = t;
    return s;
  };
  auto sense = [&](double t) -> absl::Status {
    DepthFrameData frame = camera.Render(world, CameraPose(p, yaw), &rng);
    return backend.UpdateMap(frame.View(), frame.T_world_camera, t);
  };
  auto timed_ms = [](auto&& fn) {
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    return std::chrono::duration<double, std::milli>(
               std::chrono::steady_clock::now() - t0)
        .count();
  };
  auto finish = [&](Outcome outcome, double t,
                    std::string detail) -> absl::StatusOr<TrialResult> {
    m.outcome = outcome;
    m.detail = std::move(detail);
    m.flight_time_s = t;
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
        backend.LastDecisions(kLastDecisions);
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

  // t = 0: look, then plan.
  if (absl::Status s = sense(0.0); !s.ok()) return s;
  absl::StatusOr<PlanAttempt> plan;
  m.replan_times_ms.push_back(
      timed_ms([&] { plan = backend.PlanInitial(state_at(0.0), goal); }));
  if (!plan.ok()) return plan.status();
  m.min_clearance_m = world.Distance(p, clearance_cap);
  if (!plan->planner_status.ok()) {
    return finish(Outcome::kPlanningFailure, 0.0,
                  absl::StrFormat("initial plan failed: %s",
                                  plan->planner_status.message()));
  }
  if (backend.active_trajectory() == nullptr) {
    return absl::InternalError(
        "the planner reported a plan but hands out no trajectory");
  }

  double next_sensor = sensor_dt, next_replan = replan_dt, next_trace = 0.0;
  double stuck_since = -1.0;
  int fan_of_active = -1;  // fan the active trajectory's candidates came from
  const int64_t steps =
      static_cast<int64_t>(std::ceil(scenario.timeout_s() / dt));
  for (int64_t k = 1; k <= steps; ++k) {
    const double t = k * dt;
    // Fly: sample the active trajectory (at rest at its end).
    const trajectory::PiecewiseTrajectory& traj = *backend.active_trajectory();
    const double local = t - backend.active_start_stamp_s();
    const Vector3d p_prev = p;
    p = traj.Position(local);
    v = local < traj.Duration() ? traj.Velocity(local) : Vector3d::Zero();
    a = local < traj.Duration() ? traj.Acceleration(local) : Vector3d::Zero();
    if (v.head<2>().norm() > 0.1) yaw = std::atan2(v.y(), v.x());
    m.trajectory_length_m += (p - p_prev).norm();
    const double clearance = world.Distance(p, clearance_cap);
    m.min_clearance_m = std::min(m.min_clearance_m, clearance);
    if (options.record_trace && t >= next_trace - 1e-9) {
      result.trace.path.push_back({t, p, v.norm()});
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
    if (t >= next_sensor - 1e-9) {
      next_sensor += sensor_dt;
      if (absl::Status s = sense(t); !s.ok()) return s;
    }
    if (t >= next_replan - 1e-9) {
      next_replan += replan_dt;
      absl::StatusOr<BackendStep> step;
      const double ms = timed_ms([&] { step = backend.Step(state_at(t)); });
      if (!step.ok()) return step.status();
      if (backend.active_trajectory() == nullptr) {
        return absl::InternalError("the planner's step left no trajectory");
      }
      if (Planned(*step)) m.replan_times_ms.push_back(ms);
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
