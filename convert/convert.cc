#include "convert/convert.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>

#include <algorithm>
#include <array>
#include <climits>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <utility>
#include <variant>

#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "core/map/pose_wire.h"

namespace blindspot::convert {
namespace {

// ------------------------------------------------------------ enum tables

// Each enum's wire <-> core mapping is listed once, as pairs; both
// directions read it. A wire value without a pair (UNSPECIFIED where it is
// not a value, or a number the enum does not define) is InvalidArgument
// naming the field, the number and the values the wire defines.
template <typename Core, typename Wire, size_t N>
using EnumPairs = std::array<std::pair<Core, Wire>, N>;

template <typename Core, typename Wire, size_t N>
Wire WireOf(const EnumPairs<Core, Wire, N>& pairs, Core c, Wire fallback) {
  for (const auto& [core, wire] : pairs) {
    if (core == c) return wire;
  }
  return fallback;
}

template <typename Core, typename Wire, size_t N>
absl::StatusOr<Core> CoreOf(const EnumPairs<Core, Wire, N>& pairs, Wire w,
                            absl::string_view field) {
  for (const auto& [core, wire] : pairs) {
    if (wire == w) return core;
  }
  const google::protobuf::EnumDescriptor* d =
      google::protobuf::GetEnumDescriptor<Wire>();
  std::string values;
  for (const auto& [core, wire] : pairs) {
    const google::protobuf::EnumValueDescriptor* v =
        d->FindValueByNumber(static_cast<int>(wire));
    absl::StrAppend(&values, values.empty() ? "" : ", ",
                    v != nullptr ? v->name() : std::to_string(wire));
  }
  return absl::InvalidArgumentError(
      absl::StrCat(field, " ", static_cast<int>(w), " is not a ", d->name(),
                   " (one of ", values, ")"));
}

constexpr EnumPairs<session::PlannerMode, v1::PlannerMode, 3> kPlannerModes{{
    {session::PlannerMode::kFramework, v1::PLANNER_MODE_FRAMEWORK},
    {session::PlannerMode::kOptimistic, v1::PLANNER_MODE_OPTIMISTIC},
    {session::PlannerMode::kConservative, v1::PLANNER_MODE_CONSERVATIVE},
}};
constexpr EnumPairs<session::InitialPlannerKind, v1::InitialPlannerKind, 2>
    kInitialPlanners{{
        {session::InitialPlannerKind::kGuided, v1::INITIAL_PLANNER_GUIDED},
        {session::InitialPlannerKind::kEgo, v1::INITIAL_PLANNER_EGO},
    }};
constexpr EnumPairs<map::DepthIntegration, v1::DepthIntegration, 2>
    kDepthIntegrations{{
        {map::DepthIntegration::kRaycast, v1::DEPTH_INTEGRATION_RAYCAST},
        {map::DepthIntegration::kProjective, v1::DEPTH_INTEGRATION_PROJECTIVE},
    }};
constexpr EnumPairs<occlusion::OcclusionClass, v1::OcclusionClass, 3>
    kOcclusionClasses{{
        {occlusion::OcclusionClass::kFree, v1::OCCLUSION_CLASS_FREE},
        {occlusion::OcclusionClass::kPartial, v1::OCCLUSION_CLASS_PARTIAL},
        {occlusion::OcclusionClass::kFull, v1::OCCLUSION_CLASS_FULL},
    }};
constexpr EnumPairs<occlusion::DetectionReason, v1::DetectionReason, 9>
    kDetectionReasons{{
        {occlusion::DetectionReason::kNoUnknownAhead,
         v1::DETECTION_REASON_NO_UNKNOWN_AHEAD},
        {occlusion::DetectionReason::kGoalLineClear,
         v1::DETECTION_REASON_GOAL_LINE_CLEAR},
        {occlusion::DetectionReason::kPartialDetected,
         v1::DETECTION_REASON_PARTIAL_DETECTED},
        {occlusion::DetectionReason::kMildCurvature,
         v1::DETECTION_REASON_MILD_CURVATURE},
        {occlusion::DetectionReason::kTangentNeverDiverges,
         v1::DETECTION_REASON_TANGENT_NEVER_DIVERGES},
        {occlusion::DetectionReason::kFullDetected,
         v1::DETECTION_REASON_FULL_DETECTED},
        {occlusion::DetectionReason::kDirectionMismatch,
         v1::DETECTION_REASON_DIRECTION_MISMATCH},
        {occlusion::DetectionReason::kObstacleSmall,
         v1::DETECTION_REASON_OBSTACLE_SMALL},
        {occlusion::DetectionReason::kNoBoundary,
         v1::DETECTION_REASON_NO_BOUNDARY},
    }};
constexpr EnumPairs<occlusion::CandidateState, v1::CandidateState, 4>
    kCandidateStates{{
        {occlusion::CandidateState::kLive, v1::CANDIDATE_STATE_LIVE},
        {occlusion::CandidateState::kPrimary, v1::CANDIDATE_STATE_PRIMARY},
        {occlusion::CandidateState::kSecondary, v1::CANDIDATE_STATE_SECONDARY},
        {occlusion::CandidateState::kDropped, v1::CANDIDATE_STATE_DROPPED},
    }};
// DropReason has no UNSPECIFIED: NONE is 0 on both sides.
constexpr EnumPairs<occlusion::DropReason, v1::DropReason, 6> kDropReasons{{
    {occlusion::DropReason::kNone, v1::DROP_REASON_NONE},
    {occlusion::DropReason::kOutOfBounds, v1::DROP_REASON_OUT_OF_BOUNDS},
    {occlusion::DropReason::kAboveAltitude, v1::DROP_REASON_ABOVE_ALTITUDE},
    {occlusion::DropReason::kBeyondLimits, v1::DROP_REASON_BEYOND_LIMITS},
    {occlusion::DropReason::kCollision, v1::DROP_REASON_COLLISION},
    {occlusion::DropReason::kNoBrakingRoom, v1::DROP_REASON_NO_BRAKING_ROOM},
}};
constexpr EnumPairs<session::DecisionKind, v1::DecisionKind, 10> kDecisionKinds{
    {
        {session::DecisionKind::kPlanInitial, v1::DECISION_KIND_PLAN_INITIAL},
        {session::DecisionKind::kReplanCollision,
         v1::DECISION_KIND_REPLAN_COLLISION},
        {session::DecisionKind::kReplanPeriodic,
         v1::DECISION_KIND_REPLAN_PERIODIC},
        {session::DecisionKind::kReplanFallback,
         v1::DECISION_KIND_REPLAN_FALLBACK},
        {session::DecisionKind::kReplanFailed, v1::DECISION_KIND_REPLAN_FAILED},
        {session::DecisionKind::kEmergencyStop,
         v1::DECISION_KIND_EMERGENCY_STOP},
        {session::DecisionKind::kCandidatesCreated,
         v1::DECISION_KIND_CANDIDATES_CREATED},
        {session::DecisionKind::kSwitch, v1::DECISION_KIND_SWITCH},
        {session::DecisionKind::kDiscard, v1::DECISION_KIND_DISCARD},
        {session::DecisionKind::kGoalReached, v1::DECISION_KIND_GOAL_REACHED},
    }};
constexpr EnumPairs<occlusion::SwitchKind, v1::SwitchKind, 4> kSwitchKinds{{
    {occlusion::SwitchKind::kKeep, v1::SWITCH_KIND_KEEP},
    {occlusion::SwitchKind::kSwitch, v1::SWITCH_KIND_SWITCH},
    {occlusion::SwitchKind::kDiscard, v1::SWITCH_KIND_DISCARD},
    {occlusion::SwitchKind::kNoCandidate, v1::SWITCH_KIND_NO_CANDIDATE},
}};

using Eigen::Vector3d;
using trajectory::PiecewiseTrajectory;
using trajectory::Polynomial7;
using trajectory::UniformBspline;

constexpr double kInf = std::numeric_limits<double>::infinity();
// CheckSampleInterval's limit on duration / interval.
constexpr double kMaxSamples = 100'000.0;
// Below this norm a quaternion has no direction (types.proto).
constexpr double kMinQuaternionNorm = 1e-6;

absl::Status InvalidArgument(absl::string_view path, absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(path, " ", what));
}

// Collects the first error of a sequence of checks, so that a conversion
// reads as a list of fields; later checks are skipped once one failed.
class Checker {
 public:
  bool ok() const { return status_.ok(); }
  const absl::Status& status() const { return status_; }
  void Fail(absl::Status s) {
    if (status_.ok()) status_ = std::move(s);
  }

  // `value` must be finite.
  void Finite(double value, const std::string& path) {
    if (ok() && !std::isfinite(value)) {
      Fail(InvalidArgument(path, absl::StrCat("must be finite, got ", value)));
    }
  }
  void Vec(const v1::Vec3& v, const std::string& path, Vector3d* out) {
    if (!ok()) return;
    absl::StatusOr<Vector3d> r = FromProto(v, path);
    if (!r.ok()) {
      Fail(r.status());
      return;
    }
    *out = *r;
  }
  // An optional double of the wire onto an optional of the core.
  void OptionalFinite(bool has, double value, const std::string& path,
                      std::optional<double>* out) {
    if (!ok() || !has) return;
    Finite(value, path);
    if (ok()) *out = value;
  }

 private:
  absl::Status status_;
};

// ------------------------------------------------------------------ config

// Applies the set fields of the wire configuration onto the core one,
// checking that doubles are finite; "config.<section>.<field>" names them.
class ConfigApplier {
 public:
  void Set(bool has, double value, const char* path, double* out) {
    if (!status_.ok() || !has) return;
    if (!std::isfinite(value)) {
      status_ = InvalidArgument(absl::StrCat("config.", path),
                                absl::StrCat("must be finite, got ", value));
      return;
    }
    *out = value;
  }
  // Every int32 is a valid int; the ranges are ValidateSessionConfig's.
  void Set(bool has, int32_t value, const char* /*path*/, int* out) {
    if (!status_.ok() || !has) return;
    *out = value;
  }
  void Set(bool has, bool value, const char* /*path*/, bool* out) {
    if (!status_.ok() || !has) return;
    *out = value;
  }
  void Fail(absl::Status s) {
    if (status_.ok()) status_ = std::move(s);
  }
  const absl::Status& status() const { return status_; }

