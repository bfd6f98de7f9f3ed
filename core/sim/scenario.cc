#include "core/sim/scenario.h"

#include <cmath>
#include <cstdint>
#include <fstream>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "google/protobuf/util/json_util.h"

namespace blindspot::sim {
namespace {

absl::Status Invalid(const std::string& field, const std::string& what) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": ", what));
}

std::string Fmt(const Eigen::Vector3d& v) {
  return absl::StrCat("(", v.x(), ", ", v.y(), ", ", v.z(), ")");
}

}  // namespace

void ApplyScenarioDefaults(v1::Scenario* s) {
  // Defaults of docs/SCENARIOS.md and docs/METHOD.md section 0.
  v1::Limits* l = s->mutable_limits();
  if (!l->has_max_speed()) l->set_max_speed(5.0);
  if (!l->has_max_accel()) l->set_max_accel(4.0);
  if (!l->has_max_altitude()) l->set_max_altitude(3.0);
  v1::Sensor* c = s->mutable_sensor();
  if (!c->has_range()) c->set_range(4.0);
  if (!c->has_hfov_deg()) c->set_hfov_deg(90.0);
  if (!c->has_vfov_deg()) c->set_vfov_deg(60.0);
  if (!c->has_width()) c->set_width(160);
  if (!c->has_height()) c->set_height(120);
  if (!c->has_rate_hz()) c->set_rate_hz(30.0);
  if (!c->has_depth_noise_std()) c->set_depth_noise_std(0.005);
  if (!c->has_depth_noise_quadratic()) c->set_depth_noise_quadratic(0.0025);
  if (!s->has_start_yaw_deg()) s->set_start_yaw_deg(0.0);
  if (!s->has_vehicle_radius()) s->set_vehicle_radius(0.15);
  if (!s->has_trials()) s->set_trials(10);
  if (!s->has_seed()) s->set_seed(1);
  if (!s->has_timeout_s()) s->set_timeout_s(60.0);
  if (!s->has_start_jitter_m()) s->set_start_jitter_m(0.2);
  if (!s->has_goal_tolerance_m()) s->set_goal_tolerance_m(0.5);
  // The flight loop (docs/SCENARIOS.md, "The flight loop").
  if (s->loop() == v1::Scenario::LOOP_UNSPECIFIED) {
    s->set_loop(v1::Scenario::REALISTIC);
  }
  if (!s->has_sensor_latency_s()) s->set_sensor_latency_s(0.033);
  if (!s->has_plan_latency_s()) s->set_plan_latency_s(0.010);
  v1::VehicleDynamics* d = s->mutable_dynamics();
  if (!d->has_position_gain_per_s2()) d->set_position_gain_per_s2(16.0);
  if (!d->has_velocity_gain_per_s()) d->set_velocity_gain_per_s(7.2);
  if (!d->has_actuator_lag_s()) d->set_actuator_lag_s(0.05);
  if (!d->has_accel_limit_factor()) d->set_accel_limit_factor(1.5);
  if (!d->has_yaw_rate_max_deg_s()) d->set_yaw_rate_max_deg_s(180.0);
  if (!d->has_yaw_lookahead_s()) d->set_yaw_lookahead_s(1.0);
}

