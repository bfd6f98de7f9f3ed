// The load generator's schedule and its accounting, independent of gRPC:
// which call each vehicle sends when (LapPlan), and the runner that sends
// them on time through a Transport and measures every call (LoadRunner).
//
// Open loop (the default): every call has an intended send time on a fixed
// schedule, and it is sent at that time whether or not the vehicle's
// earlier calls have completed. Its latency counts from the intended time,
// not from the moment it was actually sent, so neither a slow server nor a
// busy generator can hide queueing (no coordinated omission): a server that
// takes 50 ms per call against a schedule of one call every 10 ms shows
// latencies growing by 40 ms per call. Closed loop (an option): a vehicle
// sends its next call when its previous one has completed, never before the
// call's intended time; latency counts from the actual send (what most
// benchmarks measure, and what hides a server's queue).
//
// A vehicle's calls follow its LapPlan lap after lap: the event at flight
// time t of lap L is intended at phase_s + L * lap_s + t - start_t_s after
// the run's start. Events at t <= start_t_s of lap 0 are not sent (the
// vehicle's setup stands for them), nor lap-start events of lap 0. In the
// full mix every lap flies a fresh server vehicle (generation L of the
// simulated vehicle): created during lap L - 1 (CreateVehicle), first used
// by the lap-start calls of lap L, deleted (DeleteVehicle of generation
// L - 1) right after them. Each generation has its own clock, the recorded
// flight's: its calls carry the stamp t, bit for bit the stamps of the
// recorded flight, so every lap is the recorded flight again, on a fresh
// map, and the server does exactly the work the in-process flight did.
// (The planner is not continuous in its inputs: stamps offset by the lap,
// L * lap_s + t, differ from t - start by rounding after the subtraction,
// and a replan from a start state a few 1e-16 m away can re-time to
// another duration, so from lap 1 on the server flew other trajectories
// than the recording and replanned more.) With RPCs alone every lap
// addresses generation 0, whose stamps go on increasing: L * lap_s + t.
//
// Usage:
//   LapPlan lap = BuildLapPlan(shape, mix);
//   SteadyClock clock;
//   LoadRunner runner(run_options, &clock, &transport);
//   RunResult r = runner.Run({{&lap, /*start_t_s=*/0.0, /*phase_s=*/0.0}});
//   r.rpcs["Step"].latency.p99_ms
//
// Thread safety: LoadRunner::Run is called once, from one thread; the
// Transport's completions may arrive on any thread.
#ifndef BLINDSPOT_CLIENT_LOAD_SCHEDULE_H_
#define BLINDSPOT_CLIENT_LOAD_SCHEDULE_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <queue>
#include <string>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "client/load/latency_stats.h"