 private:
  absl::Status status_;
};

// APPLY(a, msg, "section", field, &out): msg.has_field() / msg.field()
// under the path "section.field". A macro so that the presence test, the
// value and the path can never name different fields.
#define BLINDSPOT_APPLY(applier, msg, section, field, out) \
  (applier).Set((msg).has_##field(), (msg).field(), section "." #field, out)

// Core field names in ValidateSessionConfig's messages whose wire path is
// different (the wire groups the sensor and the limits, and the cycle
// parameters live in `replan`).
constexpr std::pair<absl::string_view, absl::string_view> kCoreToWirePath[] = {
    {"map.max_range_m", "sensor.range_m"},
    {"occlusion.sensor_range_m", "sensor.range_m"},
    {"occlusion.sensor_hfov_deg", "sensor.hfov_deg"},
    {"occlusion.sensor_vfov_deg", "sensor.vfov_deg"},
    {"planner.max_speed_mps", "limits.max_speed_mps"},
    {"occlusion.max_speed_mps", "limits.max_speed_mps"},
    {"planner.max_accel_mps2", "limits.max_accel_mps2"},
    {"occlusion.max_accel_mps2", "limits.max_accel_mps2"},
    {"occlusion.max_altitude_m", "limits.max_altitude_m"},
    {"replan_distance_m", "replan.replan_distance_m"},
    {"no_replan_goal_distance_m", "replan.no_replan_goal_distance_m"},
    {"emergency_horizon_s", "replan.emergency_horizon_s"},
    {"emergency_min_stop_factor", "replan.emergency_min_stop_factor"},
    {"goal_tolerance_m", "replan.goal_tolerance_m"},
    {"history_limit", "replan.history_limit"},
};

// "config." + the message, its leading field name rewritten to the wire
// path when they differ.
absl::Status WireValidationError(const absl::Status& s) {
  absl::string_view message = s.message();
  for (const auto& [core, wire] : kCoreToWirePath) {
    if (message.substr(0, core.size()) != core) continue;
    if (message.size() > core.size()) {
      const char next = message[core.size()];
      if (next != ' ' && next != '.' && next != ',' && next != ':') continue;
    }
    return absl::Status(
        s.code(), absl::StrCat("config.", wire, message.substr(core.size())));
  }
  return absl::Status(s.code(), absl::StrCat("config.", message));
}

bool IsUnboundedBox(const Vector3d& min_m, const Vector3d& max_m) {
  return (min_m.array() == -kInf).all() && (max_m.array() == kInf).all();
}

// ------------------------------------------------------------- reflection

bool SameValue(const google::protobuf::Message& a,
               const google::protobuf::Message& b,
               const google::protobuf::FieldDescriptor* f, int index) {
  using FD = google::protobuf::FieldDescriptor;
  const google::protobuf::Reflection* ra = a.GetReflection();
  const google::protobuf::Reflection* rb = b.GetReflection();
  const bool rep = index >= 0;
  const auto same_double = [](double x, double y) {
    return x == y || (std::isnan(x) && std::isnan(y));
  };
  switch (f->cpp_type()) {
    case FD::CPPTYPE_INT32:
      return rep ? ra->GetRepeatedInt32(a, f, index) ==
                       rb->GetRepeatedInt32(b, f, index)
                 : ra->GetInt32(a, f) == rb->GetInt32(b, f);
    case FD::CPPTYPE_INT64:
      return rep ? ra->GetRepeatedInt64(a, f, index) ==
                       rb->GetRepeatedInt64(b, f, index)
                 : ra->GetInt64(a, f) == rb->GetInt64(b, f);
    case FD::CPPTYPE_UINT32:
      return rep ? ra->GetRepeatedUInt32(a, f, index) ==
                       rb->GetRepeatedUInt32(b, f, index)
                 : ra->GetUInt32(a, f) == rb->GetUInt32(b, f);
    case FD::CPPTYPE_UINT64:
      return rep ? ra->GetRepeatedUInt64(a, f, index) ==
                       rb->GetRepeatedUInt64(b, f, index)
                 : ra->GetUInt64(a, f) == rb->GetUInt64(b, f);
    case FD::CPPTYPE_DOUBLE:
      return rep ? same_double(ra->GetRepeatedDouble(a, f, index),
                               rb->GetRepeatedDouble(b, f, index))
                 : same_double(ra->GetDouble(a, f), rb->GetDouble(b, f));
    case FD::CPPTYPE_FLOAT:
      return rep ? same_double(ra->GetRepeatedFloat(a, f, index),
                               rb->GetRepeatedFloat(b, f, index))
                 : same_double(ra->GetFloat(a, f), rb->GetFloat(b, f));
    case FD::CPPTYPE_BOOL:
      return rep ? ra->GetRepeatedBool(a, f, index) ==
                       rb->GetRepeatedBool(b, f, index)
                 : ra->GetBool(a, f) == rb->GetBool(b, f);
    case FD::CPPTYPE_ENUM:
      return rep ? ra->GetRepeatedEnumValue(a, f, index) ==
                       rb->GetRepeatedEnumValue(b, f, index)
                 : ra->GetEnumValue(a, f) == rb->GetEnumValue(b, f);
    case FD::CPPTYPE_STRING:
      return rep ? ra->GetRepeatedString(a, f, index) ==
                       rb->GetRepeatedString(b, f, index)
                 : ra->GetString(a, f) == rb->GetString(b, f);
    case FD::CPPTYPE_MESSAGE:
      break;  // handled by the caller
  }
  return true;
}

// The first differing field of two messages of one type, in declaration
// order, depth first.
std::optional<std::string> FirstDiff(const google::protobuf::Message& a,
                                     const google::protobuf::Message& b,
                                     const std::string& prefix) {
  using FD = google::protobuf::FieldDescriptor;
  const google::protobuf::Descriptor* d = a.GetDescriptor();
  const google::protobuf::Reflection* ra = a.GetReflection();
  const google::protobuf::Reflection* rb = b.GetReflection();
  for (int i = 0; i < d->field_count(); ++i) {
    const FD* f = d->field(i);
    const std::string path =
        prefix.empty() ? f->name() : absl::StrCat(prefix, ".", f->name());
    if (f->is_repeated()) {
      const int na = ra->FieldSize(a, f);
      const int nb = rb->FieldSize(b, f);
      for (int k = 0; k < std::min(na, nb); ++k) {
        const std::string element = absl::StrCat(path, "[", k, "]");
        if (f->cpp_type() == FD::CPPTYPE_MESSAGE) {
          if (auto diff = FirstDiff(ra->GetRepeatedMessage(a, f, k),
                                    rb->GetRepeatedMessage(b, f, k), element)) {
            return diff;
          }
        } else if (!SameValue(a, b, f, k)) {
          return element;
        }
      }
      if (na != nb) return absl::StrCat(path, "[", std::min(na, nb), "]");
      continue;
    }
    if (f->has_presence()) {
      const bool ha = ra->HasField(a, f);
      if (ha != rb->HasField(b, f)) return path;
      if (!ha) continue;
    }
    if (f->cpp_type() == FD::CPPTYPE_MESSAGE) {
      if (auto diff =
              FirstDiff(ra->GetMessage(a, f), rb->GetMessage(b, f), path)) {
        return diff;
      }
      continue;
    }
    if (!SameValue(a, b, f, -1)) return path;
  }
  return std::nullopt;
}

// ------------------------------------------------------------ trajectory

void PolynomialToProto(const Polynomial7& p, v1::PolynomialSegment* out) {
  out->set_duration_s(p.Duration());
  const Polynomial7::Coefficients& c = p.coefficients();
  for (int k = 0; k < 8; ++k) {
    out->add_coefficients_x(c(0, k));
    out->add_coefficients_y(c(1, k));
    out->add_coefficients_z(c(2, k));
  }
}

void BsplineToProto(const UniformBspline& s, v1::BsplineSegment* out) {
  out->set_degree(static_cast<uint32_t>(s.degree()));
  out->set_knot_span_s(s.knot_span_s());
  const Eigen::Matrix3Xd& q = s.control_points();
  out->mutable_control_points_xyz_m()->Reserve(static_cast<int>(q.size()));
  for (Eigen::Index j = 0; j < q.cols(); ++j) {
    out->add_control_points_xyz_m(q(0, j));
    out->add_control_points_xyz_m(q(1, j));
    out->add_control_points_xyz_m(q(2, j));
  }
}

// `allow_zero_duration`: candidates may carry a zero-length polynomial;
// trajectory segments may not.
absl::StatusOr<Polynomial7> PolynomialFromProto(const v1::PolynomialSegment& p,
                                                const std::string& path,
                                                bool allow_zero_duration) {
  const double d = p.duration_s();
  const bool duration_ok =
      std::isfinite(d) && (allow_zero_duration ? d >= 0.0 : d > 0.0);
  if (!duration_ok) {
    return InvalidArgument(
        absl::StrCat(path, ".duration_s"),
        absl::StrCat("must be finite and ", allow_zero_duration ? ">=" : ">",
                     " 0, got ", d));
  }
  using Repeated = google::protobuf::RepeatedField<double>;
  const std::pair<const Repeated*, const char*> axes[3] = {
      {&p.coefficients_x(), "coefficients_x"},
      {&p.coefficients_y(), "coefficients_y"},
      {&p.coefficients_z(), "coefficients_z"}};
  Polynomial7::Coefficients c;
  for (int axis = 0; axis < 3; ++axis) {
    const Repeated& values = *axes[axis].first;
    const std::string field = absl::StrCat(path, ".", axes[axis].second);
    if (values.size() != 8) {
      return InvalidArgument(
          field,
          absl::StrCat("must have 8 values (c_0 .. c_7), got ", values.size()));
    }
    for (int k = 0; k < 8; ++k) {
      if (!std::isfinite(values.Get(k))) {
        return InvalidArgument(
            absl::StrCat(field, "[", k, "]"),
            absl::StrCat("must be finite, got ", values.Get(k)));
      }
      c(axis, k) = values.Get(k);
    }
  }
  return Polynomial7(c, d);
}

absl::StatusOr<UniformBspline> BsplineFromProto(const v1::BsplineSegment& b,
                                                const std::string& path) {
  const uint64_t degree = b.degree();
  if (degree < 1) {
    return InvalidArgument(absl::StrCat(path, ".degree"),
                           absl::StrCat("must be >= 1, got ", degree));
  }
  const std::string points_path = absl::StrCat(path, ".control_points_xyz_m");
  const int values = b.control_points_xyz_m_size();
  if (values % 3 != 0) {
    return InvalidArgument(
        points_path,
        absl::StrCat("has ", values, " values, not a multiple of 3 (x, y, z)"));
  }
  const uint64_t n = static_cast<uint64_t>(values / 3);
  if (n < degree + 1) {
    return InvalidArgument(
        points_path, absl::StrCat("needs at least degree + 1 = ", degree + 1,
                                  " points, got ", n));
  }
  const double dt = b.knot_span_s();
  if (!(dt > 0.0) || !std::isfinite(dt)) {
    return InvalidArgument(absl::StrCat(path, ".knot_span_s"),
                           absl::StrCat("must be finite and > 0, got ", dt));
  }
  Eigen::Matrix3Xd q(3, static_cast<Eigen::Index>(n));
  for (int i = 0; i < values; ++i) {
    const double v = b.control_points_xyz_m(i);
    if (!std::isfinite(v)) {
      return InvalidArgument(absl::StrCat(points_path, "[", i, "]"),
                             absl::StrCat("must be finite, got ", v));
    }
    q(i % 3, i / 3) = v;
  }
  const double duration = static_cast<double>(n - degree) * dt;
  if (!std::isfinite(duration)) {
    return InvalidArgument(
        path, "has a non-finite duration (points - degree) * knot_span_s");
  }
  // degree < n <= INT_MAX / 3 here, so the cast is exact.
  return UniformBspline(std::move(q), dt, static_cast<int>(degree));
}

double SegmentDuration(const PiecewiseTrajectory::Segment& s) {
  return std::visit([](const auto& seg) { return seg.Duration(); }, s);
}

void SetSample(const trajectory::Trajectory& traj, double t,
               v1::TrajectorySample* out) {
  out->set_t_s(t);
  *out->mutable_position_m() = ToProto(traj.Position(t));
  *out->mutable_velocity_mps() = ToProto(traj.Velocity(t));
  *out->mutable_acceleration_mps2() = ToProto(traj.Acceleration(t));
}

// ------------------------------------------------------------ little endian

void AppendLittleEndian(uint32_t bits, int bytes, std::string* out) {
  for (int i = 0; i < bytes; ++i) {
    out->push_back(static_cast<char>((bits >> (8 * i)) & 0xffu));
  }
}

uint32_t ReadLittleEndian(const char* p, int bytes) {
  uint32_t bits = 0;
  for (int i = 0; i < bytes; ++i) {
    bits |= static_cast<uint32_t>(static_cast<unsigned char>(p[i])) << (8 * i);
  }
  return bits;
}

}  // namespace

// ------------------------------------------------------------------ config

absl::StatusOr<session::SessionConfig> ToSessionConfig(
    const v1::VehicleConfig& config, const session::SessionConfig& defaults) {
  session::SessionConfig c = defaults;
  ConfigApplier a;

  // UNSPECIFIED keeps the base's value.
  if (config.mode() != v1::PLANNER_MODE_UNSPECIFIED) {
    absl::StatusOr<session::PlannerMode> mode =
        CoreOf(kPlannerModes, config.mode(), "config.mode");
    if (!mode.ok()) return mode.status();
    c.mode = *mode;
  }
  if (config.initial_planner() != v1::INITIAL_PLANNER_UNSPECIFIED) {
    absl::StatusOr<session::InitialPlannerKind> kind = CoreOf(
        kInitialPlanners, config.initial_planner(), "config.initial_planner");
    if (!kind.ok()) return kind.status();
    c.initial_planner = *kind;
  }
  // Not on the wire: the mode decides it, as VehicleSession::Create does
  // (and the conservative mode plans with the guided planner).
  c.planner.astar.unknown_is_occupied =
      c.mode == session::PlannerMode::kConservative;
  if (c.mode == session::PlannerMode::kConservative) {
    c.initial_planner = session::InitialPlannerKind::kGuided;
  }

  if (config.has_map()) {
    const v1::MapConfig& m = config.map();
    map::OccupancyMapConfig& mc = c.map;
    BLINDSPOT_APPLY(a, m, "map", resolution_m, &mc.resolution_m);
    BLINDSPOT_APPLY(a, m, "map", window_recenter_distance_m,
                    &mc.window_recenter_distance_m);
    BLINDSPOT_APPLY(a, m, "map", prob_hit, &mc.prob_hit);
    BLINDSPOT_APPLY(a, m, "map", prob_miss, &mc.prob_miss);
    BLINDSPOT_APPLY(a, m, "map", clamping_min, &mc.clamping_min);
    BLINDSPOT_APPLY(a, m, "map", clamping_max, &mc.clamping_max);
    BLINDSPOT_APPLY(a, m, "map", occupancy_threshold, &mc.occupancy_threshold);
    BLINDSPOT_APPLY(a, m, "map", inflation_radius_m, &mc.inflation_radius_m);
    BLINDSPOT_APPLY(a, m, "map", free_ray_stop_after_seen_cells,
                    &mc.free_ray_stop_after_seen_cells);
    BLINDSPOT_APPLY(a, m, "map", deferred_write_back_cells_per_insert,
                    &mc.deferred_write_back_cells_per_insert);
    BLINDSPOT_APPLY(a, m, "map", depth_noise_std_m, &mc.depth_noise_std_m);
    BLINDSPOT_APPLY(a, m, "map", depth_noise_quadratic_per_m,
                    &mc.depth_noise_quadratic_per_m);
    if (m.depth_integration() != v1::DEPTH_INTEGRATION_UNSPECIFIED) {
      absl::StatusOr<map::DepthIntegration> d =
          CoreOf(kDepthIntegrations, m.depth_integration(),
                 "config.map.depth_integration");
      if (d.ok()) {
        mc.depth_integration = *d;
      } else {
        a.Fail(d.status());
      }
    }
    if (a.status().ok() && m.has_window_size_m()) {
      absl::StatusOr<Vector3d> size =
          FromProto(m.window_size_m(), "config.map.window_size_m");
      if (size.ok()) {
        mc.window_size_m = *size;
      } else {
        a.Fail(size.status());
      }
    }
    if (a.status().ok() && m.has_bounds_m()) {
      const v1::Box& box = m.bounds_m();
      const Vector3d min_m(box.min_m().x(), box.min_m().y(), box.min_m().z());
      const Vector3d max_m(box.max_m().x(), box.max_m().y(), box.max_m().z());
      if (IsUnboundedBox(min_m, max_m)) {
        mc.bounds_m = Eigen::AlignedBox3d();  // empty: unbounded
      } else if (!min_m.allFinite() || !max_m.allFinite()) {
        a.Fail(absl::InvalidArgumentError(
            "config.map.bounds_m corners must be finite (or min_m all -inf "
            "and max_m all +inf for an unbounded map)"));
      } else if ((min_m.array() > max_m.array()).any()) {
        a.Fail(absl::InvalidArgumentError(absl::StrCat(
            "config.map.bounds_m must have min_m <= max_m in "
            "every axis, got min_m (",
            min_m.x(), ", ", min_m.y(), ", ", min_m.z(), ") and max_m (",
            max_m.x(), ", ", max_m.y(), ", ", max_m.z(), ")")));
      } else {
        mc.bounds_m = Eigen::AlignedBox3d(min_m, max_m);
      }
    }
  }

  if (config.has_sensor()) {
    const v1::SensorConfig& s = config.sensor();
    BLINDSPOT_APPLY(a, s, "sensor", range_m, &c.map.max_range_m);
    BLINDSPOT_APPLY(a, s, "sensor", range_m, &c.occlusion.sensor_range_m);
    BLINDSPOT_APPLY(a, s, "sensor", hfov_deg, &c.occlusion.sensor_hfov_deg);
    BLINDSPOT_APPLY(a, s, "sensor", vfov_deg, &c.occlusion.sensor_vfov_deg);
  }

  if (config.has_limits()) {
    const v1::LimitsConfig& l = config.limits();
    BLINDSPOT_APPLY(a, l, "limits", max_speed_mps, &c.planner.max_speed_mps);
    BLINDSPOT_APPLY(a, l, "limits", max_speed_mps, &c.occlusion.max_speed_mps);
    BLINDSPOT_APPLY(a, l, "limits", max_accel_mps2, &c.planner.max_accel_mps2);
    BLINDSPOT_APPLY(a, l, "limits", max_accel_mps2,
                    &c.occlusion.max_accel_mps2);
    BLINDSPOT_APPLY(a, l, "limits", max_altitude_m,
                    &c.occlusion.max_altitude_m);
  }

  if (config.has_planner()) {
    const v1::InitialPlannerConfig& p = config.planner();
    initial::InitialPlannerConfig& pc = c.planner;
    BLINDSPOT_APPLY(a, p, "planner", planning_horizon_m,
                    &pc.planning_horizon_m);
    BLINDSPOT_APPLY(a, p, "planner", control_point_spacing_m,
                    &pc.control_point_spacing_m);
    BLINDSPOT_APPLY(a, p, "planner", max_time_reallocations,
                    &pc.max_time_reallocations);
    BLINDSPOT_APPLY(a, p, "planner", limit_tolerance, &pc.limit_tolerance);
    BLINDSPOT_APPLY(a, p, "planner", feasibility_target,
                    &pc.feasibility_target);
    BLINDSPOT_APPLY(a, p, "planner", collision_check_cell_fraction,
                    &pc.collision_check_cell_fraction);
    BLINDSPOT_APPLY(a, p, "planner", fallback_speed_factor,
                    &pc.fallback_speed_factor);
    BLINDSPOT_APPLY(a, p, "planner", min_fallback_speed_fraction,
                    &pc.min_fallback_speed_fraction);
    BLINDSPOT_APPLY(a, p, "planner", window_exit, &pc.window_exit);
    if (p.has_astar()) {
      const v1::AstarConfig& s = p.astar();
      BLINDSPOT_APPLY(a, s, "planner.astar", max_expansions,
                      &pc.astar.max_expansions);
      BLINDSPOT_APPLY(a, s, "planner.astar", search_margin_m,
                      &pc.astar.search_margin_m);
      BLINDSPOT_APPLY(a, s, "planner.astar", heuristic_weight,
                      &pc.astar.heuristic_weight);
      BLINDSPOT_APPLY(a, s, "planner.astar", level_band_m,
                      &pc.astar.level_band_m);
    }
    if (p.has_optimizer()) {
      const v1::OptimizerConfig& o = p.optimizer();
      initial::BsplineOptimizerConfig& oc = pc.optimizer;
      BLINDSPOT_APPLY(a, o, "planner.optimizer", lambda_smoothness,
                      &oc.lambda_smoothness);
      BLINDSPOT_APPLY(a, o, "planner.optimizer", lambda_feasibility,
                      &oc.lambda_feasibility);
      BLINDSPOT_APPLY(a, o, "planner.optimizer", lambda_collision,
                      &oc.lambda_collision);
      BLINDSPOT_APPLY(a, o, "planner.optimizer", clearance_m, &oc.clearance_m);
      BLINDSPOT_APPLY(a, o, "planner.optimizer", max_iterations,
                      &oc.max_iterations);
      BLINDSPOT_APPLY(a, o, "planner.optimizer", gradient_tolerance,
                      &oc.gradient_tolerance);
      BLINDSPOT_APPLY(a, o, "planner.optimizer", relative_cost_tolerance,
                      &oc.relative_cost_tolerance);
      BLINDSPOT_APPLY(a, o, "planner.optimizer", max_rebound_rounds,
                      &oc.max_rebound_rounds);
    }
  }

  if (config.has_occlusion()) {
    const v1::OcclusionConfig& o = config.occlusion();
    occlusion::OcclusionConfig& oc = c.occlusion;
    BLINDSPOT_APPLY(a, o, "occlusion", curvature_threshold_per_m,
                    &oc.curvature_threshold_per_m);
    BLINDSPOT_APPLY(a, o, "occlusion", cosine_distance_threshold,
                    &oc.cosine_distance_threshold);
    BLINDSPOT_APPLY(a, o, "occlusion", size_ratio_threshold,
                    &oc.size_ratio_threshold);
    BLINDSPOT_APPLY(a, o, "occlusion", min_visibility_distance_m,
                    &oc.min_visibility_distance_m);
    BLINDSPOT_APPLY(a, o, "occlusion", arc_sampling_dt_s,
                    &oc.arc_sampling_dt_s);
    BLINDSPOT_APPLY(a, o, "occlusion", max_candidate_length_m,
                    &oc.max_candidate_length_m);
    BLINDSPOT_APPLY(a, o, "occlusion", sampling_length_scale,
                    &oc.sampling_length_scale);
    BLINDSPOT_APPLY(a, o, "occlusion", duration_scale, &oc.duration_scale);
    BLINDSPOT_APPLY(a, o, "occlusion", partial_lambda1, &oc.partial_lambda1);
    BLINDSPOT_APPLY(a, o, "occlusion", partial_lambda2, &oc.partial_lambda2);
    BLINDSPOT_APPLY(a, o, "occlusion", full_lambda1, &oc.full_lambda1);
    BLINDSPOT_APPLY(a, o, "occlusion", full_lambda2, &oc.full_lambda2);
    BLINDSPOT_APPLY(a, o, "occlusion", t_m_s, &oc.t_m_s);
    BLINDSPOT_APPLY(a, o, "occlusion", t_q_s, &oc.t_q_s);
    BLINDSPOT_APPLY(a, o, "occlusion", candidates_horizontal,
                    &oc.candidates_horizontal);
    BLINDSPOT_APPLY(a, o, "occlusion", candidates_vertical,
                    &oc.candidates_vertical);
    BLINDSPOT_APPLY(a, o, "occlusion", half_angle_horizontal_deg,
                    &oc.half_angle_horizontal_deg);
    BLINDSPOT_APPLY(a, o, "occlusion", half_angle_vertical_deg,
                    &oc.half_angle_vertical_deg);
    BLINDSPOT_APPLY(a, o, "occlusion", evaluation_dt_s, &oc.evaluation_dt_s);
    BLINDSPOT_APPLY(a, o, "occlusion", partial_w_t, &oc.partial_w_t);
    BLINDSPOT_APPLY(a, o, "occlusion", partial_w_g, &oc.partial_w_g);
    BLINDSPOT_APPLY(a, o, "occlusion", partial_w_s, &oc.partial_w_s);
    BLINDSPOT_APPLY(a, o, "occlusion", full_w_t, &oc.full_w_t);
    BLINDSPOT_APPLY(a, o, "occlusion", full_w_e, &oc.full_w_e);
    BLINDSPOT_APPLY(a, o, "occlusion", full_w_s, &oc.full_w_s);
    BLINDSPOT_APPLY(a, o, "occlusion", max_failed_connectors,
                    &oc.max_failed_connectors);
  }

  if (config.has_replan()) {
    const v1::ReplanConfig& r = config.replan();
    BLINDSPOT_APPLY(a, r, "replan", replan_distance_m, &c.replan_distance_m);
    BLINDSPOT_APPLY(a, r, "replan", no_replan_goal_distance_m,
                    &c.no_replan_goal_distance_m);
    BLINDSPOT_APPLY(a, r, "replan", emergency_horizon_s,
                    &c.emergency_horizon_s);
    BLINDSPOT_APPLY(a, r, "replan", emergency_min_stop_factor,
                    &c.emergency_min_stop_factor);
    BLINDSPOT_APPLY(a, r, "replan", goal_tolerance_m, &c.goal_tolerance_m);
    BLINDSPOT_APPLY(a, r, "replan", history_limit, &c.history_limit);
  }

  if (config.has_blind_motion()) {
    const v1::BlindMotionConfig& b = config.blind_motion();
    occlusion::BlindMotionConfig& bc = c.blind_motion;
    BLINDSPOT_APPLY(a, b, "blind_motion", enabled, &bc.enabled);
    BLINDSPOT_APPLY(a, b, "blind_motion", yaw_rate_max_deg_s,
                    &bc.yaw_rate_max_deg_s);
    BLINDSPOT_APPLY(a, b, "blind_motion", perception_delay_s,
                    &bc.perception_delay_s);
    BLINDSPOT_APPLY(a, b, "blind_motion", min_speed_mps, &bc.min_speed_mps);
  }

  if (!a.status().ok()) return a.status();
  if (absl::Status s = session::ValidateSessionConfig(c); !s.ok()) {
    return WireValidationError(s);
  }
  return c;
}

#undef BLINDSPOT_APPLY

v1::VehicleConfig ToProto(const session::SessionConfig& c) {
  v1::VehicleConfig out;
  out.set_mode(ToProto(c.mode));
  out.set_initial_planner(WireOf(kInitialPlanners, c.initial_planner,
                                 v1::INITIAL_PLANNER_UNSPECIFIED));

  v1::MapConfig* m = out.mutable_map();
  m->set_resolution_m(c.map.resolution_m);
  *m->mutable_window_size_m() = ToProto(c.map.window_size_m);
  m->set_window_recenter_distance_m(c.map.window_recenter_distance_m);
  m->set_prob_hit(c.map.prob_hit);
  m->set_prob_miss(c.map.prob_miss);
  m->set_clamping_min(c.map.clamping_min);
  m->set_clamping_max(c.map.clamping_max);
  m->set_occupancy_threshold(c.map.occupancy_threshold);
  m->set_inflation_radius_m(c.map.inflation_radius_m);
  m->set_free_ray_stop_after_seen_cells(c.map.free_ray_stop_after_seen_cells);
  m->set_deferred_write_back_cells_per_insert(
      c.map.deferred_write_back_cells_per_insert);
  m->set_depth_integration(WireOf(kDepthIntegrations, c.map.depth_integration,
                                  v1::DEPTH_INTEGRATION_UNSPECIFIED));
  m->set_depth_noise_std_m(c.map.depth_noise_std_m);
  m->set_depth_noise_quadratic_per_m(c.map.depth_noise_quadratic_per_m);
  v1::Box* box = m->mutable_bounds_m();
  if (c.map.bounds_m.isEmpty()) {
    *box->mutable_min_m() = ToProto(Vector3d::Constant(-kInf));
    *box->mutable_max_m() = ToProto(Vector3d::Constant(kInf));
  } else {
    *box->mutable_min_m() = ToProto(Vector3d(c.map.bounds_m.min()));
    *box->mutable_max_m() = ToProto(Vector3d(c.map.bounds_m.max()));
  }

  v1::SensorConfig* s = out.mutable_sensor();
  s->set_range_m(c.map.max_range_m);
  s->set_hfov_deg(c.occlusion.sensor_hfov_deg);
  s->set_vfov_deg(c.occlusion.sensor_vfov_deg);

  v1::LimitsConfig* l = out.mutable_limits();
  l->set_max_speed_mps(c.planner.max_speed_mps);
  l->set_max_accel_mps2(c.planner.max_accel_mps2);
  l->set_max_altitude_m(c.occlusion.max_altitude_m);

  const initial::InitialPlannerConfig& pc = c.planner;
  v1::InitialPlannerConfig* p = out.mutable_planner();
  p->set_planning_horizon_m(pc.planning_horizon_m);
  p->set_control_point_spacing_m(pc.control_point_spacing_m);
  p->set_max_time_reallocations(pc.max_time_reallocations);
  p->set_limit_tolerance(pc.limit_tolerance);
  p->set_feasibility_target(pc.feasibility_target);
  p->set_collision_check_cell_fraction(pc.collision_check_cell_fraction);
  p->set_fallback_speed_factor(pc.fallback_speed_factor);
  p->set_min_fallback_speed_fraction(pc.min_fallback_speed_fraction);
  p->set_window_exit(pc.window_exit);
  v1::AstarConfig* astar = p->mutable_astar();
  astar->set_max_expansions(pc.astar.max_expansions);
  astar->set_search_margin_m(pc.astar.search_margin_m);
  astar->set_heuristic_weight(pc.astar.heuristic_weight);
  astar->set_level_band_m(pc.astar.level_band_m);
  v1::OptimizerConfig* opt = p->mutable_optimizer();
  opt->set_lambda_smoothness(pc.optimizer.lambda_smoothness);
  opt->set_lambda_feasibility(pc.optimizer.lambda_feasibility);
  opt->set_lambda_collision(pc.optimizer.lambda_collision);
  opt->set_clearance_m(pc.optimizer.clearance_m);
  opt->set_max_iterations(pc.optimizer.max_iterations);
  opt->set_gradient_tolerance(pc.optimizer.gradient_tolerance);
  opt->set_relative_cost_tolerance(pc.optimizer.relative_cost_tolerance);
  opt->set_max_rebound_rounds(pc.optimizer.max_rebound_rounds);

  const occlusion::OcclusionConfig& oc = c.occlusion;
  v1::OcclusionConfig* o = out.mutable_occlusion();
  o->set_curvature_threshold_per_m(oc.curvature_threshold_per_m);
  o->set_cosine_distance_threshold(oc.cosine_distance_threshold);
  o->set_size_ratio_threshold(oc.size_ratio_threshold);
  o->set_min_visibility_distance_m(oc.min_visibility_distance_m);
  o->set_arc_sampling_dt_s(oc.arc_sampling_dt_s);
  o->set_max_candidate_length_m(oc.max_candidate_length_m);
  o->set_sampling_length_scale(oc.sampling_length_scale);
  o->set_duration_scale(oc.duration_scale);
  o->set_partial_lambda1(oc.partial_lambda1);
  o->set_partial_lambda2(oc.partial_lambda2);
  o->set_full_lambda1(oc.full_lambda1);
  o->set_full_lambda2(oc.full_lambda2);
  o->set_t_m_s(oc.t_m_s);
  o->set_t_q_s(oc.t_q_s);
  o->set_candidates_horizontal(oc.candidates_horizontal);
  o->set_candidates_vertical(oc.candidates_vertical);
  o->set_half_angle_horizontal_deg(oc.half_angle_horizontal_deg);
  o->set_half_angle_vertical_deg(oc.half_angle_vertical_deg);
  o->set_evaluation_dt_s(oc.evaluation_dt_s);
  o->set_partial_w_t(oc.partial_w_t);
  o->set_partial_w_g(oc.partial_w_g);
  o->set_partial_w_s(oc.partial_w_s);
  o->set_full_w_t(oc.full_w_t);
  o->set_full_w_e(oc.full_w_e);
  o->set_full_w_s(oc.full_w_s);
  o->set_max_failed_connectors(oc.max_failed_connectors);

  v1::ReplanConfig* r = out.mutable_replan();
  r->set_replan_distance_m(c.replan_distance_m);
  r->set_no_replan_goal_distance_m(c.no_replan_goal_distance_m);
  r->set_emergency_horizon_s(c.emergency_horizon_s);
  r->set_emergency_min_stop_factor(c.emergency_min_stop_factor);
  r->set_goal_tolerance_m(c.goal_tolerance_m);
  r->set_history_limit(c.history_limit);

  v1::BlindMotionConfig* b = out.mutable_blind_motion();
  b->set_enabled(c.blind_motion.enabled);
  b->set_yaw_rate_max_deg_s(c.blind_motion.yaw_rate_max_deg_s);
  b->set_perception_delay_s(c.blind_motion.perception_delay_s);
  b->set_min_speed_mps(c.blind_motion.min_speed_mps);
  return out;
}

std::optional<std::string> FirstDifference(const v1::VehicleConfig& a,
                                           const v1::VehicleConfig& b) {
  return FirstDiff(a, b, "");
}

std::optional<std::string> FirstMapField(const v1::VehicleConfig& update) {
  if (update.has_map()) {
    const v1::MapConfig& m = update.map();
    const google::protobuf::Descriptor* d = m.GetDescriptor();
    const google::protobuf::Reflection* r = m.GetReflection();
    for (int i = 0; i < d->field_count(); ++i) {
      const google::protobuf::FieldDescriptor* f = d->field(i);
      if (f->has_presence() && r->HasField(m, f)) {
        return absl::StrCat("map.", f->name());
      }
    }
  }
  // The sensor range is also the map's max_range_m.
  if (update.has_sensor() && update.sensor().has_range_m()) {
    return std::string("sensor.range_m");
  }
  return std::nullopt;
}

// ------------------------------------------------------------- state, goal

absl::StatusOr<Vector3d> FromProto(const v1::Vec3& v,
                                   const std::string& field) {
  const std::pair<double, const char*> axes[3] = {
      {v.x(), "x"}, {v.y(), "y"}, {v.z(), "z"}};
  for (const auto& [value, axis] : axes) {
    if (!std::isfinite(value)) {
      return absl::InvalidArgumentError(
          absl::StrCat(field, ".", axis, " must be finite, got ", value));
    }
  }
  return Vector3d(v.x(), v.y(), v.z());
}

v1::Vec3 ToProto(const Vector3d& v) {
  v1::Vec3 out;
  out.set_x(v.x());
  out.set_y(v.y());
  out.set_z(v.z());
  return out;
}

absl::StatusOr<session::VehicleState> FromProto(const v1::VehicleState& s,
                                                const std::string& field) {
  if (!s.has_position_m()) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, ".position_m is required"));
  }
  session::VehicleState state;
  Checker check;
  check.Vec(s.position_m(), absl::StrCat(field, ".position_m"), &state.p);
  if (s.has_velocity_mps()) {
    check.Vec(s.velocity_mps(), absl::StrCat(field, ".velocity_mps"), &state.v);
  }
  if (s.has_acceleration_mps2()) {
    check.Vec(s.acceleration_mps2(), absl::StrCat(field, ".acceleration_mps2"),
              &state.a);
  }
  check.OptionalFinite(s.has_yaw_rad(), s.yaw_rad(),
                       absl::StrCat(field, ".yaw_rad"), &state.yaw_rad);
  check.Finite(s.stamp_s(), absl::StrCat(field, ".stamp_s"));
  if (!check.ok()) return check.status();
  state.stamp_s = s.stamp_s();
  return state;
}

