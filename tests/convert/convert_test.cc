// Tests of the wire <-> core conversions (convert/convert.h). Expected values
// come from the API's documentation (types.proto: paper defaults, packing,
// byte order, google.rpc codes) or from the test's own inputs, never from
// the code under test. Wire fields are read and written by path through
// protobuf reflection, independently of the conversion code.
#include "convert/convert.h"

#include <gmock/gmock.h>
#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <set>
#include <string>
#include <utility>
#include <variant>
#include <vector>

#include "core/map/occupancy_map.h"
#include "core/map/pose_wire.h"
#include "core/occlusion/candidates.h"
#include "core/trajectory/polynomial7.h"
#include "core/trajectory/uniform_bspline.h"

namespace blindspot::convert {
namespace {

using Eigen::Vector3d;
using session::SessionConfig;
using ::testing::HasSubstr;
using ::testing::StartsWith;
using trajectory::PiecewiseTrajectory;
using trajectory::Polynomial7;
using trajectory::UniformBspline;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

uint64_t Bits(double v) {
  uint64_t b;
  std::memcpy(&b, &v, sizeof(b));
  return b;
}
#define EXPECT_BIT_EQ(a, b) EXPECT_EQ(Bits(a), Bits(b))

// ------------------------------------------------------------- reflection

std::vector<std::string> Split(const std::string& path) {
  std::vector<std::string> parts;
  size_t begin = 0;
  while (true) {
    const size_t dot = path.find('.', begin);
    parts.push_back(path.substr(begin, dot - begin));
    if (dot == std::string::npos) return parts;
    begin = dot + 1;
  }
}

// Sets the numeric (or bool: 0 false, else true) scalar at `path`
// ("planner.astar.heuristic_weight"),
// creating the messages on the way.
void SetByPath(google::protobuf::Message* m, const std::string& path,
               double value) {
  const std::vector<std::string> parts = Split(path);
  for (size_t i = 0; i < parts.size(); ++i) {
    const google::protobuf::FieldDescriptor* f =
        m->GetDescriptor()->FindFieldByName(parts[i]);
    ASSERT_NE(f, nullptr) << path;
    const google::protobuf::Reflection* r = m->GetReflection();
    if (i + 1 < parts.size()) {
      m = r->MutableMessage(m, f);
      continue;
    }
    switch (f->cpp_type()) {
      case google::protobuf::FieldDescriptor::CPPTYPE_DOUBLE:
        r->SetDouble(m, f, value);
        break;
      case google::protobuf::FieldDescriptor::CPPTYPE_INT32:
        r->SetInt32(m, f, static_cast<int32_t>(value));
        break;
      case google::protobuf::FieldDescriptor::CPPTYPE_BOOL:
        r->SetBool(m, f, value != 0.0);
        break;
      default:
        FAIL() << path << " is not a double, int32 or bool";
    }
  }
}

// Paths of every scalar leaf of `m` (recursing into message fields), and
// those of fields with presence that are not set.
void Leaves(const google::protobuf::Message& m, const std::string& prefix,
            std::set<std::string>* leaves, std::vector<std::string>* unset) {
  const google::protobuf::Descriptor* d = m.GetDescriptor();
  const google::protobuf::Reflection* r = m.GetReflection();
  for (int i = 0; i < d->field_count(); ++i) {
    const google::protobuf::FieldDescriptor* f = d->field(i);
    const std::string path =
        prefix.empty() ? f->name() : prefix + "." + f->name();
    if (f->has_presence() && !r->HasField(m, f)) unset->push_back(path);
    if (f->cpp_type() == google::protobuf::FieldDescriptor::CPPTYPE_MESSAGE) {
      Leaves(r->GetMessage(m, f), path, leaves, unset);
    } else {
      leaves->insert(path);
    }
  }
}

// ------------------------------------------------------------------ config

// One numeric field of SessionConfig with its wire path and a changed value
// that passes validation alone and together with all the others.
struct Field {
  const char* wire_path;
  double (*get)(const SessionConfig&);
  void (*set)(SessionConfig&, double);
  double changed;
};

#define FIELD(path, member, value)                                 \
  Field {                                                          \
    path, [](const SessionConfig& c) { return double(c.member); }, \
        [](SessionConfig& c, double v) {                           \
          c.member = static_cast<decltype(c.member)>(v);           \
        },                                                         \
        value                                                      \
  }

const std::vector<Field>& Fields() {
  static const std::vector<Field>* fields = new std::vector<Field>{
      FIELD("map.resolution_m", map.resolution_m, 0.2),
      FIELD("map.window_recenter_distance_m", map.window_recenter_distance_m,
            1.5),
      FIELD("map.prob_hit", map.prob_hit, 0.8),
      FIELD("map.prob_miss", map.prob_miss, 0.3),
      FIELD("map.clamping_min", map.clamping_min, 0.12),
      FIELD("map.clamping_max", map.clamping_max, 0.97),
      FIELD("map.occupancy_threshold", map.occupancy_threshold, 0.55),
      FIELD("map.inflation_radius_m", map.inflation_radius_m, 0.3),
      FIELD("map.free_ray_stop_after_seen_cells",
            map.free_ray_stop_after_seen_cells, 0),
      FIELD("map.deferred_write_back_cells_per_insert",
            map.deferred_write_back_cells_per_insert, 0),
      FIELD("map.depth_noise_std_m", map.depth_noise_std_m, 0.01),
      FIELD("map.depth_noise_quadratic_per_m", map.depth_noise_quadratic_per_m,
            0.004),
      FIELD("sensor.range_m", map.max_range_m, 5.0),
      FIELD("sensor.range_m", occlusion.sensor_range_m, 5.0),
      FIELD("sensor.hfov_deg", occlusion.sensor_hfov_deg, 80.0),
      FIELD("sensor.vfov_deg", occlusion.sensor_vfov_deg, 50.0),
      FIELD("limits.max_speed_mps", planner.max_speed_mps, 3.0),
      FIELD("limits.max_speed_mps", occlusion.max_speed_mps, 3.0),
      FIELD("limits.max_accel_mps2", planner.max_accel_mps2, 3.5),
      FIELD("limits.max_accel_mps2", occlusion.max_accel_mps2, 3.5),
      FIELD("limits.max_altitude_m", occlusion.max_altitude_m, 2.5),
      FIELD("planner.planning_horizon_m", planner.planning_horizon_m, 6.0),
      FIELD("planner.control_point_spacing_m", planner.control_point_spacing_m,
            0.35),
      FIELD("planner.max_time_reallocations", planner.max_time_reallocations,
            5),
      FIELD("planner.limit_tolerance", planner.limit_tolerance, 2e-3),
      FIELD("planner.feasibility_target", planner.feasibility_target, 0.9),
      FIELD("planner.collision_check_cell_fraction",
            planner.collision_check_cell_fraction, 0.4),
      FIELD("planner.fallback_speed_factor", planner.fallback_speed_factor,
            0.6),
      FIELD("planner.min_fallback_speed_fraction",
            planner.min_fallback_speed_fraction, 0.2),
      FIELD("planner.window_exit", planner.window_exit, false),
      FIELD("planner.astar.max_expansions", planner.astar.max_expansions,
            50000),
      FIELD("planner.astar.search_margin_m", planner.astar.search_margin_m,
            5.0),
      FIELD("planner.astar.heuristic_weight", planner.astar.heuristic_weight,
            1.5),
      FIELD("planner.astar.level_band_m", planner.astar.level_band_m, -1.0),
      FIELD("planner.optimizer.lambda_smoothness",
            planner.optimizer.lambda_smoothness, 2.0),
      FIELD("planner.optimizer.lambda_feasibility",
            planner.optimizer.lambda_feasibility, 0.2),
      FIELD("planner.optimizer.lambda_collision",
            planner.optimizer.lambda_collision, 50.0),
      FIELD("planner.optimizer.clearance_m", planner.optimizer.clearance_m,
            0.05),
      FIELD("planner.optimizer.max_iterations",
            planner.optimizer.max_iterations, 150),
      FIELD("planner.optimizer.gradient_tolerance",
            planner.optimizer.gradient_tolerance, 1e-6),
      FIELD("planner.optimizer.relative_cost_tolerance",
            planner.optimizer.relative_cost_tolerance, 1e-5),
      FIELD("planner.optimizer.max_rebound_rounds",
            planner.optimizer.max_rebound_rounds, 4),
      FIELD("occlusion.curvature_threshold_per_m",
            occlusion.curvature_threshold_per_m, 0.3),
      FIELD("occlusion.cosine_distance_threshold",
            occlusion.cosine_distance_threshold, 0.2),
      FIELD("occlusion.size_ratio_threshold", occlusion.size_ratio_threshold,
            0.6),
      FIELD("occlusion.min_visibility_distance_m",
            occlusion.min_visibility_distance_m, 0.6),
      FIELD("occlusion.arc_sampling_dt_s", occlusion.arc_sampling_dt_s, 0.03),
      FIELD("occlusion.max_candidate_length_m",
            occlusion.max_candidate_length_m, 2.5),
      FIELD("occlusion.sampling_length_scale", occlusion.sampling_length_scale,
            0.8),
      FIELD("occlusion.duration_scale", occlusion.duration_scale, 1.3),
      FIELD("occlusion.partial_lambda1", occlusion.partial_lambda1, 0.6),
      FIELD("occlusion.partial_lambda2", occlusion.partial_lambda2, 0.4),
      FIELD("occlusion.full_lambda1", occlusion.full_lambda1, 0.7),
      FIELD("occlusion.full_lambda2", occlusion.full_lambda2, 0.3),
      FIELD("occlusion.t_m_s", occlusion.t_m_s, 0.03),
      FIELD("occlusion.t_q_s", occlusion.t_q_s, 0.04),
      FIELD("occlusion.candidates_horizontal", occlusion.candidates_horizontal,
            6),
      FIELD("occlusion.candidates_vertical", occlusion.candidates_vertical, 2),
      FIELD("occlusion.half_angle_horizontal_deg",
            occlusion.half_angle_horizontal_deg, 40.0),
      FIELD("occlusion.half_angle_vertical_deg",
            occlusion.half_angle_vertical_deg, 15.0),
      FIELD("occlusion.evaluation_dt_s", occlusion.evaluation_dt_s, 0.025),
      FIELD("occlusion.partial_w_t", occlusion.partial_w_t, 0.55),
      FIELD("occlusion.partial_w_g", occlusion.partial_w_g, 0.9),
      FIELD("occlusion.partial_w_s", occlusion.partial_w_s, 0.45),
      FIELD("occlusion.full_w_t", occlusion.full_w_t, 0.95),
      FIELD("occlusion.full_w_e", occlusion.full_w_e, 0.65),
      FIELD("occlusion.full_w_s", occlusion.full_w_s, 0.35),
      FIELD("occlusion.max_failed_connectors", occlusion.max_failed_connectors,
            2),
      FIELD("replan.replan_distance_m", replan_distance_m, 2.0),
      FIELD("replan.no_replan_goal_distance_m", no_replan_goal_distance_m, 1.0),
      FIELD("replan.emergency_horizon_s", emergency_horizon_s, 0.8),
      FIELD("replan.emergency_min_stop_factor", emergency_min_stop_factor, 1.5),
      FIELD("replan.goal_tolerance_m", goal_tolerance_m, 0.4),
      FIELD("replan.history_limit", history_limit, 50),
      FIELD("blind_motion.yaw_rate_max_deg_s", blind_motion.yaw_rate_max_deg_s,
            120.0),
      FIELD("blind_motion.perception_delay_s", blind_motion.perception_delay_s,
            0.05),
      FIELD("blind_motion.min_speed_mps", blind_motion.min_speed_mps, 0.4),
  };
  return *fields;
}
#undef FIELD

// The wire value at `path` (double, int32 or bool as 0/1), through
// reflection.
double WireValue(const v1::VehicleConfig& w, const std::string& path) {
  const google::protobuf::Message* m = &w;
  const std::vector<std::string> parts = Split(path);
  for (size_t i = 0; i < parts.size(); ++i) {
    const google::protobuf::FieldDescriptor* f =
        m->GetDescriptor()->FindFieldByName(parts[i]);
    EXPECT_NE(f, nullptr) << path;
    if (f == nullptr) return kNaN;
    const google::protobuf::Reflection* r = m->GetReflection();
    if (i + 1 < parts.size()) {
      m = &r->GetMessage(*m, f);
    } else if (f->cpp_type() ==
               google::protobuf::FieldDescriptor::CPPTYPE_DOUBLE) {
      return r->GetDouble(*m, f);
    } else if (f->cpp_type() ==
               google::protobuf::FieldDescriptor::CPPTYPE_BOOL) {
      return r->GetBool(*m, f) ? 1.0 : 0.0;
    } else {
      return r->GetInt32(*m, f);
    }
  }
  return kNaN;
}

const Vector3d kWindow(10.0, 8.0, 3.0);
const Eigen::AlignedBox3d kBounds(Vector3d(-1.0, -2.0, 0.0),
                                  Vector3d(20.0, 10.0, 3.0));

// Every field different from the defaults.
SessionConfig Changed() {
  SessionConfig c;
  for (const Field& f : Fields()) f.set(c, f.changed);
  c.map.window_size_m = kWindow;
  c.map.bounds_m = kBounds;
  c.mode = session::PlannerMode::kConservative;
  c.planner.astar.unknown_is_occupied = true;
  return c;
}

// Every field of a and b equal, bit for bit.
void ExpectSameConfig(const SessionConfig& a, const SessionConfig& b) {
  for (const Field& f : Fields()) {
    EXPECT_BIT_EQ(f.get(a), f.get(b)) << f.wire_path;
  }
  EXPECT_EQ(a.mode, b.mode);
  EXPECT_EQ(a.initial_planner, b.initial_planner);
  EXPECT_EQ(a.planner.astar.unknown_is_occupied,
            b.planner.astar.unknown_is_occupied);
  for (int i = 0; i < 3; ++i) {
    EXPECT_BIT_EQ(a.map.window_size_m[i], b.map.window_size_m[i]) << i;
  }
  EXPECT_EQ(a.map.bounds_m.isEmpty(), b.map.bounds_m.isEmpty());
  if (!a.map.bounds_m.isEmpty() && !b.map.bounds_m.isEmpty()) {
    EXPECT_EQ(a.map.bounds_m.min(), b.map.bounds_m.min());
    EXPECT_EQ(a.map.bounds_m.max(), b.map.bounds_m.max());
  }
}

TEST(ConfigTest, ToProtoSetsEveryFieldAndTheTableCoversEveryLeaf) {
  std::set<std::string> leaves;
  std::vector<std::string> unset;
  Leaves(ToProto(SessionConfig{}), "", &leaves, &unset);
  EXPECT_THAT(unset, ::testing::IsEmpty());
  std::set<std::string> expected = {"mode", "initial_planner",
                                    "map.depth_integration",
                                    "blind_motion.enabled"};
  for (const Field& f : Fields()) expected.insert(f.wire_path);
  for (const char* axis : {"x", "y", "z"}) {
    expected.insert(std::string("map.window_size_m.") + axis);
    expected.insert(std::string("map.bounds_m.min_m.") + axis);
    expected.insert(std::string("map.bounds_m.max_m.") + axis);
  }
  EXPECT_EQ(leaves, expected);
}

TEST(ConfigTest, BlindMotionEnabledRoundTripsAndUnsetKeepsTheBase) {
  EXPECT_TRUE(ToProto(SessionConfig{}).blind_motion().enabled());
  v1::VehicleConfig w;
  w.mutable_blind_motion()->set_enabled(false);
  absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_FALSE(c->blind_motion.enabled);
  EXPECT_FALSE(ToProto(*c).blind_motion().enabled());
  // Unset: the base's value (here the disabled one) stays.
  c = ToSessionConfig(v1::VehicleConfig{}, *c);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_FALSE(c->blind_motion.enabled);
}

TEST(ConfigTest, DepthIntegrationRoundTripsAndABadValueNamesTheField) {
  v1::VehicleConfig w = ToProto(SessionConfig{});
  EXPECT_EQ(w.map().depth_integration(), v1::DEPTH_INTEGRATION_PROJECTIVE);
  w.mutable_map()->set_depth_integration(v1::DEPTH_INTEGRATION_RAYCAST);
  absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->map.depth_integration, map::DepthIntegration::kRaycast);
  EXPECT_EQ(ToProto(*c).map().depth_integration(),
            v1::DEPTH_INTEGRATION_RAYCAST);
  // Unset: the base's value (here RAYCAST) stays.
  w.mutable_map()->set_depth_integration(v1::DEPTH_INTEGRATION_UNSPECIFIED);
  c = ToSessionConfig(w, *c);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->map.depth_integration, map::DepthIntegration::kRaycast);
  c = ToSessionConfig(w, SessionConfig{});
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->map.depth_integration, map::DepthIntegration::kProjective);
  w.mutable_map()->set_depth_integration(static_cast<v1::DepthIntegration>(9));
  c = ToSessionConfig(w, SessionConfig{});
  EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(c.status().message()),
              ::testing::HasSubstr("config.map.depth_integration 9"));
}

