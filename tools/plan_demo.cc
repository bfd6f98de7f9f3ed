// blindspot-plan: plans a trajectory through a scenario world with the
// initial planner (docs/METHOD.md section 1) and prints it.
//
// The map is seeded from the scenario's ground truth (every cell in bounds
// known: free, or occupied inside a box), so this shows the planner alone,
// without the sensor or the occlusion framework (blindspot-sim flies those).
// It plans in receding-horizon steps like the flight loop: plan to the local
// goal, fly replan_distance_m of it, plan again from the state reached, and
// prints the concatenated trajectory, which is continuous in p, v and a.
//
//   build/bin/blindspot-plan --scenario=scenarios/demo/corridor.json
#include <chrono>
#include <cmath>
#include <cstdio>
#include <string>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "core/initial/initial_planner.h"
#include "core/initial/plan_error.h"
#include "core/map/occupancy_map.h"
#include "core/sim/scenario.h"
#include "core/sim/world.h"
#include "core/trajectory/analysis.h"
#include "core/trajectory/piecewise_trajectory.h"

ABSL_FLAG(std::string, scenario, "scenarios/demo/corridor.json",
          "scenario file (docs/SCENARIOS.md)");
ABSL_FLAG(double, safety_margin_m, 0.1,
          "added to the vehicle radius for map inflation, metres");
ABSL_FLAG(double, replan_distance_m, 1.5,
          "distance flown on each plan before planning again, metres (EGO)");
ABSL_FLAG(double, print_dt_s, 0.1, "sampling step of the printed table, s");
ABSL_FLAG(int, max_plans, 100, "give up after this many plans");

