#include "core/trajectory/piecewise_trajectory.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <random>

namespace blindspot::trajectory {
namespace {

using ::testing::HasSubstr;

UniformBspline Prefix() {
  Eigen::Matrix3Xd q(3, 7);
  q << 0.0, 0.2, 0.5, 0.9, 1.4, 2.0, 2.7,  //
      0.0, 0.1, 0.1, 0.3, 0.2, 0.5, 0.4,   //
      1.0, 1.0, 1.1, 1.0, 1.2, 1.1, 1.3;
  return UniformBspline(q, 0.25);  // cubic, duration 1.0 s
}

Polynomial7 Candidate(const BoundaryState& start, double duration_s) {
  BoundaryState end;
  end.p = start.p + Eigen::Vector3d(2.0, 1.0, 0.5);
  end.v = Eigen::Vector3d(1.0, 0.2, 0.0);
  auto poly = Polynomial7::MinimumSnap(start, end, duration_s);
  EXPECT_TRUE(poly.ok());
  return *poly;
}

TEST(PiecewiseTrajectoryTest, EmptyHasZeroDuration) {
  const PiecewiseTrajectory empty;
  EXPECT_EQ(empty.num_segments(), 0);
  EXPECT_EQ(empty.Duration(), 0.0);
  EXPECT_EQ(empty.Position(1.0), Eigen::Vector3d::Zero());
  EXPECT_EQ(empty.SegmentAt(0.0), -1);
}

TEST(PiecewiseTrajectoryTest, ContinuousAppendSucceedsAndDurationsAdd) {
  const UniformBspline prefix = Prefix();
  const Polynomial7 candidate = Candidate(prefix.StateAt(1.0), 1.5);
  const Polynomial7 connector = Candidate(candidate.StateAt(1.5), 0.8);
  PiecewiseTrajectory flown;
  ASSERT_TRUE(flown.Append(prefix).ok());
  ASSERT_TRUE(flown.Append(candidate).ok());
  ASSERT_TRUE(flown.Append(connector).ok());
  EXPECT_EQ(flown.num_segments(), 3);
  EXPECT_NEAR(flown.Duration(), 1.0 + 1.5 + 0.8, 1e-12);
  EXPECT_DOUBLE_EQ(flown.segment_start(0), 0.0);
  EXPECT_DOUBLE_EQ(flown.segment_start(1), 1.0);
  EXPECT_DOUBLE_EQ(flown.segment_start(2), 2.5);
  EXPECT_TRUE(std::holds_alternative<UniformBspline>(flown.segment(0)));
  EXPECT_TRUE(std::holds_alternative<Polynomial7>(flown.segment(1)));
}

TEST(PiecewiseTrajectoryTest, EvaluatesEachSideOfAJoin) {
  const UniformBspline prefix = Prefix();
  const Polynomial7 candidate = Candidate(prefix.StateAt(1.0), 1.5);
  PiecewiseTrajectory flown;
  ASSERT_TRUE(flown.Append(prefix).ok());
  ASSERT_TRUE(flown.Append(candidate).ok());
  for (double t : {0.0, 0.3, 0.999}) {
    for (int k = 0; k <= 3; ++k) {
      EXPECT_EQ(flown.Derivative(t, k), prefix.Derivative(t, k)) << t;
    }
  }
  for (double t : {1.0, 1.001, 1.7, 2.5}) {
    for (int k = 0; k <= 4; ++k) {
      EXPECT_EQ(flown.Derivative(t, k), candidate.Derivative(t - 1.0, k)) << t;
    }
  }
  // At the join the later segment is active; p, v, a agree with the
  // earlier one's end, jerk in general does not.
  EXPECT_EQ(flown.SegmentAt(1.0), 1);
  EXPECT_EQ(flown.SegmentAt(0.999), 0);
  EXPECT_EQ(flown.SegmentAt(-4.0), 0);
  EXPECT_EQ(flown.SegmentAt(9.0), 1);
  EXPECT_EQ(flown.Jerk(1.0), candidate.Jerk(0.0));
  EXPECT_LT((flown.Position(1.0) - prefix.Position(1.0)).norm(), 1e-9);
  EXPECT_LT((flown.Velocity(1.0) - prefix.Velocity(1.0)).norm(), 1e-9);
  EXPECT_LT((flown.Acceleration(1.0) - prefix.Acceleration(1.0)).norm(), 1e-9);
  // Clamping.
  EXPECT_EQ(flown.Position(-1.0), prefix.Position(0.0));
  EXPECT_EQ(flown.Position(10.0), candidate.Position(1.5));
}

TEST(PiecewiseTrajectoryTest, DiscontinuousAppendIsRejectedAndNothingAppended) {
  const UniformBspline prefix = Prefix();
  const BoundaryState end = prefix.StateAt(1.0);
  struct Gap {
    const char* quantity;
    BoundaryState start;
  };
  BoundaryState p_gap = end;
  p_gap.p.x() += 0.01;
  BoundaryState v_gap = end;
  v_gap.v.y() -= 0.5;
  BoundaryState a_gap = end;
  a_gap.a.z() += 1e-4;
  for (const Gap& gap : {Gap{"position", p_gap}, Gap{"velocity", v_gap},
                         Gap{"acceleration", a_gap}}) {
    PiecewiseTrajectory flown;
    ASSERT_TRUE(flown.Append(prefix).ok());
    const absl::Status s = flown.Append(Candidate(gap.start, 1.0));
    EXPECT_EQ(s.code(), absl::StatusCode::kFailedPrecondition) << gap.quantity;
    EXPECT_THAT(s.message(), HasSubstr(gap.quantity));
    EXPECT_THAT(s.message(), HasSubstr("gap"));
    EXPECT_EQ(flown.num_segments(), 1);
    EXPECT_DOUBLE_EQ(flown.Duration(), 1.0);
  }
}

TEST(PiecewiseTrajectoryTest, ToleranceIsHonoured) {
  const UniformBspline prefix = Prefix();
  BoundaryState start = prefix.StateAt(1.0);
  start.p.x() += 1e-3;  // 1 mm
  PiecewiseTrajectory::Tolerance loose;
  loose.position_m = 1e-2;
  PiecewiseTrajectory::Tolerance tight;
  tight.position_m = 1e-4;
  PiecewiseTrajectory flown;
  ASSERT_TRUE(flown.Append(prefix).ok());
  EXPECT_EQ(flown.Append(Candidate(start, 1.0), tight).code(),
            absl::StatusCode::kFailedPrecondition);
  EXPECT_TRUE(flown.Append(Candidate(start, 1.0), loose).ok());
  EXPECT_EQ(flown.num_segments(), 2);
}

TEST(PiecewiseTrajectoryTest, FirstSegmentIsAcceptedAsIs) {
  BoundaryState far;
  far.p = Eigen::Vector3d(100, 100, 100);
  far.v = Eigen::Vector3d(5, 0, 0);
  PiecewiseTrajectory flown;
  EXPECT_TRUE(flown.Append(Candidate(far, 2.0)).ok());
  EXPECT_DOUBLE_EQ(flown.Duration(), 2.0);
}

TEST(PiecewiseTrajectoryTest, ZeroDurationSegmentIsInvalidArgument) {
  PiecewiseTrajectory flown;
  EXPECT_EQ(flown.Append(Polynomial7()).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(flown.Append(UniformBspline()).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(flown.num_segments(), 0);
}

TEST(PiecewiseTrajectoryTest, TruncatedCutsAndDropsLaterSegments) {
  const UniformBspline prefix = Prefix();
  const Polynomial7 candidate = Candidate(prefix.StateAt(1.0), 1.5);
  const Polynomial7 connector = Candidate(candidate.StateAt(1.5), 0.8);
  PiecewiseTrajectory flown;
  ASSERT_TRUE(flown.Append(prefix).ok());
  ASSERT_TRUE(flown.Append(candidate).ok());
  ASSERT_TRUE(flown.Append(connector).ok());

  const PiecewiseTrajectory inside_second = flown.Truncated(1.6);
  EXPECT_EQ(inside_second.num_segments(), 2);
  EXPECT_DOUBLE_EQ(inside_second.Duration(), 1.6);
  for (double t : {0.0, 0.5, 1.0, 1.3, 1.6}) {
    EXPECT_EQ(inside_second.Position(t), flown.Position(t)) << t;
  }
  EXPECT_EQ(inside_second.Position(2.0), flown.Position(1.6));  // clamped

  const PiecewiseTrajectory inside_first = flown.Truncated(0.4);
  EXPECT_EQ(inside_first.num_segments(), 1);
  EXPECT_DOUBLE_EQ(inside_first.Duration(), 0.4);

  // At a join: the later segment starts at t_end and is dropped.
  const PiecewiseTrajectory at_join = flown.Truncated(1.0);
  EXPECT_EQ(at_join.num_segments(), 1);
  EXPECT_DOUBLE_EQ(at_join.Duration(), 1.0);

  const PiecewiseTrajectory past_end = flown.Truncated(50.0);
  EXPECT_EQ(past_end.num_segments(), 3);
  EXPECT_DOUBLE_EQ(past_end.Duration(), flown.Duration());
  EXPECT_EQ(flown.Truncated(-1.0).Duration(), 0.0);
  EXPECT_EQ(flown.Truncated(-1.0).num_segments(), 1);
}

TEST(PiecewiseTrajectoryTest, AppendAfterTruncatedJoinsAtTheCut) {
  const UniformBspline prefix = Prefix();
  PiecewiseTrajectory flown;
  ASSERT_TRUE(flown.Append(prefix).ok());
  PiecewiseTrajectory cut = flown.Truncated(0.6);
  // A segment continuing from the full end is rejected; one from the cut
  // state is accepted and starts at 0.6.
  EXPECT_EQ(cut.Append(Candidate(prefix.StateAt(1.0), 1.0)).code(),
            absl::StatusCode::kFailedPrecondition);
  const Polynomial7 branch = Candidate(prefix.StateAt(0.6), 1.0);
  ASSERT_TRUE(cut.Append(branch).ok());
  EXPECT_EQ(cut.num_segments(), 2);
  EXPECT_DOUBLE_EQ(cut.segment_start(1), 0.6);
  EXPECT_NEAR(cut.Duration(), 1.6, 1e-12);
  EXPECT_EQ(cut.Position(0.3), prefix.Position(0.3));
  EXPECT_LT((cut.Position(1.1) - branch.Position(0.5)).norm(), 1e-12);
}

TEST(PiecewiseTrajectoryTest, FromPartsRebuildsExactly) {
  const UniformBspline prefix = Prefix();
  PiecewiseTrajectory flown;
  ASSERT_TRUE(flown.Append(prefix).ok());
  PiecewiseTrajectory cut = flown.Truncated(0.6);
  ASSERT_TRUE(cut.Append(Candidate(prefix.StateAt(0.6), 1.0)).ok());
  cut = cut.Truncated(1.2);  // ends inside the second segment
  std::vector<PiecewiseTrajectory::Segment> segments;
  std::vector<double> starts;
  for (int i = 0; i < cut.num_segments(); ++i) {
    segments.push_back(cut.segment(i));
    starts.push_back(cut.segment_start(i));
  }
  auto rebuilt =
      PiecewiseTrajectory::FromParts(segments, starts, cut.Duration());
  ASSERT_TRUE(rebuilt.ok()) << rebuilt.status();
  EXPECT_EQ(rebuilt->Duration(), cut.Duration());
  for (double t = 0.0; t <= 1.3; t += 0.01) {
    ASSERT_EQ(rebuilt->Position(t), cut.Position(t)) << t;
    ASSERT_EQ(rebuilt->Acceleration(t), cut.Acceleration(t)) << t;
  }
  // One segment cut at 0 (Truncated(0)) is a valid trajectory too.
  EXPECT_TRUE(PiecewiseTrajectory::FromParts({prefix}, {0.0}, 0.0).ok());
}

TEST(PiecewiseTrajectoryTest, FromPartsRejectsInconsistentParts) {
  const UniformBspline prefix = Prefix();  // 1.0 s
  const Polynomial7 next = Candidate(prefix.StateAt(1.0), 1.0);
  using P = PiecewiseTrajectory;
  const auto code = [](const absl::StatusOr<P>& r) {
    return r.status().code();
  };
  const auto kInvalid = absl::StatusCode::kInvalidArgument;
  EXPECT_EQ(code(P::FromParts({}, {}, 0.0)), kInvalid);
  EXPECT_EQ(code(P::FromParts({prefix}, {0.0, 1.0}, 1.0)), kInvalid);
  EXPECT_EQ(code(P::FromParts({prefix}, {0.1}, 1.0)), kInvalid);
  // The second start beyond the first segment's end, or not increasing.
  EXPECT_EQ(code(P::FromParts({prefix, next}, {0.0, 1.5}, 2.0)), kInvalid);
  EXPECT_EQ(code(P::FromParts({prefix, next}, {0.0, 0.0}, 1.0)), kInvalid);
  // Duration beyond the last segment's end, or before its start.
  EXPECT_EQ(code(P::FromParts({prefix, next}, {0.0, 1.0}, 2.5)), kInvalid);
  EXPECT_EQ(code(P::FromParts({prefix, next}, {0.0, 1.0}, 1.0)), kInvalid);
  EXPECT_THAT(
      std::string(
          P::FromParts({prefix, next}, {0.0, 1.5}, 2.0).status().message()),
      HasSubstr("starts[1]"));
  EXPECT_TRUE(P::FromParts({prefix, next}, {0.0, 1.0}, 2.0).ok());
  EXPECT_EQ(code(P::FromParts({prefix, Polynomial7()}, {0.0, 1.0}, 1.0)),
            kInvalid);
}

}  // namespace
}  // namespace blindspot::trajectory