TEST(ConfigTest, DefaultsOnTheWireAreThePapersValues) {
  const v1::VehicleConfig w = ToProto(SessionConfig{});
  EXPECT_EQ(w.mode(), v1::PLANNER_MODE_FRAMEWORK);
  EXPECT_EQ(w.initial_planner(), v1::INITIAL_PLANNER_GUIDED);
  EXPECT_EQ(w.map().resolution_m(), 0.1);
  EXPECT_EQ(w.map().window_size_m().x(), 12.0);
  EXPECT_EQ(w.map().window_size_m().z(), 4.0);
  EXPECT_EQ(w.map().inflation_radius_m(), 0.25);
  EXPECT_EQ(w.sensor().range_m(), 4.0);
  EXPECT_EQ(w.sensor().hfov_deg(), 90.0);
  EXPECT_EQ(w.sensor().vfov_deg(), 60.0);
  EXPECT_EQ(w.limits().max_speed_mps(), 5.0);
  EXPECT_EQ(w.limits().max_accel_mps2(), 4.0);
  EXPECT_EQ(w.limits().max_altitude_m(), 3.0);
  EXPECT_EQ(w.planner().astar().max_expansions(), 100000);
  EXPECT_EQ(w.planner().optimizer().lambda_collision(), 100.0);
  EXPECT_EQ(w.occlusion().curvature_threshold_per_m(), 0.25);
  EXPECT_EQ(w.occlusion().candidates_horizontal(), 8);
  EXPECT_EQ(w.occlusion().t_m_s(), 0.02);
  EXPECT_EQ(w.replan().replan_distance_m(), 1.5);
  EXPECT_EQ(w.replan().history_limit(), 1000);
  // Unbounded: the all-infinite box.
  EXPECT_EQ(w.map().bounds_m().min_m().x(), -kInf);
  EXPECT_EQ(w.map().bounds_m().min_m().z(), -kInf);
  EXPECT_EQ(w.map().bounds_m().max_m().y(), kInf);
}

TEST(ConfigTest, EveryFieldChangedRoundTripsExactly) {
  const SessionConfig defaults;
  const SessionConfig changed = Changed();
  ASSERT_TRUE(session::ValidateSessionConfig(changed).ok())
      << session::ValidateSessionConfig(changed);
  const v1::VehicleConfig w = ToProto(changed);
  for (const Field& f : Fields()) {
    EXPECT_NE(f.get(defaults), f.changed) << f.wire_path << " not changed";
    EXPECT_EQ(WireValue(w, f.wire_path), f.changed) << f.wire_path;
  }
  EXPECT_EQ(w.mode(), v1::PLANNER_MODE_CONSERVATIVE);
  EXPECT_EQ(w.map().window_size_m().y(), 8.0);
  EXPECT_EQ(w.map().bounds_m().min_m().y(), -2.0);
  EXPECT_EQ(w.map().bounds_m().max_m().x(), 20.0);

  absl::StatusOr<SessionConfig> back = ToSessionConfig(w, defaults);
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameConfig(*back, changed);
}

TEST(ConfigTest, DefaultsRoundTripOverOtherDefaults) {
  const SessionConfig defaults;
  absl::StatusOr<SessionConfig> back =
      ToSessionConfig(ToProto(defaults), Changed());
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameConfig(*back, defaults);
  EXPECT_TRUE(back->map.bounds_m.isEmpty());
}

TEST(ConfigTest, EmptyMessageKeepsTheDefaults) {
  const SessionConfig changed = Changed();
  absl::StatusOr<SessionConfig> back =
      ToSessionConfig(v1::VehicleConfig{}, changed);
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameConfig(*back, changed);
}

TEST(ConfigTest, EachFieldAloneChangesOnlyItsCoreFields) {
  const SessionConfig defaults;
  for (const Field& set : Fields()) {
    v1::VehicleConfig w;
    SetByPath(&w, set.wire_path, set.changed);
    absl::StatusOr<SessionConfig> c = ToSessionConfig(w, defaults);
    ASSERT_TRUE(c.ok()) << set.wire_path << ": " << c.status();
    for (const Field& f : Fields()) {
      const bool same_wire = std::string(f.wire_path) == set.wire_path;
      EXPECT_EQ(f.get(*c), same_wire ? f.changed : f.get(defaults))
          << "setting " << set.wire_path << ", reading " << f.wire_path;
    }
  }
}

TEST(ConfigTest, SensorRangeSetsMapAndOcclusionRange) {
  v1::VehicleConfig w;
  w.mutable_sensor()->set_range_m(6.5);
  absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->map.max_range_m, 6.5);
  EXPECT_EQ(c->occlusion.sensor_range_m, 6.5);
}

TEST(ConfigTest, MaxAccelSetsPlannerAndOcclusion) {
  v1::VehicleConfig w;
  w.mutable_limits()->set_max_accel_mps2(2.5);
  absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->planner.max_accel_mps2, 2.5);
  EXPECT_EQ(c->occlusion.max_accel_mps2, 2.5);
}

TEST(ConfigTest, MaxSpeedSetsPlannerAndOcclusion) {
  v1::VehicleConfig w;
  w.mutable_limits()->set_max_speed_mps(3.5);
  absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->planner.max_speed_mps, 3.5);
  EXPECT_EQ(c->occlusion.max_speed_mps, 3.5);
}

TEST(ConfigTest, OutOfRangeValueIsInvalidArgumentNamingTheWirePath) {
  const std::pair<const char*, double> cases[] = {
      {"occlusion.t_m_s", -0.1},
      {"occlusion.max_failed_connectors", 0},
      {"limits.max_speed_mps", 0.0},
      {"sensor.hfov_deg", -5.0},
      {"replan.goal_tolerance_m", 0.0},
      {"replan.history_limit", -1},
      {"map.prob_hit", 0.3},
      {"planner.astar.max_expansions", 0},
      {"planner.optimizer.lambda_smoothness", -1.0},
  };
  for (const auto& [path, value] : cases) {
    v1::VehicleConfig w;
    SetByPath(&w, path, value);
    absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
    EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument) << path;
    EXPECT_THAT(std::string(c.status().message()),
                StartsWith(std::string("config.") + path))
        << c.status();
  }
}

TEST(ConfigTest, NonFiniteValueIsInvalidArgumentNamingTheField) {
  for (const Field& f : Fields()) {
    const google::protobuf::FieldDescriptor* leaf = nullptr;
    {
      const google::protobuf::Descriptor* d = v1::VehicleConfig::descriptor();
      for (const std::string& part : Split(f.wire_path)) {
        leaf = d->FindFieldByName(part);
        if (leaf->message_type() != nullptr) d = leaf->message_type();
      }
    }
    if (leaf->cpp_type() != google::protobuf::FieldDescriptor::CPPTYPE_DOUBLE) {
      continue;
    }
    for (double bad : {kNaN, kInf}) {
      v1::VehicleConfig w;
      SetByPath(&w, f.wire_path, bad);
      absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
      EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
      EXPECT_THAT(
          std::string(c.status().message()),
          StartsWith(std::string("config.") + f.wire_path + " must be finite"))
          << c.status();
    }
  }
  v1::VehicleConfig w;
  w.mutable_map()->mutable_window_size_m()->set_x(10.0);
  w.mutable_map()->mutable_window_size_m()->set_y(kNaN);
  w.mutable_map()->mutable_window_size_m()->set_z(3.0);
  absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
  EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(c.status().message()),
              HasSubstr("config.map.window_size_m.y must be finite"));
}

TEST(ConfigTest, WindowSizeReplacesTheWholeVector) {
  v1::VehicleConfig w;
  w.mutable_map()->mutable_window_size_m()->set_x(6.0);
  w.mutable_map()->mutable_window_size_m()->set_y(7.0);
  w.mutable_map()->mutable_window_size_m()->set_z(2.0);
  absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->map.window_size_m, Vector3d(6.0, 7.0, 2.0));
}