v1::VehicleState ToProto(const session::VehicleState& s) {
  v1::VehicleState out;
  *out.mutable_position_m() = ToProto(s.p);
  *out.mutable_velocity_mps() = ToProto(s.v);
  *out.mutable_acceleration_mps2() = ToProto(s.a);
  if (s.yaw_rad) out.set_yaw_rad(*s.yaw_rad);
  out.set_stamp_s(s.stamp_s);
  return out;
}

// ------------------------------------------------------------- sensor data

session::SensorFrame OwnedSensorFrame::frame() const {
  if (is_cloud_) {
    return session::PointCloudFrame{&points_, origin_};
  }
  session::DepthFrame depth;
  depth.image.intrinsics = intrinsics_;
  if (!depth_mm_.empty()) depth.image.depth_mm = depth_mm_.data();
  if (!depth_m_.empty()) depth.image.depth_m = depth_m_.data();
  depth.T_world_camera = T_world_camera_;
  return depth;
}

absl::Status ToSensorFrame(const v1::PointCloud& cloud,
                           const FrameLimits& limits, OwnedSensorFrame* out) {
  const int values = cloud.points_xyz_m_size();
  if (values == 0) {
    return absl::InvalidArgumentError(
        "point_cloud.points_xyz_m is empty (at least one point)");
  }
  if (values % 3 != 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("point_cloud.points_xyz_m has ", values,
                     " values, not a multiple of 3 (x, y, z)"));
  }
  const int64_t points = values / 3;
  if (points > limits.max_points) {
    return absl::OutOfRangeError(
        absl::StrCat("point_cloud.points_xyz_m has ", points,
                     " points, more than the limit of ", limits.max_points));
  }
  if (!cloud.has_sensor_origin_m()) {
    return absl::InvalidArgumentError(
        "point_cloud.sensor_origin_m is required");
  }
  OwnedSensorFrame frame;
  frame.is_cloud_ = true;
  absl::StatusOr<Vector3d> origin =
      FromProto(cloud.sensor_origin_m(), "point_cloud.sensor_origin_m");
  if (!origin.ok()) return origin.status();
  frame.origin_ = *origin;
  const float* xyz = cloud.points_xyz_m().data();
  frame.points_.resize(static_cast<size_t>(points));
  for (int i = 0; i < values; ++i) {
    if (!std::isfinite(xyz[i])) {
      return absl::InvalidArgumentError(
          absl::StrCat("point_cloud.points_xyz_m[", i, "] must be finite, got ",
                       xyz[i], " (point ", i / 3, ")"));
    }
    frame.points_[static_cast<size_t>(i / 3)][i % 3] = xyz[i];
  }
  *out = std::move(frame);
  return absl::OkStatus();
}

