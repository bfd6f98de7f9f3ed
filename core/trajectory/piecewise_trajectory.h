// PiecewiseTrajectory: a concatenation of UniformBspline and Polynomial7
// segments, each starting where the previous one ends, on one local time
// axis [0, Duration()]. This is what the vehicle flies: the executed prefix
// of the initial trajectory, a candidate, and the connector (docs/METHOD.md
// section 5). Append() checks continuity of position, velocity and
// acceleration at the join.
//
// Usage:
//   PiecewiseTrajectory flown;
//   flown.Append(prefix);                         // first segment: any
//   absl::Status s = flown.Append(candidate);     // checked join
//   Eigen::Vector3d p = flown.Position(t);
#ifndef BLINDSPOT_CORE_TRAJECTORY_PIECEWISE_TRAJECTORY_H_
#define BLINDSPOT_CORE_TRAJECTORY_PIECEWISE_TRAJECTORY_H_

#include <variant>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/trajectory/polynomial7.h"
#include "core/trajectory/trajectory.h"
#include "core/trajectory/uniform_bspline.h"

namespace blindspot::trajectory {

class PiecewiseTrajectory : public Trajectory {
 public:
  using Segment = std::variant<UniformBspline, Polynomial7>;

  // Join tolerances for Append(): |dp| in m, |dv| in m/s, |da| in m/s^2.
  struct Tolerance {
    double position_m = 1e-6;
    double velocity_mps = 1e-6;
    double acceleration_mps2 = 1e-6;
  };

  PiecewiseTrajectory() = default;

  // Appends `segment` (of duration > 0) after the current end. The first
  // segment is accepted as is; later ones must start at the current end
  // state within `tolerance`: otherwise FailedPrecondition naming the
  // quantity and the gap, and nothing is appended. A segment whose
  // duration is not finite and > 0 is InvalidArgument (nothing appended).
  // (Two overloads rather than a `= {}` default argument: GCC rejects a
  // default argument that value-initializes a nested class with default
  // member initializers inside the enclosing class.)
  absl::Status Append(Segment segment, const Tolerance& tolerance);
  absl::Status Append(Segment segment);  // default Tolerance

  // A copy cut to local time [0, t_end] (segments past t_end dropped, the
  // last one kept whole but the duration reported as t_end).
  PiecewiseTrajectory Truncated(double t_end) const;

  // Rebuilds a trajectory from its parts exactly as segment(i),
  // segment_start(i) and Duration() report them (for the wire and for
  // persistence; joins are not re-checked). InvalidArgument naming the
  // index when: the counts differ or are zero, starts[0] != 0, a segment's
  // duration is not finite and > 0, a start is not finite or not greater
  // than the previous one, or lies beyond the previous segment's end, or
  // duration_s is not in (starts.back(), starts.back() + last duration]
  // ([0, first duration] for one segment).
  static absl::StatusOr<PiecewiseTrajectory> FromParts(
      std::vector<Segment> segments, std::vector<double> starts,
      double duration_s);

  double Duration() const override;
  Eigen::Vector3d Derivative(double t, int k) const override;

  int num_segments() const { return static_cast<int>(segments_.size()); }
  const Segment& segment(int i) const { return segments_[i]; }
  // Local start time of segment i.
  double segment_start(int i) const { return starts_[i]; }
  // Index of the segment active at local time t (clamped); -1 when empty.
  int SegmentAt(double t) const;

 private:
  static const Trajectory& AsTrajectory(const Segment& s);

  std::vector<Segment> segments_;
  std::vector<double> starts_;  // local start time per segment
  double duration_s_ = 0.0;     // may be less than the sum after Truncated()
};

}  // namespace blindspot::trajectory

#endif  // BLINDSPOT_CORE_TRAJECTORY_PIECEWISE_TRAJECTORY_H_