v1::Box Box(const Vector3d& min_m, const Vector3d& max_m) {
  v1::Box box;
  box.mutable_min_m()->set_x(min_m.x());
  box.mutable_min_m()->set_y(min_m.y());
  box.mutable_min_m()->set_z(min_m.z());
  box.mutable_max_m()->set_x(max_m.x());
  box.mutable_max_m()->set_y(max_m.y());
  box.mutable_max_m()->set_z(max_m.z());
  return box;
}

TEST(ConfigTest, BoundsAreCheckedAndTheInfiniteBoxMeansUnbounded) {
  SessionConfig bounded;
  bounded.map.bounds_m = kBounds;
  {
    v1::VehicleConfig w;
    *w.mutable_map()->mutable_bounds_m() =
        Box(Vector3d(0, 5, 0), Vector3d(1, 4, 1));  // y inverted
    absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
    EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(c.status().message()),
                StartsWith("config.map.bounds_m"));
  }
  {
    v1::VehicleConfig w;
    *w.mutable_map()->mutable_bounds_m() =
        Box(Vector3d(0, 0, -kInf), Vector3d(1, 1, 1));  // partly infinite
    absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
    EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(c.status().message()),
                StartsWith("config.map.bounds_m"));
  }
  {
    v1::VehicleConfig w;
    *w.mutable_map()->mutable_bounds_m() =
        Box(Vector3d(kNaN, 0, 0), Vector3d(1, 1, 1));
    EXPECT_EQ(ToSessionConfig(w, SessionConfig{}).status().code(),
              absl::StatusCode::kInvalidArgument);
  }
  {
    v1::VehicleConfig w;
    *w.mutable_map()->mutable_bounds_m() =
        Box(Vector3d::Constant(-kInf), Vector3d::Constant(kInf));
    absl::StatusOr<SessionConfig> c = ToSessionConfig(w, bounded);
    ASSERT_TRUE(c.ok()) << c.status();
    EXPECT_TRUE(c->map.bounds_m.isEmpty());
  }
  {
    // A flat box (min == max in z) is allowed.
    v1::VehicleConfig w;
    *w.mutable_map()->mutable_bounds_m() =
        Box(Vector3d(0, 0, 1), Vector3d(5, 5, 1));
    absl::StatusOr<SessionConfig> c = ToSessionConfig(w, SessionConfig{});
    ASSERT_TRUE(c.ok()) << c.status();
    EXPECT_EQ(c->map.bounds_m.min(), Vector3d(0, 0, 1));
    EXPECT_EQ(c->map.bounds_m.max(), Vector3d(5, 5, 1));
  }
}

TEST(ConfigTest, ModeUnspecifiedKeepsTheDefaultAndConservativeBlocksUnknown) {
  SessionConfig optimistic;
  optimistic.mode = session::PlannerMode::kOptimistic;
  absl::StatusOr<SessionConfig> kept =
      ToSessionConfig(v1::VehicleConfig{}, optimistic);
  ASSERT_TRUE(kept.ok());
  EXPECT_EQ(kept->mode, session::PlannerMode::kOptimistic);
  EXPECT_FALSE(kept->planner.astar.unknown_is_occupied);

  v1::VehicleConfig w;
  w.set_mode(v1::PLANNER_MODE_CONSERVATIVE);
  absl::StatusOr<SessionConfig> conservative =
      ToSessionConfig(w, SessionConfig{});
  ASSERT_TRUE(conservative.ok());
  EXPECT_EQ(conservative->mode, session::PlannerMode::kConservative);
  EXPECT_TRUE(conservative->planner.astar.unknown_is_occupied);

  w.set_mode(static_cast<v1::PlannerMode>(17));
  absl::StatusOr<SessionConfig> bad = ToSessionConfig(w, SessionConfig{});
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(bad.status().message()), StartsWith("config.mode"));
}

TEST(ConfigTest, InitialPlannerRoundTripsAndConservativePlansGuided) {
  v1::VehicleConfig w;
  w.set_initial_planner(v1::INITIAL_PLANNER_EGO);
  absl::StatusOr<SessionConfig> ego = ToSessionConfig(w, SessionConfig{});
  ASSERT_TRUE(ego.ok()) << ego.status();
  EXPECT_EQ(ego->initial_planner, session::InitialPlannerKind::kEgo);
  EXPECT_EQ(ToProto(*ego).initial_planner(), v1::INITIAL_PLANNER_EGO);
  // Unspecified keeps the defaults' planner.
  SessionConfig defaults;
  defaults.initial_planner = session::InitialPlannerKind::kEgo;
  absl::StatusOr<SessionConfig> kept =
      ToSessionConfig(v1::VehicleConfig{}, defaults);
  ASSERT_TRUE(kept.ok());
  EXPECT_EQ(kept->initial_planner, session::InitialPlannerKind::kEgo);
  // EGO's map has no unknown-as-occupied: conservative plans guided.
  w.set_initial_planner(v1::INITIAL_PLANNER_EGO);
  w.set_mode(v1::PLANNER_MODE_CONSERVATIVE);
  absl::StatusOr<SessionConfig> conservative =
      ToSessionConfig(w, SessionConfig{});
  ASSERT_TRUE(conservative.ok());
  EXPECT_EQ(conservative->initial_planner,
            session::InitialPlannerKind::kGuided);
  // A value outside the enum names the field.
  w.set_initial_planner(static_cast<v1::InitialPlannerKind>(9));
  absl::StatusOr<SessionConfig> bad = ToSessionConfig(w, SessionConfig{});
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(bad.status().message()),
              StartsWith("config.initial_planner"));
}

TEST(ConfigTest, FirstDifferenceFindsTheFirstNestedField) {
  const v1::VehicleConfig base = ToProto(SessionConfig{});
  EXPECT_EQ(FirstDifference(base, base), std::nullopt);
  EXPECT_EQ(FirstDifference(base, ToProto(SessionConfig{})), std::nullopt);

  SessionConfig c;
  c.planner.astar.heuristic_weight = 1.25;
  EXPECT_EQ(FirstDifference(base, ToProto(c)),
            "planner.astar.heuristic_weight");
  c.occlusion.full_w_s = 0.1;  // later in declaration order
  c.planner.optimizer.max_iterations = 7;
  EXPECT_EQ(FirstDifference(ToProto(c), base),
            "planner.astar.heuristic_weight");

  SessionConfig bounded;
  bounded.map.bounds_m = kBounds;
  EXPECT_EQ(FirstDifference(base, ToProto(bounded)), "map.bounds_m.min_m.x");

  SessionConfig optimistic;
  optimistic.mode = session::PlannerMode::kOptimistic;
  optimistic.replan_distance_m = 3.0;
  EXPECT_EQ(FirstDifference(base, ToProto(optimistic)), "mode");

  v1::VehicleConfig partial = base;
  partial.mutable_replan()->clear_history_limit();
  EXPECT_EQ(FirstDifference(base, partial), "replan.history_limit");
}

TEST(ConfigTest, FirstMapFieldNamesTheFixedFields) {
  v1::VehicleConfig w;
  EXPECT_EQ(FirstMapField(w), std::nullopt);
  w.mutable_occlusion()->set_t_m_s(0.05);
  w.mutable_sensor()->set_hfov_deg(70.0);
  w.mutable_map();  // present, nothing set
  EXPECT_EQ(FirstMapField(w), std::nullopt);
  w.mutable_sensor()->set_range_m(5.0);
  EXPECT_EQ(FirstMapField(w), "sensor.range_m");
  w.mutable_map()->set_inflation_radius_m(0.3);
  EXPECT_EQ(FirstMapField(w), "map.inflation_radius_m");
  w.mutable_map()->mutable_window_size_m()->set_x(4.0);
  EXPECT_EQ(FirstMapField(w), "map.window_size_m");
  w.mutable_map()->set_resolution_m(0.2);
  EXPECT_EQ(FirstMapField(w), "map.resolution_m");
}

// ------------------------------------------------------------- state, goal

TEST(StateTest, Vec3NonFiniteNamesTheAxis) {
  const char* axes[] = {"x", "y", "z"};
  for (int axis = 0; axis < 3; ++axis) {
    for (double bad : {kNaN, kInf, -kInf}) {
      v1::Vec3 v;
      SetByPath(&v, axes[axis], bad);
      absl::StatusOr<Vector3d> r = FromProto(v, "goal_m");
      EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
      EXPECT_THAT(
          std::string(r.status().message()),
          StartsWith(std::string("goal_m.") + axes[axis] + " must be finite"));
    }
  }
  v1::Vec3 v;
  v.set_x(1.5);
  v.set_y(-2.0);
  v.set_z(0.25);
  absl::StatusOr<Vector3d> r = FromProto(v, "goal_m");
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(*r, Vector3d(1.5, -2.0, 0.25));
}

v1::VehicleState ValidState() {
  v1::VehicleState s;
  SetByPath(&s, "position_m.x", 1.0);
  SetByPath(&s, "position_m.y", 2.0);
  SetByPath(&s, "position_m.z", 3.0);
  SetByPath(&s, "velocity_mps.x", 0.5);
  SetByPath(&s, "acceleration_mps2.z", -0.25);
  s.set_yaw_rad(0.75);
  s.set_stamp_s(100.5);
  return s;
}

TEST(StateTest, EveryNonFiniteFieldIsNamed) {
  const char* paths[] = {"position_m.x",
                         "position_m.y",
                         "position_m.z",
                         "velocity_mps.x",
                         "velocity_mps.y",
                         "velocity_mps.z",
                         "acceleration_mps2.x",
                         "acceleration_mps2.y",
                         "acceleration_mps2.z",
                         "yaw_rad",
                         "stamp_s"};
  for (const char* path : paths) {
    v1::VehicleState s = ValidState();
    SetByPath(&s, path, kNaN);
    absl::StatusOr<session::VehicleState> r = FromProto(s, "state");
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << path;
    EXPECT_THAT(std::string(r.status().message()),
                StartsWith(std::string("state.") + path + " must be finite"));
  }
}

TEST(StateTest, PositionIsRequiredOthersDefaultToZero) {
  v1::VehicleState s;
  s.set_stamp_s(1.0);
  absl::StatusOr<session::VehicleState> missing = FromProto(s, "state");
  EXPECT_EQ(missing.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(missing.status().message(), "state.position_m is required");

  SetByPath(&s, "position_m.z", 1.0);
  absl::StatusOr<session::VehicleState> r = FromProto(s, "state");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->p, Vector3d(0, 0, 1));
  EXPECT_EQ(r->v, Vector3d::Zero());
  EXPECT_EQ(r->a, Vector3d::Zero());
  EXPECT_FALSE(r->yaw_rad.has_value());
  EXPECT_EQ(r->stamp_s, 1.0);
}

TEST(StateTest, RoundTrip) {
  absl::StatusOr<session::VehicleState> r = FromProto(ValidState(), "state");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->p, Vector3d(1, 2, 3));
  EXPECT_EQ(r->v, Vector3d(0.5, 0, 0));
  EXPECT_EQ(r->a, Vector3d(0, 0, -0.25));
  ASSERT_TRUE(r->yaw_rad.has_value());
  EXPECT_EQ(*r->yaw_rad, 0.75);
  EXPECT_EQ(r->stamp_s, 100.5);
  absl::StatusOr<session::VehicleState> back = FromProto(ToProto(*r), "s");
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->p, r->p);
  EXPECT_EQ(back->v, r->v);
  EXPECT_EQ(back->a, r->a);
  EXPECT_EQ(back->yaw_rad, r->yaw_rad);
  EXPECT_EQ(back->stamp_s, r->stamp_s);
  session::VehicleState no_yaw = *r;
  no_yaw.yaw_rad.reset();
  EXPECT_FALSE(ToProto(no_yaw).has_yaw_rad());
}

// ------------------------------------------------------------- point cloud

v1::PointCloud Cloud(const std::vector<float>& xyz) {
  v1::PointCloud c;
  for (float v : xyz) c.add_points_xyz_m(v);
  c.mutable_sensor_origin_m()->set_z(1.0);
  return c;
}

TEST(PointCloudTest, ValidCloudConverts) {
  OwnedSensorFrame frame;
  ASSERT_TRUE(
      ToSensorFrame(Cloud({1, 2, 3, 4, 5, 6}), FrameLimits{}, &frame).ok());
  const session::SensorFrame f = frame.frame();
  const auto* cloud = std::get_if<session::PointCloudFrame>(&f);
  ASSERT_NE(cloud, nullptr);
  ASSERT_EQ(cloud->points_world->size(), 2u);
  EXPECT_EQ((*cloud->points_world)[0], Eigen::Vector3f(1, 2, 3));
  EXPECT_EQ((*cloud->points_world)[1], Eigen::Vector3f(4, 5, 6));
  EXPECT_EQ(cloud->sensor_origin_world, Vector3d(0, 0, 1));
}