absl::Status ToSensorFrame(const v1::DepthImage& image,
                           const FrameLimits& limits, OwnedSensorFrame* out) {
  const v1::PinholeIntrinsics& k = image.intrinsics();
  if (k.width() == 0 || k.height() == 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "depth_image.intrinsics.width and height must be > 0, got ", k.width(),
        " x ", k.height()));
  }
  int bytes_per_pixel = 0;
  switch (image.encoding()) {
    case v1::DEPTH_ENCODING_UINT16_MM:
      bytes_per_pixel = 2;
      break;
    case v1::DEPTH_ENCODING_FLOAT32_M:
      bytes_per_pixel = 4;
      break;
    default:
      return absl::InvalidArgumentError(
          absl::StrCat("depth_image.encoding must be DEPTH_ENCODING_UINT16_MM "
                       "or DEPTH_ENCODING_FLOAT32_M, got ",
                       static_cast<int>(image.encoding())));
  }
  const uint64_t pixels = uint64_t{k.width()} * uint64_t{k.height()};
  if (pixels > static_cast<uint64_t>(std::max<int64_t>(limits.max_points, 0))) {
    return absl::OutOfRangeError(
        absl::StrCat("depth_image has ", pixels,
                     " pixels, more than the limit of ", limits.max_points));
  }
  if (k.width() > INT_MAX || k.height() > INT_MAX) {
    return absl::OutOfRangeError(
        "depth_image.intrinsics.width and height must fit in an int");
  }
  const uint64_t expected = pixels * static_cast<uint64_t>(bytes_per_pixel);
  if (image.data().size() != expected) {
    return absl::InvalidArgumentError(absl::StrCat(
        "depth_image.data has ", image.data().size(), " bytes, expected ",
        k.width(), " x ", k.height(), " x ", bytes_per_pixel, " = ", expected));
  }
  const std::pair<double, const char*> focal[2] = {{k.fx(), "fx"},
                                                   {k.fy(), "fy"}};
  for (const auto& [value, name] : focal) {
    if (!(value > 0.0) || !std::isfinite(value)) {
      return absl::InvalidArgumentError(
          absl::StrCat("depth_image.intrinsics.", name,
                       " must be finite and > 0, got ", value));
    }
  }
  if (!(k.cx() >= 0.0 && k.cx() <= k.width())) {
    return absl::InvalidArgumentError(absl::StrCat(
        "depth_image.intrinsics.cx must lie in [0, width = ", k.width(),
        "], got ", k.cx()));
  }
  if (!(k.cy() >= 0.0 && k.cy() <= k.height())) {
    return absl::InvalidArgumentError(absl::StrCat(
        "depth_image.intrinsics.cy must lie in [0, height = ", k.height(),
        "], got ", k.cy()));
  }
  if (!image.has_camera_pose()) {
    return absl::InvalidArgumentError("depth_image.camera_pose is required");
  }
  const v1::Pose& pose = image.camera_pose();
  if (!pose.has_position_m()) {
    return absl::InvalidArgumentError(
        "depth_image.camera_pose.position_m is required");
  }
  if (!pose.has_orientation()) {
    return absl::InvalidArgumentError(
        "depth_image.camera_pose.orientation is required");
  }
  absl::StatusOr<Vector3d> position =
      FromProto(pose.position_m(), "depth_image.camera_pose.position_m");
  if (!position.ok()) return position.status();
  const v1::Quaternion& q = pose.orientation();
  const std::pair<double, const char*> parts[4] = {
      {q.w(), "w"}, {q.x(), "x"}, {q.y(), "y"}, {q.z(), "z"}};
  for (const auto& [value, name] : parts) {
    if (!std::isfinite(value)) {
      return absl::InvalidArgumentError(
          absl::StrCat("depth_image.camera_pose.orientation.", name,
                       " must be finite, got ", value));
    }
  }
  const map::WireQuaternion rotation{q.w(), q.x(), q.y(), q.z()};
  if (!(rotation.norm() >= kMinQuaternionNorm)) {
    return absl::InvalidArgumentError(
        "depth_image.camera_pose.orientation has zero norm");
  }

  OwnedSensorFrame frame;
  frame.is_cloud_ = false;
  frame.intrinsics_.width = static_cast<int>(k.width());
  frame.intrinsics_.height = static_cast<int>(k.height());
  frame.intrinsics_.fx = k.fx();
  frame.intrinsics_.fy = k.fy();
  frame.intrinsics_.cx = k.cx();
  frame.intrinsics_.cy = k.cy();
  frame.T_world_camera_ = Eigen::Isometry3d::Identity();
  // pose_wire.h: the one normalisation, shared with in-process backends.
  frame.T_world_camera_.linear() = map::FromWireQuaternion(rotation);
  frame.T_world_camera_.translation() = *position;
  // Little-endian on the wire: assembled byte by byte, so the result does
  // not depend on this machine's byte order.
  const char* data = image.data().data();
  const size_t n = static_cast<size_t>(pixels);
  if (bytes_per_pixel == 2) {
    frame.depth_mm_.resize(n);
    for (size_t i = 0; i < n; ++i) {
      frame.depth_mm_[i] =
          static_cast<uint16_t>(ReadLittleEndian(data + 2 * i, 2));
    }
  } else {
    static_assert(sizeof(float) == sizeof(uint32_t), "IEEE float32 expected");
    frame.depth_m_.resize(n);
    for (size_t i = 0; i < n; ++i) {
      const uint32_t bits = ReadLittleEndian(data + 4 * i, 4);
      std::memcpy(&frame.depth_m_[i], &bits, sizeof(float));
    }
  }
  *out = std::move(frame);
  return absl::OkStatus();
}

