// RecordedFlight: one vehicle's flight of a scenario, flown ahead of time
// in-process so that a load run only sends. The simulator's own flight loop
// flies it (sim::FlyTrial with the in-process planner, sim::SessionBackend,
// behind a recording decorator), on the scenario's world, with the load's
// rates: the camera renders at map_hz and the planner cycles at step_hz, on
// the loop's 10 ms control grid (a frame or state due at k / rate is sent at
// the first control step at or after it; a frame and a state at the same
// step: the frame first). The loop is the IDEAL one whatever the scenario
// says: a load schedule sends every call at its stamp, in stamp order,
// which the REALISTIC loop's late frames (fused after later states) would
// break. Frames and states are kept in their wire form (blindspot.v1), so
// the clouds and maps a server sees under load look like a real flight,
// and a server given the same calls in order reproduces the recorded plan
// bit for bit (the pose goes through the wire round trip and the depth is
// quantised to the wire's millimetres before the in-process planner sees
// it).
//
// The flight ends as sim::FlyTrial's does: at the goal (SUCCESS), when the
// vehicle touches an obstacle or leaves the flyable bounds (COLLISION),
// when it has stood at the end of its trajectory for stuck_timeout_s
// (PLANNING_FAILURE), or at max_flight_s (TIMEOUT). A failed initial plan
// is an error (the flight is useless for load).
//
// Usage:
//   RecordOptions options;
//   options.step_hz = 10;
//   options.map_hz = 15;
//   absl::StatusOr<RecordedFlight> flight =
//       RecordFlight(scenario, world, options, /*seed=*/1);
//   flight->frames[3].image  // v1::DepthImage at flight->frames[3].t_s
//
// Cost: one in-process flight (about 0.1-0.5 s of CPU for the partial
// routes); memory 2 bytes per pixel per frame (38 KB at 160x120).
//
// Thread safety: RecordFlight is reentrant; a RecordedFlight is immutable
// once made and may be read from any thread.
#ifndef BLINDSPOT_CLIENT_LOAD_RECORDED_FLIGHT_H_
#define BLINDSPOT_CLIENT_LOAD_RECORDED_FLIGHT_H_

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "blindspot/sim/v1/scenario.pb.h"
#include "blindspot/v1/types.pb.h"
#include "core/session/vehicle_session.h"
#include "core/sim/world.h"

namespace blindspot::load {

struct RecordOptions {
  session::PlannerMode mode = session::PlannerMode::kFramework;
  // The vehicles' map depth integration when set; else the map's default.
  std::optional<map::DepthIntegration> depth_integration;
  // The initial planner the vehicles fly: the server's default (GUIDED),
  // as blindspot-sim's --initial_planner default.
  session::InitialPlannerKind initial_planner =
      session::InitialPlannerKind::kGuided;
  double step_hz = 10.0;  // planner cycles (states) per simulated second
  double map_hz = 15.0;   // depth frames per simulated second
  // Depth image size; 0 keeps the scenario's sensor.width / height.
  int depth_width = 0;
  int depth_height = 0;
  // Wire encoding of the frames: uint16 millimetres (what depth cameras
  // send) or float32 metres.
  bool depth_uint16_mm = true;
  double stuck_timeout_s = 3.0;
  // 0: the scenario's timeout_s.
  double max_flight_s = 0.0;
};

struct RecordedFrame {
  double t_s = 0.0;  // flight time: frame k at k / map_hz
  ::blindspot::v1::DepthImage image;
};

struct RecordedState {
  double t_s = 0.0;  // flight time: state j at j / step_hz
  // stamp_s = t_s; the load generator restamps it on the vehicle's clock.
  ::blindspot::v1::VehicleState state;
};

struct RecordedFlight {
  int32_t seed = 0;
  // "SUCCESS", "COLLISION", "TIMEOUT" or "PLANNING_FAILURE".
  std::string outcome;
  double end_t_s = 0.0;  // the last frame's or state's time
  // The vehicle's configuration (server::ToProto of SessionConfigFor).
  ::blindspot::v1::VehicleConfig config;
  ::blindspot::v1::Vec3 goal_m;
  // frames[0] and states[0] are at t = 0: the first look and the state of
  // the initial plan.
  std::vector<RecordedFrame> frames;
  std::vector<RecordedState> states;
  // What the in-process planner did (for comparisons with a server).
  session::SessionCounters counters;
  // CPU time of the recording thread in each in-process map update and
  // planner cycle (CLOCK_THREAD_CPUTIME_ID, so other processes do not
  // inflate it): what each call intrinsically costs on this machine,
  // without transport, queueing or contention. map_cpu_ms[k] is frame k's
  // update (frame 0 included), step_cpu_ms[j - 1] state j's Step.
  std::vector<double> map_cpu_ms;
  std::vector<double> step_cpu_ms;
};

// Flies trial `seed` of `scenario` (start jitter and depth noise drawn from
// the seed as in sim::FlyTrial) and records it. InvalidArgument for rates
// that are not finite and > 0, or a depth size outside [1, 4096];
// FailedPrecondition naming the planner's error when the initial plan
// fails.
absl::StatusOr<RecordedFlight> RecordFlight(const sim::v1::Scenario& scenario,
                                            const sim::World& world,
                                            const RecordOptions& options,
                                            int32_t seed);

}  // namespace blindspot::load

#endif  // BLINDSPOT_CLIENT_LOAD_RECORDED_FLIGHT_H_
