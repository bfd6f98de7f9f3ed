// Blind motion: a trajectory that enters unknown space outside the camera's
// horizontal field of view (behind or beside the vehicle), where no
// occlusion rule of the paper applies: detection and the candidates
// (sections 3.2-3.3) work on the space in front of the camera. The camera
// turns with the vehicle's yaw, which follows the trajectory at a bounded
// rate, so such space can be seen only after the turn; a trajectory is safe
// there when, at the time the camera can first see the entry point, the
// vehicle can still brake to rest before it (docs/ALGORITHM-NOTES.md,
// "Blind motion"; the paper is silent: its routes never ask the vehicle to
// fly where its camera cannot look).
//
//   t_see = perception_delay_s + max(0, |bearing - yaw| - hfov / 2) /
//           yaw_rate_max
//   safe  <=>  t_see < t_u  and
//              s_u - s(t_see) - margin >= |v(t_see)|^2 / (2 a_max)
//
// with p_u the first sample of T (every dt) in an unknown cell whose
// horizontal bearing from the camera lies outside the field of view, t_u its
// time and s_u its arc length, s(t) the arc length of T and `margin` the
// inflation radius (an obstacle may start anywhere in the unknown cell's
// inflated neighbourhood). When unsafe, the cruise speed at which a plan
// that flies at constant speed reaches p_u safely:
//
//   d = s_u - margin,   v_cap = a_max (sqrt(t_see^2 + 2 d / a_max) - t_see)
//
// (the root of d = v t_see + v^2 / (2 a_max)), not below min_speed_mps: the
// yaw of a vehicle at rest does not turn (EGO's trajectory server aims yaw
// along the reference's motion), so the vehicle creeps toward the space to
// turn its camera to it.
//
// Usage:
//   std::optional<BlindEntry> e = FindBlindEntry(map, plan, p, yaw, c, ...);
//   if (e && !e->safe) replan with the cruise speed capped at e->speed_cap_mps
//
// Thread safety: pure functions of their arguments.
#ifndef BLINDSPOT_CORE_OCCLUSION_BLIND_MOTION_H_
#define BLINDSPOT_CORE_OCCLUSION_BLIND_MOTION_H_

#include <Eigen/Core>
#include <optional>

#include "absl/status/status.h"
#include "core/map/occupancy_map.h"
#include "core/trajectory/trajectory.h"

namespace blindspot::occlusion {

struct BlindMotionConfig {
  // Cap the initial planner's speed into blind space (guided initial
  // planner only; EGO-Planner as released has no such rule).
  bool enabled = true;
  // The vehicle's yaw rate limit, deg/s (EGO-Planner's traj_server: pi
  // rad/s).
  double yaw_rate_max_deg_s = 180.0;
  // From the camera facing a cell to the cell being in the map, s: one
  // frame period of a 30 Hz depth camera (a frame is fused one period
  // after it is rendered).
  double perception_delay_s = 1.0 / 30.0;
  // Lowest cruise speed of a capped plan, m/s: above the 0.1 m/s at which
  // a look-ahead chord of 1 s stays under EGO's 0.1 m yaw threshold.
  double min_speed_mps = 0.25;
};

// InvalidArgument naming the field ("blind_motion.<field>").
absl::Status ValidateBlindMotionConfig(const BlindMotionConfig& c);

struct BlindEntry {
  double t_u = 0.0;  // local time of p_u on T, s
  double s_u = 0.0;  // arc length of T to p_u, m
  Eigen::Vector3d p_u = Eigen::Vector3d::Zero();
  double outside_fov_rad = 0.0;  // |bearing - yaw| - hfov / 2 at p_u
  double t_see = 0.0;            // when the camera can first see p_u, s
  bool safe = true;
  double speed_cap_mps = 0.0;  // when !safe: the cruise speed cap
};

// The first blind entry of `traj` (local time 0 = the camera at camera_p
// with heading yaw_rad), or nullopt when T never enters unknown space
// outside the horizontal field of view. Samples closer to the camera than
// one cell horizontally have no bearing and are skipped.
std::optional<BlindEntry> FindBlindEntry(const map::OccupancyMap& map,
                                         const trajectory::Trajectory& traj,
                                         const Eigen::Vector3d& camera_p,
                                         double yaw_rad, double hfov_rad,
                                         double max_accel_mps2, double margin_m,
                                         double dt_s, double max_speed_mps,
                                         const BlindMotionConfig& config);

}  // namespace blindspot::occlusion

#endif  // BLINDSPOT_CORE_OCCLUSION_BLIND_MOTION_H_