v1::DepthImage ToProto(const map::DepthImageView& image,
                       const Eigen::Isometry3d& T_world_camera) {
  v1::DepthImage out;
  const map::PinholeIntrinsics& k = image.intrinsics;
  v1::PinholeIntrinsics* intrinsics = out.mutable_intrinsics();
  intrinsics->set_width(static_cast<uint32_t>(std::max(k.width, 0)));
  intrinsics->set_height(static_cast<uint32_t>(std::max(k.height, 0)));
  intrinsics->set_fx(k.fx);
  intrinsics->set_fy(k.fy);
  intrinsics->set_cx(k.cx);
  intrinsics->set_cy(k.cy);
  const size_t n = static_cast<size_t>(std::max(k.width, 0)) *
                   static_cast<size_t>(std::max(k.height, 0));
  std::string* data = out.mutable_data();
  if (image.depth_mm != nullptr) {
    out.set_encoding(v1::DEPTH_ENCODING_UINT16_MM);
    data->reserve(2 * n);
    for (size_t i = 0; i < n; ++i) {
      AppendLittleEndian(image.depth_mm[i], 2, data);
    }
  } else if (image.depth_m != nullptr) {
    out.set_encoding(v1::DEPTH_ENCODING_FLOAT32_M);
    data->reserve(4 * n);
    for (size_t i = 0; i < n; ++i) {
      uint32_t bits = 0;
      std::memcpy(&bits, &image.depth_m[i], sizeof(float));
      AppendLittleEndian(bits, 4, data);
    }
  }
  v1::Pose* pose = out.mutable_camera_pose();
  *pose->mutable_position_m() = ToProto(Vector3d(T_world_camera.translation()));
  const map::WireQuaternion q =
      map::ToWireQuaternion(T_world_camera.rotation());
  v1::Quaternion* orientation = pose->mutable_orientation();
  orientation->set_w(q.w);
  orientation->set_x(q.x);
  orientation->set_y(q.y);
  orientation->set_z(q.z);
  return out;
}

