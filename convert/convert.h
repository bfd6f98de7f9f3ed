// Conversions between the wire types of blindspot.v1 (proto/blindspot/v1/)
// and the core types, one function per direction and type: the only place
// where the API and the core meet (docs/DESIGN.md, "one translation
// function per boundary"). Used by the server and by clients that evaluate
// what the server sends (the simulator's remote backend, the CLI).
//
// Every FromProto/To* that reads client input validates it and returns
// InvalidArgument (or OutOfRange where the message says so) naming the
// field by its path in the request, e.g. "state.position_m.x must be
// finite"; `field` is the prefix to use ("state", "goal_m", ...). Nothing
// is partially converted: on error the output is untouched.
//
// ToProto of a trajectory and FromProto of it round-trip exactly (doubles
// are copied bit for bit), so a client evaluates the same trajectory the
// server flies.
//
// Usage:
//   absl::StatusOr<session::SessionConfig> config =
//       ToSessionConfig(request.config(), defaults);
//   OwnedSensorFrame frame;
//   absl::Status s = ToSensorFrame(request.depth_image(), limits, &frame);
//   session->UpdateMap(frame.frame(), request.stamp_s());
//
// Thread safety: pure functions.
#ifndef BLINDSPOT_CONVERT_CONVERT_H_
#define BLINDSPOT_CONVERT_CONVERT_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "blindspot/v1/types.pb.h"
#include "core/initial/initial_planner.h"
#include "core/occlusion/candidates.h"
#include "core/occlusion/detection.h"
#include "core/occlusion/switching.h"
#include "core/session/vehicle_session.h"
#include "core/trajectory/piecewise_trajectory.h"

namespace blindspot::convert {

// ------------------------------------------------------------------ config

// `defaults` with every field set in `config` applied on top, validated
// (ValidateSessionConfig; its message is prefixed with "config."). The
// wire's sensor.range_m sets both map.max_range_m and
// occlusion.sensor_range_m, and limits.max_accel_mps2 both
// planner.max_accel_mps2 and occlusion.max_accel_mps2. A window_size_m or
// bounds_m message that is present replaces the default as a whole; a
// bounds_m box with min_m all -inf and max_m all +inf means unbounded (the
// form ToProto writes for an unbounded map), other non-finite corners and
// min > max in an axis are InvalidArgument naming "config.map.bounds_m".
// planner.astar.unknown_is_occupied (not on the wire) is set from the mode,
// as VehicleSession::Create does. Errors name the wire path
// ("config.limits.max_speed_mps must be finite and > 0, ..."). Cost: O(1).
absl::StatusOr<session::SessionConfig> ToSessionConfig(
    const v1::VehicleConfig& config, const session::SessionConfig& defaults);

// Every field set (the effective values); an unbounded map has bounds_m
// min_m = (-inf, -inf, -inf), max_m = (+inf, +inf, +inf). For a config that
// passes ValidateSessionConfig with unknown_is_occupied matching its mode,
// ToSessionConfig(ToProto(c), anything) == c exactly.
v1::VehicleConfig ToProto(const session::SessionConfig& config);

// The path of the first field whose value differs ("planner.astar.
// heuristic_weight"), or nullopt when equal. Both configs must be complete
// (as returned by ToProto).
std::optional<std::string> FirstDifference(const v1::VehicleConfig& a,
                                           const v1::VehicleConfig& b);

// Whether `update` sets a field of the map section (which is fixed after
// CreateVehicle); the path of the first such field ("map.resolution_m").
// sensor.range_m counts too ("sensor.range_m"): it is also the map's
// max_range_m. A present but empty `map` message sets nothing.
std::optional<std::string> FirstMapField(const v1::VehicleConfig& update);

// ------------------------------------------------------------- state, goal

absl::StatusOr<Eigen::Vector3d> FromProto(const v1::Vec3& v,
                                          const std::string& field);
v1::Vec3 ToProto(const Eigen::Vector3d& v);

// InvalidArgument for non-finite values (naming e.g. "state.velocity_mps.y")
// and a missing position.
absl::StatusOr<session::VehicleState> FromProto(const v1::VehicleState& s,
                                                const std::string& field);
v1::VehicleState ToProto(const session::VehicleState& s);

// ------------------------------------------------------------- sensor data

// Limits on one frame of sensor data.
struct FrameLimits {
  int64_t max_points = 2'000'000;  // cloud points or image pixels
};

// Sensor data owned for one call; frame() borrows from it. Move-only.
class OwnedSensorFrame {
 public:
  OwnedSensorFrame() = default;
  OwnedSensorFrame(OwnedSensorFrame&&) = default;
  OwnedSensorFrame& operator=(OwnedSensorFrame&&) = default;
  OwnedSensorFrame(const OwnedSensorFrame&) = delete;
  OwnedSensorFrame& operator=(const OwnedSensorFrame&) = delete;

  // The frame for VehicleSession::UpdateMap / Step; valid while *this is.
  session::SensorFrame frame() const;

