#include "client/load/recorded_flight.h"

#include <time.h>

#include <algorithm>
#include <cmath>
#include <optional>
#include <random>
#include <utility>

#include "absl/strings/str_cat.h"
#include "core/sim/depth_camera.h"
#include "core/sim/flight.h"
#include "core/sim/scenario.h"
#include "core/sim/session_backend.h"
#include "server/convert.h"

namespace blindspot::load {
namespace {

using Eigen::Vector3d;
constexpr double kDegToRad = M_PI / 180.0;
// Events closer than this are simultaneous (k / map_hz vs j / step_hz).
constexpr double kSameTimeS = 1e-9;
constexpr int kMaxDepthSide = 4096;
// Collision and goal checks between events (sim::FlightOptions' default).
constexpr double kControlDtS = 0.01;

bool PositiveFinite(double x) { return std::isfinite(x) && x > 0.0; }

// CPU time of the calling thread, milliseconds.
double ThreadCpuMs() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

// The frame in its wire form, and the view the in-process planner fuses
// (the same values the server will decode).
struct WireFrame {
  std::vector<uint16_t> depth_mm;
  std::vector<float> depth_m;
  map::DepthImageView view;
};

WireFrame Quantize(const sim::DepthFrameData& frame, bool uint16_mm) {
  WireFrame out;
  out.view.intrinsics = frame.intrinsics;
  if (uint16_mm) {
    out.depth_mm.resize(frame.depth_m.size());
    for (size_t i = 0; i < frame.depth_m.size(); ++i) {
      const float d = frame.depth_m[i];
      if (!(d > 0.0f) || !std::isfinite(d)) {
        out.depth_mm[i] = 0;  // no return
        continue;
      }
      const long mm = std::lround(static_cast<double>(d) * 1000.0);
      out.depth_mm[i] = static_cast<uint16_t>(std::clamp<long>(mm, 1, 65535));
    }
    out.view.depth_mm = out.depth_mm.data();
  } else {
    out.depth_m = frame.depth_m;
    out.view.depth_m = out.depth_m.data();
  }
  return out;
}

}  // namespace

absl::StatusOr<RecordedFlight> RecordFlight(const sim::v1::Scenario& scenario,
                                            const sim::World& world,
                                            const RecordOptions& options,
                                            int32_t seed) {
  if (!PositiveFinite(options.step_hz) || !PositiveFinite(options.map_hz)) {
    return absl::InvalidArgumentError(
        "step_hz and map_hz must be finite and > 0");
  }
  if (!PositiveFinite(options.stuck_timeout_s) ||
      !(options.max_flight_s >= 0.0)) {
    return absl::InvalidArgumentError(
        "stuck_timeout_s must be > 0 and max_flight_s >= 0");
  }
  sim::v1::Sensor sensor = scenario.sensor();
  if (options.depth_width != 0 || options.depth_height != 0) {
    if (options.depth_width < 1 || options.depth_width > kMaxDepthSide ||
        options.depth_height < 1 || options.depth_height > kMaxDepthSide) {
      return absl::InvalidArgumentError(absl::StrCat(
          "depth size ", options.depth_width, "x", options.depth_height,
          " must be within 1x1 .. ", kMaxDepthSide, "x", kMaxDepthSide));
    }
    sensor.set_width(options.depth_width);
    sensor.set_height(options.depth_height);
  }

  sim::FlightOptions flight_options;
  flight_options.mode = options.mode;
  flight_options.replan_rate_hz = options.step_hz;
  const session::SessionConfig config =
      sim::SessionConfigFor(scenario, flight_options);
  sim::SessionBackend backend;
  if (absl::Status s = backend.Create(config); !s.ok()) return s;

  RecordedFlight out;
  out.seed = seed;
  out.config = server::ToProto(config);
  out.goal_m = server::ToProto(sim::ToEigen(scenario.goal()));

  std::mt19937_64 rng(static_cast<uint64_t>(seed));
  Vector3d p = sim::ToEigen(scenario.start());
  {
    std::uniform_real_distribution<double> u(0.0, 1.0);
    const double r = scenario.start_jitter_m() * std::sqrt(u(rng));
    const double a = 2.0 * M_PI * u(rng);
    p += Vector3d(r * std::cos(a), r * std::sin(a), 0.0);
  }
  const Vector3d goal = sim::ToEigen(scenario.goal());
  double yaw = scenario.start_yaw_deg() * kDegToRad;
  Vector3d v = Vector3d::Zero(), a = Vector3d::Zero();
  const sim::DepthCamera camera(sim::DepthCamera::Config::FromScenario(sensor));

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
    const sim::DepthFrameData frame =
        camera.Render(world, sim::CameraPose(p, yaw), &rng);
    const WireFrame wire = Quantize(frame, options.depth_uint16_mm);
    const double cpu0 = ThreadCpuMs();
    if (absl::Status s = backend.UpdateMap(wire.view, frame.T_world_camera, t);
        !s.ok()) {
      return s;
    }
    out.map_cpu_ms.push_back(ThreadCpuMs() - cpu0);
    out.frames.push_back({t, server::ToProto(wire.view, frame.T_world_camera)});
    return absl::OkStatus();
  };

