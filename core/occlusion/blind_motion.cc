#include "core/occlusion/blind_motion.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"

namespace blindspot::occlusion {
namespace {

constexpr double kPi = 3.141592653589793;

// Angle in (-pi, pi].
double Wrap(double rad) {
  rad = std::fmod(rad + kPi, 2.0 * kPi);
  if (rad <= 0.0) rad += 2.0 * kPi;
  return rad - kPi;
}

}  // namespace

absl::Status ValidateBlindMotionConfig(const BlindMotionConfig& c) {
  if (!std::isfinite(c.yaw_rate_max_deg_s) || c.yaw_rate_max_deg_s <= 0.0) {
    return absl::InvalidArgumentError(
        absl::StrCat("blind_motion.yaw_rate_max_deg_s: must be finite and > "
                     "0, got ",
                     c.yaw_rate_max_deg_s));
  }
  if (!std::isfinite(c.perception_delay_s) || c.perception_delay_s < 0.0) {
    return absl::InvalidArgumentError(
        absl::StrCat("blind_motion.perception_delay_s: must be finite and >= "
                     "0, got ",
                     c.perception_delay_s));
  }
  if (!std::isfinite(c.min_speed_mps) || c.min_speed_mps <= 0.0) {
    return absl::InvalidArgumentError(
        absl::StrCat("blind_motion.min_speed_mps: must be finite and > 0, got ",
                     c.min_speed_mps));
  }
  return absl::OkStatus();
}

std::optional<BlindEntry> FindBlindEntry(const map::OccupancyMap& map,
                                         const trajectory::Trajectory& traj,
                                         const Eigen::Vector3d& camera_p,
                                         double yaw_rad, double hfov_rad,
                                         double max_accel_mps2, double margin_m,
                                         double dt_s, double max_speed_mps,
                                         const BlindMotionConfig& config) {
  const double duration = traj.Duration();
  const double half_fov = 0.5 * hfov_rad;
  const int n = static_cast<int>(std::ceil(duration / dt_s));
  double s = 0.0;
  Eigen::Vector3d prev = traj.Position(0.0);
  std::optional<BlindEntry> entry;
  for (int k = 0; k <= n && !entry; ++k) {
    const double t = std::min(k * dt_s, duration);
    const Eigen::Vector3d p = traj.Position(t);
    s += (p - prev).norm();
    prev = p;
    const Eigen::Vector2d d = (p - camera_p).head<2>();
    if (d.norm() < map.resolution()) continue;
    if (map.State(p) != map::CellState::kUnknown) continue;
    const double off =
        std::abs(Wrap(std::atan2(d.y(), d.x()) - yaw_rad)) - half_fov;
    if (off <= 0.0) continue;
    entry = BlindEntry{};
    entry->t_u = t;
    entry->s_u = s;
    entry->p_u = p;
    entry->outside_fov_rad = off;
  }
  if (!entry) return std::nullopt;
  BlindEntry& e = *entry;
  e.t_see = config.perception_delay_s +
            e.outside_fov_rad / (config.yaw_rate_max_deg_s * kPi / 180.0);
  if (e.t_see >= e.t_u) {
    e.safe = false;
  } else {
    // Arc length to t_see, on the same grid as above.
    double s_see = 0.0;
    Eigen::Vector3d q = traj.Position(0.0);
    for (double t = dt_s; t < e.t_see; t += dt_s) {
      const Eigen::Vector3d p = traj.Position(t);
      s_see += (p - q).norm();
      q = p;
    }
    s_see += (traj.Position(e.t_see) - q).norm();
    const double v = traj.Velocity(e.t_see).norm();
    e.safe = e.s_u - s_see - margin_m >= v * v / (2.0 * max_accel_mps2);
  }
  if (!e.safe) {
    const double d = std::max(0.0, e.s_u - margin_m);
    const double a = max_accel_mps2;
    const double v_cap =
        a * (std::sqrt(e.t_see * e.t_see + 2.0 * d / a) - e.t_see);
    e.speed_cap_mps = std::clamp(
        v_cap, std::min(config.min_speed_mps, max_speed_mps), max_speed_mps);
  }
  return entry;
}

}  // namespace blindspot::occlusion
