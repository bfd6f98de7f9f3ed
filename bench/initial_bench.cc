// BM_PlanInitial: one initial plan (A*, pruning, B-spline optimization,
// re-timing) on the demo corridor world (scenarios/demo/corridor.json), map
// fully known, from the start to the first corner and around it.
#include <benchmark/benchmark.h>

#include <cstdio>
#include <cstdlib>

#include "core/initial/initial_planner.h"
#include "core/sim/scenario.h"

namespace {

using Eigen::Vector3d;

blindspot::map::OccupancyMap CorridorWorld(
    const blindspot::sim::v1::Scenario& s) {
  blindspot::map::OccupancyMapConfig config;
  config.bounds_m = blindspot::sim::ToEigen(s.bounds());
  config.inflation_radius_m = s.vehicle_radius() + 0.1;
  blindspot::map::OccupancyMap m(config);
  m.MoveWindowTo(Vector3d(6.5, 3.0, 1.0), /*force=*/true);
  blindspot::sim::SeedKnownMap(s, config.bounds_m, &m);
  return m;
}

void BM_PlanInitial(benchmark::State& state) {
  const std::string path =
      std::string(BLINDSPOT_SOURCE_DIR) + "/scenarios/demo/corridor.json";
  auto scenario = blindspot::sim::LoadScenarioFile(path);
  if (!scenario.ok()) {
    state.SkipWithError(std::string(scenario.status().message()).c_str());
    return;
  }
  blindspot::map::OccupancyMap m = CorridorWorld(*scenario);
  blindspot::initial::InitialPlannerConfig config;
  config.max_speed_mps = scenario->limits().max_speed();
  config.max_accel_mps2 = scenario->limits().max_accel();
  if (const char* w = std::getenv("BLINDSPOT_BENCH_HEURISTIC_WEIGHT")) {
    config.astar.heuristic_weight = std::atof(w);
  }
  blindspot::initial::AstarBsplinePlanner planner(config);
  // Moving at 3 m/s down the first leg, goal 5.5 m up the second leg: the
  // plan turns the corner (about 7.5 m of path).
  const blindspot::trajectory::BoundaryState start{
      Vector3d(4.0, 0.0, 1.0), Vector3d(3.0, 0.0, 0.0), Vector3d::Zero()};
  const Vector3d goal(10.0, 5.5, 1.0);
  int failures = 0;
  double length = 0;
  int expansions = 0, iterations = 0;
  for (auto _ : state) {
    auto plan = planner.Plan(m, start, goal);
    if (!plan.ok()) ++failures;
    benchmark::DoNotOptimize(plan);
    if (plan.ok()) {
      length = plan->trajectory.Duration();
      expansions = plan->astar_expansions;
      iterations = plan->optimizer_iterations;
    }
  }
  state.counters["failures"] = failures;
  state.counters["duration_s"] = length;
  state.counters["astar_expansions"] = expansions;
  state.counters["lbfgs_iterations"] = iterations;
}
BENCHMARK(BM_PlanInitial)->Unit(benchmark::kMillisecond);

}  // namespace