v1::PointCloud ToProto(const std::vector<Eigen::Vector3f>& points_world,
                       const Vector3d& sensor_origin_world) {
  v1::PointCloud out;
  out.mutable_points_xyz_m()->Reserve(
      static_cast<int>(3 * points_world.size()));
  for (const Eigen::Vector3f& p : points_world) {
    out.add_points_xyz_m(p.x());
    out.add_points_xyz_m(p.y());
    out.add_points_xyz_m(p.z());
  }
  *out.mutable_sensor_origin_m() = ToProto(sensor_origin_world);
  return out;
}

// -------------------------------------------------------------- trajectory

void ToProto(const PiecewiseTrajectory& trajectory, double start_stamp_s,
             uint64_t trajectory_id, double sample_interval_s,
             v1::Trajectory* out) {
  out->Clear();
  out->set_trajectory_id(trajectory_id);
  out->set_start_stamp_s(start_stamp_s);
  const double duration = trajectory.Duration();
  out->set_duration_s(duration);
  for (int i = 0; i < trajectory.num_segments(); ++i) {
    v1::TrajectorySegment* segment = out->add_segments();
    segment->set_start_s(trajectory.segment_start(i));
    const PiecewiseTrajectory::Segment& s = trajectory.segment(i);
    if (const auto* spline = std::get_if<UniformBspline>(&s)) {
      BsplineToProto(*spline, segment->mutable_bspline());
    } else {
      PolynomialToProto(std::get<Polynomial7>(s),
                        segment->mutable_polynomial());
    }
  }
  if (!(sample_interval_s > 0.0) || trajectory.num_segments() == 0 ||
      !CheckSampleInterval(sample_interval_s, duration, "sample_interval_s")
           .ok()) {
    return;
  }
  // t = k dt (not accumulated, so no drift), then the end.
  for (int64_t k = 0;; ++k) {
    const double t = static_cast<double>(k) * sample_interval_s;
    if (!(t < duration)) break;
    SetSample(trajectory, t, out->add_samples());
  }
  SetSample(trajectory, duration, out->add_samples());
}

absl::StatusOr<PiecewiseTrajectory> FromProto(const v1::Trajectory& trajectory,
                                              const std::string& field) {
  Checker check;
  check.Finite(trajectory.start_stamp_s(),
               absl::StrCat(field, ".start_stamp_s"));
  check.Finite(trajectory.duration_s(), absl::StrCat(field, ".duration_s"));
  if (!check.ok()) return check.status();
  const double duration = trajectory.duration_s();
  const int count = trajectory.segments_size();
  if (count == 0) {
    if (duration == 0.0) return PiecewiseTrajectory();  // the empty one
    return absl::InvalidArgumentError(
        absl::StrCat(field, ".segments is empty but ", field, ".duration_s is ",
                     duration, " (not 0)"));
  }
  std::vector<PiecewiseTrajectory::Segment> segments;
  std::vector<double> starts;
  segments.reserve(static_cast<size_t>(count));
  starts.reserve(static_cast<size_t>(count));
  for (int i = 0; i < count; ++i) {
    const v1::TrajectorySegment& s = trajectory.segments(i);
    const std::string path = absl::StrCat(field, ".segments[", i, "]");
    const double start = s.start_s();
    const std::string start_path = absl::StrCat(path, ".start_s");
    if (!std::isfinite(start)) {
      return InvalidArgument(start_path,
                             absl::StrCat("must be finite, got ", start));
    }
    if (i == 0 && start != 0.0) {
      return InvalidArgument(start_path,
                             absl::StrCat("must be 0, got ", start));
    }
    if (i > 0) {
      const double previous_start = starts.back();
      const double previous_end =
          previous_start + SegmentDuration(segments.back());
      if (!(start > previous_start) || start > previous_end) {
        return InvalidArgument(
            start_path,
            absl::StrCat("must be in (", previous_start, ", ", previous_end,
                         "] (after the previous segment's start, not beyond "
                         "its end), got ",
                         start));
      }
    }
    switch (s.kind_case()) {
      case v1::TrajectorySegment::kBspline: {
        absl::StatusOr<UniformBspline> spline =
            BsplineFromProto(s.bspline(), absl::StrCat(path, ".bspline"));
        if (!spline.ok()) return spline.status();
        segments.emplace_back(*std::move(spline));
        break;
      }
      case v1::TrajectorySegment::kPolynomial: {
        absl::StatusOr<Polynomial7> poly = PolynomialFromProto(
            s.polynomial(), absl::StrCat(path, ".polynomial"),
            /*allow_zero_duration=*/false);
        if (!poly.ok()) return poly.status();
        segments.emplace_back(*std::move(poly));
        break;
      }
      case v1::TrajectorySegment::KIND_NOT_SET:
        return absl::InvalidArgumentError(
            absl::StrCat(path, " has neither bspline nor polynomial"));
    }
    starts.push_back(start);
  }
  const double last_start = starts.back();
  const double last_end = last_start + SegmentDuration(segments.back());
  const bool after_last_start =
      count == 1 ? duration >= last_start : duration > last_start;
  if (!after_last_start || duration > last_end) {
    return InvalidArgument(
        absl::StrCat(field, ".duration_s"),
        absl::StrCat("must be in ", count == 1 ? "[" : "(", last_start, ", ",
                     last_end, "] (within the last segment), got ", duration));
  }
  absl::StatusOr<PiecewiseTrajectory> result = PiecewiseTrajectory::FromParts(
      std::move(segments), std::move(starts), duration);
  if (!result.ok()) {
    return absl::Status(result.status().code(),
                        absl::StrCat(field, ": ", result.status().message()));
  }
  return result;
}

