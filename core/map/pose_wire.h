// The one way a rotation crosses the API boundary: as a unit quaternion
// (w, x, y, z), normalised on arrival. The simulator's in-process backend
// applies the same round trip as a remote client, so that both fly
// bit-identical maps (docs/SCENARIOS.md: in-process and --server reports
// are equal).
//
// Usage:
//   WireQuaternion q = ToWireQuaternion(T.rotation());   // sender
//   Eigen::Matrix3d R = FromWireQuaternion(q);            // receiver
#ifndef BLINDSPOT_CORE_MAP_POSE_WIRE_H_
#define BLINDSPOT_CORE_MAP_POSE_WIRE_H_

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace blindspot::map {

struct WireQuaternion {
  double w = 1.0, x = 0.0, y = 0.0, z = 0.0;
  double norm() const { return Eigen::Quaterniond(w, x, y, z).norm(); }
};

inline WireQuaternion ToWireQuaternion(const Eigen::Matrix3d& rotation) {
  const Eigen::Quaterniond q(rotation);
  return {q.w(), q.x(), q.y(), q.z()};
}

// Precondition: q.norm() > 0 (the server rejects norms below 1e-6).
inline Eigen::Matrix3d FromWireQuaternion(const WireQuaternion& q) {
  return Eigen::Quaterniond(q.w, q.x, q.y, q.z).normalized().toRotationMatrix();
}

// The pose as the receiver of ToWireQuaternion sees it.
inline Eigen::Isometry3d WireRoundTrip(const Eigen::Isometry3d& pose) {
  Eigen::Isometry3d out = Eigen::Isometry3d::Identity();
  out.linear() = FromWireQuaternion(ToWireQuaternion(pose.rotation()));
  out.translation() = pose.translation();
  return out;
}

}  // namespace blindspot::map

#endif  // BLINDSPOT_CORE_MAP_POSE_WIRE_H_