namespace blindspot::load {

// The RPCs the generator drives. kCheck is grpc.health.v1.Health/Check.
enum class Rpc {
  kUpdateMap = 0,
  kPlanInitial,
  kClassifyOcclusion,
  kGetBestCandidate,
  kStep,
  kGetVehicle,
  kCheck,
  // Scheduled by the full mix only (a fresh vehicle per lap); not
  // accepted by ParseRpc.
  kCreateVehicle,
  kDeleteVehicle,
};
// "UpdateMap", "PlanInitial", ..., "Check" (the method name).
const char* RpcName(Rpc rpc);
// The RPCs a user may drive (--rpc, --cycle); InvalidArgument listing the
// accepted names.
absl::StatusOr<Rpc> ParseRpc(const std::string& name);
// Whether the RPC sends a vehicle state (and so needs a trajectory on the
// server, except PlanInitial).
bool IsStateRpc(Rpc rpc);

// What the vehicles send.
struct TrafficMix {
  // Not empty: these RPCs alone (overhead comparisons; usually one):
  // UpdateMap at every frame, Check / GetVehicle / the state RPCs at every
  // state (in this order, at the same intended time); laps follow each
  // other without restarts (frame 0 / state 0 again at the lap's start).
  // Empty: the full mix: UpdateMap at every frame, `cycle` at every state
  // (in this order, at the same intended time), and every lap from the
  // second on starts with UpdateMap of frame 0 and PlanInitial from state
  // 0 (the vehicle is back at the start), on a fresh server vehicle
  // (CreateVehicle of the next generation at the first state slot at or
  // after max(lap_s / 2, lap_s - 1 s), DeleteVehicle of the previous one
  // after the lap-start calls).
  std::vector<Rpc> only;
  std::vector<Rpc> cycle = {Rpc::kStep};
};

// The times of one lap of a recorded flight.
struct LapShape {
  int frames = 0;  // frame k at k / map_hz, k < frames
  int states = 0;  // state j at j / step_hz, j < states
  double map_hz = 15.0;
  double step_hz = 10.0;
  double lap_s = 0.0;  // > every frame's and state's time
};

// The lap length for a flight whose last event is at end_t_s: the next
// state slot after it (so that the next lap's first state call keeps the
// replanning rate).
double LapLength(double end_t_s, double step_hz);

struct LapEvent {
  double t_s = 0.0;  // flight time within the lap
  Rpc rpc = Rpc::kStep;
  int index = 0;  // frame index (UpdateMap), else state index
  // Sent from lap 1 on only (lap 0's stand-in is the vehicle's setup).
  bool lap_start = false;
  // A state call (IsStateRpc) due at the same flight time as a frame of
  // its vehicle, which goes first: the server applies the frame before it
  // (the recorded flight did too), so its latency includes that update.
  bool with_frame = false;
};

// The server vehicle (generation) an event of lap `lap` addresses when
// every lap flies a fresh vehicle (the full mix): CreateVehicle the next
// lap's, DeleteVehicle the previous lap's, every other call this lap's.
// (RPCs alone keep generation 0 for every lap.)
int64_t GenerationOf(Rpc rpc, int64_t lap);

struct LapPlan {
  std::vector<LapEvent> events;  // by t_s; simultaneous: frames first
  double lap_s = 0.0;
  // The time of the CreateVehicle event when every lap flies a fresh
  // vehicle (the full mix); unset: every lap flies generation 0.
  std::optional<double> create_t_s;
};

// Frame events (k >= 1), state events (j >= 1) and the lap-start events at
// t = 0 (full mix: UpdateMap of frame 0 and PlanInitial from state 0;
// alone: the RPCs of frame 0 / state 0), by time.
LapPlan BuildLapPlan(const LapShape& shape, const TrafficMix& mix);

// One call as the runner hands it to the transport.
struct PlannedCall {
  Rpc rpc = Rpc::kStep;
  int vehicle = 0;
  int index = 0;  // LapEvent::index
  int64_t lap = 0;
  // GenerationOf(rpc, lap) with fresh vehicles per lap, else 0.
  int64_t generation = 0;
  // On the server vehicle's clock: t_s with a fresh vehicle per lap (the
  // full mix), else lap * lap_s + t_s.
  double stamp_s = 0.0;
};

// How a call ended.
struct CallOutcome {
  absl::StatusCode code = absl::StatusCode::kOk;
  double completed_s = 0.0;  // on the runner's clock
  // The server's ComputeTiming, when the response carried one.
  bool has_timing = false;
  double queue_ms = 0.0;
  double compute_ms = 0.0;
  std::vector<std::pair<std::string, double>> stages_ms;
};

class Transport {
 public:
  virtual ~Transport() = default;
  // Starts the call; `done` runs exactly once, on any thread, possibly
  // before Send returns.
  virtual void Send(const PlannedCall& call,
                    std::function<void(const CallOutcome&)> done) = 0;
};

class Clock {
 public:
  virtual ~Clock() = default;
  // Seconds on a monotonic clock.
  virtual double NowS() = 0;
  // With `mu` held: waits until `cv` is signalled or NowS() >= until_s
  // (spurious returns are allowed).
  virtual void WaitUntil(absl::Mutex* mu, absl::CondVar* cv,
                         double until_s) = 0;
};

// std::chrono::steady_clock.
class SteadyClock : public Clock {
 public:
  double NowS() override;
  void WaitUntil(absl::Mutex* mu, absl::CondVar* cv, double until_s) override;
};

// One vehicle's part of a run.
struct VehiclePlan {
  const LapPlan* lap = nullptr;  // not owned
  // Flight time of the vehicle's setup (its first look and plan): lap 0
  // sends the events after it.
  double start_t_s = 0.0;
  // Offset of the vehicle's schedule from the run's start, seconds.
  double phase_s = 0.0;
};

struct RunOptions {
  // Calls intended in [0, duration_s) from the run's start are sent; in
  // closed loop also only while the run is that young.
  double duration_s = 10.0;
  // > 0: at most this many calls are sent.
  int64_t max_calls = 0;
  bool closed_loop = false;
  // The run starts this long after Run() is called.
  double start_delay_s = 0.05;
  // After the last send, wait at most this long for calls in flight (the
  // transport's deadlines end them sooner).
  double drain_timeout_s = 60.0;
  // Progress reports (every progress_interval_s of the run) go here.
  std::function<void(const struct Progress&)> progress;
  double progress_interval_s = 1.0;
  // The RPC whose p99 the progress line shows.
  Rpc progress_rpc = Rpc::kStep;
  // Set (e.g. by a signal handler): stop sending, drain, return.
  const std::atomic<bool>* stop = nullptr;
};

struct Progress {
  double elapsed_s = 0.0;
  int64_t sent = 0;
  int64_t completed = 0;
  int64_t in_flight = 0;
  int64_t errors = 0;
  // progress_rpc: calls completed since the last report and their p99;
  // p99 of all so far.
  int64_t window_calls = 0;
  double window_p99_ms = 0.0;
  double total_p99_ms = 0.0;
};

struct RpcResult {
  int64_t calls = 0;  // completed, errors included
  int64_t ok = 0;
  std::map<std::string, int64_t> errors;  // non-OK status code name -> n
  double rate_hz = 0.0;                   // calls / RunResult::duration_s
  // Latency of every completed call, errors included (open loop: from
  // the intended send time; closed loop: from the actual send).
  LatencySummary latency;
  // Means over the OK responses that carried a ComputeTiming.
  int64_t timed_calls = 0;
  double compute_ms_mean = 0.0;
  double queue_ms_mean = 0.0;
  // Their distributions (nearest rank), to tell the server's compute tail
  // from queueing and transport.
  LatencySummary compute;
  LatencySummary queue;
  // Mean of each stage over the timed calls that reported it.
  std::map<std::string, double> stage_ms_mean;
  // State RPCs only (IsStateRpc; counts 0 otherwise): `latency` split by
  // LapEvent::with_frame, the calls due with a frame of their vehicle
  // (which they wait for) and the others. With 15 Hz frames and 10 Hz
  // states every other state shares its instant with a frame.
  LatencySummary latency_with_frame;
  LatencySummary latency_without_frame;
};

struct RunResult {
  int vehicles = 0;
  bool closed_loop = false;
  // The schedule window: duration_s, or shorter when sending stopped early
  // (max_calls, stop).
  double duration_s = 0.0;
  // From the run's start to the last completion.
  double elapsed_s = 0.0;
  int64_t sent = 0;
  // Calls still in flight when the drain timed out (not in `rpcs`).
  int64_t incomplete = 0;
  bool stopped_by_max_calls = false;
  bool stopped_by_signal = false;
  // Actual send time minus intended send time of every call: how far the
  // generator itself fell behind its schedule.
  LatencySummary send_lag;
  // Time spent in Transport::Send per call (building the request and
  // starting the call): the generator's own cost per call.
  LatencySummary send_cost;
  std::map<std::string, RpcResult> rpcs;  // by RpcName
};

class LoadRunner {
 public:
  // `clock` and `transport` must outlive the runner.
  LoadRunner(RunOptions options, Clock* clock, Transport* transport);
  // Waits for calls still in flight.
  ~LoadRunner();
  LoadRunner(const LoadRunner&) = delete;
  LoadRunner& operator=(const LoadRunner&) = delete;