namespace {

using blindspot::initial::AstarBsplinePlanner;
using blindspot::initial::InitialPlannerConfig;
using blindspot::map::OccupancyMap;
using blindspot::map::OccupancyMapConfig;
using blindspot::trajectory::BoundaryState;
using blindspot::trajectory::PiecewiseTrajectory;
using Eigen::Vector3d;

int Run() {
  const std::string path = absl::GetFlag(FLAGS_scenario);
  absl::StatusOr<blindspot::sim::v1::Scenario> scenario =
      blindspot::sim::LoadScenarioFile(path);
  if (!scenario.ok()) {
    std::fprintf(stderr, "blindspot-plan: %s\n",
                 std::string(scenario.status().message()).c_str());
    return 2;
  }
  if (!scenario->ground_truth_map().empty()) {
    std::fprintf(stderr,
                 "blindspot-plan: ground_truth_map is flown by blindspot-sim; "
                 "this demo takes box worlds only\n");
    return 2;
  }

  // Ground truth for the clearance column (boxes only, checked above).
  const blindspot::sim::World world = blindspot::sim::World::FromBoxes(
      blindspot::sim::ToEigen(scenario->bounds()), [&] {
        std::vector<Eigen::AlignedBox3d> boxes;
        for (const auto& o : scenario->obstacles()) {
          boxes.push_back(blindspot::sim::ToEigen(o.box()));
        }
        return boxes;
      }());
  auto clearance = [&world](const Vector3d& p) {
    return world.Distance(p, INFINITY);
  };

  OccupancyMapConfig map_config;
  Eigen::AlignedBox3d bounds = blindspot::sim::ToEigen(scenario->bounds());
  bounds.max().z() =
      std::min(bounds.max().z(), scenario->limits().max_altitude());
  map_config.bounds_m = bounds;
  map_config.inflation_radius_m =
      scenario->vehicle_radius() + absl::GetFlag(FLAGS_safety_margin_m);
  map_config.max_range_m = scenario->sensor().range();
  absl::StatusOr<OccupancyMap> map = OccupancyMap::Create(map_config);
  if (!map.ok()) {
    std::fprintf(stderr, "blindspot-plan: %s\n",
                 std::string(map.status().message()).c_str());
    return 2;
  }
  const Vector3d start = blindspot::sim::ToEigen(scenario->start());
  const Vector3d goal = blindspot::sim::ToEigen(scenario->goal());
  map->MoveWindowTo(start, /*force=*/true);
  blindspot::sim::SeedKnownMap(*scenario, bounds, &*map);

  InitialPlannerConfig config;
  config.max_speed_mps = scenario->limits().max_speed();
  config.max_accel_mps2 = scenario->limits().max_accel();
  if (absl::Status s = blindspot::initial::ValidateInitialPlannerConfig(config);
      !s.ok()) {
    std::fprintf(stderr, "blindspot-plan: %s\n",
                 std::string(s.message()).c_str());
    return 2;
  }
  AstarBsplinePlanner planner(config);

  std::printf("scenario   %s: %s\n", scenario->name().c_str(),
              scenario->description().c_str());
  std::printf("start      (%.2f, %.2f, %.2f)  goal (%.2f, %.2f, %.2f)\n",
              start.x(), start.y(), start.z(), goal.x(), goal.y(), goal.z());
  std::printf("limits     %.1f m/s, %.1f m/s^2 per axis; inflation %.2f m\n\n",
              config.max_speed_mps, config.max_accel_mps2,
              map_config.inflation_radius_m);
  std::printf(
      "plan  local goal               astar_exp  lbfgs_it  retime  "
      "duration_s  compute_ms\n");

  PiecewiseTrajectory flown;
  BoundaryState state{start, Vector3d::Zero(), Vector3d::Zero()};
  const double replan_m = absl::GetFlag(FLAGS_replan_distance_m);
  bool arrived = false;
  for (int k = 0; k < absl::GetFlag(FLAGS_max_plans) && !arrived; ++k) {
    map->MoveWindowTo(state.p);
    const auto t0 = std::chrono::steady_clock::now();
    absl::StatusOr<blindspot::initial::InitialPlan> plan =
        planner.Plan(*map, state, goal);
    const double ms = std::chrono::duration<double, std::milli>(
                          std::chrono::steady_clock::now() - t0)
                          .count();
    if (!plan.ok()) {
      std::fprintf(stderr, "blindspot-plan: plan %d failed: %s\n", k,
                   std::string(plan.status().message()).c_str());
      return 1;
    }
    std::printf("%4d  (%6.2f, %6.2f, %5.2f)  %9d  %8d  %6d  %10.2f  %10.3f\n",
                k, plan->local_goal.x(), plan->local_goal.y(),
                plan->local_goal.z(), plan->astar_expansions,
                plan->optimizer_iterations, plan->time_reallocations,
                plan->trajectory.Duration(), ms);
    const auto& traj = plan->trajectory;
    // Fly until replan_m of arc length, or all of it when it ends at the goal.
    double t_cut = traj.Duration();
    if (!plan->reached_final_goal) {
      double s = 0.0;
      const double dt = 0.01;
      for (double t = dt; t <= traj.Duration(); t += dt) {
        s += (traj.Position(t) - traj.Position(t - dt)).norm();
        if (s >= replan_m) {
          t_cut = t;
          break;
        }
      }
    } else {
      arrived = true;
    }
    // Append the whole plan, then cut the total where the next plan starts.
    if (absl::Status st = flown.Append(traj); !st.ok()) {
      std::fprintf(stderr, "blindspot-plan: join failed: %s\n",
                   std::string(st.message()).c_str());
      return 1;
    }
    flown = flown.Truncated(flown.Duration() - traj.Duration() + t_cut);
    state = traj.StateAt(t_cut);
  }
  if (!arrived) {
    std::fprintf(stderr, "blindspot-plan: goal not reached after %d plans\n",
                 absl::GetFlag(FLAGS_max_plans));
    return 1;
  }

  const double print_dt = absl::GetFlag(FLAGS_print_dt_s);
  std::printf(
      "\n   t_s      x_m      y_m      z_m   vx_mps   vy_mps   vz_mps"
      "  speed_mps  clearance_m\n");
  double min_clear = INFINITY;
  Vector3d vmax = Vector3d::Zero(), amax = Vector3d::Zero();
  for (double t = 0.0; t <= flown.Duration() + 1e-9; t += 0.01) {
    min_clear = std::min(min_clear, clearance(flown.Position(t)));
    vmax = vmax.cwiseMax(flown.Velocity(t).cwiseAbs());
    amax = amax.cwiseMax(flown.Acceleration(t).cwiseAbs());
  }
  const int rows = static_cast<int>(std::floor(flown.Duration() / print_dt));
  for (int i = 0; i <= rows + 1; ++i) {
    const double t = std::min(i * print_dt, flown.Duration());
    const Vector3d p = flown.Position(t), v = flown.Velocity(t);
    std::printf(
        "%6.2f  %7.3f  %7.3f  %7.3f  %7.3f  %7.3f  %7.3f  %9.3f  %11.3f\n", t,
        p.x(), p.y(), p.z(), v.x(), v.y(), v.z(), v.norm(), clearance(p));
    if (t >= flown.Duration()) break;
  }
  const Vector3d end = flown.Position(flown.Duration());
  std::printf(
      "\nflight time %.2f s, length %.2f m, end (%.2f, %.2f, %.2f), "
      "%.3f m from the goal\n",
      flown.Duration(),
      blindspot::trajectory::ArcLength(flown, 0, flown.Duration(), 0.02),
      end.x(), end.y(), end.z(), (end - goal).norm());
  std::printf(
      "max |v| per axis (%.2f, %.2f, %.2f) m/s, max |a| per axis "
      "(%.2f, %.2f, %.2f) m/s^2, min clearance to walls %.3f m\n",
      vmax.x(), vmax.y(), vmax.z(), amax.x(), amax.y(), amax.z(), min_clear);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "Plans through a scenario world with the initial planner and prints "
      "the trajectory.\nUsage: blindspot-plan --scenario=FILE");
  absl::ParseCommandLine(argc, argv);
  return Run();
}