 private:
  friend absl::Status ToSensorFrame(const v1::PointCloud&, const FrameLimits&,
                                    OwnedSensorFrame*);
  friend absl::Status ToSensorFrame(const v1::DepthImage&, const FrameLimits&,
                                    OwnedSensorFrame*);
  bool is_cloud_ = true;
  std::vector<Eigen::Vector3f> points_;
  Eigen::Vector3d origin_ = Eigen::Vector3d::Zero();
  std::vector<uint16_t> depth_mm_;
  std::vector<float> depth_m_;
  map::PinholeIntrinsics intrinsics_;
  Eigen::Isometry3d T_world_camera_ = Eigen::Isometry3d::Identity();
};

// Point cloud: INVALID_ARGUMENT when empty, the length is not a multiple of
// 3, a point or the origin is not finite ("point_cloud.points_xyz_m[7]");
// OUT_OF_RANGE above limits.max_points.
absl::Status ToSensorFrame(const v1::PointCloud& cloud,
                           const FrameLimits& limits, OwnedSensorFrame* out);
// Depth image: INVALID_ARGUMENT for a zero size, an unspecified encoding,
// data whose length is not width * height * bytes per pixel, intrinsics
// that are not finite and positive (fx, fy) or a principal point outside
// the image, a pose that is not finite or a quaternion of norm < 1e-6
// (normalised otherwise); OUT_OF_RANGE above limits.max_points pixels.
absl::Status ToSensorFrame(const v1::DepthImage& image,
                           const FrameLimits& limits, OwnedSensorFrame* out);

// Client side: the wire form of a depth frame (uint16 mm or float32 m).
v1::DepthImage ToProto(const map::DepthImageView& image,
                       const Eigen::Isometry3d& T_world_camera);
v1::PointCloud ToProto(const std::vector<Eigen::Vector3f>& points_world,
                       const Eigen::Vector3d& sensor_origin_world);

// -------------------------------------------------------------- trajectory

// Samples every sample_interval_s from 0 and at Duration() last when
// sample_interval_s > 0 and CheckSampleInterval accepts it (otherwise no
// samples: check it first to report the error). Clears *out first.
void ToProto(const trajectory::PiecewiseTrajectory& trajectory,
             double start_stamp_s, uint64_t trajectory_id,
             double sample_interval_s, v1::Trajectory* out);
// INVALID_ARGUMENT naming the field for malformed segments (degree 0, too
// few control points, coefficient count != 8, non-finite numbers, starts
// not increasing or not matching the previous segments, duration beyond the
// segments). Samples are ignored. No segments with duration_s 0 is the
// empty trajectory (what ToProto writes for one).
absl::StatusOr<trajectory::PiecewiseTrajectory> FromProto(
    const v1::Trajectory& trajectory, const std::string& field);

// Checks a requested sample interval: INVALID_ARGUMENT when negative or
// not finite, OUT_OF_RANGE when duration / interval > 100,000 samples.
absl::Status CheckSampleInterval(double sample_interval_s, double duration_s,
                                 const std::string& field);

// ------------------------------------------------------- planning results

v1::PlanInfo ToProto(const initial::InitialPlan& plan);
v1::InsertStats ToProto(const map::InsertStats& stats);
v1::MapUpdate ToProto(const session::MapUpdateResult& update);
v1::OcclusionResult ToProto(const occlusion::OcclusionResult& result);
absl::StatusOr<occlusion::OcclusionResult> FromProto(
    const v1::OcclusionResult& result, const std::string& field);
v1::CandidateSet ToProto(const occlusion::CandidateSet& set);
absl::StatusOr<occlusion::CandidateSet> FromProto(const v1::CandidateSet& set,
                                                  const std::string& field);
// The decision fields of a CandidateDecision (its set goes separately).
v1::SwitchDecision ToProto(const session::CandidateDecision& decision);
v1::Decision ToProto(const session::DecisionRecord& record);
// An UNSPECIFIED or unknown kind becomes the core default (kPlanInitial).
session::DecisionRecord FromProto(const v1::Decision& decision);
v1::SessionCounters ToProto(const session::SessionCounters& counters);
session::SessionCounters FromProto(const v1::SessionCounters& counters);

// Enum mappings (UNSPECIFIED maps to the core default where one exists).
v1::PlannerMode ToProto(session::PlannerMode mode);
v1::OcclusionClass ToProto(occlusion::OcclusionClass c);
v1::DecisionKind ToProto(session::DecisionKind kind);
v1::SwitchKind ToProto(occlusion::SwitchKind kind);
v1::DetectionReason ToProto(occlusion::DetectionReason reason);
v1::CandidateState ToProto(occlusion::CandidateState state);
v1::DropReason ToProto(occlusion::DropReason reason);

// The reverse mappings: InvalidArgument naming `field` for UNSPECIFIED
// (except PlannerMode, whose UNSPECIFIED is kFramework) and for values
// outside the enum. DropReason's 0 is NONE, a valid value.
absl::StatusOr<session::PlannerMode> FromProto(v1::PlannerMode mode,
                                               const std::string& field);
absl::StatusOr<occlusion::OcclusionClass> FromProto(v1::OcclusionClass c,
                                                    const std::string& field);
absl::StatusOr<session::DecisionKind> FromProto(v1::DecisionKind kind,
                                                const std::string& field);
absl::StatusOr<occlusion::SwitchKind> FromProto(v1::SwitchKind kind,
                                                const std::string& field);
absl::StatusOr<occlusion::DetectionReason> FromProto(v1::DetectionReason reason,
                                                     const std::string& field);
absl::StatusOr<occlusion::CandidateState> FromProto(v1::CandidateState state,
                                                    const std::string& field);
absl::StatusOr<occlusion::DropReason> FromProto(v1::DropReason reason,
                                                const std::string& field);

// The vehicle's status as GetVehicle reports it. last_stamp_s (the last
// state stamp; unset before the first) and goal_reached come from
// session.Snapshot(), which copies the active trajectory and the live
// candidate set: O(size of both).
v1::VehicleStatus StatusOf(const session::VehicleSession& session);

}  // namespace blindspot::convert

#endif  // BLINDSPOT_CONVERT_CONVERT_H_
