// The load generator (client/load/): nearest-rank percentiles on known
// samples, the lap schedule, the open-loop accounting against a fake slow
// server on a fake clock (latency from the intended send time; closed loop
// hides the queue), the bounds of a run, the report's JSON fields, the
// target rules, and short runs against an in-process server whose own
// per-RPC counts (GetServerStats) must equal the generator's.
#include <google/protobuf/struct.pb.h>
#include <google/protobuf/util/json_util.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "client/load/latency_stats.h"
#include "client/load/load_generator.h"
#include "client/load/load_report.h"
#include "client/load/schedule.h"
#include "client/load/target.h"
#include "server/server.h"

namespace blindspot::load {
namespace {

using google::protobuf::Struct;
using google::protobuf::Value;

// ------------------------------------------------------------ percentiles

TEST(LatencyStatsTest, NearestRankOfFourSamples) {
  const std::vector<double> v = {1, 2, 3, 4};
  EXPECT_EQ(NearestRankPercentile(v, 25), 1);
  EXPECT_EQ(NearestRankPercentile(v, 26), 2);
  EXPECT_EQ(NearestRankPercentile(v, 50), 2);  // no interpolation (not 2.5)
  EXPECT_EQ(NearestRankPercentile(v, 75), 3);
  EXPECT_EQ(NearestRankPercentile(v, 90), 4);
  EXPECT_EQ(NearestRankPercentile(v, 100), 4);
}

TEST(LatencyStatsTest, RanksAreExactIntegers) {
  // 99.9 / 100 * 1000 is 999.0000000000001 in doubles: a naive ceil would
  // give rank 1000.
  EXPECT_EQ(NearestRank(99.9, 1000), 999);
  EXPECT_EQ(NearestRank(99.9, 1001), 1000);
  EXPECT_EQ(NearestRank(99.0, 100), 99);
  EXPECT_EQ(NearestRank(99.0, 101), 100);
  EXPECT_EQ(NearestRank(50.0, 1), 1);
  EXPECT_EQ(NearestRank(100.0, 7), 7);
  EXPECT_EQ(NearestRank(0.0, 7), 1);    // clamped to the minimum
  EXPECT_EQ(NearestRank(250.0, 7), 7);  // clamped to the maximum
  EXPECT_EQ(NearestRank(50.0, 0), 0);
  EXPECT_EQ(NearestRankPercentile({}, 50.0), 0.0);
}

TEST(LatencyStatsTest, SummaryOfAShuffledThousand) {
  std::vector<double> v;
  for (int i = 1; i <= 1000; ++i) v.push_back(i);
  std::mt19937 rng(7);
  std::shuffle(v.begin(), v.end(), rng);
  LatencySamples samples;
  for (double x : v) samples.Add(x);
  const LatencySummary s = samples.Summarize();
  EXPECT_EQ(s.count, 1000);
  EXPECT_EQ(s.min_ms, 1);
  EXPECT_EQ(s.p50_ms, 500);
  EXPECT_EQ(s.p90_ms, 900);
  EXPECT_EQ(s.p99_ms, 990);
  EXPECT_EQ(s.p999_ms, 999);
  EXPECT_EQ(s.max_ms, 1000);
  EXPECT_DOUBLE_EQ(s.mean_ms, 500.5);
  // Summarize sorts a copy: the samples keep their order.
  EXPECT_EQ(samples.samples_ms(), v);
}

TEST(LatencyStatsTest, SummaryOfTenAndOfOne) {
  std::vector<double> ten = {10, 9, 8, 7, 6, 5, 4, 3, 2, 1};
  const LatencySummary s = Summarize(&ten);
  EXPECT_EQ(s.p50_ms, 5);
  EXPECT_EQ(s.p90_ms, 9);
  EXPECT_EQ(s.p99_ms, 10);
  EXPECT_EQ(s.p999_ms, 10);
  std::vector<double> one = {3.5};
  const LatencySummary o = Summarize(&one);
  EXPECT_EQ(o.p50_ms, 3.5);
  EXPECT_EQ(o.p999_ms, 3.5);
  EXPECT_EQ(o.max_ms, 3.5);
  std::vector<double> none;
  EXPECT_EQ(Summarize(&none).count, 0);
  EXPECT_EQ(Summarize(&none).p99_ms, 0.0);
}

// --------------------------------------------------------------- schedule

TEST(ScheduleTest, LapLengthIsTheNextSlotPlusOne) {
  EXPECT_DOUBLE_EQ(LapLength(0.65, 10.0), 0.7);
  EXPECT_DOUBLE_EQ(LapLength(0.6, 10.0), 0.7);
  EXPECT_DOUBLE_EQ(LapLength(0.0, 10.0), 0.1);
}

TEST(ScheduleTest, FullMixLapOrdersFramesFirst) {
  LapShape shape;
  shape.frames = 4;  // 0, 1/15, 2/15, 3/15 = 0.2
  shape.states = 3;  // 0, 0.1, 0.2
  shape.map_hz = 15;
  shape.step_hz = 10;
  shape.lap_s = 0.4;
  const LapPlan lap = BuildLapPlan(shape, TrafficMix{});
  // The next generation is created at the first state slot at or after
  // max(lap / 2, lap - 1 s) = 0.2 s.
  ASSERT_TRUE(lap.create_t_s.has_value());
  EXPECT_NEAR(*lap.create_t_s, 0.2, 1e-12);
  ASSERT_EQ(lap.events.size(), 9u);
  struct Want {
    Rpc rpc;
    int index;
    bool lap_start;
    bool with_frame;  // a state call at a frame's time (only those)
  };
  const Want want[] = {
      {Rpc::kUpdateMap, 0, true, false},     {Rpc::kPlanInitial, 0, true, true},
      {Rpc::kDeleteVehicle, 0, true, false}, {Rpc::kUpdateMap, 1, false, false},
      {Rpc::kStep, 1, false, false},  // 0.1: no frame
      {Rpc::kUpdateMap, 2, false, false},    {Rpc::kUpdateMap, 3, false, false},
      {Rpc::kStep, 2, false, true},  // 0.2 = 3 / 15
      {Rpc::kCreateVehicle, 2, false, false}};
  for (size_t i = 0; i < 9; ++i) {
    EXPECT_EQ(lap.events[i].rpc, want[i].rpc) << i;
    EXPECT_EQ(lap.events[i].index, want[i].index) << i;
    EXPECT_EQ(lap.events[i].lap_start, want[i].lap_start) << i;
    EXPECT_EQ(lap.events[i].with_frame, want[i].with_frame) << i;
  }
  EXPECT_NEAR(lap.events[6].t_s, 0.2, 1e-12);
  EXPECT_NEAR(lap.events[7].t_s, 0.2, 1e-12);
  EXPECT_EQ(GenerationOf(Rpc::kCreateVehicle, 3), 4);
  EXPECT_EQ(GenerationOf(Rpc::kDeleteVehicle, 3), 2);
  EXPECT_EQ(GenerationOf(Rpc::kStep, 3), 3);

  TrafficMix split;
  split.cycle = {Rpc::kClassifyOcclusion, Rpc::kGetBestCandidate};
  const LapPlan two = BuildLapPlan(shape, split);
  ASSERT_EQ(two.events.size(), 11u);
  EXPECT_EQ(two.events[4].rpc, Rpc::kClassifyOcclusion);
  EXPECT_EQ(two.events[5].rpc, Rpc::kGetBestCandidate);

  TrafficMix only;
  only.only = {Rpc::kCheck};
  const LapPlan check = BuildLapPlan(shape, only);
  ASSERT_EQ(check.events.size(), 3u);  // every state, state 0 at lap start
  EXPECT_EQ(check.events[0].rpc, Rpc::kCheck);
  EXPECT_TRUE(check.events[0].lap_start);
  EXPECT_FALSE(check.events[1].lap_start);
  only.only = {Rpc::kUpdateMap};
  EXPECT_EQ(BuildLapPlan(shape, only).events.size(), 4u);
  only.only = {Rpc::kCheck, Rpc::kGetBestCandidate};
  const LapPlan both = BuildLapPlan(shape, only);
  ASSERT_EQ(both.events.size(), 6u);
  EXPECT_EQ(both.events[2].rpc, Rpc::kCheck);
  EXPECT_EQ(both.events[3].rpc, Rpc::kGetBestCandidate);
  EXPECT_EQ(both.events[2].t_s, both.events[3].t_s);
  EXPECT_FALSE(both.create_t_s.has_value());  // alone: no fresh vehicles
  for (const LapEvent& e : both.events) EXPECT_FALSE(e.with_frame);  // none
  only.only = {Rpc::kUpdateMap, Rpc::kStep};
  const LapPlan frames = BuildLapPlan(shape, only);
  ASSERT_EQ(frames.events.size(), 7u);  // U0 S0 U1 S1 U2 U3 S2
  EXPECT_EQ(frames.events[1].rpc, Rpc::kStep);
  EXPECT_TRUE(frames.events[1].with_frame);    // t = 0, frame 0
  EXPECT_FALSE(frames.events[3].with_frame);   // t = 0.1
  EXPECT_TRUE(frames.events[6].with_frame);    // t = 0.2, frame 3
  only.only = {Rpc::kUpdateMap, Rpc::kCheck};  // not a state RPC: no flag
  for (const LapEvent& e : BuildLapPlan(shape, only).events) {
    EXPECT_FALSE(e.with_frame);
  }
}

TEST(ScheduleTest, ParsesRpcNames) {
  for (Rpc rpc :
       {Rpc::kUpdateMap, Rpc::kPlanInitial, Rpc::kClassifyOcclusion,
        Rpc::kGetBestCandidate, Rpc::kStep, Rpc::kGetVehicle, Rpc::kCheck}) {
    absl::StatusOr<Rpc> parsed = ParseRpc(RpcName(rpc));
    ASSERT_TRUE(parsed.ok());
    EXPECT_EQ(*parsed, rpc);
  }
  EXPECT_EQ(ParseRpc("Steps").status().code(),
            absl::StatusCode::kInvalidArgument);
}

// A clock that jumps to wherever the runner waits.
class FakeClock : public Clock {
 public:
  double NowS() override { return now_s_; }
  void WaitUntil(absl::Mutex*, absl::CondVar*, double until_s) override {
    now_s_ = std::max(now_s_, until_s);
  }

