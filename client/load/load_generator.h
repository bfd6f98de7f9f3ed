// The load generator behind build/bin/blindspot-load: drives N simulated
// vehicles against a blindspot server and measures every call.
//
// Each vehicle streams realistic sensor frames with UpdateMap at the
// sensor rate (map_hz) and calls Step (or a chosen cycle of PlanInitial,
// ClassifyOcclusion, GetBestCandidate) at the replanning rate (step_hz).
// The frames and states come from flights of the scenario flown ahead of
// time in-process (recorded_flight.h), so the generator's own work during
// the run is sending; vehicle k flies flight k % flights, lap after lap.
// In the full mix every lap is a fresh server vehicle that starts again
// with a look and a PlanInitial (schedule.h), so each lap costs the server
// what the recorded flight cost in-process. With `stagger` vehicle k
// starts k / n of the way through its flight (the setup replays the flight
// up to there, so the server vehicle is where the recorded one was) and
// k / n of a replanning period into the schedule, as an unsynchronised
// fleet would be; without it every vehicle starts at the start, in step.
//
// The server does not order concurrent calls of one vehicle: a frame and a
// Step due at the same instant are sent in that order but may be applied
// the other way round (then the server's plan drifts from the recorded
// one), and two calls of one stream sent back to back after a stall may
// be reordered (FAILED_PRECONDITION: stamps going backwards).
//
// The schedule is open loop by default (schedule.h: latency counts from
// each call's intended send time, so queueing cannot hide); closed loop is
// an option. A run is bounded by duration_s and max_calls, and only
// loopback and private targets are accepted (target.h).
//
// Each run: connect, create the vehicles ("load-<pid>-<k>", later laps
// "load-<pid>-<k>.<lap>") and give each its first look and plan (setup,
// not measured), snapshot the server's
// stats (GetServerStats, when the server has it), run the schedule, drain,
// snapshot again (the per-RPC deltas go into the report next to the
// generator's own counts), read each live vehicle's status and delete it.
// Under overload the calls in flight hold their requests until their
// deadline (a 160x120 frame is 38 KB: 750 frames/s for 5 s is 140 MB).
//
// Ramp: runs with vehicles, vehicles + ramp_step, ... (at most
// ramp_max_vehicles) until the ramp RPC's p99 exceeds p99_bound_ms or a
// call fails (a count that fails is run again ramp_retries times and fails
// only when every attempt does); then, with ramp_resolution > 0, bisects
// between the last count that held and the first that did not down to
// that resolution. The capacity figure is the largest count that held (0
// when none did). Single runs of duration_s each: p99 of a short run is
// noisy, so give each level enough calls (duration_s * vehicles * step_hz
// well above 100).
//
// Usage:
//   LoadOptions options;
//   options.target = "127.0.0.1:50051";
//   options.vehicles = 3;
//   options.duration_s = 2;
//   absl::StatusOr<LoadReport> report = RunLoad(options);
//   report->levels[report->reported_level].run.rpcs["Step"].latency.p99_ms
//
// Thread safety: RunLoad may run in several threads at once (each with its
// own vehicles: set id_prefix apart).
#ifndef BLINDSPOT_CLIENT_LOAD_LOAD_GENERATOR_H_
#define BLINDSPOT_CLIENT_LOAD_LOAD_GENERATOR_H_

#include <atomic>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "client/load/grpc_fleet.h"
#include "client/load/schedule.h"
#include "core/session/vehicle_session.h"

namespace blindspot::load {

struct LoadOptions {
  std::string target = "127.0.0.1:50051";  // HOST:PORT, loopback/private
  int vehicles = 10;
  double duration_s = 10.0;  // of each run (each ramp level)
  // At most this many scheduled calls per run (0: no bound but duration).
  int64_t max_calls = 10'000'000;
  // Relative paths are tried from the working directory, then from the
  // source tree's root.
  std::string scenario = "scenarios/partial/route_1.json";
  double step_hz = 10.0;
  double map_hz = 15.0;
  int depth_width = 160;
  int depth_height = 120;
  bool depth_uint16_mm = true;  // false: float32 metres on the wire
  session::PlannerMode mode = session::PlannerMode::kFramework;
  // The vehicles' map depth integration when set; else the map's default.
  std::optional<map::DepthIntegration> depth_integration;
  // The vehicles' initial planner (GUIDED: the server's default).
  session::InitialPlannerKind initial_planner =
      session::InitialPlannerKind::kGuided;
  bool closed_loop = false;
  // The full mix (UpdateMap + cycle, Step by default) or some RPCs alone
  // (schedule.h).
  TrafficMix mix;
  bool stagger = true;
  // Distinct recorded flights (seeds scenario.seed + i); 0: min(vehicles,
  // 8).
  int flights = 0;
  int channels = 0;  // 0: one per vehicle
  double deadline_s = 5.0;
  // Vehicle ids are "<id_prefix>-<k>"; empty: "load-<pid>".
  std::string id_prefix;

