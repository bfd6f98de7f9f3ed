#include "core/trajectory/piecewise_trajectory.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include "absl/strings/str_cat.h"

namespace blindspot::trajectory {
namespace {

// Checks one quantity of the join; `gap` NaN is rejected too.
absl::Status CheckGap(const char* quantity, const char* unit,
                      const Eigen::Vector3d& end_value,
                      const Eigen::Vector3d& start_value, double tolerance,
                      double join_time_s) {
  const double gap = (start_value - end_value).norm();
  if (gap <= tolerance) return absl::OkStatus();
  return absl::FailedPreconditionError(
      absl::StrCat("PiecewiseTrajectory::Append: ", quantity, " gap ", gap, " ",
                   unit, " at the join (local time ", join_time_s,
                   " s) exceeds the tolerance ", tolerance, " ", unit));
}

}  // namespace

const Trajectory& PiecewiseTrajectory::AsTrajectory(const Segment& s) {
  return std::visit([](const auto& seg) -> const Trajectory& { return seg; },
                    s);
}

absl::Status PiecewiseTrajectory::Append(Segment segment,
                                         const Tolerance& tolerance) {
  const Trajectory& next = AsTrajectory(segment);
  const double next_duration = next.Duration();
  if (!(next_duration > 0.0) || !std::isfinite(next_duration)) {
    return absl::InvalidArgumentError(
        absl::StrCat("PiecewiseTrajectory::Append: segment duration must be "
                     "finite and > 0, got ",
                     next_duration, " s"));
  }
  if (!segments_.empty()) {
    // The current end: the last segment at the reported end time (which
    // may lie inside it after Truncated()).
    const Trajectory& last = AsTrajectory(segments_.back());
    const double local_end = duration_s_ - starts_.back();
    const BoundaryState end = last.StateAt(local_end);
    const BoundaryState start = next.StateAt(0.0);
    if (absl::Status s = CheckGap("position", "m", end.p, start.p,
                                  tolerance.position_m, duration_s_);
        !s.ok()) {
      return s;
    }
    if (absl::Status s = CheckGap("velocity", "m/s", end.v, start.v,
                                  tolerance.velocity_mps, duration_s_);
        !s.ok()) {
      return s;
    }
    if (absl::Status s = CheckGap("acceleration", "m/s^2", end.a, start.a,
                                  tolerance.acceleration_mps2, duration_s_);
        !s.ok()) {
      return s;
    }
  }
  starts_.push_back(duration_s_);
  segments_.push_back(std::move(segment));
  duration_s_ += next_duration;
  return absl::OkStatus();
}

absl::Status PiecewiseTrajectory::Append(Segment segment) {
  return Append(std::move(segment), Tolerance{});
}

PiecewiseTrajectory PiecewiseTrajectory::Truncated(double t_end) const {
  PiecewiseTrajectory result;
  if (segments_.empty()) return result;
  if (std::isnan(t_end)) t_end = 0.0;
  t_end = std::clamp(t_end, 0.0, duration_s_);
  // Keep every segment that starts before t_end (at least the first one).
  const int keep = std::max<int>(
      1,
      static_cast<int>(std::lower_bound(starts_.begin(), starts_.end(), t_end) -
                       starts_.begin()));
  result.segments_.assign(segments_.begin(), segments_.begin() + keep);
  result.starts_.assign(starts_.begin(), starts_.begin() + keep);
  result.duration_s_ = t_end;
  return result;
}

absl::StatusOr<PiecewiseTrajectory> PiecewiseTrajectory::FromParts(
    std::vector<Segment> segments, std::vector<double> starts,
    double duration_s) {
  const auto error = [](auto&&... parts) {
    return absl::InvalidArgumentError(
        absl::StrCat("PiecewiseTrajectory::FromParts: ", parts...));
  };
  if (segments.empty()) return error("no segments");
  if (segments.size() != starts.size()) {
    return error(segments.size(), " segments but ", starts.size(), " starts");
  }
  if (starts[0] != 0.0) return error("starts[0] is ", starts[0], ", not 0");
  for (size_t i = 0; i < segments.size(); ++i) {
    const double d = AsTrajectory(segments[i]).Duration();
    if (!(d > 0.0) || !std::isfinite(d)) {
      return error("segment ", i, " duration must be finite and > 0, got ", d,
                   " s");
    }
    if (i == 0) continue;
    const double prev_end =
        starts[i - 1] + AsTrajectory(segments[i - 1]).Duration();
    if (!std::isfinite(starts[i]) || !(starts[i] > starts[i - 1]) ||
        starts[i] > prev_end) {
      return error("starts[", i, "] = ", starts[i],
                   " s must be finite, after starts[", i - 1,
                   "] = ", starts[i - 1],
                   " s and not beyond that segment's end ", prev_end, " s");
    }
  }
  const double last_end =
      starts.back() + AsTrajectory(segments.back()).Duration();
  // Truncated(0) of one segment gives duration 0 = starts.back().
  const bool after_last_start = segments.size() == 1
                                    ? duration_s >= starts.back()
                                    : duration_s > starts.back();
  if (!std::isfinite(duration_s) || !after_last_start ||
      duration_s > last_end) {
    return error("duration_s = ", duration_s, " s must be in (", starts.back(),
                 ", ", last_end, "]");
  }
  PiecewiseTrajectory result;
  result.segments_ = std::move(segments);
  result.starts_ = std::move(starts);
  result.duration_s_ = duration_s;
  return result;
}

double PiecewiseTrajectory::Duration() const { return duration_s_; }

int PiecewiseTrajectory::SegmentAt(double t) const {
  if (segments_.empty()) return -1;
  // The last segment whose start is <= t: at a join the later segment.
  if (std::isnan(t)) return 0;
  const auto it = std::upper_bound(starts_.begin(), starts_.end(), t);
  return std::max(0, static_cast<int>(it - starts_.begin()) - 1);
}

Eigen::Vector3d PiecewiseTrajectory::Derivative(double t, int k) const {
  if (segments_.empty()) return Eigen::Vector3d::Zero();
  if (std::isnan(t)) {
    return Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  }
  t = std::clamp(t, 0.0, duration_s_);
  const int i = SegmentAt(t);
  return AsTrajectory(segments_[i]).Derivative(t - starts_[i], k);
}

}  // namespace blindspot::trajectory