  // Runs the schedule of `vehicles` (vehicle k of PlannedCall is
  // vehicles[k]) and returns the accounting. Call once.
  RunResult Run(const std::vector<VehiclePlan>& vehicles);

 private:
  struct Cursor {
    int64_t lap = 0;
    size_t event = 0;
    bool done = false;
  };
  struct Queued {
    double key_s;  // when the call may be sent
    int vehicle;
    uint64_t seq;
    bool operator>(const Queued& o) const {
      if (key_s != o.key_s) return key_s > o.key_s;
      return seq > o.seq;
    }
  };
  struct Acc {
    RpcResult result;
    LatencySamples latency;
    LatencySamples latency_with_frame;
    LatencySamples latency_without_frame;
    double compute_sum_ms = 0.0;
    double queue_sum_ms = 0.0;
    LatencySamples compute_ms;
    LatencySamples queue_ms;
    std::map<std::string, std::pair<double, int64_t>> stages;
  };

  // Moves `c` to the vehicle's next event that may be sent; false at the
  // end of the window.
  bool Advance(int vehicle, Cursor* c) const;
  // Intended time of the cursor's event, on the clock.
  double Intended(int vehicle, const Cursor& c) const;
  void Push(int vehicle, double key_s) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  bool MaySend() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Complete(Rpc rpc, int vehicle, bool with_frame, double intended_s,
                double sent_s, const CallOutcome& outcome);
  void Report(double now) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const RunOptions options_;
  Clock* const clock_;
  Transport* const transport_;
  std::vector<VehiclePlan> vehicles_;
  double t0_ = 0.0;

  absl::Mutex mu_;
  absl::CondVar cv_;
  std::priority_queue<Queued, std::vector<Queued>, std::greater<Queued>> queue_
      ABSL_GUARDED_BY(mu_);
  std::vector<Cursor> cursors_ ABSL_GUARDED_BY(mu_);
  uint64_t seq_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t sent_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t completed_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t errors_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t in_flight_ ABSL_GUARDED_BY(mu_) = 0;
  bool sending_ ABSL_GUARDED_BY(mu_) = true;
  double last_completed_s_ ABSL_GUARDED_BY(mu_) = 0.0;
  std::map<Rpc, Acc> acc_ ABSL_GUARDED_BY(mu_);
  LatencySamples send_lag_ ABSL_GUARDED_BY(mu_);
  LatencySamples send_cost_ ABSL_GUARDED_BY(mu_);
  std::vector<double> window_ms_ ABSL_GUARDED_BY(mu_);
};

}  // namespace blindspot::load

#endif  // BLINDSPOT_CLIENT_LOAD_SCHEDULE_H_
