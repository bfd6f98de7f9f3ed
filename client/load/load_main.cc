// blindspot-load: the load generator of the blindspot planning service.
// Drives N simulated vehicles against a server (client/load/
// load_generator.h): each streams depth frames rendered along a flight of
// the scenario with UpdateMap at --map_hz and calls Step (or --cycle) at
// --step_hz, on an open-loop schedule by default; prints a table per RPC
// (calls, errors by code, achieved rate, exact p50/p90/p99/p99.9/max, the
// server's compute and queue share) and writes it as JSON with --report.
//
//   build/bin/blindspot-load --target=127.0.0.1:50051 --vehicles=50
//       --duration_s=30 --report=load.json
//   build/bin/blindspot-load --target=127.0.0.1:50051 --vehicles=50
//       --duration_s=10 --rpc=Check --report=check.json
//   build/bin/blindspot-load --target=127.0.0.1:50051 --vehicles=10
//       --duration_s=10 --ramp --p99_bound_ms=10 --report=ramp.json
//
// Only loopback and private targets are accepted (client/load/target.h).
// A progress line goes to stderr every second; SIGINT / SIGTERM stop the
// run early (it drains, deletes its vehicles and reports).
//
// Exit status: 0 when the load ran (whatever the calls returned), 2 for a
// bad flag, a refused target or an unusable scenario, 1 when the server
// could not be reached or the setup failed, or the report file cannot be
// written.
#include <signal.h>

#include <atomic>
#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "absl/synchronization/mutex.h"
#include "client/load/load_generator.h"
#include "client/load/load_report.h"

namespace {
const blindspot::load::LoadOptions kDefaults;
}  // namespace

ABSL_FLAG(std::string, target, "",
          "HOST:PORT of the server (loopback or private addresses only)");
ABSL_FLAG(int, vehicles, kDefaults.vehicles,
          "simulated vehicles (with --ramp: the first level)");
ABSL_FLAG(double, duration_s, kDefaults.duration_s,
          "seconds of scheduled calls per run (per ramp level)");
ABSL_FLAG(int64_t, max_calls, kDefaults.max_calls,
          "at most this many scheduled calls per run (0: duration only)");
ABSL_FLAG(std::string, scenario, kDefaults.scenario,
          "scenario file whose flights the vehicles fly");
ABSL_FLAG(double, step_hz, kDefaults.step_hz,
          "replanning rate: Step (or --cycle) calls per vehicle-second");
ABSL_FLAG(double, map_hz, kDefaults.map_hz,
          "sensor rate: UpdateMap calls per vehicle-second");
ABSL_FLAG(std::string, depth, "160x120", "depth image size, WIDTHxHEIGHT");
ABSL_FLAG(std::string, depth_encoding, "mm",
          "mm (uint16 millimetres, as depth cameras send) or m (float32)");
ABSL_FLAG(std::string, planner, "framework",
          "vehicle planner mode: framework, optimistic or conservative");
ABSL_FLAG(std::string, initial_planner, "guided",
          "the vehicles' initial planner: guided (the server's default) or "
          "ego");
ABSL_FLAG(std::string, depth_integration, "",
          "the vehicles' map depth integration: raycast or projective "
          "(empty: the map's default, projective)");
ABSL_FLAG(bool, closed_loop, kDefaults.closed_loop,
          "send a vehicle's next call only after its previous one completed "
          "(latency from the actual send); default open loop (latency from "
          "the intended send time)");
ABSL_FLAG(std::string, rpc, "",
          "drive this RPC alone: Check (grpc.health.v1), GetVehicle, "
          "UpdateMap, PlanInitial, ClassifyOcclusion, GetBestCandidate or "
          "Step; a comma-separated list drives those side by side (e.g. "
          "Check,GetBestCandidate: an overhead comparison in one run)");
ABSL_FLAG(std::string, cycle, "Step",
          "the calls of one replanning cycle, comma-separated, e.g. "
          "ClassifyOcclusion,GetBestCandidate");
ABSL_FLAG(bool, stagger, kDefaults.stagger,
          "start the vehicles at spread points of their flights and phases "
          "(false: all at the start, in step)");