 private:
  double now_s_ = 0.0;
};

// A server that serves one call at a time, service_s each, completing
// synchronously with the completion time it would have; every
// fail_every-th call fails with DEADLINE_EXCEEDED.
class FakeSerialServer : public Transport {
 public:
  FakeSerialServer(Clock* clock, double service_s, int fail_every = 0)
      : clock_(clock), service_s_(service_s), fail_every_(fail_every) {}
  void Send(const PlannedCall& call,
            std::function<void(const CallOutcome&)> done) override {
    calls.push_back(call);
    send_times_s.push_back(clock_->NowS());
    const double start = std::max(clock_->NowS(), free_at_s_);
    free_at_s_ = start + service_s_;
    CallOutcome outcome;
    outcome.completed_s = free_at_s_;
    const int n = static_cast<int>(calls.size());
    if (fail_every_ > 0 && n % fail_every_ == 0) {
      outcome.code = absl::StatusCode::kDeadlineExceeded;
    } else {
      outcome.has_timing = true;
      outcome.queue_ms = (start - clock_->NowS()) * 1e3;
      outcome.compute_ms = service_s_ * 1e3;
      outcome.stages_ms = {{"step", service_s_ * 1e3}};
    }
    done(outcome);
  }
  std::vector<PlannedCall> calls;
  std::vector<double> send_times_s;

