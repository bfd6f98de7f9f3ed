// Benchmarks of one vehicle's whole flight through a VehicleSession, without
// transport: the flight blindspot-load replays against a server (issue 6,
// "Planning latency under load"), recorded once with the simulator's depth
// camera (client/load/recorded_flight.h), then replayed call by call in the
// recorded order (UpdateMap for every frame, Step for every state). The
// figure that sizes a server is the CPU one vehicle costs per second of
// flight: counters "cpu_ms_per_flight_s" (whole replay), "update_ms" and
// "step_ms" (mean per call), "step_p50_ms" .. "step_max_ms" (Steps). With
// BLINDSPOT_BENCH_SLOW_STEP_MS=3 in the environment it prints every Step
// slower than 3 ms with the decisions it made; with
// BLINDSPOT_BENCH_SLOW_UPDATE_MS=0.5, every UpdateMap slower than 0.5 ms
// with its flight, frame and insert counts (the frames behind
// update_p99_ms). "update_frame_p99_ms" is the 99th percentile over the
// frames of each frame's median time over the iterations (update_p99_ms is
// over every call, so it also counts the host's interruptions).
//
// Run: build/bin/blindspot-bench --benchmark_filter=Flight
#include <benchmark/benchmark.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <iostream>
#include <memory>

#include "client/load/recorded_flight.h"
#include "convert/convert.h"
#include "core/sim/scenario.h"
#include "core/sim/world.h"

