#include "client/load/load_generator.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <thread>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "client/load/recorded_flight.h"
#include "client/load/target.h"
#include "core/sim/scenario.h"
#include "core/sim/world.h"

#ifndef BLINDSPOT_SOURCE_DIR
#define BLINDSPOT_SOURCE_DIR "."
#endif

namespace blindspot::load {
namespace {

namespace api = ::blindspot::v1;
constexpr int kDefaultMaxFlights = 8;
// Batches of seeds tried for successful flights.
constexpr int kSeedBatches = 4;
constexpr int kMaxVehicles = 100'000;
constexpr double kMaxRateHz = 1000.0;
// GetServerStats after the run: the server may count a call a moment after
// its response reached us; retry until the counts settle.
constexpr int kStatsAttempts = 20;
constexpr absl::Duration kStatsRetry = absl::Milliseconds(50);

bool PositiveFinite(double x) { return std::isfinite(x) && x > 0.0; }

double WallS() {
  return std::chrono::duration<double>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

absl::Status Validate(const LoadOptions& o) {
  auto bad = [](const std::string& what) {
    return absl::InvalidArgumentError(what);
  };
  if (o.vehicles < 1 || o.vehicles > kMaxVehicles) {
    return bad(absl::StrCat("--vehicles must be in 1..", kMaxVehicles));
  }
  if (!PositiveFinite(o.duration_s)) return bad("--duration_s must be > 0");
  if (o.max_calls < 0) return bad("--max_calls must be >= 0");
  if (!PositiveFinite(o.step_hz) || o.step_hz > kMaxRateHz) {
    return bad(absl::StrCat("--step_hz must be in (0, ", kMaxRateHz, "]"));
  }
  if (!PositiveFinite(o.map_hz) || o.map_hz > kMaxRateHz) {
    return bad(absl::StrCat("--map_hz must be in (0, ", kMaxRateHz, "]"));
  }
  if (o.depth_width < 1 || o.depth_height < 1 || o.depth_width > 4096 ||
      o.depth_height > 4096) {
    return bad("--depth must be WxH within 1x1 .. 4096x4096");
  }
  if (!PositiveFinite(o.deadline_s)) return bad("--deadline_ms must be > 0");
  if (o.flights < 0) return bad("--flights must be >= 0");
  if (o.channels < 0) return bad("--channels must be >= 0");
  if (o.mix.only.empty() && o.mix.cycle.empty()) {
    return bad("--cycle needs at least one RPC");
  }
  for (Rpc rpc : o.mix.cycle) {
    if (!IsStateRpc(rpc)) {
      return bad(absl::StrCat("--cycle: ", RpcName(rpc),
                              " is not one of Step, PlanInitial, "
                              "ClassifyOcclusion, GetBestCandidate"));
    }
  }
  if (o.ramp) {
    if (!PositiveFinite(o.p99_bound_ms))
      return bad("--p99_bound_ms must be > 0");
    if (o.ramp_step < 0) return bad("--ramp_step must be >= 0");
    if (o.ramp_resolution < 0) return bad("--ramp_resolution must be >= 0");
    if (o.ramp_retries < 0) return bad("--ramp_retries must be >= 0");
    if (o.ramp_max_vehicles < o.vehicles ||
        o.ramp_max_vehicles > kMaxVehicles) {
      return bad(absl::StrCat("--ramp_max_vehicles must be in --vehicles..",
                              kMaxVehicles));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<std::string> ResolveScenario(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::exists(path, ec)) return path;
  const std::filesystem::path p(path);
  if (p.is_relative()) {
    const std::filesystem::path in_tree =
        std::filesystem::path(BLINDSPOT_SOURCE_DIR) / p;
    if (std::filesystem::exists(in_tree, ec)) return in_tree.string();
  }
  return absl::NotFoundError(absl::StrCat("--scenario=", path,
                                          ": no such file (also looked in ",
                                          BLINDSPOT_SOURCE_DIR, ")"));
}

// Server RPC names are method names, or "package.Service/Method".
std::string MethodName(const std::string& rpc) {
  const size_t slash = rpc.rfind('/');
  return slash == std::string::npos ? rpc : rpc.substr(slash + 1);
}

std::map<std::string, std::map<std::string, std::pair<uint64_t, double>>>
ByMethod(const api::ServerStats& stats) {
  // method -> code -> (count, latency sum over all codes in .second of "")
  std::map<std::string, std::map<std::string, std::pair<uint64_t, double>>> out;
  for (const api::RpcStats& r : stats.rpcs()) {
    auto& codes = out[MethodName(r.rpc())];
    for (const auto& [code, n] : r.calls_by_code()) codes[code].first += n;
    codes[""].first += r.latency().count();
    codes[""].second += r.latency().sum_ms();
  }
  return out;
}

// Fills the comparison from the snapshots before and after the run.
void Compare(const api::ServerStats& before, const api::ServerStats& after,
             const RunResult& run, ServerStatsComparison* out) {
  out->available = true;
  out->rpcs.clear();
  out->workers = after.workers();
  const auto a = ByMethod(before);
  const auto b = ByMethod(after);
  bool calls_match = true, codes_match = true;
  for (const auto& [name, generator] : run.rpcs) {
    ServerRpcDelta delta;
    auto it_b = b.find(name);
    auto it_a = a.find(name);
    if (it_b != b.end()) {
      for (const auto& [code, count_sum] : it_b->second) {
        uint64_t base_n = 0;
        double base_sum = 0.0;
        if (it_a != a.end()) {
          auto c = it_a->second.find(code);
          if (c != it_a->second.end()) {
            base_n = c->second.first;
            base_sum = c->second.second;
          }
        }
        const int64_t n = static_cast<int64_t>(count_sum.first - base_n);
        if (code.empty()) {
          if (n > 0) delta.latency_mean_ms = (count_sum.second - base_sum) / n;
          continue;
        }
        if (n != 0) {
          delta.calls_by_code[code] = n;
          delta.calls += n;
        }
      }
    }
    std::map<std::string, int64_t> expected = generator.errors;
    if (generator.ok > 0) expected["OK"] = generator.ok;
    if (expected != delta.calls_by_code) codes_match = false;
    if (delta.calls != generator.calls) calls_match = false;
    out->rpcs[name] = std::move(delta);
  }
  out->counts_match = calls_match;
  out->codes_match = codes_match;
}

struct Prepared {
  sim::v1::Scenario scenario;
  std::vector<RecordedFlight> flights;
  std::vector<LapPlan> laps;  // one per flight
};

absl::StatusOr<Prepared> Prepare(const LoadOptions& options,
                                 const std::string& scenario_path,
                                 LoadReport* report) {
  Prepared p;
  absl::StatusOr<sim::v1::Scenario> scenario =
      sim::LoadScenarioFile(scenario_path);
  if (!scenario.ok()) return scenario.status();
  p.scenario = *std::move(scenario);
  const std::string dir =
      std::filesystem::path(scenario_path).parent_path().string();
  absl::StatusOr<sim::World> world =
      sim::World::FromScenario(p.scenario, dir.empty() ? "." : dir);
  if (!world.ok()) return world.status();

  const int most_vehicles =
      options.ramp ? options.ramp_max_vehicles : options.vehicles;
  int n = options.flights > 0 ? options.flights
                              : std::min(most_vehicles, kDefaultMaxFlights);
  if (options.mix.only == std::vector<Rpc>{Rpc::kCheck}) {
    n = 1;  // only the times matter
  }
  n = std::max(1, std::min(n, most_vehicles));

  RecordOptions record;
  record.mode = options.mode;
  record.depth_integration = options.depth_integration;
  record.initial_planner = options.initial_planner;
  record.step_hz = options.step_hz;
  record.map_hz = options.map_hz;
  record.depth_width = options.depth_width;
  record.depth_height = options.depth_height;
  record.depth_uint16_mm = options.depth_uint16_mm;

  // Seeds scenario.seed, scenario.seed + 1, ... in batches (in parallel),
  // each batch as large as the successful flights still missing; the
  // first n successful flights in seed order are used, topped up with the
  // others when fewer than n succeed within kSeedBatches batches.
  const double t0 = WallS();
  const int cores =
      std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  std::vector<RecordedFlight> successes, others;
  absl::Status last_error;
  int32_t next_seed = p.scenario.seed();
  for (int batch = 0;
       batch < kSeedBatches && static_cast<int>(successes.size()) < n;
       ++batch) {
    const int size = n - static_cast<int>(successes.size());
    std::vector<absl::StatusOr<RecordedFlight>> flown(
        static_cast<size_t>(size), absl::UnknownError("not flown"));
    std::vector<std::thread> pool;
    std::atomic<int> next{0};
    const int32_t first_seed = next_seed;
    next_seed += size;
    for (int t = 0; t < std::min(size, cores); ++t) {
      pool.emplace_back([&] {
        for (int i = next++; i < size; i = next++) {
          flown[i] = RecordFlight(p.scenario, *world, record, first_seed + i);
        }
      });
    }
    for (std::thread& t : pool) t.join();
    for (auto& f : flown) {
      if (!f.ok()) {
        last_error = f.status();
      } else if (f->states.size() < 2) {
        last_error = absl::FailedPreconditionError(
            absl::StrCat("the flight of seed ", f->seed,
                         " ended before its first state (", f->outcome, ")"));
      } else if (f->outcome == "SUCCESS") {
        successes.push_back(*std::move(f));
      } else {
        others.push_back(*std::move(f));
      }
    }
  }
  report->record_s = WallS() - t0;
  for (RecordedFlight& f : successes) {
    if (static_cast<int>(p.flights.size()) < n)
      p.flights.push_back(std::move(f));
  }
  for (RecordedFlight& f : others) {
    if (static_cast<int>(p.flights.size()) < n)
      p.flights.push_back(std::move(f));
  }
  if (p.flights.empty()) {
    return absl::FailedPreconditionError(
        absl::StrCat("no flight of ", p.scenario.name(),
                     " can drive a load: ", last_error.ToString()));
  }
  std::vector<double> all_map_cpu, all_step_cpu;
  for (const RecordedFlight& f : p.flights) {
    LapShape shape;
    shape.frames = static_cast<int>(f.frames.size());
    shape.states = static_cast<int>(f.states.size());
    shape.map_hz = options.map_hz;
    shape.step_hz = options.step_hz;
    shape.lap_s = LapLength(f.end_t_s, options.step_hz);
    p.laps.push_back(BuildLapPlan(shape, options.mix));
    FlightSummary s;
    s.seed = f.seed;
    s.outcome = f.outcome;
    s.lap_s = shape.lap_s;
    s.frames = shape.frames;
    s.states = shape.states;
    s.counters = f.counters;
    std::vector<double> map_cpu = f.map_cpu_ms, step_cpu = f.step_cpu_ms;
    s.map_cpu = Summarize(&map_cpu);
    s.step_cpu = Summarize(&step_cpu);
    all_map_cpu.insert(all_map_cpu.end(), f.map_cpu_ms.begin(),
                       f.map_cpu_ms.end());
    all_step_cpu.insert(all_step_cpu.end(), f.step_cpu_ms.begin(),
                        f.step_cpu_ms.end());
    report->flights.push_back(s);
  }
  report->map_cpu = Summarize(&all_map_cpu);
  report->step_cpu = Summarize(&all_step_cpu);
  return p;
}

bool Held(const LevelReport& level, Rpc rpc, double bound_ms, double* p99) {
  auto it = level.run.rpcs.find(RpcName(rpc));
  *p99 = it == level.run.rpcs.end() ? 0.0 : it->second.latency.p99_ms;
  if (it == level.run.rpcs.end() || it->second.calls == 0) return false;
  if (level.run.incomplete > 0 || !level.setup_error.empty()) return false;
  for (const auto& [name, r] : level.run.rpcs) {
    if (!r.errors.empty()) return false;
  }
  return *p99 <= bound_ms;
}

// One run with `n` vehicles. A failed setup is returned as a status (the
// vehicles created so far are deleted).
absl::StatusOr<LevelReport> RunLevel(const LoadOptions& options,
                                     const Prepared& prepared,
                                     const std::string& id_prefix, int n,
                                     Rpc progress_rpc) {
  LevelReport level;
  level.vehicles = n;
  const int flights = static_cast<int>(prepared.flights.size());
  std::vector<const RecordedFlight*> flight_of(static_cast<size_t>(n));
  std::vector<double> start_t(static_cast<size_t>(n), 0.0);
  for (int k = 0; k < n; ++k) {
    const int f = k % flights;
    flight_of[k] = &prepared.flights[f];
    if (options.stagger) {
      // Vehicle k starts k / n of the way through its flight.
      const RecordedFlight& flight = prepared.flights[f];
      const int64_t states = static_cast<int64_t>(flight.states.size());
      const int64_t j = std::min<int64_t>(states - 1, k * states / n);
      start_t[k] = flight.states[j].t_s;
    }
  }

  FleetOptions fleet_options;
  fleet_options.target = options.target;
  fleet_options.vehicles = n;
  fleet_options.channels = options.channels;
  fleet_options.deadline_s = options.deadline_s;
  fleet_options.id_prefix = id_prefix;
  // Vehicles unless Check alone; a first plan unless no state RPC runs.
  bool needs_vehicles = options.mix.only.empty();
  bool needs_plan = options.mix.only.empty();
  for (Rpc rpc : options.mix.only) {
    needs_vehicles |= rpc != Rpc::kCheck;
    needs_plan |= IsStateRpc(rpc);
  }
  fleet_options.create_vehicles = needs_vehicles;
  SetupMode mode = SetupMode::kConnectOnly;
  if (options.mix.only.empty()) {
    mode = SetupMode::kReplay;
  } else if (needs_vehicles) {
    mode = needs_plan ? SetupMode::kCreateAndPlan : SetupMode::kCreate;
  }
  std::vector<const LapPlan*> laps(static_cast<size_t>(n));
  for (int k = 0; k < n; ++k) laps[k] = &prepared.laps[k % flights];
  SteadyClock clock;
  GrpcFleet fleet(fleet_options, &clock, flight_of);

  const double setup_t0 = WallS();
  absl::Status setup = fleet.Setup(&start_t, mode, laps);
  level.setup_s = WallS() - setup_t0;
  if (!setup.ok()) {
    fleet.Teardown().IgnoreError();
    return setup;
  }

  absl::StatusOr<api::ServerStats> before = fleet.GetServerStats();
  if (!before.ok()) {
    level.server.unavailable_reason = before.status().ToString();
  }

  std::vector<VehiclePlan> plans(static_cast<size_t>(n));
  for (int k = 0; k < n; ++k) {
    plans[k].lap = laps[k];
    plans[k].start_t_s = start_t[k];
    plans[k].phase_s =
        options.stagger ? static_cast<double>(k) / n / options.step_hz : 0.0;
  }
  RunOptions run_options;
  run_options.duration_s = options.duration_s;
  run_options.max_calls = options.max_calls;
  run_options.closed_loop = options.closed_loop;
  run_options.drain_timeout_s = options.deadline_s + 10.0;
  run_options.progress_rpc = progress_rpc;
  run_options.stop = options.stop;
  const bool poll = before.ok();
  if (options.progress || poll) {
    const bool print = options.progress;
    run_options.progress = [&fleet, n, progress_rpc, print,
                            poll](const Progress& p) {
      if (poll) fleet.PollServerStats();
      if (!print) return;
      std::fprintf(stderr,
                   "[load %d vehicles] t=%5.1fs sent=%lld done=%lld "
                   "in_flight=%lld errors=%lld %s p99: last 1s %.3f ms "
                   "(%lld calls), all %.3f ms\n",
                   n, p.elapsed_s, static_cast<long long>(p.sent),
                   static_cast<long long>(p.completed),
                   static_cast<long long>(p.in_flight),
                   static_cast<long long>(p.errors), RpcName(progress_rpc),
                   p.window_p99_ms, static_cast<long long>(p.window_calls),
                   p.total_p99_ms);
    };
  }
  {
    LoadRunner runner(run_options, &clock, &fleet);
    level.run = runner.Run(plans);
  }

  if (before.ok()) {
    for (int attempt = 0; attempt < kStatsAttempts; ++attempt) {
      absl::StatusOr<api::ServerStats> after = fleet.GetServerStats();
      if (!after.ok()) {
        level.server.available = false;
        level.server.unavailable_reason = after.status().ToString();
        break;
      }
      Compare(*before, *after, level.run, &level.server);
      // The maxima include the snapshots around the run.
      level.server.worker_queue_depth_max =
          std::max({fleet.worker_queue_depth_max(),
                    before->worker_queue_depth(), after->worker_queue_depth()});
      level.server.resident_memory_bytes_max = std::max<uint64_t>(
          {fleet.resident_memory_bytes_max(), before->resident_memory_bytes(),
           after->resident_memory_bytes()});
      if (level.server.codes_match) break;
      absl::SleepFor(kStatsRetry);
    }
    level.server.polls = fleet.server_stats_polls();
  }

  absl::StatusOr<ServerTotals> totals = fleet.Teardown();
  if (totals.ok()) {
    if (fleet_options.create_vehicles) level.server_totals = *totals;
  } else {
    level.teardown_error = totals.status().ToString();
  }
  level.setup_calls = fleet.setup_calls();
  return level;
}

}  // namespace

Rpc RampRpc(const LoadOptions& options) {
  if (options.ramp_rpc) return *options.ramp_rpc;
  const std::vector<Rpc>& driven =
      options.mix.only.empty() ? options.mix.cycle : options.mix.only;
  for (Rpc rpc : driven) {
    if (rpc == Rpc::kStep) return rpc;
  }
  return driven.empty() ? Rpc::kStep : driven.back();
}

absl::StatusOr<LoadReport> RunLoad(const LoadOptions& options) {
  if (absl::Status s = Validate(options); !s.ok()) return s;
  if (absl::Status s = CheckLoadTarget(options.target); !s.ok()) return s;
  absl::StatusOr<std::string> path = ResolveScenario(options.scenario);
  if (!path.ok()) return path.status();

  LoadReport report;
  report.options = options;
  report.scenario_path = *path;
  report.ramp_rpc = RampRpc(options);
  report.id_prefix = options.id_prefix.empty()
                         ? absl::StrCat("load-", static_cast<int64_t>(getpid()))
                         : options.id_prefix;
  absl::StatusOr<Prepared> prepared = Prepare(options, *path, &report);
  if (!prepared.ok()) return prepared.status();
  report.scenario_name = prepared->scenario.name();
  const Rpc rpc = report.ramp_rpc;
  auto stopped = [&] {
    return options.stop != nullptr && options.stop->load();
  };

  if (!options.ramp) {
    absl::StatusOr<LevelReport> level =
        RunLevel(options, *prepared, report.id_prefix, options.vehicles, rpc);
    if (!level.ok()) return level.status();
    Held(*level, rpc, options.p99_bound_ms, &level->ramp_p99_ms);
    report.levels.push_back(*std::move(level));
    report.reported_level = 0;
    return report;
  }

  // Ramp: returns whether `n` held; false also when its setup failed (the
  // ramp then ends).
  bool setup_failed = false;
  auto run_once = [&](int n, int attempt) -> absl::StatusOr<bool> {
    absl::StatusOr<LevelReport> level =
        RunLevel(options, *prepared, report.id_prefix, n, rpc);
    if (!level.ok()) {
      if (report.levels.empty()) return level.status();
      LevelReport failed;
      failed.vehicles = n;
      failed.attempt = attempt;
      failed.setup_error = level.status().ToString();
      report.levels.push_back(std::move(failed));
      setup_failed = true;
      return false;
    }
    level->attempt = attempt;
    level->held = Held(*level, rpc, options.p99_bound_ms, &level->ramp_p99_ms);
    const bool held = level->held;
    report.levels.push_back(*std::move(level));
    return held;
  };
  // A count that did not hold is run again (up to ramp_retries times): it
  // fails only when every attempt does, so one disturbed run (another
  // process taking the CPU) does not end the ramp.
  auto run = [&](int n) -> absl::StatusOr<bool> {
    for (int attempt = 0;; ++attempt) {
      absl::StatusOr<bool> held = run_once(n, attempt);
      if (!held.ok() || *held || setup_failed || stopped() ||
          attempt >= options.ramp_retries) {
        return held;
      }
    }
  };
  const int step = options.ramp_step > 0 ? options.ramp_step : options.vehicles;
  int lo = 0;             // largest count that held
  std::optional<int> hi;  // smallest count that did not
  for (int n = options.vehicles; n <= options.ramp_max_vehicles; n += step) {
    absl::StatusOr<bool> held = run(n);
    if (!held.ok()) return held.status();
    if (!*held) {
      hi = n;
      break;
    }
    lo = n;
    if (stopped()) break;
  }
  if (hi && options.ramp_resolution > 0 && !setup_failed) {
    while (*hi - lo > options.ramp_resolution && !stopped()) {
      const int mid = lo + (*hi - lo) / 2;
      if (mid < 1 || mid == lo) break;
      absl::StatusOr<bool> held = run(mid);
      if (!held.ok()) return held.status();
      if (setup_failed) break;
      if (*held) {
        lo = mid;
      } else {
        hi = mid;
      }
    }
  }
  report.capacity_vehicles = lo;
  report.reported_level = 0;
  for (size_t i = 0; i < report.levels.size(); ++i) {
    if (report.levels[i].held && report.levels[i].vehicles == lo) {
      report.reported_level = static_cast<int>(i);
    }
  }
  return report;
}

}  // namespace blindspot::load
