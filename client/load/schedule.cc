#include "client/load/schedule.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/time/time.h"

namespace blindspot::load {
namespace {

// The RPCs ParseRpc accepts.
constexpr Rpc kAllRpcs[] = {Rpc::kUpdateMap,
                            Rpc::kPlanInitial,
                            Rpc::kClassifyOcclusion,
                            Rpc::kGetBestCandidate,
                            Rpc::kStep,
                            Rpc::kGetVehicle,
                            Rpc::kCheck};
// The next generation is created this long before the lap ends (at least
// half a lap before), so that it exists when the lap-start calls arrive.
constexpr double kCreateAheadS = 1.0;
// Events this close count as simultaneous.
constexpr double kSameTimeS = 1e-9;

}  // namespace

const char* RpcName(Rpc rpc) {
  switch (rpc) {
    case Rpc::kUpdateMap:
      return "UpdateMap";
    case Rpc::kPlanInitial:
      return "PlanInitial";
    case Rpc::kClassifyOcclusion:
      return "ClassifyOcclusion";
    case Rpc::kGetBestCandidate:
      return "GetBestCandidate";
    case Rpc::kStep:
      return "Step";
    case Rpc::kGetVehicle:
      return "GetVehicle";
    case Rpc::kCheck:
      return "Check";
    case Rpc::kCreateVehicle:
      return "CreateVehicle";
    case Rpc::kDeleteVehicle:
      return "DeleteVehicle";
  }
  return "?";
}

absl::StatusOr<Rpc> ParseRpc(const std::string& name) {
  std::vector<std::string> names;
  for (Rpc rpc : kAllRpcs) {
    if (name == RpcName(rpc)) return rpc;
    names.push_back(RpcName(rpc));
  }
  return absl::InvalidArgumentError(absl::StrCat("unknown RPC '", name,
                                                 "'; expected one of ",
                                                 absl::StrJoin(names, ", ")));
}

bool IsStateRpc(Rpc rpc) {
  switch (rpc) {
    case Rpc::kPlanInitial:
    case Rpc::kClassifyOcclusion:
    case Rpc::kGetBestCandidate:
    case Rpc::kStep:
      return true;
    default:
      return false;
  }
}

int64_t GenerationOf(Rpc rpc, int64_t lap) {
  switch (rpc) {
    case Rpc::kCreateVehicle:
      return lap + 1;
    case Rpc::kDeleteVehicle:
      return lap - 1;
    default:
      return lap;
  }
}

double LapLength(double end_t_s, double step_hz) {
  const double slots = std::floor(end_t_s * step_hz + kSameTimeS) + 1.0;
  return slots / step_hz;
}

LapPlan BuildLapPlan(const LapShape& shape, const TrafficMix& mix) {
  LapPlan plan;
  plan.lap_s = shape.lap_s;
  const bool full = mix.only.empty();
  std::vector<Rpc> state_rpcs;
  bool maps = full;
  for (Rpc rpc : mix.only) {
    if (rpc == Rpc::kUpdateMap) {
      maps = true;
    } else {
      state_rpcs.push_back(rpc);
    }
  }
  if (full) state_rpcs = mix.cycle;
  const bool states = !state_rpcs.empty();
  // Full mix: the state slot of the next generation's CreateVehicle.
  std::optional<int> create_j;
  if (full && shape.states > 1) {
    const double at = std::max(shape.lap_s / 2, shape.lap_s - kCreateAheadS);
    create_j = shape.states - 1;
    for (int j = 1; j < shape.states; ++j) {
      if (j / shape.step_hz >= at - kSameTimeS) {
        create_j = j;
        break;
      }
    }
    plan.create_t_s = *create_j / shape.step_hz;
  }
  if (full) {
    plan.events.push_back({0.0, Rpc::kUpdateMap, 0, true});
    plan.events.push_back({0.0, Rpc::kPlanInitial, 0, true, true});
    plan.events.push_back({0.0, Rpc::kDeleteVehicle, 0, true});
  } else {
    const bool frame0 = maps && shape.frames > 0;
    if (frame0) plan.events.push_back({0.0, Rpc::kUpdateMap, 0, true});
    if (shape.states > 0) {
      for (Rpc rpc : state_rpcs) {
        plan.events.push_back({0.0, rpc, 0, true, frame0 && IsStateRpc(rpc)});
      }
    }
  }
  int k = 1, j = 1;
  while (true) {
    const bool more_maps = maps && k < shape.frames;
    const bool more_states = states && j < shape.states;
    if (!more_maps && !more_states) break;
    const double t_map =
        more_maps ? k / shape.map_hz : std::numeric_limits<double>::infinity();
    const double t_step = more_states ? j / shape.step_hz
                                      : std::numeric_limits<double>::infinity();
    const double t = std::min(t_map, t_step);
    const bool frame_now = t_map <= t + kSameTimeS;
    if (frame_now) {
      plan.events.push_back({t_map, Rpc::kUpdateMap, k, false});
      ++k;
    }
    if (t_step <= t + kSameTimeS) {
      for (Rpc rpc : state_rpcs) {
        plan.events.push_back(
            {t_step, rpc, j, false, frame_now && IsStateRpc(rpc)});
      }
      if (create_j == j) {
        plan.events.push_back({t_step, Rpc::kCreateVehicle, j, false});
      }
      ++j;
    }
  }
  return plan;
}

double SteadyClock::NowS() {
  return std::chrono::duration<double>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

void SteadyClock::WaitUntil(absl::Mutex* mu, absl::CondVar* cv,
                            double until_s) {
  const double wait_s = until_s - NowS();
  if (wait_s <= 0.0) return;
  cv->WaitWithTimeout(mu, absl::Seconds(wait_s));
}

LoadRunner::LoadRunner(RunOptions options, Clock* clock, Transport* transport)
    : options_(std::move(options)), clock_(clock), transport_(transport) {}

LoadRunner::~LoadRunner() {
  absl::MutexLock lock(&mu_);
  mu_.Await(absl::Condition(
      +[](int64_t* n) { return *n == 0; }, &in_flight_));
}

double LoadRunner::Intended(int vehicle, const Cursor& c) const {
  const VehiclePlan& v = vehicles_[vehicle];
  const LapEvent& e = v.lap->events[c.event];
  return t0_ + v.phase_s + static_cast<double>(c.lap) * v.lap->lap_s + e.t_s -
         v.start_t_s;
}

bool LoadRunner::Advance(int vehicle, Cursor* c) const {
  const VehiclePlan& v = vehicles_[vehicle];
  const std::vector<LapEvent>& events = v.lap->events;
  if (events.empty() || !(v.lap->lap_s > 0.0)) {
    c->done = true;
    return false;
  }
  // Moves to the first sendable event at or after c->event.
  while (true) {
    if (c->event >= events.size()) {
      c->event = 0;
      ++c->lap;
    }
    const LapEvent& e = events[c->event];
    const bool sendable =
        c->lap > 0 || (!e.lap_start && e.t_s > v.start_t_s + kSameTimeS);
    if (sendable) break;
    ++c->event;
    if (c->lap > 0 && c->event >= events.size()) {
      // A lap with nothing sendable after lap 0 cannot happen (lap-start
      // events are sendable from lap 1), but never spin.
      c->done = true;
      return false;
    }
  }
  if (Intended(vehicle, *c) - t0_ >= options_.duration_s) {
    c->done = true;
    return false;
  }
  return true;
}

void LoadRunner::Push(int vehicle, double key_s) {
  queue_.push({key_s, vehicle, seq_++});
}

bool LoadRunner::MaySend() const {
  return sending_ && (options_.max_calls <= 0 || sent_ < options_.max_calls);
}

void LoadRunner::Complete(Rpc rpc, int vehicle, bool with_frame,
                          double intended_s, double sent_s,
                          const CallOutcome& outcome) {
  absl::MutexLock lock(&mu_);
  Acc& acc = acc_[rpc];
  RpcResult& r = acc.result;
  ++r.calls;
  ++completed_;
  if (outcome.code == absl::StatusCode::kOk) {
    ++r.ok;
    if (outcome.has_timing) {
      ++r.timed_calls;
      acc.compute_sum_ms += outcome.compute_ms;
      acc.queue_sum_ms += outcome.queue_ms;
      acc.compute_ms.Add(outcome.compute_ms);
      acc.queue_ms.Add(outcome.queue_ms);
      for (const auto& [stage, ms] : outcome.stages_ms) {
        auto& [sum, n] = acc.stages[stage];
        sum += ms;
        ++n;
      }
    }
  } else {
    ++r.errors[absl::StatusCodeToString(outcome.code)];
    ++errors_;
  }
  const double from_s = options_.closed_loop ? sent_s : intended_s;
  const double latency_ms = (outcome.completed_s - from_s) * 1e3;
  acc.latency.Add(latency_ms);
  if (IsStateRpc(rpc)) {
    (with_frame ? acc.latency_with_frame : acc.latency_without_frame)
        .Add(latency_ms);
  }
  if (rpc == options_.progress_rpc) window_ms_.push_back(latency_ms);
  last_completed_s_ = std::max(last_completed_s_, outcome.completed_s);
  --in_flight_;
  if (options_.closed_loop) {
    Cursor& c = cursors_[vehicle];
    ++c.event;
    if (Advance(vehicle, &c) && MaySend()) {
      Push(vehicle, std::max(Intended(vehicle, c), outcome.completed_s));
    }
  }
  // The sending loop waits for the next intended send time; a completion
  // concerns it only when it schedules the next call (closed loop) or ends
  // the drain. (A wake-up per completion costs the generator CPU that the
  // server on the same machine would otherwise have.)
  if (options_.closed_loop || !sending_) cv_.SignalAll();
}

void LoadRunner::Report(double now) {
  Progress p;
  p.elapsed_s = now - t0_;
  p.sent = sent_;
  p.completed = completed_;
  p.in_flight = in_flight_;
  p.errors = errors_;
  p.window_calls = static_cast<int64_t>(window_ms_.size());
  std::sort(window_ms_.begin(), window_ms_.end());
  p.window_p99_ms = NearestRankPercentile(window_ms_, 99.0);
  window_ms_.clear();
  auto it = acc_.find(options_.progress_rpc);
  if (it != acc_.end()) {
    std::vector<double> all = it->second.latency.samples_ms();
    std::sort(all.begin(), all.end());
    p.total_p99_ms = NearestRankPercentile(all, 99.0);
  }
  options_.progress(p);
}

RunResult LoadRunner::Run(const std::vector<VehiclePlan>& vehicles) {
  absl::MutexLock lock(&mu_);
  vehicles_ = vehicles;
  cursors_.assign(vehicles_.size(), Cursor{});
  t0_ = clock_->NowS() + options_.start_delay_s;
  for (int k = 0; k < static_cast<int>(vehicles_.size()); ++k) {
    if (Advance(k, &cursors_[k])) Push(k, Intended(k, cursors_[k]));
  }
  const double interval =
      options_.progress_interval_s > 0.0 ? options_.progress_interval_s : 1.0;
  double next_progress = t0_ + interval;
  double stop_s = t0_ + options_.duration_s;  // end of the sending window
  bool stopped_early = false;
  double drain_deadline = std::numeric_limits<double>::infinity();
  RunResult result;

  while (true) {
    const double now = clock_->NowS();
    if (sending_) {
      const bool signalled = options_.stop != nullptr && options_.stop->load();
      const bool max_reached =
          options_.max_calls > 0 && sent_ >= options_.max_calls;
      // Open loop: every cursor ran past the window. Closed loop: the run
      // is duration_s old, or every vehicle is done.
      const bool window_over =
          (queue_.empty() && (!options_.closed_loop || in_flight_ == 0)) ||
          (options_.closed_loop && now >= t0_ + options_.duration_s);
      if (signalled || max_reached || window_over) {
        if (signalled || max_reached) {
          stopped_early = true;
          stop_s = std::max(t0_, std::min(stop_s, now));
          result.stopped_by_signal = signalled;
          result.stopped_by_max_calls = max_reached && !signalled;
        }
        sending_ = false;
        drain_deadline = now + options_.drain_timeout_s;
      }
    }
    if (options_.progress && now >= next_progress) {
      Report(now);
      while (next_progress <= now) next_progress += interval;
    }
    double wait_until;
    if (sending_ && !queue_.empty()) {
      const Queued top = queue_.top();
      if (top.key_s <= now) {
        queue_.pop();
        Cursor& c = cursors_[top.vehicle];
        const VehiclePlan& v = vehicles_[top.vehicle];
        const LapEvent& e = v.lap->events[c.event];
        PlannedCall call;
        call.rpc = e.rpc;
        call.vehicle = top.vehicle;
        call.index = e.index;
        call.lap = c.lap;
        call.generation = v.lap->create_t_s ? GenerationOf(e.rpc, c.lap) : 0;
        // A fresh vehicle per lap flies on the recording's own clock, so
        // every lap sends the recorded stamps exactly (schedule.h).
        call.stamp_s = v.lap->create_t_s
                           ? e.t_s
                           : static_cast<double>(c.lap) * v.lap->lap_s + e.t_s;
        const double intended_s = Intended(top.vehicle, c);
        const double sent_s = now;
        send_lag_.Add((sent_s - top.key_s) * 1e3);
        ++sent_;
        ++in_flight_;
        if (!options_.closed_loop) {
          ++c.event;
          if (Advance(top.vehicle, &c)) {
            Push(top.vehicle, Intended(top.vehicle, c));
          }
        }
        const Rpc rpc = e.rpc;
        const int vehicle = top.vehicle;
        const bool with_frame = e.with_frame;
        mu_.Unlock();
        transport_->Send(call, [this, rpc, vehicle, with_frame, intended_s,
                                sent_s](const CallOutcome& outcome) {
          Complete(rpc, vehicle, with_frame, intended_s, sent_s, outcome);
        });
        const double send_cost_ms = (clock_->NowS() - sent_s) * 1e3;
        mu_.Lock();
        send_cost_.Add(send_cost_ms);
        continue;
      }
      wait_until = top.key_s;
    } else if (sending_) {
      // Closed loop: every vehicle has a call in flight.
      wait_until = t0_ + options_.duration_s;
    } else {
      if (in_flight_ == 0) break;
      if (now >= drain_deadline) break;
      wait_until = drain_deadline;
    }
    if (options_.progress) wait_until = std::min(wait_until, next_progress);
    clock_->WaitUntil(&mu_, &cv_, wait_until);
  }

  result.vehicles = static_cast<int>(vehicles_.size());
  result.closed_loop = options_.closed_loop;
  result.duration_s = stopped_early ? stop_s - t0_ : options_.duration_s;
  result.elapsed_s = std::max(0.0, last_completed_s_ - t0_);
  result.sent = sent_;
  result.incomplete = in_flight_;
  result.send_lag = send_lag_.Summarize();
  result.send_cost = send_cost_.Summarize();
  for (auto& [rpc, acc] : acc_) {
    RpcResult r = acc.result;
    r.latency = acc.latency.Summarize();
    r.latency_with_frame = acc.latency_with_frame.Summarize();
    r.latency_without_frame = acc.latency_without_frame.Summarize();
    r.rate_hz = result.duration_s > 0.0
                    ? static_cast<double>(r.calls) / result.duration_s
                    : 0.0;
    if (r.timed_calls > 0) {
      r.compute_ms_mean = acc.compute_sum_ms / r.timed_calls;
      r.queue_ms_mean = acc.queue_sum_ms / r.timed_calls;
      r.compute = acc.compute_ms.Summarize();
      r.queue = acc.queue_ms.Summarize();
    }
    for (const auto& [stage, sum_n] : acc.stages) {
      r.stage_ms_mean[stage] = sum_n.first / sum_n.second;
    }
    result.rpcs[RpcName(rpc)] = std::move(r);
  }
  return result;
}

}  // namespace blindspot::load