absl::Status ValidateScenario(const v1::Scenario& s) {
  const Eigen::AlignedBox3d bounds = ToEigen(s.bounds());
  if (!s.has_bounds() || !(bounds.min().array() < bounds.max().array()).all()) {
    return Invalid("bounds", "min must be below max on every axis");
  }
  for (int i = 0; i < s.obstacles_size(); ++i) {
    const v1::Obstacle& o = s.obstacles(i);
    if (!o.has_box()) {
      return Invalid(absl::StrCat("obstacles[", i, "]"), "has no shape");
    }
    const Eigen::AlignedBox3d b = ToEigen(o.box());
    if (!(b.min().array() <= b.max().array()).all()) {
      return Invalid(absl::StrCat("obstacles[", i, "].box"),
                     "min must not exceed max");
    }
  }
  const Eigen::Vector3d start = ToEigen(s.start());
  const Eigen::Vector3d goal = ToEigen(s.goal());
  if (!bounds.contains(start)) {
    return Invalid("start", absl::StrCat(Fmt(start), " is outside bounds"));
  }
  if (!bounds.contains(goal)) {
    return Invalid("goal", absl::StrCat(Fmt(goal), " is outside bounds"));
  }
  auto positive = [](double v, const char* field) -> absl::Status {
    if (!(v > 0.0) || !std::isfinite(v)) {
      return Invalid(field, absl::StrCat("must be > 0, got ", v));
    }
    return absl::OkStatus();
  };
  for (auto [v, f] : std::initializer_list<std::pair<double, const char*>>{
           {s.limits().max_speed(), "limits.max_speed"},
           {s.limits().max_accel(), "limits.max_accel"},
           {s.limits().max_altitude(), "limits.max_altitude"},
           {s.sensor().range(), "sensor.range"},
           {s.sensor().hfov_deg(), "sensor.hfov_deg"},
           {s.sensor().vfov_deg(), "sensor.vfov_deg"},
           {s.sensor().rate_hz(), "sensor.rate_hz"},
           {s.vehicle_radius(), "vehicle_radius"},
           {s.timeout_s(), "timeout_s"},
           {s.goal_tolerance_m(), "goal_tolerance_m"}}) {
    if (absl::Status st = positive(v, f); !st.ok()) return st;
  }
  if (s.sensor().hfov_deg() >= 180.0 || s.sensor().vfov_deg() >= 180.0) {
    return Invalid("sensor.hfov_deg/vfov_deg", "must be below 180");
  }
  if (s.sensor().width() <= 0) return Invalid("sensor.width", "must be > 0");
  if (s.sensor().height() <= 0) return Invalid("sensor.height", "must be > 0");
  if (!(s.sensor().depth_noise_std() >= 0.0) ||
      !std::isfinite(s.sensor().depth_noise_std())) {
    return Invalid("sensor.depth_noise_std", "must be finite and >= 0");
  }
  if (!(s.sensor().depth_noise_quadratic() >= 0.0) ||
      !std::isfinite(s.sensor().depth_noise_quadratic())) {
    return Invalid("sensor.depth_noise_quadratic", "must be finite and >= 0");
  }
  if (s.loop() != v1::Scenario::REALISTIC && s.loop() != v1::Scenario::IDEAL) {
    return Invalid("loop", "must be REALISTIC or IDEAL");
  }
  // Delays: at least zero, and below a second (a loop slower than that is
  // a scenario error, not a drone).
  for (auto [v, f] : std::initializer_list<std::pair<double, const char*>>{
           {s.sensor_latency_s(), "sensor_latency_s"},
           {s.plan_latency_s(), "plan_latency_s"}}) {
    if (!(v >= 0.0 && v < 1.0)) {
      return Invalid(f, absl::StrCat("must be in [0, 1) s, got ", v));
    }
  }
  const v1::VehicleDynamics& d = s.dynamics();
  for (auto [v, f] : std::initializer_list<std::pair<double, const char*>>{
           {d.position_gain_per_s2(), "dynamics.position_gain_per_s2"},
           {d.velocity_gain_per_s(), "dynamics.velocity_gain_per_s"},
           {d.actuator_lag_s(), "dynamics.actuator_lag_s"},
           {d.yaw_lookahead_s(), "dynamics.yaw_lookahead_s"}}) {
    if (!(v >= 0.0) || !std::isfinite(v)) {
      return Invalid(f, absl::StrCat("must be finite and >= 0, got ", v));
    }
  }
  for (auto [v, f] : std::initializer_list<std::pair<double, const char*>>{
           {d.accel_limit_factor(), "dynamics.accel_limit_factor"},
           {d.yaw_rate_max_deg_s(), "dynamics.yaw_rate_max_deg_s"}}) {
    if (absl::Status st = positive(v, f); !st.ok()) return st;
  }
  if (s.trials() <= 0) return Invalid("trials", "must be > 0");
  if (static_cast<int64_t>(s.seed()) + s.trials() > INT32_MAX) {
    return Invalid("seed", "seed + trials must fit in 32 bits");
  }
  if (s.start_jitter_m() < 0.0)
    return Invalid("start_jitter_m", "must be >= 0");
  return absl::OkStatus();
}

absl::StatusOr<v1::Scenario> ParseScenarioJson(const std::string& json,
                                               const std::string& origin) {
  v1::Scenario scenario;
  google::protobuf::util::JsonParseOptions options;
  options.ignore_unknown_fields = false;  // a misspelt field is an error
  const auto parsed =
      google::protobuf::util::JsonStringToMessage(json, &scenario, options);
  if (!parsed.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat(origin, ": ", std::string(parsed.message())));
  }
  ApplyScenarioDefaults(&scenario);
  if (absl::Status st = ValidateScenario(scenario); !st.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(origin, ": ", st.message()));
  }
  return scenario;
}

void SeedKnownMap(const v1::Scenario& scenario,
                  const Eigen::AlignedBox3d& free_region,
                  map::OccupancyMap* map) {
  map->SetRegion(free_region, map::CellState::kFree);
  for (const v1::Obstacle& o : scenario.obstacles()) {
    if (o.has_box())
      map->SetRegion(ToEigen(o.box()), map::CellState::kOccupied);
  }
}

absl::StatusOr<v1::Scenario> LoadScenarioFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) {
    return absl::NotFoundError(
        absl::StrCat("cannot read scenario file ", path));
  }
  std::stringstream buffer;
  buffer << in.rdbuf();
  return ParseScenarioJson(buffer.str(), path);
}

}  // namespace blindspot::sim