 private:
  Clock* clock_;
  double service_s_;
  int fail_every_;
  double free_at_s_ = 0.0;
};

// One vehicle, Step alone every 10 ms (far more states than needed).
LapPlan StepsEvery10Ms() {
  LapShape shape;
  shape.states = 1000;
  shape.step_hz = 100;
  shape.lap_s = 20.0;
  TrafficMix mix;
  mix.only = {Rpc::kStep};
  return BuildLapPlan(shape, mix);
}

RunOptions FakeRun(double duration_s, bool closed_loop) {
  RunOptions o;
  o.duration_s = duration_s;
  o.closed_loop = closed_loop;
  o.start_delay_s = 0.0;
  return o;
}

TEST(LoadRunnerTest, OpenLoopCountsLatencyFromTheIntendedTime) {
  FakeClock clock;
  FakeSerialServer server(&clock, /*service_s=*/0.05);
  const LapPlan lap = StepsEvery10Ms();
  RunResult r;
  {
    LoadRunner runner(FakeRun(0.1, /*closed_loop=*/false), &clock, &server);
    r = runner.Run({{&lap, 0.0, 0.0}});
  }
  // Calls intended at 10, 20, ..., 90 ms are all sent on time, whatever
  // the server does; call j completes at 10 + 50 j ms.
  ASSERT_EQ(server.calls.size(), 9u);
  for (int j = 1; j <= 9; ++j) {
    EXPECT_NEAR(server.send_times_s[j - 1], 0.01 * j, 1e-12);
    EXPECT_NEAR(server.calls[j - 1].stamp_s, 0.01 * j, 1e-12);
  }
  const RpcResult& step = r.rpcs.at("Step");
  EXPECT_EQ(step.calls, 9);
  EXPECT_EQ(step.ok, 9);
  EXPECT_TRUE(step.errors.empty());
  // Latency of call j: 10 + 40 j ms (its queue grows 40 ms per call).
  EXPECT_NEAR(step.latency.min_ms, 50.0, 1e-6);
  EXPECT_NEAR(step.latency.p50_ms, 210.0, 1e-6);  // rank 5 of 9
  EXPECT_NEAR(step.latency.p90_ms, 370.0, 1e-6);  // rank 9
  EXPECT_NEAR(step.latency.max_ms, 370.0, 1e-6);
  EXPECT_NEAR(step.rate_hz, 90.0, 1e-9);
  // The server's share: 50 ms of compute, queue (j - 1) * 40 ms.
  EXPECT_EQ(step.timed_calls, 9);
  EXPECT_NEAR(step.compute_ms_mean, 50.0, 1e-9);
  EXPECT_NEAR(step.queue_ms_mean, 160.0, 1e-6);
  EXPECT_NEAR(step.queue.p50_ms, 160.0, 1e-6);  // rank 5: (5 - 1) * 40
  EXPECT_NEAR(step.queue.p99_ms, 320.0, 1e-6);
  EXPECT_NEAR(step.compute.p99_ms, 50.0, 1e-9);
  EXPECT_NEAR(step.stage_ms_mean.at("step"), 50.0, 1e-9);
  EXPECT_EQ(r.sent, 9);
  EXPECT_EQ(r.incomplete, 0);
  EXPECT_NEAR(r.send_lag.max_ms, 0.0, 1e-9);
  EXPECT_NEAR(r.elapsed_s, 0.46, 1e-9);
}

TEST(LoadRunnerTest, ClosedLoopHidesTheQueue) {
  FakeClock clock;
  FakeSerialServer server(&clock, /*service_s=*/0.05);
  const LapPlan lap = StepsEvery10Ms();
  RunResult r;
  {
    LoadRunner runner(FakeRun(0.1, /*closed_loop=*/true), &clock, &server);
    r = runner.Run({{&lap, 0.0, 0.0}});
  }
  // Sent at 10 ms and, after the first completed, at 60 ms; the next
  // could only go at 110 ms, after the run.
  ASSERT_EQ(server.calls.size(), 2u);
  EXPECT_NEAR(server.send_times_s[1], 0.06, 1e-12);
  // The vehicle clock still follows the schedule.
  EXPECT_NEAR(server.calls[1].stamp_s, 0.02, 1e-12);
  const RpcResult& step = r.rpcs.at("Step");
  EXPECT_EQ(step.calls, 2);
  EXPECT_NEAR(step.latency.p50_ms, 50.0, 1e-6);
  EXPECT_NEAR(step.latency.max_ms, 50.0, 1e-6);
  EXPECT_TRUE(r.closed_loop);
}

TEST(LoadRunnerTest, RpcsAloneKeepTheirVehicleOverLaps) {
  // Without fresh vehicles per lap every call addresses generation 0, in
  // every lap.
  LapShape shape;
  shape.states = 3;  // 0, 0.1, 0.2
  shape.step_hz = 10;
  shape.lap_s = LapLength(0.2, 10);  // 0.3
  TrafficMix mix;
  mix.only = {Rpc::kGetBestCandidate};
  const LapPlan lap = BuildLapPlan(shape, mix);
  FakeClock clock;
  FakeSerialServer server(&clock, 0.0001);
  {
    LoadRunner runner(FakeRun(0.95, false), &clock, &server);
    runner.Run({{&lap, 0.0, 0.0}});
  }
  // Laps 0 (0.1, 0.2), 1 (0.3, 0.4, 0.5), 2 (0.6, 0.7, 0.8), 3 (0.9).
  ASSERT_EQ(server.calls.size(), 9u);
  for (const PlannedCall& call : server.calls) {
    EXPECT_EQ(call.rpc, Rpc::kGetBestCandidate);
    EXPECT_EQ(call.generation, 0);
  }
  EXPECT_EQ(server.calls.back().lap, 3);
  EXPECT_NEAR(server.calls.back().stamp_s, 0.9, 1e-12);
}

TEST(LoadRunnerTest, StatesDueWithAFrameAreReportedApart) {
  // Frames at k / 15 s and states at j / 10 s on one serial server taking
  // 1 ms a call: a state due alone completes 1 ms after its intended time;
  // one due with a frame (j even) is served after the frame, 2 ms.
  LapShape shape;
  shape.frames = 30;
  shape.states = 20;
  shape.map_hz = 15;
  shape.step_hz = 10;
  shape.lap_s = 2.0;
  TrafficMix mix;
  mix.only = {Rpc::kUpdateMap, Rpc::kStep};
  const LapPlan lap = BuildLapPlan(shape, mix);
  FakeClock clock;
  FakeSerialServer server(&clock, /*service_s=*/0.001);
  RunResult r;
  {
    LoadRunner runner(FakeRun(0.95, false), &clock, &server);
    r = runner.Run({{&lap, 0.0, 0.0}});
  }
  const RpcResult& step = r.rpcs.at("Step");
  ASSERT_EQ(step.calls, 9);                     // 0.1 ... 0.9 s
  EXPECT_EQ(step.latency_with_frame.count, 4);  // 0.2, 0.4, 0.6, 0.8 s
  EXPECT_NEAR(step.latency_with_frame.min_ms, 2.0, 1e-6);
  EXPECT_NEAR(step.latency_with_frame.max_ms, 2.0, 1e-6);
  EXPECT_EQ(step.latency_without_frame.count, 5);
  EXPECT_NEAR(step.latency_without_frame.min_ms, 1.0, 1e-6);
  EXPECT_NEAR(step.latency_without_frame.max_ms, 1.0, 1e-6);
  EXPECT_NEAR(step.latency.max_ms, 2.0, 1e-6);
  // Frames are not split.
  const RpcResult& map = r.rpcs.at("UpdateMap");
  EXPECT_EQ(map.calls, 14);  // 1/15 ... 14/15 s
  EXPECT_EQ(map.latency_with_frame.count + map.latency_without_frame.count, 0);
}

TEST(LoadRunnerTest, MaxCallsBoundsTheRun) {
  FakeClock clock;
  FakeSerialServer server(&clock, 0.001);
  const LapPlan lap = StepsEvery10Ms();
  RunOptions o = FakeRun(5.0, false);
  o.max_calls = 5;
  RunResult r;
  {
    LoadRunner runner(o, &clock, &server);
    r = runner.Run({{&lap, 0.0, 0.0}, {&lap, 0.0, 0.005}});
  }
  EXPECT_EQ(server.calls.size(), 5u);
  EXPECT_EQ(r.sent, 5);
  EXPECT_TRUE(r.stopped_by_max_calls);
  // The window ends at the last send (30 ms: vehicle 0 at 10, 20, 30 ms,
  // vehicle 1 at 15, 25 ms).
  EXPECT_NEAR(r.duration_s, 0.03, 1e-12);
  EXPECT_EQ(r.rpcs.at("Step").calls, 5);
}

TEST(LoadRunnerTest, ErrorsByCode) {
  FakeClock clock;
  FakeSerialServer server(&clock, 0.001, /*fail_every=*/3);
  const LapPlan lap = StepsEvery10Ms();
  RunResult r;
  {
    LoadRunner runner(FakeRun(0.1, false), &clock, &server);
    r = runner.Run({{&lap, 0.0, 0.0}});
  }
  const RpcResult& step = r.rpcs.at("Step");
  EXPECT_EQ(step.calls, 9);
  EXPECT_EQ(step.ok, 6);
  ASSERT_EQ(step.errors.size(), 1u);
  EXPECT_EQ(step.errors.at("DEADLINE_EXCEEDED"), 3);
  EXPECT_EQ(step.timed_calls, 6);
}

TEST(LoadRunnerTest, LapsStartFromTheVehiclesOffsetOnFreshClocks) {
  LapShape shape;
  shape.frames = 3;  // 0, 1/15, 2/15
  shape.states = 3;  // 0, 0.1, 0.2
  shape.map_hz = 15;
  shape.step_hz = 10;
  shape.lap_s = LapLength(0.2, 10);  // 0.3
  const LapPlan lap = BuildLapPlan(shape, TrafficMix{});
  FakeClock clock;
  FakeSerialServer server(&clock, 0.0001);
  RunResult r;
  {
    // Starts at t = 0.1 of its flight (its setup planned there), 3 ms
    // into the run's schedule.
    LoadRunner runner(FakeRun(0.65, false), &clock, &server);
    r = runner.Run({{&lap, 0.1, 0.003}});
  }
  // Lap 0 after t = 0.1: U2 (0.1333), S2 (0.2), CreateVehicle of
  // generation 1 (0.2); lap 1 (intended from 0.3) on generation 1: U0, P0,
  // DeleteVehicle of generation 0, U1, S1, U2, S2, CreateVehicle of
  // generation 2; lap 2 (from 0.6) up to 0.747 (0.65 - 0.003 + 0.1): U0,
  // P0, DeleteVehicle of generation 1, U1, S1, U2. Every generation flies
  // on its own clock: its stamps are the flight times, bit for bit.
  struct Want {
    Rpc rpc;
    int64_t lap;
    double t_s;  // flight time in the lap
    int64_t generation;
  };
  const double u1 = 1.0 / 15, u2 = 2.0 / 15;
  const std::vector<Want> want = {
      {Rpc::kUpdateMap, 0, u2, 0},      {Rpc::kStep, 0, 0.2, 0},
      {Rpc::kCreateVehicle, 0, 0.2, 1}, {Rpc::kUpdateMap, 1, 0.0, 1},
      {Rpc::kPlanInitial, 1, 0.0, 1},   {Rpc::kDeleteVehicle, 1, 0.0, 0},
      {Rpc::kUpdateMap, 1, u1, 1},      {Rpc::kStep, 1, 0.1, 1},
      {Rpc::kUpdateMap, 1, u2, 1},      {Rpc::kStep, 1, 0.2, 1},
      {Rpc::kCreateVehicle, 1, 0.2, 2}, {Rpc::kUpdateMap, 2, 0.0, 2},
      {Rpc::kPlanInitial, 2, 0.0, 2},   {Rpc::kDeleteVehicle, 2, 0.0, 1},
      {Rpc::kUpdateMap, 2, u1, 2},      {Rpc::kStep, 2, 0.1, 2},
      {Rpc::kUpdateMap, 2, u2, 2}};
  ASSERT_EQ(server.calls.size(), want.size());
  for (size_t i = 0; i < want.size(); ++i) {
    EXPECT_EQ(server.calls[i].rpc, want[i].rpc) << i;
    EXPECT_EQ(server.calls[i].lap, want[i].lap) << i;
    // Exactly, not near: a stamp rounded otherwise than the recording's
    // changes the flight (schedule.h).
    EXPECT_EQ(server.calls[i].stamp_s, want[i].t_s) << i;
    EXPECT_EQ(server.calls[i].generation, want[i].generation) << i;
    // Intended (= sent, open loop) at lap * 0.3 + t - 0.1 + 0.003.
    EXPECT_NEAR(server.send_times_s[i],
                want[i].lap * 0.3 + want[i].t_s - 0.1 + 0.003, 1e-12)
        << i;
  }
  EXPECT_EQ(r.rpcs.at("UpdateMap").calls, 7);
  EXPECT_EQ(r.rpcs.at("PlanInitial").calls, 2);
  EXPECT_EQ(r.rpcs.at("Step").calls, 4);
  EXPECT_EQ(r.rpcs.at("CreateVehicle").calls, 2);
  EXPECT_EQ(r.rpcs.at("DeleteVehicle").calls, 2);
}

// ----------------------------------------------------------------- report

const Value& Field(const Struct& s, const std::string& name) {
  static const Value kNull;
  auto it = s.fields().find(name);
  EXPECT_TRUE(it != s.fields().end()) << "missing field " << name;
  return it == s.fields().end() ? kNull : it->second;
}

Struct ParseJson(const std::string& json) {
  Struct s;
  const auto status = google::protobuf::util::JsonStringToMessage(json, &s);
  EXPECT_TRUE(status.ok()) << status.ToString() << "\n" << json;
  return s;
}

LoadReport SampleReport(bool ramp) {
  LoadReport report;
  report.options.vehicles = 4;
  report.options.ramp = ramp;
  report.scenario_name = "partial_route_1";
  LevelReport level;
  level.vehicles = 4;
  level.run.duration_s = 2.0;
  RpcResult step;
  step.calls = 80;
  step.ok = 78;
  step.errors["DEADLINE_EXCEEDED"] = 2;
  step.rate_hz = 40.0;
  step.latency = {80, 0.1, 1.0, 0.9, 1.5, 3.25, 4.5, 5.0};
  step.timed_calls = 78;
  step.compute_ms_mean = 0.4;
  step.queue_ms_mean = 0.1;
  step.stage_ms_mean["step"] = 0.39;
  step.latency_with_frame = {40, 0.5, 1.5, 1.4, 2.0, 4.0, 5.0, 5.0};
  step.latency_without_frame = {40, 0.1, 0.5, 0.4, 0.8, 1.0, 1.2, 1.3};
  level.run.rpcs["Step"] = step;
  RpcResult check;
  check.calls = 10;
  check.ok = 10;
  check.rate_hz = 5;
  level.run.rpcs["Check"] = check;
  report.levels.push_back(level);
  if (ramp) {
    LevelReport more = level;
    more.vehicles = 8;
    more.held = false;
    report.levels.front().held = true;
    report.levels.push_back(more);
    report.capacity_vehicles = 4;
  }
  return report;
}

TEST(LoadReportTest, JsonHoldsEveryFixedField) {
  const Struct root = ParseJson(ReportToJson(SampleReport(/*ramp=*/false)));
  EXPECT_EQ(Field(root, "vehicles").number_value(), 4);
  EXPECT_EQ(root.fields().count("capacity_vehicles"), 0u);
  const Struct& rpcs = Field(root, "rpcs").struct_value();
  const Struct& step = Field(rpcs, "Step").struct_value();
  EXPECT_EQ(Field(step, "calls").number_value(), 80);
  EXPECT_EQ(Field(Field(step, "errors").struct_value(), "DEADLINE_EXCEEDED")
                .number_value(),
            2);
  EXPECT_EQ(Field(step, "rate_hz").number_value(), 40);
  EXPECT_EQ(Field(step, "p50_ms").number_value(), 0.9);
  EXPECT_EQ(Field(step, "p90_ms").number_value(), 1.5);
  EXPECT_EQ(Field(step, "p99_ms").number_value(), 3.25);
  EXPECT_EQ(Field(step, "p999_ms").number_value(), 4.5);
  EXPECT_EQ(Field(step, "max_ms").number_value(), 5);
  EXPECT_EQ(Field(step, "compute_ms_mean").number_value(), 0.4);
  EXPECT_EQ(Field(step, "queue_ms_mean").number_value(), 0.1);
  EXPECT_NEAR(Field(step, "server_share").number_value(), 0.5, 1e-12);
  const Struct& with_frame = Field(step, "with_frame").struct_value();
  EXPECT_EQ(Field(with_frame, "calls").number_value(), 40);
  EXPECT_EQ(Field(with_frame, "p99_ms").number_value(), 4.0);
  const Struct& alone = Field(step, "without_frame").struct_value();
  EXPECT_EQ(Field(alone, "calls").number_value(), 40);
  EXPECT_EQ(Field(alone, "p99_ms").number_value(), 1.0);
  EXPECT_EQ(Field(alone, "max_ms").number_value(), 1.3);
  const Struct& check = Field(rpcs, "Check").struct_value();
  EXPECT_EQ(Field(check, "calls").number_value(), 10);
  EXPECT_EQ(Field(check, "errors").struct_value().fields_size(), 0);
  // No ComputeTiming from a health check: no server share; not a state
  // RPC: no split.
  EXPECT_EQ(check.fields().count("compute_ms_mean"), 0u);
  EXPECT_EQ(check.fields().count("with_frame"), 0u);
}

TEST(LoadReportTest, RampReportsCapacityAndLevels) {
  const Struct root = ParseJson(ReportToJson(SampleReport(/*ramp=*/true)));
  EXPECT_EQ(Field(root, "capacity_vehicles").number_value(), 4);
  EXPECT_EQ(Field(root, "vehicles").number_value(), 4);
  const Struct& ramp = Field(root, "ramp").struct_value();
  const auto& levels = Field(ramp, "levels").list_value().values();
  ASSERT_EQ(levels.size(), 2);
  EXPECT_EQ(Field(levels[1].struct_value(), "vehicles").number_value(), 8);
  EXPECT_FALSE(Field(levels[1].struct_value(), "held").bool_value());
  EXPECT_TRUE(Field(levels[0].struct_value(), "held").bool_value());
}

TEST(LoadReportTest, TableNamesEveryRpc) {
  const std::string table = ReportTable(SampleReport(false));
  EXPECT_NE(table.find("Step"), std::string::npos);
  EXPECT_NE(table.find("Check"), std::string::npos);
  EXPECT_NE(table.find("2 x DEADLINE_EXCEEDED"), std::string::npos);
  EXPECT_NE(table.find("  with frame"), std::string::npos);
  EXPECT_NE(table.find("  without frame"), std::string::npos);
}

// ----------------------------------------------------------------- target

TEST(TargetTest, AcceptsLoopbackAndPrivateOnly) {
  for (const char* ok :
       {"127.0.0.1:50051", "127.8.9.10:1", "localhost:50051", "LOCALHOST:80",
        "[::1]:50051", "10.1.2.3:443", "172.16.0.1:50051",
        "172.31.255.255:50051", "192.168.1.20:50051", "[fd00::5]:50051",
        "[::ffff:127.0.0.1]:50051"}) {
    EXPECT_TRUE(CheckLoadTarget(ok).ok()) << ok;
  }
  for (const char* bad :
       {"8.8.8.8:53", "172.32.0.1:50051", "172.15.255.255:50051",
        "192.169.0.1:50051", "[2001:db8::1]:50051", "[::ffff:8.8.8.8]:53",
        "127.0.0.1", "127.0.0.1:0", "127.0.0.1:70000", "::1:50051",
        "[::1]50051", ":50051", "1.1.1.1:50051"}) {
    const absl::Status s = CheckLoadTarget(bad);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << bad;
  }
}

// ------------------------------------------- runs against a real server

class LoadRunTest : public ::testing::Test {
 protected:
  void SetUp() override {
    server::ServerOptions options;
    options.listen_address = "127.0.0.1:0";
    options.workers = 2;
    absl::StatusOr<std::unique_ptr<server::PlannerServer>> started =
        server::PlannerServer::BuildAndStart(options);
    ASSERT_TRUE(started.ok()) << started.status();
    server_ = *std::move(started);
  }
  void TearDown() override {
    if (server_) {
      EXPECT_TRUE(server_->Shutdown(absl::Seconds(5)).ok());
    }
  }

