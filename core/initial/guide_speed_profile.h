#ifndef BLINDSPOT_CORE_INITIAL_GUIDE_SPEED_PROFILE_H_
#define BLINDSPOT_CORE_INITIAL_GUIDE_SPEED_PROFILE_H_

#include <vector>

#include "Eigen/Core"

namespace blindspot::initial {

// A speed profile along a polyline guide that is slow only at its corners:
// the speed is at most v_max_mps everywhere and at most v_corner_mps
// within corner_zone_m (arc length) of each interior vertex; it changes at
// acc_mps2 (starting at v_start_mps, braked down at acc_mps2 when that is
// above the limits, and ending at rest at the guide's end).
//
// It is the slow fallback seed of the guided initial planner
// (docs/ALGORITHM-NOTES.md, "Slow-seed fallback"): an unoptimized uniform
// B-spline whose control points lie on a straight leg of the guide stays on
// it at any spacing, so only the control points near a vertex need the
// density of a slow speed; the legs between corners are flown at full
// speed instead of the whole guide at the corner's.
//
// Tabulated every kStepM of arc length: on each step v^2 is linear in s
// (every limit is an arc of constant acceleration or a constant), so the
// step's time 2 ds / (v_i + v_i+1) is exact for the tabulated speeds.
class GuideSpeedProfile {
 public:
  static constexpr double kStepM = 0.01;

  // guide: at least two points. v_corner_mps <= v_max_mps, both > 0;
  // acc_mps2 > 0; corner_zone_m >= 0.
  GuideSpeedProfile(const std::vector<Eigen::Vector3d>& guide,
                    double v_start_mps, double v_max_mps, double v_corner_mps,
                    double corner_zone_m, double acc_mps2);

  double Length() const { return s_.back(); }
  double Duration() const { return t_.back(); }
  // Arc length travelled at time t (clamped to [0, Length()]).
  double Distance(double t) const;
  // Speed at arc length s (the tabulated limit, linear in v^2 between
  // samples).
  double SpeedAt(double s) const;

 private:
  std::vector<double> s_, v_, t_;
};

}  // namespace blindspot::initial

#endif  // BLINDSPOT_CORE_INITIAL_GUIDE_SPEED_PROFILE_H_