TEST(PointCloudTest, BadInputIsRejectedAndLeavesTheOutputAlone) {
  OwnedSensorFrame frame;
  ASSERT_TRUE(ToSensorFrame(Cloud({1, 2, 3}), FrameLimits{}, &frame).ok());

  absl::Status empty = ToSensorFrame(Cloud({}), FrameLimits{}, &frame);
  EXPECT_EQ(empty.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(empty.message()),
              StartsWith("point_cloud.points_xyz_m"));

  absl::Status length =
      ToSensorFrame(Cloud({1, 2, 3, 4, 5, 6, 7}), FrameLimits{}, &frame);
  EXPECT_EQ(length.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(length.message()), HasSubstr("multiple of 3"));

  std::vector<float> xyz(9, 1.0f);
  xyz[7] = std::numeric_limits<float>::quiet_NaN();
  absl::Status nan = ToSensorFrame(Cloud(xyz), FrameLimits{}, &frame);
  EXPECT_EQ(nan.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(nan.message()),
              StartsWith("point_cloud.points_xyz_m[7] must be finite"));

  v1::PointCloud no_origin = Cloud({1, 2, 3});
  no_origin.clear_sensor_origin_m();
  absl::Status origin = ToSensorFrame(no_origin, FrameLimits{}, &frame);
  EXPECT_EQ(origin.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(origin.message()),
              StartsWith("point_cloud.sensor_origin_m"));

  v1::PointCloud bad_origin = Cloud({1, 2, 3});
  bad_origin.mutable_sensor_origin_m()->set_y(kInf);
  absl::Status inf = ToSensorFrame(bad_origin, FrameLimits{}, &frame);
  EXPECT_EQ(inf.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(inf.message()),
              StartsWith("point_cloud.sensor_origin_m.y must be finite"));

  // The frame of the first call is intact.
  const session::SensorFrame f = frame.frame();
  const auto* cloud = std::get_if<session::PointCloudFrame>(&f);
  ASSERT_NE(cloud, nullptr);
  ASSERT_EQ(cloud->points_world->size(), 1u);
  EXPECT_EQ((*cloud->points_world)[0], Eigen::Vector3f(1, 2, 3));
}

TEST(PointCloudTest, MorePointsThanTheLimitIsOutOfRange) {
  FrameLimits limits;
  limits.max_points = 2;
  OwnedSensorFrame frame;
  EXPECT_TRUE(ToSensorFrame(Cloud({1, 2, 3, 4, 5, 6}), limits, &frame).ok());
  absl::Status s =
      ToSensorFrame(Cloud({1, 2, 3, 4, 5, 6, 7, 8, 9}), limits, &frame);
  EXPECT_EQ(s.code(), absl::StatusCode::kOutOfRange);
}

TEST(PointCloudTest, ClientSideToProtoRoundTrips) {
  const std::vector<Eigen::Vector3f> points = {{0.5f, -1.25f, 2.0f},
                                               {3.0f, 4.0f, 5.5f}};
  const v1::PointCloud w = ToProto(points, Vector3d(1, 2, 3));
  ASSERT_EQ(w.points_xyz_m_size(), 6);
  EXPECT_EQ(w.points_xyz_m(1), -1.25f);  // packed x0, y0, z0, x1, ...
  EXPECT_EQ(w.points_xyz_m(5), 5.5f);
  OwnedSensorFrame frame;
  ASSERT_TRUE(ToSensorFrame(w, FrameLimits{}, &frame).ok());
  const session::SensorFrame f = frame.frame();
  const auto& cloud = std::get<session::PointCloudFrame>(f);
  EXPECT_EQ(*cloud.points_world, points);
  EXPECT_EQ(cloud.sensor_origin_world, Vector3d(1, 2, 3));
}

// -------------------------------------------------------------- depth image

constexpr int kWidth = 4;
constexpr int kHeight = 3;

// A 4 x 3 image; pixel (row 1, col 2) holds 1234 mm (uint16) or 2.5 m
// (float32), the others 0; the camera at (1, 2, 3) rotated 90 deg about z
// by an unnormalised quaternion (3, 0, 0, 3).
v1::DepthImage Image(v1::DepthEncoding encoding) {
  v1::DepthImage image;
  v1::PinholeIntrinsics* k = image.mutable_intrinsics();
  k->set_width(kWidth);
  k->set_height(kHeight);
  k->set_fx(2.0);
  k->set_fy(2.5);
  k->set_cx(2.0);
  k->set_cy(1.5);
  image.set_encoding(encoding);
  const int bytes = encoding == v1::DEPTH_ENCODING_UINT16_MM ? 2 : 4;
  std::string data(static_cast<size_t>(kWidth * kHeight * bytes), '\0');
  const size_t at = static_cast<size_t>((1 * kWidth + 2) * bytes);
  if (bytes == 2) {
    data[at] = static_cast<char>(0xD2);  // 1234 = 0x04D2, little-endian
    data[at + 1] = static_cast<char>(0x04);
  } else {
    data[at + 2] = static_cast<char>(0x20);  // 2.5f = 0x40200000
    data[at + 3] = static_cast<char>(0x40);
  }
  image.set_data(data);
  v1::Pose* pose = image.mutable_camera_pose();
  pose->mutable_position_m()->set_x(1.0);
  pose->mutable_position_m()->set_y(2.0);
  pose->mutable_position_m()->set_z(3.0);
  pose->mutable_orientation()->set_w(3.0);
  pose->mutable_orientation()->set_z(3.0);
  return image;
}

void ExpectPose(const Eigen::Isometry3d& T) {
  // 90 deg about z: camera x maps to world y.
  EXPECT_TRUE(T.translation().isApprox(Vector3d(1, 2, 3)));
  EXPECT_TRUE((T * Vector3d(1, 0, 0)).isApprox(Vector3d(1, 3, 3), 1e-12));
  EXPECT_TRUE((T.linear() * T.linear().transpose())
                  .isApprox(Eigen::Matrix3d::Identity(), 1e-12));
}

TEST(DepthImageTest, Uint16FrameConverts) {
  OwnedSensorFrame frame;
  absl::Status s =
      ToSensorFrame(Image(v1::DEPTH_ENCODING_UINT16_MM), FrameLimits{}, &frame);
  ASSERT_TRUE(s.ok()) << s;
  const session::SensorFrame f = frame.frame();
  const auto* depth = std::get_if<session::DepthFrame>(&f);
  ASSERT_NE(depth, nullptr);
  ASSERT_NE(depth->image.depth_mm, nullptr);
  EXPECT_EQ(depth->image.depth_m, nullptr);
  EXPECT_EQ(depth->image.intrinsics.width, kWidth);
  EXPECT_EQ(depth->image.intrinsics.height, kHeight);
  EXPECT_EQ(depth->image.intrinsics.fy, 2.5);
  EXPECT_EQ(depth->image.intrinsics.cy, 1.5);
  EXPECT_EQ(depth->image.depth_mm[1 * kWidth + 2], 1234);
  EXPECT_EQ(depth->image.depth_mm[1 * kWidth + 1], 0);
  ExpectPose(depth->T_world_camera);
}

TEST(DepthImageTest, Float32FrameConverts) {
  OwnedSensorFrame frame;
  absl::Status s =
      ToSensorFrame(Image(v1::DEPTH_ENCODING_FLOAT32_M), FrameLimits{}, &frame);
  ASSERT_TRUE(s.ok()) << s;
  const session::SensorFrame f = frame.frame();
  const auto* depth = std::get_if<session::DepthFrame>(&f);
  ASSERT_NE(depth, nullptr);
  ASSERT_NE(depth->image.depth_m, nullptr);
  EXPECT_EQ(depth->image.depth_mm, nullptr);
  EXPECT_EQ(depth->image.depth_m[1 * kWidth + 2], 2.5f);
  EXPECT_EQ(depth->image.depth_m[0], 0.0f);
  ExpectPose(depth->T_world_camera);
}

TEST(DepthImageTest, MalformedImagesAreRejectedNamingTheField) {
  struct Case {
    const char* name;
    void (*mutate)(v1::DepthImage*);
    const char* message_prefix;
  };
  const Case cases[] = {
      {"size mismatch",
       [](v1::DepthImage* i) { i->mutable_data()->pop_back(); },
       "depth_image.data"},
      {"zero width",
       [](v1::DepthImage* i) { i->mutable_intrinsics()->set_width(0); },
       "depth_image.intrinsics.width"},
      {"unspecified encoding",
       [](v1::DepthImage* i) {
         i->set_encoding(v1::DEPTH_ENCODING_UNSPECIFIED);
       },
       "depth_image.encoding"},
      {"zero fx",
       [](v1::DepthImage* i) { i->mutable_intrinsics()->set_fx(0.0); },
       "depth_image.intrinsics.fx"},
      {"nan fy",
       [](v1::DepthImage* i) { i->mutable_intrinsics()->set_fy(kNaN); },
       "depth_image.intrinsics.fy"},
      {"cx below 0",
       [](v1::DepthImage* i) { i->mutable_intrinsics()->set_cx(-0.5); },
       "depth_image.intrinsics.cx"},
      {"cx beyond width",
       [](v1::DepthImage* i) { i->mutable_intrinsics()->set_cx(kWidth + 0.5); },
       "depth_image.intrinsics.cx"},
      {"cy beyond height",
       [](v1::DepthImage* i) {
         i->mutable_intrinsics()->set_cy(kHeight + 0.5);
       },
       "depth_image.intrinsics.cy"},
      {"zero quaternion",
       [](v1::DepthImage* i) {
         i->mutable_camera_pose()->mutable_orientation()->set_w(0.0);
         i->mutable_camera_pose()->mutable_orientation()->set_z(1e-7);
       },
       "depth_image.camera_pose.orientation has zero norm"},
      {"nan quaternion",
       [](v1::DepthImage* i) {
         i->mutable_camera_pose()->mutable_orientation()->set_x(kNaN);
       },
       "depth_image.camera_pose.orientation.x"},
      {"missing pose", [](v1::DepthImage* i) { i->clear_camera_pose(); },
       "depth_image.camera_pose"},
      {"inf position",
       [](v1::DepthImage* i) {
         i->mutable_camera_pose()->mutable_position_m()->set_z(kInf);
       },
       "depth_image.camera_pose.position_m.z"},
  };
  for (const Case& c : cases) {
    v1::DepthImage image = Image(v1::DEPTH_ENCODING_UINT16_MM);
    c.mutate(&image);
    OwnedSensorFrame frame;
    absl::Status s = ToSensorFrame(image, FrameLimits{}, &frame);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << c.name;
    EXPECT_THAT(std::string(s.message()), StartsWith(c.message_prefix))
        << c.name;
  }
}

TEST(DepthImageTest, PrincipalPointOnTheBorderIsAccepted) {
  v1::DepthImage image = Image(v1::DEPTH_ENCODING_UINT16_MM);
  image.mutable_intrinsics()->set_cx(kWidth);
  image.mutable_intrinsics()->set_cy(0.0);
  OwnedSensorFrame frame;
  EXPECT_TRUE(ToSensorFrame(image, FrameLimits{}, &frame).ok());
}

TEST(DepthImageTest, MorePixelsThanTheLimitIsOutOfRange) {
  FrameLimits limits;
  limits.max_points = kWidth * kHeight - 1;
  OwnedSensorFrame frame;
  EXPECT_EQ(
      ToSensorFrame(Image(v1::DEPTH_ENCODING_FLOAT32_M), limits, &frame).code(),
      absl::StatusCode::kOutOfRange);
  limits.max_points = kWidth * kHeight;
  EXPECT_TRUE(
      ToSensorFrame(Image(v1::DEPTH_ENCODING_FLOAT32_M), limits, &frame).ok());
}