  bool ramp = false;
  double p99_bound_ms = 10.0;
  int ramp_step = 0;  // 0: the starting count (vehicles, 2x, 3x, ...)
  int ramp_max_vehicles = 1000;
  int ramp_resolution = 1;  // 0: no bisection
  // A count that does not hold is run again up to this many times before
  // it counts as failed.
  int ramp_retries = 1;
  // The RPC whose p99 the ramp bounds (and the progress line shows);
  // unset: Step when it is driven, else the last RPC of mix.only (or of
  // mix.cycle).
  std::optional<Rpc> ramp_rpc;

  // A progress line every second on stderr.
  bool progress = true;
  // Set (e.g. by SIGINT): the current run stops sending, drains and
  // reports; no further ramp levels start.
  const std::atomic<bool>* stop = nullptr;
};

// The server's own count of one RPC over the run (GetServerStats deltas).
struct ServerRpcDelta {
  int64_t calls = 0;
  std::map<std::string, int64_t> calls_by_code;
  double latency_mean_ms = 0.0;  // sum_ms / count of the delta
};

struct ServerStatsComparison {
  bool available = false;
  std::string unavailable_reason;              // e.g. "UNIMPLEMENTED: ..."
  std::map<std::string, ServerRpcDelta> rpcs;  // by method name
  // Whether every RPC's server count equals the generator's (calls), and
  // also by status code (a call that outlives its deadline is
  // DEADLINE_EXCEEDED for the generator but may be OK or CANCELLED for the
  // server, so codes can differ under overload while the calls agree).
  bool counts_match = false;
  bool codes_match = false;
  int workers = 0;
  int worker_queue_depth_max = 0;  // over the polls during the run
  uint64_t resident_memory_bytes_max = 0;
  int64_t polls = 0;
};

struct LevelReport {
  int vehicles = 0;
  RunResult run;
  double setup_s = 0.0;  // wall time of the setup
  std::map<std::string, int64_t> setup_calls;
  ServerStatsComparison server;
  std::optional<ServerTotals> server_totals;
  // Ramp: why a level could not run (its setup failed); the ramp ends.
  std::string setup_error;
  std::string teardown_error;
  // Ramp: whether the level held the bound (p99 <= bound, no errors), and
  // which attempt at this count it was (0: the first; retries follow).
  bool held = false;
  int attempt = 0;
  double ramp_p99_ms = 0.0;
};

struct FlightSummary {
  int32_t seed = 0;
  std::string outcome;
  double lap_s = 0.0;
  int frames = 0;
  int states = 0;
  session::SessionCounters counters;
  // In-process CPU time per call of the recorded flight (RecordedFlight).
  LatencySummary map_cpu;
  LatencySummary step_cpu;
};

struct LoadReport {
  LoadOptions options;
  std::string scenario_name;
  std::string scenario_path;  // as resolved
  std::string id_prefix;
  std::vector<FlightSummary> flights;
  // The same over every recorded flight: the intrinsic cost of a call.
  LatencySummary map_cpu;
  LatencySummary step_cpu;
  double record_s = 0.0;            // wall time spent flying the flights
  std::vector<LevelReport> levels;  // in the order they ran
  // The level whose figures are the report's "rpcs": the only one, or
  // with ramp the largest count that held (the first level when none did).
  int reported_level = 0;
  std::optional<int> capacity_vehicles;  // with ramp
  Rpc ramp_rpc = Rpc::kStep;
};

// Checks the options (InvalidArgument naming the option), the target
// (target.h), loads the scenario, records the flights and runs. A server
// that cannot be reached is UNAVAILABLE; a failed setup returns its status
// (but a ramp level whose setup fails ends the ramp, reported).
absl::StatusOr<LoadReport> RunLoad(const LoadOptions& options);

// The RPC the ramp bounds for these options.
Rpc RampRpc(const LoadOptions& options);

}  // namespace blindspot::load

#endif  // BLINDSPOT_CLIENT_LOAD_LOAD_GENERATOR_H_