namespace {

using namespace blindspot;

constexpr int kFlights = 4;

// The flights (seeds 1..kFlights) of partial/route_1, 160x120 depth at 15 Hz,
// states at 10 Hz (blindspot-load's defaults).
const std::vector<load::RecordedFlight>& Route1Flights() {
  static const std::vector<load::RecordedFlight>* flights = [] {
    const std::string path =
        std::string(BLINDSPOT_SOURCE_DIR) + "/scenarios/partial/route_1.json";
    absl::StatusOr<sim::v1::Scenario> scenario = sim::LoadScenarioFile(path);
    if (!scenario.ok()) {
      std::cerr << scenario.status() << "\n";
      std::abort();
    }
    absl::StatusOr<sim::World> world = sim::World::FromScenario(
        *scenario, std::string(BLINDSPOT_SOURCE_DIR) + "/scenarios/partial");
    if (!world.ok()) {
      std::cerr << world.status() << "\n";
      std::abort();
    }
    load::RecordOptions options;
    options.depth_width = 160;
    options.depth_height = 120;
    auto* out = new std::vector<load::RecordedFlight>;
    for (int seed = 1; seed <= kFlights; ++seed) {
      absl::StatusOr<load::RecordedFlight> f =
          load::RecordFlight(*scenario, *world, options, seed);
      if (!f.ok()) {
        std::cerr << f.status() << "\n";
        std::abort();
      }
      out->push_back(*std::move(f));
    }
    return out;
  }();
  return *flights;
}

// One flight in its core form, converted once outside the timed loop.
struct Replay {
  const load::RecordedFlight* flight = nullptr;
  session::SessionConfig config;
  Eigen::Vector3d goal;
  std::vector<convert::OwnedSensorFrame> frames;
  std::vector<session::VehicleState> states;
};

std::unique_ptr<Replay> Prepare(const load::RecordedFlight& flight) {
  auto out = std::make_unique<Replay>();
  Replay& r = *out;
  r.flight = &flight;
  absl::StatusOr<session::SessionConfig> config =
      convert::ToSessionConfig(flight.config, session::SessionConfig{});
  absl::StatusOr<Eigen::Vector3d> goal =
      convert::FromProto(flight.goal_m, "goal_m");
  if (!config.ok() || !goal.ok()) std::abort();
  r.config = *config;
  r.goal = *goal;
  r.frames.resize(flight.frames.size());
  for (size_t i = 0; i < r.frames.size(); ++i) {
    if (!convert::ToSensorFrame(flight.frames[i].image, convert::FrameLimits{},
                                &r.frames[i])
             .ok()) {
      std::abort();
    }
  }
  for (const load::RecordedState& s : flight.states) {
    r.states.push_back(*convert::FromProto(s.state, "state"));
  }
  return out;
}

// `integration`: the maps' depth path (the recorded config's is PROJECTIVE,
// the default; BM_FlightReplayRaycast replays the same calls ray cast).
void FlightReplay(benchmark::State& st, map::DepthIntegration integration) {
  const char* slow_env = std::getenv("BLINDSPOT_BENCH_SLOW_STEP_MS");
  const double slow_step_ms = slow_env != nullptr ? std::atof(slow_env) : 0.0;
  const char* slow_update_env = std::getenv("BLINDSPOT_BENCH_SLOW_UPDATE_MS");
  const double slow_update_ms =
      slow_update_env != nullptr ? std::atof(slow_update_env) : 0.0;
  std::vector<std::unique_ptr<Replay>> replays;
  double flight_s = 0.0;
  for (const load::RecordedFlight& f : Route1Flights()) {
    replays.push_back(Prepare(f));
    flight_s += f.end_t_s;
  }
  using Clock = std::chrono::steady_clock;
  double update_s = 0, step_s = 0;
  int64_t updates = 0, steps = 0;
  int64_t rays = 0, free_updates = 0, hits = 0;
  std::vector<double> step_samples;
  // Each frame's times over the iterations (frame_samples[first_frame[r] +
  // k]: frame k of replay r).
  std::vector<size_t> first_frame;
  size_t num_frames = 0;
  for (const auto& replay : replays) {
    first_frame.push_back(num_frames);
    num_frames += replay->frames.size();
  }
  std::vector<std::vector<double>> frame_samples(num_frames);
  for (auto _ : st) {
    for (const auto& replay : replays) {
      const size_t flight_index = static_cast<size_t>(&replay - replays.data());
      const Replay& r = *replay;
      session::SessionConfig config = r.config;
      config.map.depth_integration = integration;
      auto session = std::move(*session::VehicleSession::Create(config));
      size_t k = 0, j = 0;
      const load::RecordedFlight& flight = *r.flight;
      while (k < r.frames.size() || j < r.states.size()) {
        // A frame and a state at the same instant: the frame first.
        const bool frame_next = k < r.frames.size() &&
                                (j >= r.states.size() ||
                                 flight.frames[k].t_s <= flight.states[j].t_s);
        const Clock::time_point t0 = Clock::now();
        if (frame_next) {
          auto u =
              session->UpdateMap(r.frames[k].frame(), flight.frames[k].t_s);
          const double dt =
              std::chrono::duration<double>(Clock::now() - t0).count();
          update_s += dt;
          frame_samples[first_frame[flight_index] + k].push_back(dt);
          if (slow_update_ms > 0.0 && 1e3 * dt > slow_update_ms && u.ok()) {
            std::cerr << "update " << 1e3 * dt << " ms: flight " << flight_index
                      << " frame " << k << " free " << u->stats.free_updates
                      << " hits " << u->stats.occupied_updates << " frustum "
                      << u->stats.frustum_cells << " rays " << u->stats.rays
                      << "\n";
          }
          if (u.ok()) {
            rays += u->stats.rays;
            free_updates += u->stats.free_updates;
            hits += u->stats.occupied_updates;
          }
          ++updates;
          ++k;
        } else {
          if (j == 0) {
            auto p = session->PlanInitial(r.states[0], r.goal);
            benchmark::DoNotOptimize(p);
          } else {
            auto p = session->Step(nullptr, r.states[j]);
            const double ms =
                1e3 * std::chrono::duration<double>(Clock::now() - t0).count();
            if (slow_step_ms > 0.0 && ms > slow_step_ms && p.ok()) {
              std::cerr << "step " << ms << " ms:";
              for (const session::DecisionRecord& d : p->decisions) {
                std::cerr << " [" << session::DecisionKindName(d.kind) << ": "
                          << d.detail << "]";
              }
              std::cerr << "\n";
            }
          }
          const double dt =
              std::chrono::duration<double>(Clock::now() - t0).count();
          step_s += dt;
          if (j > 0) step_samples.push_back(dt);
          ++steps;
          ++j;
        }
      }
    }
  }
  const double iterations = static_cast<double>(st.iterations());
  const double per_update = 1.0 / std::max<int64_t>(updates, 1);
  st.counters["flight_s"] = flight_s;
  st.counters["cpu_ms_per_flight_s"] =
      1e3 * (update_s + step_s) / iterations / flight_s;
  st.counters["update_ms"] = 1e3 * update_s * per_update;
  st.counters["step_ms"] = 1e3 * step_s / std::max<int64_t>(steps, 1);
  // Percentiles, milliseconds: the sample at index floor(q (n - 1)) of the
  // sorted samples (for the 377 frames, p99 is the 5th slowest).
  auto rank = [](std::vector<double>& samples, double q) {
    if (samples.empty()) return 0.0;
    std::sort(samples.begin(), samples.end());
    return 1e3 * samples[static_cast<size_t>(q * (samples.size() - 1))];
  };
  st.counters["step_p50_ms"] = rank(step_samples, 0.5);
  st.counters["step_p90_ms"] = rank(step_samples, 0.9);
  st.counters["step_p99_ms"] = rank(step_samples, 0.99);
  st.counters["step_max_ms"] = rank(step_samples, 1.0);
  // Every call's time: the frames' samples together.
  std::vector<double> update_samples;
  update_samples.reserve(static_cast<size_t>(updates));
  for (const std::vector<double>& samples : frame_samples) {
    update_samples.insert(update_samples.end(), samples.begin(), samples.end());
  }
  st.counters["update_p50_ms"] = rank(update_samples, 0.5);
  st.counters["update_p99_ms"] = rank(update_samples, 0.99);
  st.counters["update_max_ms"] = rank(update_samples, 1.0);
  // The same percentile over the frames, each frame's time the median of
  // its iterations: a preemption of the benchmark (a shared host's other
  // tenants, ~0.1-0.2 ms) lands on one iteration of a frame and leaves its
  // median, where update_p99_ms, over all samples, counts it.
  // Published only with at least 3 iterations (with 1 the median is the
  // one sample, and the counter repeats update_p99_ms).
  std::vector<double> frame_medians;
  for (std::vector<double>& samples : frame_samples) {
    if (samples.size() < 3) continue;
    std::sort(samples.begin(), samples.end());
    const size_t m = samples.size() / 2;
    frame_medians.push_back(samples.size() % 2 == 1
                                ? samples[m]
                                : 0.5 * (samples[m - 1] + samples[m]));
  }
  if (!frame_medians.empty()) {
    st.counters["update_frame_p99_ms"] = rank(frame_medians, 0.99);
  }
  st.counters["rays_per_frame"] = rays * per_update;
  st.counters["hits_per_frame"] = hits * per_update;
  st.counters["free_updates_per_frame"] = free_updates * per_update;
}
BENCHMARK_CAPTURE(FlightReplay, projective, map::DepthIntegration::kProjective)
    ->Name("BM_FlightReplay")
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(FlightReplay, raycast, map::DepthIntegration::kRaycast)
    ->Name("BM_FlightReplayRaycast")
    ->Unit(benchmark::kMillisecond);

// The same flights flown by N vehicles at once, their calls interleaved in
// time order (vehicle k flies flight k % 4), as a server holding N vehicles
// sees them: each call finds its vehicle's map cold in the caches. Counter
// "cpu_ms_per_vehicle_s": CPU per vehicle per second of flight; N times it
// is the share of one core the fleet needs.
void BM_FleetReplay(benchmark::State& st) {
  const int n = static_cast<int>(st.range(0));
  std::vector<std::unique_ptr<Replay>> replays;
  for (const load::RecordedFlight& f : Route1Flights()) {
    replays.push_back(Prepare(f));
  }
  struct Call {
    double t_s;
    int vehicle;
    bool frame;
    size_t index;
  };
  std::vector<Call> calls;
  double vehicle_s = 0.0;
  for (int v = 0; v < n; ++v) {
    const Replay& r = *replays[v % replays.size()];
    vehicle_s += r.flight->end_t_s;
    for (size_t k = 0; k < r.frames.size(); ++k) {
      calls.push_back({r.flight->frames[k].t_s, v, true, k});
    }
    for (size_t j = 0; j < r.states.size(); ++j) {
      calls.push_back({r.flight->states[j].t_s, v, false, j});
    }
  }
  // By time; at one instant by vehicle, a vehicle's frame before its state.
  std::stable_sort(calls.begin(), calls.end(),
                   [](const Call& a, const Call& b) {
                     if (a.t_s != b.t_s) return a.t_s < b.t_s;
                     if (a.vehicle != b.vehicle) return a.vehicle < b.vehicle;
                     return a.frame && !b.frame;
                   });
  double calls_s = 0.0;  // the calls alone, without creating the sessions
  for (auto _ : st) {
    std::vector<std::unique_ptr<session::VehicleSession>> sessions;
    for (int v = 0; v < n; ++v) {
      sessions.push_back(std::move(*session::VehicleSession::Create(
          replays[v % replays.size()]->config)));
    }
    const auto t0 = std::chrono::steady_clock::now();
    for (const Call& c : calls) {
      const Replay& r = *replays[c.vehicle % replays.size()];
      session::VehicleSession& s = *sessions[c.vehicle];
      if (c.frame) {
        auto u = s.UpdateMap(r.frames[c.index].frame(),
                             r.flight->frames[c.index].t_s);
        benchmark::DoNotOptimize(u);
      } else if (c.index == 0) {
        auto p = s.PlanInitial(r.states[0], r.goal);
        benchmark::DoNotOptimize(p);
      } else {
        auto p = s.Step(nullptr, r.states[c.index]);
        benchmark::DoNotOptimize(p);
      }
    }
    calls_s +=
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0)
            .count();
  }
  st.counters["cpu_ms_per_vehicle_s"] =
      1e3 * calls_s / static_cast<double>(st.iterations()) / vehicle_s;
  st.counters["vehicles"] = n;
}
BENCHMARK(BM_FleetReplay)->Arg(1)->Arg(50)->Unit(benchmark::kMillisecond);

}  // namespace
