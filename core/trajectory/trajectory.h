// Trajectory: the interface every stage hands around. A trajectory is a
// smooth curve in the world frame (metres, z up) over local time
// [0, Duration()] seconds; Derivative(t, k) is its k-th time derivative
// (k = 0 position, 1 velocity m/s, 2 acceleration m/s^2, 3 jerk m/s^3,
// 4 snap m/s^4). Times outside [0, Duration()] are clamped.
//
// Implementations: UniformBspline, Polynomial7, PiecewiseTrajectory.
//
// Thread safety: implementations are immutable after construction and
// thread-safe for concurrent const use.
#ifndef BLINDSPOT_CORE_TRAJECTORY_TRAJECTORY_H_
#define BLINDSPOT_CORE_TRAJECTORY_TRAJECTORY_H_

#include <Eigen/Core>

namespace blindspot::trajectory {

// Position, velocity and acceleration at one instant (world frame, SI).
struct BoundaryState {
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  Eigen::Vector3d v = Eigen::Vector3d::Zero();
  Eigen::Vector3d a = Eigen::Vector3d::Zero();
};

class Trajectory {
 public:
  virtual ~Trajectory() = default;

  virtual double Duration() const = 0;
  // k-th derivative at local time t (clamped to [0, Duration()]); k >= 0.
  // Derivatives above the curve's degree are zero.
  virtual Eigen::Vector3d Derivative(double t, int k) const = 0;

  Eigen::Vector3d Position(double t) const { return Derivative(t, 0); }
  Eigen::Vector3d Velocity(double t) const { return Derivative(t, 1); }
  Eigen::Vector3d Acceleration(double t) const { return Derivative(t, 2); }
  Eigen::Vector3d Jerk(double t) const { return Derivative(t, 3); }
  BoundaryState StateAt(double t) const {
    return {Position(t), Velocity(t), Acceleration(t)};
  }
};

}  // namespace blindspot::trajectory

#endif  // BLINDSPOT_CORE_TRAJECTORY_TRAJECTORY_H_