absl::Status CheckSampleInterval(double sample_interval_s, double duration_s,
                                 const std::string& field) {
  if (!std::isfinite(sample_interval_s) || sample_interval_s < 0.0) {
    return absl::InvalidArgumentError(absl::StrCat(
        field, " must be finite and >= 0, got ", sample_interval_s));
  }
  if (sample_interval_s > 0.0 &&
      !(duration_s / sample_interval_s <= kMaxSamples)) {
    return absl::OutOfRangeError(absl::StrCat(
        field, " = ", sample_interval_s, " s over a duration of ", duration_s,
        " s gives more than ", static_cast<int64_t>(kMaxSamples), " samples"));
  }
  return absl::OkStatus();
}

// ------------------------------------------------------- planning results

v1::PlanInfo ToProto(const initial::InitialPlan& plan) {
  v1::PlanInfo out;
  *out.mutable_local_goal_m() = ToProto(plan.local_goal);
  out.set_local_goal_moved(plan.local_goal_moved);
  out.set_reached_final_goal(plan.reached_final_goal);
  for (const Vector3d& p : plan.guide_path) {
    *out.add_guide_path_m() = ToProto(p);
  }
  out.set_astar_expansions(plan.astar_expansions);
  out.set_optimizer_iterations(plan.optimizer_iterations);
  out.set_rebound_rounds(plan.rebound_rounds);
  out.set_time_reallocations(plan.time_reallocations);
  out.set_unoptimized_fallbacks(plan.unoptimized_fallbacks);
  out.set_slow_seeds(plan.slow_seeds);
  return out;
}

v1::InsertStats ToProto(const map::InsertStats& stats) {
  v1::InsertStats out;
  out.set_rays(stats.rays);
  out.set_points_in(stats.points_in);
  out.set_no_return(stats.no_return);
  out.set_outside_bounds(stats.outside_bounds);
  out.set_occupied_updates(stats.occupied_updates);
  out.set_free_updates(stats.free_updates);
  return out;
}

v1::MapUpdate ToProto(const session::MapUpdateResult& update) {
  v1::MapUpdate out;
  *out.mutable_stats() = ToProto(update.stats);
  out.set_map_revision(update.revision);
  if (update.active_collision_stamp_s) {
    out.set_active_collision_stamp_s(*update.active_collision_stamp_s);
  }
  out.set_candidates_rescored(update.candidates_rescored);
  return out;
}

v1::OcclusionResult ToProto(const occlusion::OcclusionResult& r) {
  v1::OcclusionResult out;
  out.set_occlusion_class(ToProto(r.occlusion_class));
  out.set_reason(ToProto(r.reason));
  out.set_t_cur_s(r.t_cur);
  *out.mutable_p_cur_m() = ToProto(r.p_cur);
  if (r.t_unk) out.set_t_unk_s(*r.t_unk);
  if (r.p_unk) *out.mutable_p_unk_m() = ToProto(*r.p_unk);
  if (r.mean_curvature_per_m) {
    out.set_mean_curvature_per_m(*r.mean_curvature_per_m);
  }
  if (r.exploration) {
    const occlusion::ExplorationGeometry& e = *r.exploration;
    v1::ExplorationGeometry* g = out.mutable_exploration();
    *g->mutable_p_occ_m() = ToProto(e.p_occ);
    *g->mutable_p_bou_m() = ToProto(e.p_bou);
    *g->mutable_v_exp_m() = ToProto(e.v_exp);
    *g->mutable_v_unk_m() = ToProto(e.v_unk);
    g->set_cosine_distance(e.cosine_distance);
    g->set_size_ratio(e.size_ratio);
  }
  if (r.t_c) out.set_t_c_s(*r.t_c);
  if (r.t_e) out.set_t_e_s(*r.t_e);
  out.set_cannot_stop_before_unknown(r.cannot_stop_before_unknown);
  return out;
}

absl::StatusOr<occlusion::OcclusionResult> FromProto(
    const v1::OcclusionResult& r, const std::string& field) {
  occlusion::OcclusionResult out;
  absl::StatusOr<occlusion::OcclusionClass> c =
      FromProto(r.occlusion_class(), absl::StrCat(field, ".occlusion_class"));
  if (!c.ok()) return c.status();
  out.occlusion_class = *c;
  absl::StatusOr<occlusion::DetectionReason> reason =
      FromProto(r.reason(), absl::StrCat(field, ".reason"));
  if (!reason.ok()) return reason.status();
  out.reason = *reason;
  Checker check;
  check.Finite(r.t_cur_s(), absl::StrCat(field, ".t_cur_s"));
  out.t_cur = r.t_cur_s();
  check.Vec(r.p_cur_m(), absl::StrCat(field, ".p_cur_m"), &out.p_cur);
  check.OptionalFinite(r.has_t_unk_s(), r.t_unk_s(),
                       absl::StrCat(field, ".t_unk_s"), &out.t_unk);
  if (r.has_p_unk_m()) {
    Vector3d p_unk = Vector3d::Zero();
    check.Vec(r.p_unk_m(), absl::StrCat(field, ".p_unk_m"), &p_unk);
    out.p_unk = p_unk;
  }
  check.OptionalFinite(r.has_mean_curvature_per_m(), r.mean_curvature_per_m(),
                       absl::StrCat(field, ".mean_curvature_per_m"),
                       &out.mean_curvature_per_m);
  if (r.has_exploration()) {
    const v1::ExplorationGeometry& g = r.exploration();
    const std::string path = absl::StrCat(field, ".exploration");
    occlusion::ExplorationGeometry e;
    check.Vec(g.p_occ_m(), absl::StrCat(path, ".p_occ_m"), &e.p_occ);
    check.Vec(g.p_bou_m(), absl::StrCat(path, ".p_bou_m"), &e.p_bou);
    check.Vec(g.v_exp_m(), absl::StrCat(path, ".v_exp_m"), &e.v_exp);
    check.Vec(g.v_unk_m(), absl::StrCat(path, ".v_unk_m"), &e.v_unk);
    check.Finite(g.cosine_distance(), absl::StrCat(path, ".cosine_distance"));
    check.Finite(g.size_ratio(), absl::StrCat(path, ".size_ratio"));
    e.cosine_distance = g.cosine_distance();
    e.size_ratio = g.size_ratio();
    out.exploration = e;
  }
  check.OptionalFinite(r.has_t_c_s(), r.t_c_s(), absl::StrCat(field, ".t_c_s"),
                       &out.t_c);
  check.OptionalFinite(r.has_t_e_s(), r.t_e_s(), absl::StrCat(field, ".t_e_s"),
                       &out.t_e);
  out.cannot_stop_before_unknown = r.cannot_stop_before_unknown();
  if (!check.ok()) return check.status();
  return out;
}

v1::CandidateSet ToProto(const occlusion::CandidateSet& set) {
  v1::CandidateSet out;
  out.set_created_for(ToProto(set.created_for));
  out.set_rules(ToProto(set.rules));
  out.set_fell_back_to_full_rules(set.fell_back_to_full_rules);
  out.set_t_e_s(set.t_e);
  *out.mutable_p_e_m() = ToProto(set.p_e);
  *out.mutable_v_e_mps() = ToProto(set.v_e);
  *out.mutable_a_e_mps2() = ToProto(set.a_e);
  out.set_heading_rad(set.heading_rad);
  *out.mutable_p_goal_m() = ToProto(set.p_goal);
  *out.mutable_p_unk_m() = ToProto(set.p_unk);
  out.set_radius_m(set.radius_m);
  out.set_v_avg_mps(set.v_avg_mps);
  if (set.v_exp) *out.mutable_v_exp_m() = ToProto(*set.v_exp);
  for (size_t i = 0; i < set.candidates.size(); ++i) {
    const occlusion::Candidate& c = set.candidates[i];
    v1::Candidate* w = out.add_candidates();
    w->set_index(static_cast<int32_t>(i));
    w->set_i(c.i);
    w->set_j(c.j);
    w->set_psi_rad(c.psi_rad);
    w->set_phi_rad(c.phi_rad);
    *w->mutable_terminal_point_m() = ToProto(c.terminal_point);
    *w->mutable_terminal_velocity_mps() = ToProto(c.terminal_velocity);
    w->set_duration_s(c.duration_s);
    PolynomialToProto(c.polynomial, w->mutable_polynomial());
    w->set_state(ToProto(c.state));
    w->set_drop_reason(ToProto(c.drop_reason));
    if (c.collision_time_s) w->set_collision_time_s(*c.collision_time_s);
    v1::CandidateScore* s = w->mutable_score();
    s->set_t_u_s(c.score.t_u_s);
    s->set_f_t(c.score.f_t);
    s->set_f_g(c.score.f_g);
    s->set_f_e(c.score.f_e);
    s->set_f_s(c.score.f_s);
    s->set_jerk_integral(c.score.jerk_integral);
    s->set_goal_distance_m(c.score.goal_distance_m);
    s->set_total(c.score.total);
  }
  out.set_evaluated_map_revision(set.evaluated_revision);
  const occlusion::Candidate* best = set.Best();
  out.set_best_index(best == nullptr
                         ? -1
                         : static_cast<int32_t>(best - set.candidates.data()));
  return out;
}

