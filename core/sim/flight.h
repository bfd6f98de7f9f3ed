// The closed-loop flight of one trial on simulated time (docs/SCENARIOS.md,
// "The flight loop"): the vehicle (core/sim/vehicle_model.h) tracks the
// trajectory the planner hands out, the occluding depth camera renders at
// the sensor rate and its frames reach the planner's map sensor_latency_s
// later exactly as a client would send them, the planner cycle runs at the
// replanning rate and each plan takes effect plan_latency_s after it was
// asked for, from the state predicted for then; the trial ends with
// SUCCESS, COLLISION, TIMEOUT or PLANNING_FAILURE. The scenario's
// `loop: IDEAL` (or FlightOptions::ideal_loop) flies the perfect loop: no
// delays, the vehicle exactly on its reference.
//
// Every event happens on the control grid (control_dt_s): a delay ends at
// the first control step at or after it.
//
// The planner is reached through PlannerBackend (core/sim/planner_backend.h),
// so the same loop flies the in-process session (SessionBackend) or a
// remote server (RemoteBackend, client/sim_backend.h), with the same result
// for the same scenario, planner and seed.
//
// Usage:
//   FlightOptions options;
//   options.mode = session::PlannerMode::kFramework;
//   absl::StatusOr<TrialResult> r =
//       FlyTrial(scenario, world, options, /*seed=*/1);  // in-process
//   RemoteBackend remote(client, vehicle_id);
//   r = FlyTrial(scenario, world, options, /*seed=*/1, remote);
#ifndef BLINDSPOT_CORE_SIM_FLIGHT_H_
#define BLINDSPOT_CORE_SIM_FLIGHT_H_

#include <array>
#include <cstdint>
#include <optional>

#include "absl/status/statusor.h"
#include "blindspot/sim/v1/scenario.pb.h"
#include "core/session/vehicle_session.h"
#include "core/sim/planner_backend.h"
#include "core/sim/trial.h"
#include "core/sim/world.h"

namespace blindspot::sim {

struct FlightOptions {
  session::PlannerMode mode = session::PlannerMode::kFramework;
  // The initial planner under the mode (the conservative mode always plans
  // with kGuided).
  session::InitialPlannerKind initial_planner =
      session::InitialPlannerKind::kEgo;
  // Planner cycles (Step) per simulated second.
  double replan_rate_hz = 30.0;
  // Vehicle state sampling and collision checking step, simulated seconds.
  double control_dt_s = 0.01;
  // Added to the vehicle radius for the planner's map inflation, metres.
  double safety_margin_m = 0.1;
  // The trial is a PLANNING_FAILURE when the vehicle has been at the end of
  // its trajectory, short of the goal, this long (simulated seconds).
  double stuck_timeout_s = 3.0;
  // Step between recorded path samples, simulated seconds.
  double trace_dt_s = 0.05;
  // Record the plot trace (path, fans, known map).
  bool record_trace = true;
  // Fly the IDEAL loop whatever the scenario says (--ideal).
  bool ideal_loop = false;
  // Seed the planner's map with the world's truth before the flight
  // (--known_world; SeedMapWithWorld): nothing is hidden, so the flight is
  // the bound of what foresight of the hidden space could give the planner.
  // The frames are fused as usual. In-process planner only.
  bool known_world = false;
  // REALISTIC loop: each plan takes effect after the cycle's measured
  // compute time (at least the scenario's plan_latency_s, which the
  // request's predicted state is for) instead of after plan_latency_s
  // (--plan_latency=measured). Such runs are not repeatable bit for bit.
  bool measured_plan_latency = false;
  // Decisions kept in TrialResult::last_decisions (the newest; at most the
  // session's history_limit).
  int last_decisions = 12;
  // The candidate score weights when set (w_t, w_g, w_s of eq. 11 and
  // w_t, w_e, w_s of eq. 14); else OcclusionConfig's defaults.
  std::optional<std::array<double, 3>> partial_weights;
  std::optional<std::array<double, 3>> full_weights;
  // The map's depth integration when set (--depth_integration); else the
  // map's default.
  std::optional<map::DepthIntegration> depth_integration;
};

// The loop a trial of `scenario` flies with `options` (effective values:
// the IDEAL loop has no delays and no dynamics), as the report states it.
v1::LoopSettings LoopSettingsFor(const v1::Scenario& scenario,
                                 const FlightOptions& options);

// The session configuration a scenario implies: limits, sensor, vehicle
// radius + safety margin, bounds capped at the altitude limit.
session::SessionConfig SessionConfigFor(const v1::Scenario& scenario,
                                        const FlightOptions& options);

// Flies trial `seed` (start jitter and depth noise drawn from it) with the
// in-process planner (a SessionBackend). InvalidArgument when the scenario
// or options are inconsistent.
absl::StatusOr<TrialResult> FlyTrial(const v1::Scenario& scenario,
                                     const World& world,
                                     const FlightOptions& options,
                                     int32_t seed);

// The same trial through `backend`, which must be fresh: the loop calls
// Create(SessionConfigFor(scenario, options)) first and Close() last
// (also when the trial fails). A status of the backend ends the trial with
// that status; a failed Close only when the trial itself went through.
absl::StatusOr<TrialResult> FlyTrial(const v1::Scenario& scenario,
                                     const World& world,
                                     const FlightOptions& options, int32_t seed,
                                     PlannerBackend& backend);

}  // namespace blindspot::sim

#endif  // BLINDSPOT_CORE_SIM_FLIGHT_H_
