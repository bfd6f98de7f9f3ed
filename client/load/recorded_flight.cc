#include "client/load/recorded_flight.h"

#include <time.h>

#include <algorithm>
#include <cmath>
#include <optional>
#include <random>
#include <utility>

#include "absl/strings/str_cat.h"
#include "convert/convert.h"
#include "core/sim/depth_camera.h"
#include "core/sim/flight.h"
#include "core/sim/scenario.h"
#include "core/sim/session_backend.h"

namespace blindspot::load {
namespace {

constexpr int kMaxDepthSide = 4096;

bool PositiveFinite(double x) { return std::isfinite(x) && x > 0.0; }

// CPU time of the calling thread, milliseconds.
double ThreadCpuMs() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

// The frame (the loop's float metres) in its wire form, and the view the
// in-process planner fuses (the same values the server will decode).
struct WireFrame {
  std::vector<uint16_t> depth_mm;
  std::vector<float> depth_m;
  map::DepthImageView view;
};

WireFrame Quantize(const map::DepthImageView& frame, bool uint16_mm) {
  WireFrame out;
  out.view.intrinsics = frame.intrinsics;
  const size_t pixels = static_cast<size_t>(frame.intrinsics.width) *
                        static_cast<size_t>(frame.intrinsics.height);
  if (uint16_mm) {
    out.depth_mm.resize(pixels);
    for (size_t i = 0; i < pixels; ++i) {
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
    out.depth_m.assign(frame.depth_m, frame.depth_m + pixels);
    out.view.depth_m = out.depth_m.data();
  }
  return out;
}

// Forwards to the in-process planner and keeps every call in its wire
// form: the frames quantised as the wire carries them (the planner fuses
// the quantised frame, as a server would), the states as sent, and the
// CPU time of each call.
class RecordingBackend : public sim::PlannerBackend {
 public:
  RecordingBackend(bool depth_uint16_mm, RecordedFlight* out)
      : depth_uint16_mm_(depth_uint16_mm), out_(out) {}

  absl::Status Create(const session::SessionConfig& config) override {
    out_->config = convert::ToProto(config);
    return inner_.Create(config);
  }
  absl::Status UpdateMap(const map::DepthImageView& image,
                         const Eigen::Isometry3d& T_world_camera,
                         double stamp_s) override {
    const WireFrame wire = Quantize(image, depth_uint16_mm_);
    const double cpu0 = ThreadCpuMs();
    if (absl::Status s = inner_.UpdateMap(wire.view, T_world_camera, stamp_s);
        !s.ok()) {
      return s;
    }
    out_->map_cpu_ms.push_back(ThreadCpuMs() - cpu0);
    out_->frames.push_back(
        {stamp_s, convert::ToProto(wire.view, T_world_camera)});
    out_->end_t_s = std::max(out_->end_t_s, stamp_s);
    return absl::OkStatus();
  }
  absl::StatusOr<sim::PlanAttempt> PlanInitial(
      const session::VehicleState& state,
      const Eigen::Vector3d& goal_world) override {
    absl::StatusOr<sim::PlanAttempt> plan =
        inner_.PlanInitial(state, goal_world);
    if (plan.ok()) {
      initial_status_ = plan->planner_status;
      if (plan->planner_status.ok()) {
        out_->states.push_back({state.stamp_s, convert::ToProto(state)});
      }
    }
    return plan;
  }
  absl::StatusOr<sim::BackendStep> Step(
      const session::VehicleState& state) override {
    const double cpu0 = ThreadCpuMs();
    absl::StatusOr<sim::BackendStep> step = inner_.Step(state);
    out_->step_cpu_ms.push_back(ThreadCpuMs() - cpu0);
    if (!step.ok()) return step;
    out_->states.push_back({state.stamp_s, convert::ToProto(state)});
    out_->end_t_s = std::max(out_->end_t_s, state.stamp_s);
    return step;
  }
  const trajectory::PiecewiseTrajectory* active_trajectory() const override {
    return inner_.active_trajectory();
  }
  double active_start_stamp_s() const override {
    return inner_.active_start_stamp_s();
  }
  absl::StatusOr<session::SessionCounters> Counters() override {
    absl::StatusOr<session::SessionCounters> c = inner_.Counters();
    if (c.ok()) out_->counters = *c;
    return c;
  }
  absl::StatusOr<std::vector<session::DecisionRecord>> LastDecisions(
      int max_count) override {
    return inner_.LastDecisions(max_count);
  }
  absl::StatusOr<sim::MapSlice> KnownMapSlice(double z_m) override {
    return inner_.KnownMapSlice(z_m);
  }
  absl::Status Close() override { return inner_.Close(); }

  // The initial plan's verdict (OK until PlanInitial ran).
  const absl::Status& initial_status() const { return initial_status_; }

 private:
  sim::SessionBackend inner_;
  bool depth_uint16_mm_;
  RecordedFlight* out_;
  absl::Status initial_status_;
};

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
  // The scenario as recorded: the load's rates and depth size, its flight
  // time, and the IDEAL loop (module comment).
  sim::v1::Scenario flown = scenario;
  flown.set_loop(sim::v1::Scenario::IDEAL);
  flown.mutable_sensor()->set_rate_hz(options.map_hz);
  if (options.depth_width != 0 || options.depth_height != 0) {
    if (options.depth_width < 1 || options.depth_width > kMaxDepthSide ||
        options.depth_height < 1 || options.depth_height > kMaxDepthSide) {
      return absl::InvalidArgumentError(absl::StrCat(
          "depth size ", options.depth_width, "x", options.depth_height,
          " must be within 1x1 .. ", kMaxDepthSide, "x", kMaxDepthSide));
    }
    flown.mutable_sensor()->set_width(options.depth_width);
    flown.mutable_sensor()->set_height(options.depth_height);
  }
  if (options.max_flight_s > 0.0) flown.set_timeout_s(options.max_flight_s);

  sim::FlightOptions flight_options;
  flight_options.mode = options.mode;
  flight_options.depth_integration = options.depth_integration;
  flight_options.initial_planner = options.initial_planner;
  flight_options.replan_rate_hz = options.step_hz;
  flight_options.stuck_timeout_s = options.stuck_timeout_s;
  flight_options.record_trace = false;

  RecordedFlight out;
  out.seed = seed;
  out.goal_m = convert::ToProto(sim::ToEigen(scenario.goal()));
  RecordingBackend backend(options.depth_uint16_mm, &out);
  absl::StatusOr<sim::TrialResult> trial =
      sim::FlyTrial(flown, world, flight_options, seed, backend);
  if (!trial.ok()) return trial.status();
  if (!backend.initial_status().ok()) {
    return absl::FailedPreconditionError(
        absl::StrCat("the initial plan of ", scenario.name(), " seed ", seed,
                     " failed: ", backend.initial_status().message()));
  }
  out.outcome = sim::OutcomeName(trial->metrics.outcome);
  return out;
}

}  // namespace blindspot::load