absl::StatusOr<occlusion::CandidateSet> FromProto(const v1::CandidateSet& set,
                                                  const std::string& field) {
  occlusion::CandidateSet out;
  absl::StatusOr<occlusion::OcclusionClass> created_for =
      FromProto(set.created_for(), absl::StrCat(field, ".created_for"));
  if (!created_for.ok()) return created_for.status();
  out.created_for = *created_for;
  absl::StatusOr<occlusion::OcclusionClass> rules =
      FromProto(set.rules(), absl::StrCat(field, ".rules"));
  if (!rules.ok()) return rules.status();
  out.rules = *rules;
  out.fell_back_to_full_rules = set.fell_back_to_full_rules();
  Checker check;
  check.Finite(set.t_e_s(), absl::StrCat(field, ".t_e_s"));
  out.t_e = set.t_e_s();
  check.Vec(set.p_e_m(), absl::StrCat(field, ".p_e_m"), &out.p_e);
  check.Vec(set.v_e_mps(), absl::StrCat(field, ".v_e_mps"), &out.v_e);
  check.Vec(set.a_e_mps2(), absl::StrCat(field, ".a_e_mps2"), &out.a_e);
  check.Finite(set.heading_rad(), absl::StrCat(field, ".heading_rad"));
  out.heading_rad = set.heading_rad();
  check.Vec(set.p_goal_m(), absl::StrCat(field, ".p_goal_m"), &out.p_goal);
  check.Vec(set.p_unk_m(), absl::StrCat(field, ".p_unk_m"), &out.p_unk);
  check.Finite(set.radius_m(), absl::StrCat(field, ".radius_m"));
  out.radius_m = set.radius_m();
  check.Finite(set.v_avg_mps(), absl::StrCat(field, ".v_avg_mps"));
  out.v_avg_mps = set.v_avg_mps();
  if (set.has_v_exp_m()) {
    Vector3d v_exp = Vector3d::Zero();
    check.Vec(set.v_exp_m(), absl::StrCat(field, ".v_exp_m"), &v_exp);
    out.v_exp = v_exp;
  }
  if (!check.ok()) return check.status();
  out.evaluated_revision = set.evaluated_map_revision();
  out.candidates.reserve(static_cast<size_t>(set.candidates_size()));
  for (int i = 0; i < set.candidates_size(); ++i) {
    const v1::Candidate& w = set.candidates(i);
    const std::string path = absl::StrCat(field, ".candidates[", i, "]");
    if (w.index() != i) {
      return InvalidArgument(
          absl::StrCat(path, ".index"),
          absl::StrCat("must be its position ", i, ", got ", w.index()));
    }
    occlusion::Candidate c;
    c.i = w.i();
    c.j = w.j();
    check.Finite(w.psi_rad(), absl::StrCat(path, ".psi_rad"));
    c.psi_rad = w.psi_rad();
    check.Finite(w.phi_rad(), absl::StrCat(path, ".phi_rad"));
    c.phi_rad = w.phi_rad();
    check.Vec(w.terminal_point_m(), absl::StrCat(path, ".terminal_point_m"),
              &c.terminal_point);
    check.Vec(w.terminal_velocity_mps(),
              absl::StrCat(path, ".terminal_velocity_mps"),
              &c.terminal_velocity);
    check.Finite(w.duration_s(), absl::StrCat(path, ".duration_s"));
    c.duration_s = w.duration_s();
    check.OptionalFinite(w.has_collision_time_s(), w.collision_time_s(),
                         absl::StrCat(path, ".collision_time_s"),
                         &c.collision_time_s);
    const v1::CandidateScore& s = w.score();
    const std::string score = absl::StrCat(path, ".score");
    const std::pair<double, const char*> terms[8] = {
        {s.t_u_s(), "t_u_s"},
        {s.f_t(), "f_t"},
        {s.f_g(), "f_g"},
        {s.f_e(), "f_e"},
        {s.f_s(), "f_s"},
        {s.jerk_integral(), "jerk_integral"},
        {s.goal_distance_m(), "goal_distance_m"},
        {s.total(), "total"}};
    for (const auto& [value, name] : terms) {
      check.Finite(value, absl::StrCat(score, ".", name));
    }
    if (!check.ok()) return check.status();
    c.score.t_u_s = s.t_u_s();
    c.score.f_t = s.f_t();
    c.score.f_g = s.f_g();
    c.score.f_e = s.f_e();
    c.score.f_s = s.f_s();
    c.score.jerk_integral = s.jerk_integral();
    c.score.goal_distance_m = s.goal_distance_m();
    c.score.total = s.total();
    absl::StatusOr<Polynomial7> poly =
        PolynomialFromProto(w.polynomial(), absl::StrCat(path, ".polynomial"),
                            /*allow_zero_duration=*/true);
    if (!poly.ok()) return poly.status();
    c.polynomial = *std::move(poly);
    absl::StatusOr<occlusion::CandidateState> state =
        FromProto(w.state(), absl::StrCat(path, ".state"));
    if (!state.ok()) return state.status();
    c.state = *state;
    absl::StatusOr<occlusion::DropReason> drop =
        FromProto(w.drop_reason(), absl::StrCat(path, ".drop_reason"));
    if (!drop.ok()) return drop.status();
    c.drop_reason = *drop;
    out.candidates.push_back(std::move(c));
  }
  return out;
}

v1::SwitchDecision ToProto(const session::CandidateDecision& decision) {
  v1::SwitchDecision out;
  out.set_kind(ToProto(decision.kind));
  out.set_candidate_index(-1);
  if (decision.decision) {
    const occlusion::SwitchDecision& d = *decision.decision;
    if (d.collision_time) out.set_collision_time_s(*d.collision_time);
    if (decision.kind == occlusion::SwitchKind::kSwitch) {
      out.set_candidate_index(d.candidate_index);
    }
    out.set_secondary(d.secondary);
    out.set_candidate_flown_s(d.candidate_flown_s);
    if (d.connector) *out.mutable_connector() = ToProto(*d.connector);
    for (const auto& [index, status] : d.rejected) {
      v1::RejectedCandidate* r = out.add_rejected();
      r->set_candidate_index(index);
      r->set_code(static_cast<int32_t>(status.code()));
      r->set_message(std::string(status.message()));
    }
    out.set_untried_candidates(d.untried_candidates);
  }
  out.set_replanned(decision.replanned);
  return out;
}

v1::Decision ToProto(const session::DecisionRecord& record) {
  v1::Decision out;
  out.set_stamp_s(record.stamp_s);
  out.set_kind(ToProto(record.kind));
  out.set_detail(record.detail);
  return out;
}

session::DecisionRecord FromProto(const v1::Decision& decision) {
  session::DecisionRecord out;
  out.stamp_s = decision.stamp_s();
  absl::StatusOr<session::DecisionKind> kind =
      FromProto(decision.kind(), "decision.kind");
  if (kind.ok()) out.kind = *kind;  // else the core default
  out.detail = decision.detail();
  return out;
}

v1::SessionCounters ToProto(const session::SessionCounters& c) {
  v1::SessionCounters out;
  out.set_plans(c.plans);
  out.set_replans(c.replans);
  out.set_replan_failures(c.replan_failures);
  out.set_emergency_stops(c.emergency_stops);
  out.set_partial_occlusions(c.partial_occlusions);
  out.set_full_occlusions(c.full_occlusions);
  out.set_cannot_stop_before_unknown(c.cannot_stop_before_unknown);
  out.set_switches(c.switches);
  out.set_discards(c.discards);
  out.set_no_candidate_fallbacks(c.no_candidate_fallbacks);
  return out;
}

session::SessionCounters FromProto(const v1::SessionCounters& c) {
  session::SessionCounters out;
  out.plans = c.plans();
  out.replans = c.replans();
  out.replan_failures = c.replan_failures();
  out.emergency_stops = c.emergency_stops();
  out.partial_occlusions = c.partial_occlusions();
  out.full_occlusions = c.full_occlusions();
  out.cannot_stop_before_unknown = c.cannot_stop_before_unknown();
  out.switches = c.switches();
  out.discards = c.discards();
  out.no_candidate_fallbacks = c.no_candidate_fallbacks();
  return out;
}

// ------------------------------------------------------------------- enums

v1::PlannerMode ToProto(session::PlannerMode mode) {
  return WireOf(kPlannerModes, mode, v1::PLANNER_MODE_UNSPECIFIED);
}
absl::StatusOr<session::PlannerMode> FromProto(v1::PlannerMode mode,
                                               const std::string& field) {
  if (mode == v1::PLANNER_MODE_UNSPECIFIED) {
    return session::PlannerMode::kFramework;
  }
  return CoreOf(kPlannerModes, mode, field);
}

v1::OcclusionClass ToProto(occlusion::OcclusionClass c) {
  return WireOf(kOcclusionClasses, c, v1::OCCLUSION_CLASS_UNSPECIFIED);
}
absl::StatusOr<occlusion::OcclusionClass> FromProto(v1::OcclusionClass c,
                                                    const std::string& field) {
  return CoreOf(kOcclusionClasses, c, field);
}

v1::DetectionReason ToProto(occlusion::DetectionReason r) {
  return WireOf(kDetectionReasons, r, v1::DETECTION_REASON_UNSPECIFIED);
}
absl::StatusOr<occlusion::DetectionReason> FromProto(v1::DetectionReason r,
                                                     const std::string& field) {
  return CoreOf(kDetectionReasons, r, field);
}

v1::CandidateState ToProto(occlusion::CandidateState s) {
  return WireOf(kCandidateStates, s, v1::CANDIDATE_STATE_UNSPECIFIED);
}
absl::StatusOr<occlusion::CandidateState> FromProto(v1::CandidateState s,
                                                    const std::string& field) {
  return CoreOf(kCandidateStates, s, field);
}

v1::DropReason ToProto(occlusion::DropReason r) {
  return WireOf(kDropReasons, r, v1::DROP_REASON_NONE);
}
absl::StatusOr<occlusion::DropReason> FromProto(v1::DropReason r,
                                                const std::string& field) {
  return CoreOf(kDropReasons, r, field);
}

v1::DecisionKind ToProto(session::DecisionKind kind) {
  return WireOf(kDecisionKinds, kind, v1::DECISION_KIND_UNSPECIFIED);
}
absl::StatusOr<session::DecisionKind> FromProto(v1::DecisionKind kind,
                                                const std::string& field) {
  return CoreOf(kDecisionKinds, kind, field);
}

v1::SwitchKind ToProto(occlusion::SwitchKind kind) {
  return WireOf(kSwitchKinds, kind, v1::SWITCH_KIND_UNSPECIFIED);
}
absl::StatusOr<occlusion::SwitchKind> FromProto(v1::SwitchKind kind,
                                                const std::string& field) {
  return CoreOf(kSwitchKinds, kind, field);
}

// ------------------------------------------------------------------ status

v1::VehicleStatus StatusOf(const session::VehicleSession& session) {
  v1::VehicleStatus out;
  out.set_has_trajectory(session.has_active());
  out.set_trajectory_id(session.active_id());
  if (session.goal()) *out.mutable_goal_m() = ToProto(*session.goal());
  if (session.last_stamp_s()) out.set_last_stamp_s(*session.last_stamp_s());
  out.set_goal_reached(session.goal_reached());
  out.set_map_revision(session.map().revision());
  out.set_candidates_live(session.candidates().has_value());
  *out.mutable_counters() = ToProto(session.counters());
  return out;
}

}  // namespace blindspot::convert