  if (absl::Status s = sense(0.0); !s.ok()) return s;
  absl::StatusOr<sim::PlanAttempt> plan =
      backend.PlanInitial(state_at(0.0), goal);
  if (!plan.ok()) return plan.status();
  if (!plan->planner_status.ok()) {
    return absl::FailedPreconditionError(
        absl::StrCat("the initial plan of ", scenario.name(), " seed ", seed,
                     " failed: ", plan->planner_status.message()));
  }
  out.states.push_back({0.0, server::ToProto(state_at(0.0))});

  const double max_t =
      options.max_flight_s > 0.0 ? options.max_flight_s : scenario.timeout_s();
  out.outcome = "TIMEOUT";
  int64_t k = 1, j = 1;  // next frame, next state
  double stuck_since = -1.0;
  double t_prev = 0.0;
  const double radius = scenario.vehicle_radius();
  const Eigen::AlignedBox3d& bounds = world.bounds();
  // Where the vehicle is at t on the active trajectory (at rest at its
  // end).
  auto fly_to = [&](double t) {
    const trajectory::PiecewiseTrajectory& traj = *backend.active_trajectory();
    const double local = t - backend.active_start_stamp_s();
    p = traj.Position(local);
    v = local < traj.Duration() ? traj.Velocity(local) : Vector3d::Zero();
    a = local < traj.Duration() ? traj.Acceleration(local) : Vector3d::Zero();
    if (v.head<2>().norm() > 0.1) yaw = std::atan2(v.y(), v.x());
  };
  // The flight ends (as sim::FlyTrial's would) when the vehicle touches an
  // obstacle or leaves the flyable bounds, or reaches the goal.
  auto ended = [&]() -> const char* {
    if (world.Distance(p, 10.0) < radius || bounds.exteriorDistance(p) > 0.0 ||
        (p - bounds.min()).minCoeff() < radius ||
        (bounds.max() - p).minCoeff() < radius) {
      return "COLLISION";
    }
    if ((p - goal).norm() <= scenario.goal_tolerance_m()) return "SUCCESS";
    return nullptr;
  };
  while (true) {
    const double t_map = static_cast<double>(k) / options.map_hz;
    const double t_step = static_cast<double>(j) / options.step_hz;
    const double t = std::min(t_map, t_step);
    if (t > max_t) break;
    // Check the path since the last event at the control rate.
    const char* end = nullptr;
    for (double u = t_prev + kControlDtS; u < t && end == nullptr;
         u += kControlDtS) {
      fly_to(u);
      end = ended();
    }
    if (end == nullptr) {
      fly_to(t);
      end = ended();
    }
    if (end != nullptr) {
      out.outcome = end;
      break;
    }
    t_prev = t;
    if (t_map <= t + kSameTimeS) {
      if (absl::Status s = sense(t); !s.ok()) return s;
      out.end_t_s = t;
      ++k;
    }
    if (t_step <= t + kSameTimeS) {
      const session::VehicleState state = state_at(t);
      const double cpu0 = ThreadCpuMs();
      absl::StatusOr<sim::BackendStep> step = backend.Step(state);
      out.step_cpu_ms.push_back(ThreadCpuMs() - cpu0);
      if (!step.ok()) return step.status();
      out.states.push_back({t, server::ToProto(state)});
      out.end_t_s = t;
      ++j;
      const double end = backend.active_start_stamp_s() +
                         backend.active_trajectory()->Duration();
      if (t >= end) {
        if (stuck_since < 0.0) stuck_since = t;
        if (t - stuck_since >= options.stuck_timeout_s) {
          out.outcome = "PLANNING_FAILURE";
          break;
        }
      } else {
        stuck_since = -1.0;
      }
    }
  }
  absl::StatusOr<session::SessionCounters> counters = backend.Counters();
  if (!counters.ok()) return counters.status();
  out.counters = *counters;
  backend.Close().IgnoreError();
  return out;
}

}  // namespace blindspot::load