ABSL_FLAG(int, flights, kDefaults.flights,
          "distinct flights recorded (0: min(vehicles, 8))");
ABSL_FLAG(int, channels, kDefaults.channels,
          "connections the vehicles share (0: one per vehicle)");
ABSL_FLAG(int, deadline_ms, 5000, "deadline of every call, milliseconds");
ABSL_FLAG(std::string, id_prefix, "",
          "vehicle ids are PREFIX-k (default load-<pid>)");
ABSL_FLAG(bool, ramp, kDefaults.ramp,
          "step the vehicle count up until the p99 bound is exceeded; "
          "report the largest count that held (capacity_vehicles)");
ABSL_FLAG(double, p99_bound_ms, kDefaults.p99_bound_ms,
          "--ramp: the p99 bound, milliseconds");
ABSL_FLAG(int, ramp_step, kDefaults.ramp_step,
          "--ramp: vehicles added per level (0: --vehicles)");
ABSL_FLAG(int, ramp_max_vehicles, kDefaults.ramp_max_vehicles,
          "--ramp: the largest count tried");
ABSL_FLAG(int, ramp_resolution, kDefaults.ramp_resolution,
          "--ramp: bisect between the last count that held and the first "
          "that did not down to this many vehicles (0: no bisection)");
ABSL_FLAG(int, ramp_retries, kDefaults.ramp_retries,
          "--ramp: a count that does not hold is run again this many times "
          "before it counts as failed");
ABSL_FLAG(std::string, ramp_rpc, "",
          "--ramp: the RPC whose p99 is bounded (default Step, or the RPC "
          "of --rpc)");
ABSL_FLAG(std::string, report, "", "write the JSON report here");
ABSL_FLAG(bool, progress, kDefaults.progress,
          "a progress line every second on stderr");

namespace {

std::atomic<bool> g_stop{false};

extern "C" void OnStopSignal(int) { g_stop.store(true); }

int Fail(int code, const std::string& message) {
  std::fprintf(stderr, "blindspot-load: %s\n", message.c_str());
  return code;
}

}  // namespace