  LoadOptions Options(int vehicles, double duration_s) const {
    LoadOptions o;
    o.target = server_->address();
    o.vehicles = vehicles;
    o.duration_s = duration_s;
    o.scenario =
        std::string(BLINDSPOT_SOURCE_DIR) + "/scenarios/partial/route_1.json";
    o.progress = false;
    o.deadline_s = 30.0;  // a slow (sanitizer) build must not time out
    o.id_prefix = "load-test";
    return o;
  }

  // Every RPC's server count (by status code) equals the generator's.
  static void ExpectServerCountsEqual(const LevelReport& level) {
    ASSERT_TRUE(level.server.available) << level.server.unavailable_reason;
    EXPECT_TRUE(level.server.counts_match);
    EXPECT_TRUE(level.server.codes_match);
    for (const auto& [name, r] : level.run.rpcs) {
      auto it = level.server.rpcs.find(name);
      ASSERT_TRUE(it != level.server.rpcs.end()) << name;
      EXPECT_EQ(it->second.calls, r.calls) << name;
      std::map<std::string, int64_t> expected = r.errors;
      if (r.ok > 0) expected["OK"] = r.ok;
      EXPECT_EQ(it->second.calls_by_code, expected) << name;
    }
  }

  std::unique_ptr<server::PlannerServer> server_;
};

TEST_F(LoadRunTest, ThreeVehiclesCountsMatchTheServer) {
  // 4 s: the vehicles start spread over their flights, so at least one
  // reaches the end of its lap and flies the next one on a fresh vehicle.
  absl::StatusOr<LoadReport> report = RunLoad(Options(3, 4.0));
  ASSERT_TRUE(report.ok()) << report.status();
  ASSERT_EQ(report->levels.size(), 1u);
  const LevelReport& level = report->levels[0];
  EXPECT_EQ(level.vehicles, 3);
  EXPECT_EQ(report->flights.size(), 3u);
  EXPECT_EQ(level.run.incomplete, 0);
  ASSERT_TRUE(level.run.rpcs.count("Step"));
  ASSERT_TRUE(level.run.rpcs.count("UpdateMap"));
  const RpcResult& step = level.run.rpcs.at("Step");
  const RpcResult& map = level.run.rpcs.at("UpdateMap");
  // The schedule is open loop: every intended call is sent. Per vehicle
  // 4 s of states at 10 Hz and frames at 15 Hz (give or take the one at
  // the window's edge; a lap start replaces a Step by a PlanInitial).
  EXPECT_GE(step.calls, 3 * 39 - 3);
  EXPECT_LE(step.calls, 3 * 40);
  EXPECT_GE(map.calls, 3 * 59 - 3);
  EXPECT_LE(map.calls, 3 * 60 + 3);
  // Every other state (0.2 s apart) shares its instant with a frame.
  EXPECT_EQ(step.latency_with_frame.count + step.latency_without_frame.count,
            step.calls);
  EXPECT_GE(step.latency_with_frame.count, step.calls / 2 - 3);
  EXPECT_LE(step.latency_with_frame.count, step.calls / 2 + 3);
  ASSERT_TRUE(level.run.rpcs.count("CreateVehicle"));
  ASSERT_TRUE(level.run.rpcs.count("DeleteVehicle"));
  ASSERT_TRUE(level.run.rpcs.count("PlanInitial"));
  EXPECT_EQ(level.run.rpcs.at("DeleteVehicle").calls,
            level.run.rpcs.at("PlanInitial").calls);  // one per lap start
  int64_t calls = 0;
  for (const auto& [name, r] : level.run.rpcs) {
    EXPECT_TRUE(r.errors.empty()) << name;
    EXPECT_EQ(r.latency.count, r.calls) << name;
    calls += r.calls;
    if (name != "CreateVehicle" && name != "DeleteVehicle") {
      EXPECT_EQ(r.timed_calls, r.ok) << name;  // planning calls carry timing
    }
  }
  EXPECT_EQ(level.run.sent, calls);
  ExpectServerCountsEqual(level);
  // The server's own record of the map updates: one revision per accepted
  // update (the setup's replay included) of each vehicle alive at the end.
  ASSERT_TRUE(level.server_totals.has_value()) << level.teardown_error;
  EXPECT_GE(level.server_totals->vehicles, 3);
  EXPECT_GT(level.server_totals->map_revisions, 0u);
  EXPECT_EQ(level.server_totals->map_revisions,
            level.server_totals->map_revisions_expected);
  EXPECT_GE(level.setup_calls.at("CreateVehicle"), 3);
  EXPECT_EQ(level.setup_calls.at("DeleteVehicle"),
            level.server_totals->vehicles);
  // Every vehicle was deleted.
  EXPECT_EQ(server_->num_vehicles(), 0);

  // The JSON of a real run parses and names what the table shows.
  const Struct root = ParseJson(ReportToJson(*report));
  EXPECT_EQ(Field(root, "vehicles").number_value(), 3);
  const Struct& rpcs = Field(root, "rpcs").struct_value();
  EXPECT_EQ(Field(Field(rpcs, "Step").struct_value(), "calls").number_value(),
            step.calls);
  EXPECT_EQ(
      Field(Field(rpcs, "Step").struct_value(), "server_calls").number_value(),
      step.calls);
}

TEST_F(LoadRunTest, HealthCheckAloneAndClosedLoopCycle) {
  LoadOptions check = Options(2, 1.0);
  check.flights = 1;
  check.mix.only = {Rpc::kCheck};
  absl::StatusOr<LoadReport> a = RunLoad(check);
  ASSERT_TRUE(a.ok()) << a.status();
  const LevelReport& checked = a->levels[0];
  ASSERT_EQ(checked.run.rpcs.size(), 1u);
  EXPECT_GE(checked.run.rpcs.at("Check").calls, 2 * 9);
  EXPECT_EQ(checked.run.rpcs.at("Check").ok,
            checked.run.rpcs.at("Check").calls);
  EXPECT_EQ(checked.setup_calls.count("CreateVehicle"), 0u);
  ExpectServerCountsEqual(checked);

  LoadOptions split = Options(2, 1.0);
  split.flights = 2;
  split.closed_loop = true;
  split.mix.cycle = {Rpc::kClassifyOcclusion, Rpc::kGetBestCandidate};
  absl::StatusOr<LoadReport> b = RunLoad(split);
  ASSERT_TRUE(b.ok()) << b.status();
  const LevelReport& cycled = b->levels[0];
  EXPECT_TRUE(cycled.run.closed_loop);
  ASSERT_TRUE(cycled.run.rpcs.count("ClassifyOcclusion"));
  ASSERT_TRUE(cycled.run.rpcs.count("GetBestCandidate"));
  EXPECT_EQ(cycled.run.rpcs.count("Step"), 0u);
  for (const auto& [name, r] : cycled.run.rpcs) {
    EXPECT_TRUE(r.errors.empty()) << name;
  }
  ExpectServerCountsEqual(cycled);
  EXPECT_EQ(server_->num_vehicles(), 0);
}

TEST_F(LoadRunTest, RampFindsTheLargestCountThatHeld) {
  // A bound no call can meet: the first level fails (twice: it is retried
  // once), the bisection tries 1 vehicle, which fails too: capacity 0.
  LoadOptions o = Options(2, 0.5);
  o.flights = 2;
  o.ramp = true;
  o.p99_bound_ms = 1e-6;
  o.ramp_max_vehicles = 4;
  o.ramp_retries = 1;
  absl::StatusOr<LoadReport> r = RunLoad(o);
  ASSERT_TRUE(r.ok()) << r.status();
  ASSERT_TRUE(r->capacity_vehicles.has_value());
  EXPECT_EQ(*r->capacity_vehicles, 0);
  ASSERT_EQ(r->levels.size(), 4u);
  EXPECT_EQ(r->levels[0].vehicles, 2);
  EXPECT_EQ(r->levels[0].attempt, 0);
  EXPECT_EQ(r->levels[1].vehicles, 2);
  EXPECT_EQ(r->levels[1].attempt, 1);
  EXPECT_EQ(r->levels[2].vehicles, 1);
  EXPECT_EQ(r->levels[3].vehicles, 1);
  for (const LevelReport& level : r->levels) EXPECT_FALSE(level.held);

  // A bound every call meets: the ramp climbs to the maximum.
  o.p99_bound_ms = 1e9;
  o.vehicles = 1;
  o.ramp_step = 1;
  o.ramp_max_vehicles = 2;
  r = RunLoad(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(*r->capacity_vehicles, 2);
  ASSERT_EQ(r->levels.size(), 2u);
  EXPECT_TRUE(r->levels[0].held);
  EXPECT_TRUE(r->levels[1].held);
  EXPECT_EQ(r->reported_level, 1);
  EXPECT_EQ(server_->num_vehicles(), 0);
}

TEST_F(LoadRunTest, RefusesPublicTargetsAndBadOptions) {
  LoadOptions o = Options(1, 1.0);
  o.target = "8.8.8.8:50051";
  EXPECT_EQ(RunLoad(o).status().code(), absl::StatusCode::kInvalidArgument);
  o = Options(0, 1.0);
  EXPECT_EQ(RunLoad(o).status().code(), absl::StatusCode::kInvalidArgument);
  o = Options(1, 1.0);
  o.mix.cycle = {Rpc::kUpdateMap};
  EXPECT_EQ(RunLoad(o).status().code(), absl::StatusCode::kInvalidArgument);
  o = Options(1, 1.0);
  o.scenario = "no/such/scenario.json";
  EXPECT_EQ(RunLoad(o).status().code(), absl::StatusCode::kNotFound);
}

}  // namespace
}  // namespace blindspot::load