TEST(DepthImageTest, ClientSideToProtoIsLittleEndianAndRoundTrips) {
  const map::PinholeIntrinsics k{2, 1, 1.0, 1.0, 1.0, 0.5};
  const Eigen::Isometry3d T = Eigen::Translation3d(1, 2, 3) *
                              Eigen::AngleAxisd(M_PI / 2.0, Vector3d::UnitZ());

  const uint16_t mm[2] = {0x0102, 4000};
  map::DepthImageView uint16_view;
  uint16_view.intrinsics = k;
  uint16_view.depth_mm = mm;
  const v1::DepthImage w16 = ToProto(uint16_view, T);
  EXPECT_EQ(w16.encoding(), v1::DEPTH_ENCODING_UINT16_MM);
  ASSERT_EQ(w16.data().size(), 4u);
  EXPECT_EQ(static_cast<unsigned char>(w16.data()[0]), 0x02);
  EXPECT_EQ(static_cast<unsigned char>(w16.data()[1]), 0x01);
  OwnedSensorFrame frame16;
  ASSERT_TRUE(ToSensorFrame(w16, FrameLimits{}, &frame16).ok());
  const session::SensorFrame f16 = frame16.frame();
  const auto& d16 = std::get<session::DepthFrame>(f16);
  EXPECT_EQ(d16.image.depth_mm[0], 0x0102);
  EXPECT_EQ(d16.image.depth_mm[1], 4000);
  ExpectPose(d16.T_world_camera);

  const float m[2] = {-0.0f, std::numeric_limits<float>::quiet_NaN()};
  const float one = 1.0f;  // 0x3F800000
  map::DepthImageView float_view;
  float_view.intrinsics = k;
  float_view.depth_m = &m[0];
  const v1::DepthImage wf = ToProto(float_view, T);
  EXPECT_EQ(wf.encoding(), v1::DEPTH_ENCODING_FLOAT32_M);
  ASSERT_EQ(wf.data().size(), 8u);
  EXPECT_EQ(static_cast<unsigned char>(wf.data()[3]), 0x80);  // -0.0 sign
  OwnedSensorFrame framef;
  ASSERT_TRUE(ToSensorFrame(wf, FrameLimits{}, &framef).ok());
  const session::SensorFrame ff = framef.frame();
  const auto& df = std::get<session::DepthFrame>(ff);
  EXPECT_TRUE(std::signbit(df.image.depth_m[0]));
  EXPECT_TRUE(std::isnan(df.image.depth_m[1]));

  // The pose crosses the wire as pose_wire.h says, bit for bit.
  for (int i = 0; i < 16; ++i) {
    EXPECT_BIT_EQ(d16.T_world_camera.matrix()(i),
                  map::WireRoundTrip(T).matrix()(i));
  }
  const map::WireQuaternion q = map::ToWireQuaternion(T.rotation());
  EXPECT_EQ(w16.camera_pose().orientation().w(), q.w);
  EXPECT_EQ(w16.camera_pose().orientation().z(), q.z);

  map::DepthImageView one_view;
  one_view.intrinsics = map::PinholeIntrinsics{1, 1, 1.0, 1.0, 0.5, 0.5};
  one_view.depth_m = &one;
  const std::string bytes = ToProto(one_view, T).data();
  ASSERT_EQ(bytes.size(), 4u);
  EXPECT_EQ(bytes, std::string("\x00\x00\x80\x3F", 4));
}

// -------------------------------------------------------------- trajectory

Eigen::Matrix3Xd PrefixPoints() {
  Eigen::Matrix3Xd q(3, 7);
  q << 0.0, 0.2, 0.5, 0.9, 1.4, 2.0, 2.7,  //
      0.0, 0.1, 0.1, 0.3, 0.2, 0.5, 0.4,   //
      1.0, 1.0, 1.1, 1.0, 1.2, 1.1, 1.3;
  return q;
}
UniformBspline Prefix() { return UniformBspline(PrefixPoints(), 0.25); }

Polynomial7 Poly(const trajectory::BoundaryState& start, double duration_s) {
  trajectory::BoundaryState end;
  end.p = start.p + Vector3d(2.0, 1.0, 0.5);
  end.v = Vector3d(1.0, 0.2, 0.0);
  absl::StatusOr<Polynomial7> poly =
      Polynomial7::MinimumSnap(start, end, duration_s);
  EXPECT_TRUE(poly.ok());
  return *poly;
}

PiecewiseTrajectory Single(PiecewiseTrajectory::Segment s) {
  PiecewiseTrajectory t;
  EXPECT_TRUE(t.Append(std::move(s)).ok());
  return t;
}

// Bspline [0, 1] + polynomial [1, 2.5] + polynomial [2.5, 3.3].
PiecewiseTrajectory Mixed() {
  const UniformBspline prefix = Prefix();
  const Polynomial7 candidate = Poly(prefix.StateAt(1.0), 1.5);
  const Polynomial7 connector = Poly(candidate.StateAt(1.5), 0.8);
  PiecewiseTrajectory t;
  EXPECT_TRUE(t.Append(prefix).ok());
  EXPECT_TRUE(t.Append(candidate).ok());
  EXPECT_TRUE(t.Append(connector).ok());
  return t;
}

void ExpectIdentical(const PiecewiseTrajectory& a,
                     const PiecewiseTrajectory& b) {
  ASSERT_EQ(a.num_segments(), b.num_segments());
  EXPECT_BIT_EQ(a.Duration(), b.Duration());
  for (int i = 0; i < a.num_segments(); ++i) {
    EXPECT_BIT_EQ(a.segment_start(i), b.segment_start(i));
    ASSERT_EQ(a.segment(i).index(), b.segment(i).index()) << i;
    if (const auto* sa = std::get_if<UniformBspline>(&a.segment(i))) {
      const auto& sb = std::get<UniformBspline>(b.segment(i));
      EXPECT_EQ(sa->degree(), sb.degree());
      EXPECT_BIT_EQ(sa->knot_span_s(), sb.knot_span_s());
      ASSERT_EQ(sa->control_points().cols(), sb.control_points().cols());
      for (Eigen::Index k = 0; k < sa->control_points().size(); ++k) {
        EXPECT_BIT_EQ(sa->control_points()(k), sb.control_points()(k));
      }
    } else {
      const auto& pa = std::get<Polynomial7>(a.segment(i));
      const auto& pb = std::get<Polynomial7>(b.segment(i));
      EXPECT_BIT_EQ(pa.Duration(), pb.Duration());
      for (Eigen::Index k = 0; k < pa.coefficients().size(); ++k) {
        EXPECT_BIT_EQ(pa.coefficients()(k), pb.coefficients()(k));
      }
    }
  }
  const double d = a.Duration();
  for (int k = 0; k <= 1000; ++k) {
    const double t = -0.1 + (d + 0.2) * k / 1000.0;
    for (int order = 0; order <= 3; ++order) {
      const Vector3d pa = a.Derivative(t, order);
      const Vector3d pb = b.Derivative(t, order);
      for (int axis = 0; axis < 3; ++axis) {
        ASSERT_EQ(Bits(pa[axis]), Bits(pb[axis]))
            << "t " << t << " order " << order << " axis " << axis;
      }
    }
  }
}

PiecewiseTrajectory RoundTrip(const PiecewiseTrajectory& t) {
  v1::Trajectory w;
  ToProto(t, 12.5, 42, 0.0, &w);
  EXPECT_EQ(w.trajectory_id(), 42u);
  EXPECT_EQ(w.start_stamp_s(), 12.5);
  EXPECT_EQ(w.samples_size(), 0);
  absl::StatusOr<PiecewiseTrajectory> back = FromProto(w, "trajectory");
  EXPECT_TRUE(back.ok()) << back.status();
  return back.ok() ? *back : PiecewiseTrajectory();
}

TEST(TrajectoryTest, BsplineRoundTripsExactlyAndIsPackedByColumn) {
  const PiecewiseTrajectory t = Single(Prefix());
  v1::Trajectory w;
  ToProto(t, 0.0, 1, 0.0, &w);
  ASSERT_EQ(w.segments_size(), 1);
  const v1::BsplineSegment& b = w.segments(0).bspline();
  EXPECT_EQ(b.degree(), 3u);
  EXPECT_EQ(b.knot_span_s(), 0.25);
  EXPECT_EQ(w.duration_s(), 1.0);  // (7 - 3) * 0.25
  const Eigen::Matrix3Xd q = PrefixPoints();
  ASSERT_EQ(b.control_points_xyz_m_size(), 21);
  for (int j = 0; j < 7; ++j) {
    for (int axis = 0; axis < 3; ++axis) {
      EXPECT_EQ(b.control_points_xyz_m(3 * j + axis), q(axis, j));
    }
  }
  ExpectIdentical(RoundTrip(t), t);
}

TEST(TrajectoryTest, PolynomialRoundTripsExactly) {
  const Polynomial7 p = Poly(trajectory::BoundaryState{}, 1.7);
  const PiecewiseTrajectory t = Single(p);
  v1::Trajectory w;
  ToProto(t, 0.0, 1, 0.0, &w);
  const v1::PolynomialSegment& s = w.segments(0).polynomial();
  EXPECT_EQ(s.duration_s(), 1.7);
  ASSERT_EQ(s.coefficients_y_size(), 8);
  for (int k = 0; k < 8; ++k) {
    EXPECT_EQ(s.coefficients_x(k), p.coefficients()(0, k));
    EXPECT_EQ(s.coefficients_y(k), p.coefficients()(1, k));
    EXPECT_EQ(s.coefficients_z(k), p.coefficients()(2, k));
  }
  ExpectIdentical(RoundTrip(t), t);
}

TEST(TrajectoryTest, MixedAndTruncatedRoundTripExactly) {
  const PiecewiseTrajectory mixed = Mixed();
  v1::Trajectory w;
  ToProto(mixed, 0.0, 1, 0.0, &w);
  ASSERT_EQ(w.segments_size(), 3);
  EXPECT_EQ(w.segments(0).start_s(), 0.0);
  EXPECT_EQ(w.segments(1).start_s(), 1.0);
  EXPECT_EQ(w.segments(2).start_s(), 2.5);
  EXPECT_TRUE(w.segments(0).has_bspline());
  EXPECT_TRUE(w.segments(2).has_polynomial());
  ExpectIdentical(RoundTrip(mixed), mixed);

  // Ends inside the second segment; the third is dropped.
  const PiecewiseTrajectory truncated = mixed.Truncated(1.7);
  ASSERT_EQ(truncated.num_segments(), 2);
  ExpectIdentical(RoundTrip(truncated), truncated);
  // Ends exactly at a join.
  ExpectIdentical(RoundTrip(mixed.Truncated(2.5)), mixed.Truncated(2.5));
  // Zero duration of a single segment.
  ExpectIdentical(RoundTrip(mixed.Truncated(0.0)), mixed.Truncated(0.0));
}