int main(int argc, char** argv) {
  // Debian builds abseil without NDEBUG, so absl::Mutex keeps its
  // lock-order graph for deadlock detection: every lock and every Mutex
  // destruction (gRPC creates and destroys Mutexes per call) takes a global
  // graph lock. A debugging aid the tests keep; off in the binary.
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
  absl::SetProgramUsageMessage(
      "blindspot-load --target=HOST:PORT --vehicles=N --duration_s=S "
      "[--scenario=FILE] [--step_hz=10] [--map_hz=15] [--depth=160x120] "
      "[--closed_loop] [--rpc=NAME] [--ramp --p99_bound_ms=10] "
      "[--report=FILE]");
  absl::ParseCommandLine(argc, argv);
  namespace load = blindspot::load;

  load::LoadOptions options;
  options.target = absl::GetFlag(FLAGS_target);
  if (options.target.empty()) return Fail(2, "--target=HOST:PORT is required");
  options.vehicles = absl::GetFlag(FLAGS_vehicles);
  options.duration_s = absl::GetFlag(FLAGS_duration_s);
  options.max_calls = absl::GetFlag(FLAGS_max_calls);
  options.scenario = absl::GetFlag(FLAGS_scenario);
  options.step_hz = absl::GetFlag(FLAGS_step_hz);
  options.map_hz = absl::GetFlag(FLAGS_map_hz);
  {
    const std::vector<std::string> wh =
        absl::StrSplit(absl::GetFlag(FLAGS_depth), 'x');
    if (wh.size() != 2 || !absl::SimpleAtoi(wh[0], &options.depth_width) ||
        !absl::SimpleAtoi(wh[1], &options.depth_height)) {
      return Fail(2, "--depth must be WIDTHxHEIGHT, e.g. 160x120");
    }
  }
  const std::string encoding = absl::GetFlag(FLAGS_depth_encoding);
  if (encoding != "mm" && encoding != "m") {
    return Fail(2, "--depth_encoding must be mm or m");
  }
  options.depth_uint16_mm = encoding == "mm";
  {
    absl::StatusOr<blindspot::session::PlannerMode> mode =
        blindspot::session::ParsePlannerMode(absl::GetFlag(FLAGS_planner));
    if (!mode.ok()) return Fail(2, "--planner: " + mode.status().ToString());
    options.mode = *mode;
  }
  {
    absl::StatusOr<blindspot::session::InitialPlannerKind> kind =
        blindspot::session::ParseInitialPlannerKind(
            absl::GetFlag(FLAGS_initial_planner));
    if (!kind.ok()) {
      return Fail(2, "--initial_planner: " + kind.status().ToString());
    }
    options.initial_planner = *kind;
  }
  if (const std::string d = absl::GetFlag(FLAGS_depth_integration);
      !d.empty()) {
    options.depth_integration = blindspot::map::ParseDepthIntegration(d);
    if (!options.depth_integration) {
      return Fail(
          2,
          "--depth_integration must be raycast or projective, got '" + d + "'");
    }
  }
  options.closed_loop = absl::GetFlag(FLAGS_closed_loop);
  const std::vector<std::string> only =
      absl::StrSplit(absl::GetFlag(FLAGS_rpc), ',', absl::SkipEmpty());
  for (const std::string& name : only) {
    absl::StatusOr<load::Rpc> parsed = load::ParseRpc(name);
    if (!parsed.ok()) return Fail(2, "--rpc: " + parsed.status().ToString());
    options.mix.only.push_back(*parsed);
  }
  options.mix.cycle.clear();
  const std::vector<std::string> cycle =
      absl::StrSplit(absl::GetFlag(FLAGS_cycle), ',', absl::SkipEmpty());
  for (const std::string& name : cycle) {
    absl::StatusOr<load::Rpc> parsed = load::ParseRpc(name);
    if (!parsed.ok()) return Fail(2, "--cycle: " + parsed.status().ToString());
    options.mix.cycle.push_back(*parsed);
  }
  options.stagger = absl::GetFlag(FLAGS_stagger);
  options.flights = absl::GetFlag(FLAGS_flights);
  options.channels = absl::GetFlag(FLAGS_channels);
  options.deadline_s = absl::GetFlag(FLAGS_deadline_ms) / 1000.0;
  options.id_prefix = absl::GetFlag(FLAGS_id_prefix);
  options.ramp = absl::GetFlag(FLAGS_ramp);
  options.p99_bound_ms = absl::GetFlag(FLAGS_p99_bound_ms);
  options.ramp_step = absl::GetFlag(FLAGS_ramp_step);
  options.ramp_max_vehicles = absl::GetFlag(FLAGS_ramp_max_vehicles);
  options.ramp_resolution = absl::GetFlag(FLAGS_ramp_resolution);
  options.ramp_retries = absl::GetFlag(FLAGS_ramp_retries);
  if (const std::string rpc = absl::GetFlag(FLAGS_ramp_rpc); !rpc.empty()) {
    absl::StatusOr<load::Rpc> parsed = load::ParseRpc(rpc);
    if (!parsed.ok()) {
      return Fail(2, "--ramp_rpc: " + parsed.status().ToString());
    }
    options.ramp_rpc = *parsed;
  }
  options.progress = absl::GetFlag(FLAGS_progress);
  options.stop = &g_stop;

  struct sigaction action = {};
  action.sa_handler = OnStopSignal;
  sigemptyset(&action.sa_mask);
  sigaction(SIGINT, &action, nullptr);
  sigaction(SIGTERM, &action, nullptr);

  absl::StatusOr<load::LoadReport> report = load::RunLoad(options);
  if (!report.ok()) {
    const absl::StatusCode code = report.status().code();
    const bool usage = code == absl::StatusCode::kInvalidArgument ||
                       code == absl::StatusCode::kNotFound;
    return Fail(usage ? 2 : 1, report.status().ToString());
  }
  std::fputs(load::ReportTable(*report).c_str(), stdout);
  std::fflush(stdout);
  if (const std::string path = absl::GetFlag(FLAGS_report); !path.empty()) {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out << load::ReportToJson(*report);
    out.close();
    if (!out) return Fail(1, "cannot write the report to " + path);
  }
  return 0;
}
