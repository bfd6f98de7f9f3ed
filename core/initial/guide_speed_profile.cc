#include "core/initial/guide_speed_profile.h"

#include <algorithm>
#include <cmath>

namespace blindspot::initial {

GuideSpeedProfile::GuideSpeedProfile(const std::vector<Eigen::Vector3d>& guide,
                                     double v_start_mps, double v_max_mps,
                                     double v_corner_mps, double corner_zone_m,
                                     double acc_mps2) {
  std::vector<double> corners;  // arc lengths of the interior vertices
  double length = 0.0;
  for (size_t i = 1; i < guide.size(); ++i) {
    length += (guide[i] - guide[i - 1]).norm();
    if (i + 1 < guide.size()) corners.push_back(length);
  }
  const double a = acc_mps2;
  // The limit at s: v_max, the corner zones and braking into them at a,
  // braking to rest at the end at a. Each term has |d(v^2)/ds| <= 2a, so a
  // forward pass that only bounds the acceleration keeps the braking too.
  auto limit = [&](double s) {
    double v =
        std::min(v_max_mps, std::sqrt(std::max(0.0, 2.0 * a * (length - s))));
    for (double c : corners) {
      const double d = std::max(0.0, std::abs(s - c) - corner_zone_m);
      v = std::min(v, std::sqrt(v_corner_mps * v_corner_mps + 2.0 * a * d));
    }
    return v;
  };
  const int n = std::max(1, static_cast<int>(std::ceil(length / kStepM)));
  const double ds = length / n;
  s_.resize(n + 1);
  v_.resize(n + 1);
  t_.resize(n + 1);
  s_[0] = 0.0;
  v_[0] = std::max(0.0, v_start_mps);
  t_[0] = 0.0;
  for (int i = 1; i <= n; ++i) {
    s_[i] = i == n ? length : i * ds;
    const double v2 = v_[i - 1] * v_[i - 1];
    const double upper = std::sqrt(v2 + 2.0 * a * ds);
    // Above the limit (a start faster than it), brake at a.
    const double lower = std::sqrt(std::max(0.0, v2 - 2.0 * a * ds));
    v_[i] = std::clamp(limit(s_[i]), lower, upper);
    const double sum = v_[i - 1] + v_[i];
    // Both ends at rest happens only for one step from rest to rest:
    // accelerate over half of it and brake over the other half.
    t_[i] = t_[i - 1] + (sum > 0.0 ? 2.0 * ds / sum : 2.0 * std::sqrt(ds / a));
  }
}

double GuideSpeedProfile::Distance(double t) const {
  if (t <= 0.0) return 0.0;
  if (t >= t_.back()) return s_.back();
  const size_t i = std::upper_bound(t_.begin(), t_.end(), t) - t_.begin() - 1;
  const double step = t_[i + 1] - t_[i];
  const double tau = t - t_[i];
  if (v_[i] + v_[i + 1] <= 0.0) {
    // The rest-to-rest step: symmetric accelerate and brake.
    const double half = 0.5 * step, ds = s_[i + 1] - s_[i];
    const double acc = ds / (half * half);
    return tau <= half ? s_[i] + 0.5 * acc * tau * tau
                       : s_[i + 1] - 0.5 * acc * (step - tau) * (step - tau);
  }
  // Constant acceleration over the step (v^2 linear in s).
  const double acc = (v_[i + 1] - v_[i]) / step;
  return std::min(s_[i + 1], s_[i] + v_[i] * tau + 0.5 * acc * tau * tau);
}

double GuideSpeedProfile::SpeedAt(double s) const {
  if (s <= 0.0) return v_.front();
  if (s >= s_.back()) return v_.back();
  const size_t i = std::upper_bound(s_.begin(), s_.end(), s) - s_.begin() - 1;
  const double f = (s - s_[i]) / (s_[i + 1] - s_[i]);
  return std::sqrt((1.0 - f) * v_[i] * v_[i] + f * v_[i + 1] * v_[i + 1]);
}

}  // namespace blindspot::initial