TEST(TrajectoryTest, EmptyTrajectoryRoundTrips) {
  const PiecewiseTrajectory empty;
  v1::Trajectory w;
  ToProto(empty, 3.0, 7, 0.1, &w);
  EXPECT_EQ(w.segments_size(), 0);
  EXPECT_EQ(w.samples_size(), 0);
  absl::StatusOr<PiecewiseTrajectory> back = FromProto(w, "trajectory");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->num_segments(), 0);
  w.set_duration_s(1.0);
  EXPECT_EQ(FromProto(w, "trajectory").status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(TrajectoryTest, MalformedTrajectoriesAreRejectedWithTheFieldPath) {
  struct Case {
    const char* name;
    void (*mutate)(v1::Trajectory*);
    const char* message_prefix;
  };
  const Case cases[] = {
      {"degree 0",
       [](v1::Trajectory* w) {
         w->mutable_segments(0)->mutable_bspline()->set_degree(0);
       },
       "active.segments[0].bspline.degree"},
      {"too few points for the degree",
       [](v1::Trajectory* w) {
         w->mutable_segments(0)->mutable_bspline()->set_degree(7);
       },
       "active.segments[0].bspline.control_points_xyz_m"},
      {"not a multiple of 3",
       [](v1::Trajectory* w) {
         w->mutable_segments(0)
             ->mutable_bspline()
             ->mutable_control_points_xyz_m()
             ->RemoveLast();
       },
       "active.segments[0].bspline.control_points_xyz_m"},
      {"zero knot span",
       [](v1::Trajectory* w) {
         w->mutable_segments(0)->mutable_bspline()->set_knot_span_s(0.0);
       },
       "active.segments[0].bspline.knot_span_s"},
      {"nan knot span",
       [](v1::Trajectory* w) {
         w->mutable_segments(0)->mutable_bspline()->set_knot_span_s(kNaN);
       },
       "active.segments[0].bspline.knot_span_s"},
      {"nan control point",
       [](v1::Trajectory* w) {
         w->mutable_segments(0)->mutable_bspline()->set_control_points_xyz_m(
             5, kNaN);
       },
       "active.segments[0].bspline.control_points_xyz_m[5]"},
      {"7 coefficients",
       [](v1::Trajectory* w) {
         w->mutable_segments(1)
             ->mutable_polynomial()
             ->mutable_coefficients_y()
             ->RemoveLast();
       },
       "active.segments[1].polynomial.coefficients_y"},
      {"infinite coefficient",
       [](v1::Trajectory* w) {
         w->mutable_segments(2)->mutable_polynomial()->set_coefficients_z(3,
                                                                          kInf);
       },
       "active.segments[2].polynomial.coefficients_z[3]"},
      {"zero polynomial duration",
       [](v1::Trajectory* w) {
         w->mutable_segments(2)->mutable_polynomial()->set_duration_s(0.0);
       },
       "active.segments[2].polynomial.duration_s"},
      {"no kind",
       [](v1::Trajectory* w) { w->mutable_segments(1)->clear_polynomial(); },
       "active.segments[1]"},
      {"first start not 0",
       [](v1::Trajectory* w) { w->mutable_segments(0)->set_start_s(0.1); },
       "active.segments[0].start_s"},
      {"start not increasing",
       [](v1::Trajectory* w) { w->mutable_segments(2)->set_start_s(1.0); },
       "active.segments[2].start_s"},
      {"start beyond the previous end",
       [](v1::Trajectory* w) { w->mutable_segments(1)->set_start_s(1.5); },
       "active.segments[1].start_s"},
      {"nan start",
       [](v1::Trajectory* w) { w->mutable_segments(1)->set_start_s(kNaN); },
       "active.segments[1].start_s"},
      {"duration beyond the segments",
       [](v1::Trajectory* w) { w->set_duration_s(3.4); }, "active.duration_s"},
      {"duration before the last start",
       [](v1::Trajectory* w) { w->set_duration_s(2.5); }, "active.duration_s"},
      {"nan stamp", [](v1::Trajectory* w) { w->set_start_stamp_s(kNaN); },
       "active.start_stamp_s"},
  };
  v1::Trajectory valid;
  ToProto(Mixed(), 5.0, 9, 0.0, &valid);
  ASSERT_TRUE(FromProto(valid, "active").ok());
  for (const Case& c : cases) {
    v1::Trajectory w = valid;
    c.mutate(&w);
    absl::StatusOr<PiecewiseTrajectory> r = FromProto(w, "active");
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << c.name;
    EXPECT_THAT(std::string(r.status().message()), StartsWith(c.message_prefix))
        << c.name << ": " << r.status();
  }
}

TEST(TrajectoryTest, SamplesEveryIntervalAndAtTheEnd) {
  const PiecewiseTrajectory t = Single(Prefix());  // duration 1.0
  struct Case {
    double interval_s;
    std::vector<double> times;
  };
  const Case cases[] = {
      {0.3, {0.0, 0.3, 0.6, 0.9, 1.0}},     // 3 * 0.3 < 1 < 4 * 0.3
      {0.25, {0.0, 0.25, 0.5, 0.75, 1.0}},  // 4 * 0.25 == 1: not twice
      {2.0, {0.0, 1.0}},
      {0.0, {}},
  };
  for (const Case& c : cases) {
    v1::Trajectory w;
    ToProto(t, 0.0, 1, c.interval_s, &w);
    ASSERT_EQ(w.samples_size(), static_cast<int>(c.times.size()))
        << c.interval_s;
    for (size_t k = 0; k < c.times.size(); ++k) {
      const v1::TrajectorySample& s = w.samples(static_cast<int>(k));
      EXPECT_NEAR(s.t_s(), c.times[k], 1e-12);
      const Vector3d p = t.Position(s.t_s());
      const Vector3d v = t.Velocity(s.t_s());
      const Vector3d a = t.Acceleration(s.t_s());
      EXPECT_EQ(s.position_m().x(), p.x());
      EXPECT_EQ(s.position_m().z(), p.z());
      EXPECT_EQ(s.velocity_mps().y(), v.y());
      EXPECT_EQ(s.acceleration_mps2().x(), a.x());
    }
    if (!c.times.empty()) {
      EXPECT_EQ(w.samples(w.samples_size() - 1).t_s(), 1.0);
    }
  }
}

TEST(TrajectoryTest, CheckSampleInterval) {
  EXPECT_TRUE(CheckSampleInterval(0.0, 10.0, "sample_interval_s").ok());
  EXPECT_TRUE(CheckSampleInterval(0.5, 50'000.0, "sample_interval_s").ok());
  for (double bad : {-0.1, kNaN, kInf}) {
    absl::Status s = CheckSampleInterval(bad, 10.0, "sample_interval_s");
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(std::string(s.message()), StartsWith("sample_interval_s"));
  }
  absl::Status many = CheckSampleInterval(0.49, 50'000.0, "sample_interval_s");
  EXPECT_EQ(many.code(), absl::StatusCode::kOutOfRange);
  EXPECT_THAT(std::string(many.message()), StartsWith("sample_interval_s"));
}

// ------------------------------------------------------- planning results

// p(t) = p0 + v t on [0, duration].
Polynomial7 Line(const Vector3d& p0, const Vector3d& v, double duration) {
  Polynomial7::Coefficients c = Polynomial7::Coefficients::Zero();
  c.col(0) = p0;
  c.col(1) = v;
  return Polynomial7(c, duration);
}

// A real set: PARTIAL along +x, evaluated on a map that is free around the
// route with a wall on the +y side, so that states differ.
occlusion::CandidateSet RealSet() {
  map::OccupancyMap m{map::OccupancyMapConfig{}};
  m.SetRegion(Eigen::AlignedBox3d(Vector3d(-1, -4, 0), Vector3d(5, 4, 2.5)),
              map::CellState::kFree);
  m.SetRegion(Eigen::AlignedBox3d(Vector3d(2.5, 1.0, 0), Vector3d(5, 1.3, 2.5)),
              map::CellState::kOccupied);
  occlusion::OcclusionResult detection;
  detection.occlusion_class = occlusion::OcclusionClass::kPartial;
  detection.t_c = 1.0;
  detection.t_e = 1.0;
  detection.p_unk = Vector3d(4, 0, 1);
  const occlusion::OcclusionConfig config;
  absl::StatusOr<occlusion::CandidateSet> set = occlusion::GenerateCandidates(
      m, Line(Vector3d(0, 0, 1), Vector3d(2, 0, 0), 5.0), detection,
      Vector3d(10, 0, 1), 0.0, config);
  EXPECT_TRUE(set.ok()) << set.status();
  occlusion::EvaluateCandidates(m, Vector3d(0, 0, 1), config, &*set);
  return *set;
}

// The index of the best candidate computed here: highest total among the
// primaries, else among the secondaries, lower index on ties; -1 if none.
int ExpectedBest(const occlusion::CandidateSet& set) {
  for (occlusion::CandidateState wanted :
       {occlusion::CandidateState::kPrimary,
        occlusion::CandidateState::kSecondary}) {
    int best = -1;
    for (size_t i = 0; i < set.candidates.size(); ++i) {
      if (set.candidates[i].state != wanted) continue;
      if (best < 0 ||
          set.candidates[i].score.total > set.candidates[best].score.total) {
        best = static_cast<int>(i);
      }
    }
    if (best >= 0) return best;
  }
  return -1;
}

void ExpectSameVector(const Vector3d& a, const Vector3d& b) {
  for (int i = 0; i < 3; ++i) EXPECT_BIT_EQ(a[i], b[i]);
}

void ExpectSameSet(const occlusion::CandidateSet& a,
                   const occlusion::CandidateSet& b) {
  EXPECT_EQ(a.created_for, b.created_for);
  EXPECT_EQ(a.rules, b.rules);
  EXPECT_EQ(a.fell_back_to_full_rules, b.fell_back_to_full_rules);
  EXPECT_BIT_EQ(a.t_e, b.t_e);
  ExpectSameVector(a.p_e, b.p_e);
  ExpectSameVector(a.v_e, b.v_e);
  ExpectSameVector(a.a_e, b.a_e);
  EXPECT_BIT_EQ(a.heading_rad, b.heading_rad);
  ExpectSameVector(a.p_goal, b.p_goal);
  ExpectSameVector(a.p_unk, b.p_unk);
  EXPECT_BIT_EQ(a.radius_m, b.radius_m);
  EXPECT_BIT_EQ(a.v_avg_mps, b.v_avg_mps);
  ASSERT_EQ(a.v_exp.has_value(), b.v_exp.has_value());
  if (a.v_exp) ExpectSameVector(*a.v_exp, *b.v_exp);
  EXPECT_EQ(a.evaluated_revision, b.evaluated_revision);
  ASSERT_EQ(a.candidates.size(), b.candidates.size());
  for (size_t i = 0; i < a.candidates.size(); ++i) {
    const occlusion::Candidate& ca = a.candidates[i];
    const occlusion::Candidate& cb = b.candidates[i];
    EXPECT_EQ(ca.i, cb.i);
    EXPECT_EQ(ca.j, cb.j);
    EXPECT_BIT_EQ(ca.psi_rad, cb.psi_rad);
    EXPECT_BIT_EQ(ca.phi_rad, cb.phi_rad);
    ExpectSameVector(ca.terminal_point, cb.terminal_point);
    ExpectSameVector(ca.terminal_velocity, cb.terminal_velocity);
    EXPECT_BIT_EQ(ca.duration_s, cb.duration_s);
    EXPECT_BIT_EQ(ca.polynomial.Duration(), cb.polynomial.Duration());
    EXPECT_EQ(ca.polynomial.coefficients(), cb.polynomial.coefficients());
    EXPECT_EQ(ca.state, cb.state);
    EXPECT_EQ(ca.drop_reason, cb.drop_reason);
    EXPECT_EQ(ca.collision_time_s, cb.collision_time_s);
    EXPECT_BIT_EQ(ca.score.t_u_s, cb.score.t_u_s);
    EXPECT_BIT_EQ(ca.score.f_t, cb.score.f_t);
    EXPECT_BIT_EQ(ca.score.f_g, cb.score.f_g);
    EXPECT_BIT_EQ(ca.score.f_e, cb.score.f_e);
    EXPECT_BIT_EQ(ca.score.f_s, cb.score.f_s);
    EXPECT_BIT_EQ(ca.score.jerk_integral, cb.score.jerk_integral);
    EXPECT_BIT_EQ(ca.score.goal_distance_m, cb.score.goal_distance_m);
    EXPECT_BIT_EQ(ca.score.total, cb.score.total);
  }
}

TEST(CandidateSetTest, RealSetRoundTripsWithItsBestIndex) {
  const occlusion::CandidateSet set = RealSet();
  ASSERT_EQ(set.candidates.size(), 24u);
  ASSERT_GT(set.num_in_state(occlusion::CandidateState::kPrimary), 0);
  ASSERT_GT(set.num_in_state(occlusion::CandidateState::kDropped), 0);
  const v1::CandidateSet w = ToProto(set);
  EXPECT_EQ(w.best_index(), ExpectedBest(set));
  EXPECT_EQ(w.created_for(), v1::OCCLUSION_CLASS_PARTIAL);
  for (int i = 0; i < w.candidates_size(); ++i) {
    EXPECT_EQ(w.candidates(i).index(), i);
    EXPECT_EQ(w.candidates(i).polynomial().coefficients_x_size(), 8);
  }
  absl::StatusOr<occlusion::CandidateSet> back = FromProto(w, "candidates");
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameSet(*back, set);
  EXPECT_EQ(ToProto(*back).best_index(), w.best_index());
}

TEST(CandidateSetTest, HandBuiltSetsGiveSecondaryOrNoBest) {
  occlusion::CandidateSet set;
  set.created_for = occlusion::OcclusionClass::kFull;
  set.rules = occlusion::OcclusionClass::kFull;
  set.v_exp = Vector3d(0.5, -1.0, 0.0);
  set.evaluated_revision = 77;
  for (int i = 0; i < 3; ++i) {
    occlusion::Candidate c;
    c.i = i;
    c.polynomial = Line(Vector3d(i, 0, 1), Vector3d(1, 0, 0), 1.0);
    c.duration_s = 1.0;
    c.state = i == 0 ? occlusion::CandidateState::kDropped
                     : occlusion::CandidateState::kSecondary;
    c.drop_reason = i == 0 ? occlusion::DropReason::kNoBrakingRoom
                           : occlusion::DropReason::kNone;
    c.score.total = i == 0 ? 9.0 : 0.25 * i;  // the dropped one scores best
    if (i == 2) c.collision_time_s = 0.6;
    set.candidates.push_back(c);
  }
  const v1::CandidateSet w = ToProto(set);
  EXPECT_EQ(w.best_index(), 2);
  EXPECT_TRUE(w.has_v_exp_m());
  EXPECT_TRUE(w.candidates(2).has_collision_time_s());
  EXPECT_FALSE(w.candidates(1).has_collision_time_s());
  absl::StatusOr<occlusion::CandidateSet> back = FromProto(w, "set");
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameSet(*back, set);

  set.candidates[1].state = occlusion::CandidateState::kDropped;
  set.candidates[2].state = occlusion::CandidateState::kDropped;
  set.v_exp.reset();
  const v1::CandidateSet none = ToProto(set);
  EXPECT_EQ(none.best_index(), -1);
  EXPECT_FALSE(none.has_v_exp_m());
}

TEST(CandidateSetTest, MalformedSetsAreRejectedNamingTheField) {
  const v1::CandidateSet valid = ToProto(RealSet());
  {
    v1::CandidateSet w = valid;
    w.mutable_candidates(3)->set_index(4);
    absl::StatusOr<occlusion::CandidateSet> r = FromProto(w, "set");
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(r.status().message()),
                StartsWith("set.candidates[3].index"));
  }
  {
    v1::CandidateSet w = valid;
    w.mutable_candidates(2)
        ->mutable_polynomial()
        ->mutable_coefficients_x()
        ->RemoveLast();
    absl::StatusOr<occlusion::CandidateSet> r = FromProto(w, "set");
    EXPECT_THAT(std::string(r.status().message()),
                StartsWith("set.candidates[2].polynomial.coefficients_x"));
  }
  {
    v1::CandidateSet w = valid;
    w.mutable_candidates(0)->set_state(v1::CANDIDATE_STATE_UNSPECIFIED);
    absl::StatusOr<occlusion::CandidateSet> r = FromProto(w, "set");
    EXPECT_THAT(std::string(r.status().message()),
                StartsWith("set.candidates[0].state"));
  }
  {
    v1::CandidateSet w = valid;
    w.set_rules(v1::OCCLUSION_CLASS_UNSPECIFIED);
    absl::StatusOr<occlusion::CandidateSet> r = FromProto(w, "set");
    EXPECT_THAT(std::string(r.status().message()), StartsWith("set.rules"));
  }
  {
    v1::CandidateSet w = valid;
    w.mutable_candidates(5)->mutable_score()->set_total(kNaN);
    absl::StatusOr<occlusion::CandidateSet> r = FromProto(w, "set");
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(r.status().message()),
                StartsWith("set.candidates[5].score.total must be finite"));
  }
}

TEST(OcclusionResultTest, FullAndMinimalResultsRoundTrip) {
  occlusion::OcclusionResult full;
  full.occlusion_class = occlusion::OcclusionClass::kFull;
  full.reason = occlusion::DetectionReason::kFullDetected;
  full.t_cur = 0.5;
  full.p_cur = Vector3d(1, 2, 3);
  full.t_unk = 1.25;
  full.p_unk = Vector3d(3, 2, 1);
  full.mean_curvature_per_m = 0.125;
  full.exploration = occlusion::ExplorationGeometry{Vector3d(1, 0, 0),
                                                    Vector3d(1, 1, 0),
                                                    Vector3d(0, 1, 0),
                                                    Vector3d(2, 2, 1),
                                                    0.3,
                                                    0.7};
  full.t_c = 0.75;
  full.t_e = 0.77;
  full.cannot_stop_before_unknown = true;
  const v1::OcclusionResult w = ToProto(full);
  EXPECT_EQ(w.occlusion_class(), v1::OCCLUSION_CLASS_FULL);
  EXPECT_EQ(w.reason(), v1::DETECTION_REASON_FULL_DETECTED);
  EXPECT_EQ(w.exploration().v_unk_m().z(), 1.0);
  absl::StatusOr<occlusion::OcclusionResult> back = FromProto(w, "occlusion");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->occlusion_class, full.occlusion_class);
  EXPECT_EQ(back->reason, full.reason);
  EXPECT_EQ(back->t_cur, 0.5);
  EXPECT_EQ(back->p_cur, full.p_cur);
  EXPECT_EQ(back->t_unk, full.t_unk);
  EXPECT_EQ(back->p_unk, full.p_unk);
  EXPECT_EQ(back->mean_curvature_per_m, full.mean_curvature_per_m);
  ASSERT_TRUE(back->exploration.has_value());
  EXPECT_EQ(back->exploration->p_bou, full.exploration->p_bou);
  EXPECT_EQ(back->exploration->v_unk, full.exploration->v_unk);
  EXPECT_EQ(back->exploration->cosine_distance, 0.3);
  EXPECT_EQ(back->exploration->size_ratio, 0.7);
  EXPECT_EQ(back->t_c, full.t_c);
  EXPECT_EQ(back->t_e, full.t_e);
  EXPECT_TRUE(back->cannot_stop_before_unknown);

  occlusion::OcclusionResult minimal;  // FREE, nothing optional
  const v1::OcclusionResult wm = ToProto(minimal);
  EXPECT_FALSE(wm.has_t_unk_s());
  EXPECT_FALSE(wm.has_p_unk_m());
  EXPECT_FALSE(wm.has_exploration());
  EXPECT_FALSE(wm.has_t_e_s());
  absl::StatusOr<occlusion::OcclusionResult> mback = FromProto(wm, "o");
  ASSERT_TRUE(mback.ok());
  EXPECT_EQ(mback->occlusion_class, occlusion::OcclusionClass::kFree);
  EXPECT_FALSE(mback->t_unk || mback->p_unk || mback->mean_curvature_per_m ||
               mback->exploration || mback->t_c || mback->t_e);

  v1::OcclusionResult bad = w;
  bad.set_t_c_s(kNaN);
  EXPECT_THAT(std::string(FromProto(bad, "occlusion").status().message()),
              StartsWith("occlusion.t_c_s must be finite"));
  bad = w;
  bad.set_occlusion_class(v1::OCCLUSION_CLASS_UNSPECIFIED);
  EXPECT_EQ(FromProto(bad, "occlusion").status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(SwitchDecisionTest, SwitchCarriesTheDecisionFields) {
  session::CandidateDecision d;
  d.kind = occlusion::SwitchKind::kSwitch;
  d.decision.emplace();
  d.decision->kind = occlusion::SwitchKind::kSwitch;
  d.decision->collision_time = 2.5;
  d.decision->candidate_index = 3;
  d.decision->secondary = true;
  d.decision->candidate_flown_s = 0.7;
  initial::InitialPlan connector;
  connector.local_goal = Vector3d(5, 1, 1);
  connector.reached_final_goal = true;
  connector.guide_path = {Vector3d(1, 1, 1), Vector3d(5, 1, 1)};
  connector.astar_expansions = 321;
  d.decision->connector = connector;
  d.decision->rejected = {{1, absl::NotFoundError("no path")},
                          {2, absl::ResourceExhaustedError("limit")}};
  const v1::SwitchDecision w = ToProto(d);
  EXPECT_EQ(w.kind(), v1::SWITCH_KIND_SWITCH);
  EXPECT_EQ(w.collision_time_s(), 2.5);
  EXPECT_EQ(w.candidate_index(), 3);
  EXPECT_TRUE(w.secondary());
  EXPECT_EQ(w.candidate_flown_s(), 0.7);
  ASSERT_TRUE(w.has_connector());
  EXPECT_EQ(w.connector().local_goal_m().x(), 5.0);
  EXPECT_TRUE(w.connector().reached_final_goal());
  ASSERT_EQ(w.connector().guide_path_m_size(), 2);
  EXPECT_EQ(w.connector().guide_path_m(1).x(), 5.0);
  EXPECT_EQ(w.connector().astar_expansions(), 321);
  ASSERT_EQ(w.rejected_size(), 2);
  EXPECT_EQ(w.rejected(0).candidate_index(), 1);
  EXPECT_EQ(w.rejected(0).code(), 5);  // google.rpc.Code NOT_FOUND
  EXPECT_EQ(w.rejected(0).message(), "no path");
  EXPECT_EQ(w.rejected(1).code(), 8);  // RESOURCE_EXHAUSTED
  EXPECT_FALSE(w.replanned());
}

TEST(SwitchDecisionTest, OtherKindsHaveNoCandidateIndex) {
  session::CandidateDecision d;
  d.kind = occlusion::SwitchKind::kNoCandidate;
  d.decision.emplace();
  d.decision->kind = occlusion::SwitchKind::kNoCandidate;
  d.decision->collision_time = 1.0;
  d.decision->candidate_index = 4;  // not meaningful for this kind
  d.replanned = true;
  const v1::SwitchDecision w = ToProto(d);
  EXPECT_EQ(w.kind(), v1::SWITCH_KIND_NO_CANDIDATE);
  EXPECT_EQ(w.candidate_index(), -1);
  EXPECT_TRUE(w.has_collision_time_s());
  EXPECT_FALSE(w.has_connector());
  EXPECT_TRUE(w.replanned());

  const v1::SwitchDecision keep = ToProto(session::CandidateDecision{});
  EXPECT_EQ(keep.kind(), v1::SWITCH_KIND_KEEP);
  EXPECT_EQ(keep.candidate_index(), -1);
  EXPECT_FALSE(keep.has_collision_time_s());
}

TEST(ResultsTest, MapUpdatePlanInfoDecisionsAndCounters) {
  session::MapUpdateResult update;
  update.stats = map::InsertStats{10, 20, 3, 4, 5, 6};
  update.revision = 99;
  update.candidates_rescored = 7;
  v1::MapUpdate w = ToProto(update);
  EXPECT_EQ(w.stats().rays(), 10);
  EXPECT_EQ(w.stats().points_in(), 20);
  EXPECT_EQ(w.stats().no_return(), 3);
  EXPECT_EQ(w.stats().outside_bounds(), 4);
  EXPECT_EQ(w.stats().occupied_updates(), 5);
  EXPECT_EQ(w.stats().free_updates(), 6);
  EXPECT_EQ(w.map_revision(), 99u);
  EXPECT_EQ(w.candidates_rescored(), 7);
  EXPECT_FALSE(w.has_active_collision_stamp_s());
  update.active_collision_stamp_s = 12.25;
  w = ToProto(update);
  ASSERT_TRUE(w.has_active_collision_stamp_s());
  EXPECT_EQ(w.active_collision_stamp_s(), 12.25);

  initial::InitialPlan plan;
  plan.local_goal = Vector3d(1, 2, 3);
  plan.local_goal_moved = true;
  plan.astar_path = {Vector3d::Zero()};  // not on the wire
  plan.guide_path = {Vector3d::Zero(), Vector3d(1, 2, 3)};
  plan.optimizer_iterations = 11;
  plan.rebound_rounds = 2;
  plan.time_reallocations = 1;
  plan.unoptimized_fallbacks = 3;
  plan.slow_seeds = 4;
  const v1::PlanInfo info = ToProto(plan);
  EXPECT_EQ(info.local_goal_m().z(), 3.0);
  EXPECT_TRUE(info.local_goal_moved());
  EXPECT_FALSE(info.reached_final_goal());
  EXPECT_EQ(info.guide_path_m_size(), 2);
  EXPECT_EQ(info.optimizer_iterations(), 11);
  EXPECT_EQ(info.rebound_rounds(), 2);
  EXPECT_EQ(info.time_reallocations(), 1);
  EXPECT_EQ(info.unoptimized_fallbacks(), 3);
  EXPECT_EQ(info.slow_seeds(), 4);

  const session::DecisionRecord record{4.5, session::DecisionKind::kDiscard,
                                       "passed p_e"};
  const v1::Decision wd = ToProto(record);
  EXPECT_EQ(wd.kind(), v1::DECISION_KIND_DISCARD);
  const session::DecisionRecord back = FromProto(wd);
  EXPECT_EQ(back.stamp_s, 4.5);
  EXPECT_EQ(back.kind, session::DecisionKind::kDiscard);
  EXPECT_EQ(back.detail, "passed p_e");
  v1::Decision unspecified = wd;
  unspecified.set_kind(v1::DECISION_KIND_UNSPECIFIED);
  EXPECT_EQ(FromProto(unspecified).kind, session::DecisionKind::kPlanInitial);

  const session::SessionCounters counters{1, 2, 3, 4, 5, 6, 7, 8, 9, 10};
  const v1::SessionCounters wc = ToProto(counters);
  EXPECT_EQ(wc.plans(), 1);
  EXPECT_EQ(wc.full_occlusions(), 6);
  EXPECT_EQ(wc.no_candidate_fallbacks(), 10);
  const session::SessionCounters cb = FromProto(wc);
  EXPECT_EQ(cb.plans, 1);
  EXPECT_EQ(cb.replans, 2);
  EXPECT_EQ(cb.replan_failures, 3);
  EXPECT_EQ(cb.emergency_stops, 4);
  EXPECT_EQ(cb.partial_occlusions, 5);
  EXPECT_EQ(cb.full_occlusions, 6);
  EXPECT_EQ(cb.cannot_stop_before_unknown, 7);
  EXPECT_EQ(cb.switches, 8);
  EXPECT_EQ(cb.discards, 9);
  EXPECT_EQ(cb.no_candidate_fallbacks, 10);
}

// ------------------------------------------------------------------- enums

// Every enumerator both ways, and the reverse mapping rejects UNSPECIFIED
// and values outside the enum.
template <typename Core, typename Wire>
void ExpectEnumMapping(const std::vector<std::pair<Core, Wire>>& table,
                       bool unspecified_is_valid) {
  for (const auto& [core, wire] : table) {
    EXPECT_EQ(ToProto(core), wire) << static_cast<int>(core);
    absl::StatusOr<Core> back = FromProto(wire, "f");
    ASSERT_TRUE(back.ok()) << back.status();
    EXPECT_EQ(*back, core);
  }
  if (!unspecified_is_valid) {
    absl::StatusOr<Core> zero = FromProto(static_cast<Wire>(0), "f");
    EXPECT_EQ(zero.status().code(), absl::StatusCode::kInvalidArgument);
  }
  absl::StatusOr<Core> outside = FromProto(static_cast<Wire>(1000), "f");
  EXPECT_EQ(outside.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(outside.status().message()), StartsWith("f"));
}

TEST(EnumTest, EveryEnumeratorMaps) {
  using session::DecisionKind;
  using session::PlannerMode;
  ExpectEnumMapping<PlannerMode, v1::PlannerMode>(
      {{PlannerMode::kFramework, v1::PLANNER_MODE_FRAMEWORK},
       {PlannerMode::kOptimistic, v1::PLANNER_MODE_OPTIMISTIC},
       {PlannerMode::kConservative, v1::PLANNER_MODE_CONSERVATIVE}},
      true);
  EXPECT_EQ(*FromProto(v1::PLANNER_MODE_UNSPECIFIED, "mode"),
            PlannerMode::kFramework);

  using occlusion::OcclusionClass;
  ExpectEnumMapping<OcclusionClass, v1::OcclusionClass>(
      {{OcclusionClass::kFree, v1::OCCLUSION_CLASS_FREE},
       {OcclusionClass::kPartial, v1::OCCLUSION_CLASS_PARTIAL},
       {OcclusionClass::kFull, v1::OCCLUSION_CLASS_FULL}},
      false);

  using occlusion::DetectionReason;
  ExpectEnumMapping<DetectionReason, v1::DetectionReason>(
      {{DetectionReason::kNoUnknownAhead,
        v1::DETECTION_REASON_NO_UNKNOWN_AHEAD},
       {DetectionReason::kGoalLineClear, v1::DETECTION_REASON_GOAL_LINE_CLEAR},
       {DetectionReason::kPartialDetected,
        v1::DETECTION_REASON_PARTIAL_DETECTED},
       {DetectionReason::kMildCurvature, v1::DETECTION_REASON_MILD_CURVATURE},
       {DetectionReason::kTangentNeverDiverges,
        v1::DETECTION_REASON_TANGENT_NEVER_DIVERGES},
       {DetectionReason::kFullDetected, v1::DETECTION_REASON_FULL_DETECTED},
       {DetectionReason::kDirectionMismatch,
        v1::DETECTION_REASON_DIRECTION_MISMATCH},
       {DetectionReason::kObstacleSmall, v1::DETECTION_REASON_OBSTACLE_SMALL},
       {DetectionReason::kNoBoundary, v1::DETECTION_REASON_NO_BOUNDARY}},
      false);

  using occlusion::CandidateState;
  ExpectEnumMapping<CandidateState, v1::CandidateState>(
      {{CandidateState::kLive, v1::CANDIDATE_STATE_LIVE},
       {CandidateState::kPrimary, v1::CANDIDATE_STATE_PRIMARY},
       {CandidateState::kSecondary, v1::CANDIDATE_STATE_SECONDARY},
       {CandidateState::kDropped, v1::CANDIDATE_STATE_DROPPED}},
      false);

  using occlusion::DropReason;
  ExpectEnumMapping<DropReason, v1::DropReason>(
      {{DropReason::kNone, v1::DROP_REASON_NONE},
       {DropReason::kOutOfBounds, v1::DROP_REASON_OUT_OF_BOUNDS},
       {DropReason::kAboveAltitude, v1::DROP_REASON_ABOVE_ALTITUDE},
       {DropReason::kBeyondLimits, v1::DROP_REASON_BEYOND_LIMITS},
       {DropReason::kCollision, v1::DROP_REASON_COLLISION},
       {DropReason::kNoBrakingRoom, v1::DROP_REASON_NO_BRAKING_ROOM}},
      true);

  using occlusion::SwitchKind;
  ExpectEnumMapping<SwitchKind, v1::SwitchKind>(
      {{SwitchKind::kKeep, v1::SWITCH_KIND_KEEP},
       {SwitchKind::kSwitch, v1::SWITCH_KIND_SWITCH},
       {SwitchKind::kDiscard, v1::SWITCH_KIND_DISCARD},
       {SwitchKind::kNoCandidate, v1::SWITCH_KIND_NO_CANDIDATE}},
      false);

  ExpectEnumMapping<DecisionKind, v1::DecisionKind>(
      {{DecisionKind::kPlanInitial, v1::DECISION_KIND_PLAN_INITIAL},
       {DecisionKind::kReplanCollision, v1::DECISION_KIND_REPLAN_COLLISION},
       {DecisionKind::kReplanPeriodic, v1::DECISION_KIND_REPLAN_PERIODIC},
       {DecisionKind::kReplanFallback, v1::DECISION_KIND_REPLAN_FALLBACK},
       {DecisionKind::kReplanFailed, v1::DECISION_KIND_REPLAN_FAILED},
       {DecisionKind::kEmergencyStop, v1::DECISION_KIND_EMERGENCY_STOP},
       {DecisionKind::kCandidatesCreated, v1::DECISION_KIND_CANDIDATES_CREATED},
       {DecisionKind::kSwitch, v1::DECISION_KIND_SWITCH},
       {DecisionKind::kDiscard, v1::DECISION_KIND_DISCARD},
       {DecisionKind::kGoalReached, v1::DECISION_KIND_GOAL_REACHED}},
      false);
}

// ------------------------------------------------------------------ status

TEST(StatusTest, FreshAndPlannedSessions) {
  absl::StatusOr<std::unique_ptr<session::VehicleSession>> session =
      session::VehicleSession::Create(SessionConfig{});
  ASSERT_TRUE(session.ok()) << session.status();
  const v1::VehicleStatus fresh = StatusOf(**session);
  EXPECT_FALSE(fresh.has_trajectory());
  EXPECT_EQ(fresh.trajectory_id(), 0u);
  EXPECT_FALSE(fresh.has_goal_m());
  EXPECT_FALSE(fresh.candidates_live());
  EXPECT_FALSE(fresh.goal_reached());
  EXPECT_FALSE(fresh.has_last_stamp_s());
  EXPECT_EQ(fresh.map_revision(), (*session)->map().revision());
  EXPECT_EQ(fresh.counters().plans(), 0);

  session::VehicleState state;
  state.p = Vector3d(0, 0, 1);
  state.stamp_s = 10.0;
  absl::StatusOr<session::PlanResult> plan =
      (*session)->PlanInitial(state, Vector3d(3, 0, 1));
  ASSERT_TRUE(plan.ok()) << plan.status();
  const v1::VehicleStatus planned = StatusOf(**session);
  EXPECT_TRUE(planned.has_trajectory());
  EXPECT_EQ(planned.trajectory_id(), 1u);  // ids start at 1
  ASSERT_TRUE(planned.has_goal_m());
  EXPECT_EQ(planned.goal_m().x(), 3.0);
  EXPECT_EQ(planned.goal_m().z(), 1.0);
  EXPECT_EQ(planned.counters().plans(), 1);
  ASSERT_TRUE(planned.has_last_stamp_s());
  EXPECT_EQ(planned.last_stamp_s(), 10.0);
  EXPECT_FALSE(planned.goal_reached());

  // At the goal (distance 0 <= goal_tolerance_m).
  state.p = Vector3d(3, 0, 1);
  state.stamp_s = 11.0;
  absl::StatusOr<session::StepResult> step = (*session)->Step(nullptr, state);
  ASSERT_TRUE(step.ok()) << step.status();
  const v1::VehicleStatus reached = StatusOf(**session);
  EXPECT_TRUE(reached.goal_reached());
  EXPECT_EQ(reached.last_stamp_s(), 11.0);
}

// Every value the wire enum defines (but UNSPECIFIED, where it is not a
// value) converts to the core and back to itself, so a value added to the
// proto without its pair in the table fails here; a number the enum does
// not define is InvalidArgument naming the field, the number and the enum.
template <typename Wire>
void ExpectEveryWireValueRoundTrips(bool unspecified_is_a_value) {
  const google::protobuf::EnumDescriptor* d =
      google::protobuf::GetEnumDescriptor<Wire>();
  SCOPED_TRACE(d->name());
  for (int i = 0; i < d->value_count(); ++i) {
    const Wire w = static_cast<Wire>(d->value(i)->number());
    if (w == 0 && !unspecified_is_a_value) {
      EXPECT_EQ(FromProto(w, "f").status().code(),
                absl::StatusCode::kInvalidArgument);
      continue;
    }
    auto core = FromProto(w, "f");
    ASSERT_TRUE(core.ok()) << d->value(i)->name() << ": " << core.status();
    EXPECT_EQ(ToProto(*core), w) << d->value(i)->name();
  }
  auto bad = FromProto(static_cast<Wire>(97), "x.y");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(bad.status().message()),
              ::testing::StartsWith("x.y 97 is not a " + d->name()));
}

TEST(EnumTest, EveryWireValueRoundTripsAndUnknownNumbersNameTheField) {
  ExpectEveryWireValueRoundTrips<v1::OcclusionClass>(false);
  ExpectEveryWireValueRoundTrips<v1::DetectionReason>(false);
  ExpectEveryWireValueRoundTrips<v1::CandidateState>(false);
  ExpectEveryWireValueRoundTrips<v1::DropReason>(true);  // NONE is 0
  ExpectEveryWireValueRoundTrips<v1::DecisionKind>(false);
  ExpectEveryWireValueRoundTrips<v1::SwitchKind>(false);
  // PlannerMode: UNSPECIFIED is the framework (the default mode).
  EXPECT_EQ(*FromProto(v1::PLANNER_MODE_UNSPECIFIED, "mode"),
            session::PlannerMode::kFramework);
  for (v1::PlannerMode m :
       {v1::PLANNER_MODE_FRAMEWORK, v1::PLANNER_MODE_OPTIMISTIC,
        v1::PLANNER_MODE_CONSERVATIVE}) {
    EXPECT_EQ(ToProto(*FromProto(m, "mode")), m);
  }
}

TEST(EnumTest, ConfigEnumsRoundTripAndABadNumberNamesItsPath) {
  for (v1::InitialPlannerKind k :
       {v1::INITIAL_PLANNER_GUIDED, v1::INITIAL_PLANNER_EGO}) {
    v1::VehicleConfig w;
    w.set_mode(v1::PLANNER_MODE_OPTIMISTIC);
    w.set_initial_planner(k);
    absl::StatusOr<session::SessionConfig> c =
        ToSessionConfig(w, session::SessionConfig{});
    ASSERT_TRUE(c.ok()) << c.status();
    EXPECT_EQ(ToProto(*c).initial_planner(), k);
  }
  v1::VehicleConfig w;
  w.set_mode(static_cast<v1::PlannerMode>(7));
  absl::StatusOr<session::SessionConfig> c =
      ToSessionConfig(w, session::SessionConfig{});
  EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(c.status().message()),
              ::testing::StartsWith("config.mode 7 is not a PlannerMode (one "
                                    "of PLANNER_MODE_FRAMEWORK"));
}

}  // namespace
}  // namespace blindspot::convert
