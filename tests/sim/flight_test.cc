// Closed-loop flights of the shipped scenarios (a few trials each; the full
// 10-trial runs are scripts/run_experiments.sh).
#include "core/sim/flight.h"

#include <gtest/gtest.h>

#include <cctype>
#include <string>

#include "core/sim/report.h"
#include "core/sim/scenario.h"

namespace blindspot::sim {
namespace {

using session::PlannerMode;

const std::string kScenarios =
    std::string(BLINDSPOT_SOURCE_DIR) + "/scenarios/";

struct Loaded {
  v1::Scenario scenario;
  std::unique_ptr<World> world;
};

Loaded Load(const std::string& relative) {
  const std::string path = kScenarios + relative;
  auto s = LoadScenarioFile(path);
  EXPECT_TRUE(s.ok()) << s.status();
  if (!s.ok()) return {v1::Scenario{}, nullptr};
  auto w = World::FromScenario(
      *s, kScenarios + relative.substr(0, relative.rfind('/')));
  EXPECT_TRUE(w.ok()) << w.status();
  if (!w.ok()) return {*s, nullptr};
  return {*s, std::make_unique<World>(*std::move(w))};
}

// The planner tests below fly the guided initial planner on the IDEAL loop
// with the sensor they were written for (depth noise 0.01 m, no range
// term): they pin what that planner does on a vehicle that follows it
// exactly, on fixed frames. How
// the planners fare on the REALISTIC loop and sensor (the scenarios'
// default) is measured by scripts/run_experiments.sh (docs/RESULTS.md),
// not asserted here.
TrialMetrics Fly(const Loaded& l, PlannerMode mode, int seed,
                 bool ideal = true) {
  if (!l.world) {
    ADD_FAILURE() << "no world";
    return TrialMetrics{};
  }
  v1::Scenario scenario = l.scenario;
  if (ideal) {
    scenario.mutable_sensor()->set_depth_noise_std(0.01);
    scenario.mutable_sensor()->set_depth_noise_quadratic(0.0);
  }
  FlightOptions o;
  o.mode = mode;
  o.record_trace = false;
  o.ideal_loop = ideal;
  o.initial_planner = session::InitialPlannerKind::kGuided;
  auto r = FlyTrial(scenario, *l.world, o, seed);
  EXPECT_TRUE(r.ok()) << r.status();
  return r.ok() ? r->metrics : TrialMetrics{};
}

// Everything but the measured compute times, which are wall-clock.
std::string Deterministic(v1::Report report) {
  for (auto& t : *report.mutable_trials()) {
    t.clear_replan_time_ms_mean();
    t.clear_replan_time_ms_std();
  }
  report.mutable_summary()->clear_art_ms();
  report.mutable_summary()->clear_srt_ms();
  return *ReportToJson(report);
}

// Both loops are deterministic with the fixed plan latency.
TEST(FlightTest, SameScenarioPlannerAndSeedGiveTheSameReport) {
  Loaded l = Load("partial/route_3.json");
  for (bool ideal : {false, true}) {
    std::vector<std::string> runs;
    for (int rep = 0; rep < 2; ++rep) {
      std::vector<TrialMetrics> trials = {
          Fly(l, PlannerMode::kFramework, 3, ideal)};
      runs.push_back(
          Deterministic(BuildReport("route_3", "framework", trials)));
    }
    EXPECT_EQ(runs[0], runs[1]) << (ideal ? "IDEAL" : "REALISTIC");
    // A different seed flies a different trial (jitter and noise).
    std::vector<TrialMetrics> other = {
        Fly(l, PlannerMode::kFramework, 4, ideal)};
    EXPECT_NE(runs[0],
              Deterministic(BuildReport("route_3", "framework", other)));
  }
}

// The REALISTIC loop tracks with an error; the IDEAL one has none.
TEST(FlightTest, TheRealisticLoopTracksWithAnErrorTheIdealOneWithout) {
  Loaded l = Load("partial/route_3.json");
  const TrialMetrics real = Fly(l, PlannerMode::kOptimistic, 1, false);
  const TrialMetrics ideal = Fly(l, PlannerMode::kOptimistic, 1, true);
  EXPECT_EQ(ideal.tracking_error_max_m, 0.0);
  EXPECT_EQ(ideal.tracking_error_mean_m, 0.0);
  EXPECT_GT(real.tracking_error_mean_m, 0.0);
  EXPECT_GE(real.tracking_error_max_m, real.tracking_error_mean_m);
  // A 4 rad/s, 0.9-damped tracker on a 5 m/s, 4 m/s^2 route: centimetres,
  // not metres.
  EXPECT_LT(real.tracking_error_mean_m, 0.3);
}

struct ShippedCase {
  std::string file;
  bool expect_partial;  // else full
};

class ShippedScenarioTest : public ::testing::TestWithParam<ShippedCase> {};

TEST_P(ShippedScenarioTest, FrameworkSucceedsAndTheIntendedClassFires) {
  Loaded l = Load(GetParam().file);
  for (int seed : {1, 2}) {
    TrialMetrics m = Fly(l, PlannerMode::kFramework, seed);
    EXPECT_EQ(m.outcome, Outcome::kSuccess)
        << GetParam().file << " seed " << seed << ": " << OutcomeName(m.outcome)
        << " (" << m.detail << ")";
    if (GetParam().expect_partial) {
      EXPECT_GE(m.partial_occlusions, 1) << GetParam().file << " seed " << seed;
    } else {
      EXPECT_GE(m.full_occlusions, 1) << GetParam().file << " seed " << seed;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(
    Shipped, ShippedScenarioTest,
    ::testing::Values(ShippedCase{"partial/route_1.json", true},
                      ShippedCase{"partial/route_2.json", true},
                      ShippedCase{"partial/route_4.json", true},
                      ShippedCase{"partial/route_5.json", true},
                      ShippedCase{"partial/route_3.json", true},
                      ShippedCase{"partial/route_6.json", true},
                      ShippedCase{"partial/route_7.json", true},
                      ShippedCase{"full/a.json", false},
                      ShippedCase{"full/b.json", false},
                      ShippedCase{"full/c.json", false}),
    [](const auto& info) {
      std::string name = info.param.file;
      for (char& c : name) {
        if (!isalnum(static_cast<unsigned char>(c))) c = '_';
      }
      return name;
    });

// The world built for the optimistic mode to fail (the blocking box comes
// into view closer than the braking distance). The framework must not fail
// there. The optimistic mode has so far not failed there either (see the
// issue notes and docs/RESULTS.md): that half is reported, not asserted.
TEST(FlightTest, FrameworkSurvivesTheAmbush) {
  Loaded l = Load("stress/ambush.json");
  for (int seed : {1, 2}) {
    TrialMetrics m = Fly(l, PlannerMode::kFramework, seed);
    EXPECT_EQ(m.outcome, Outcome::kSuccess)
        << "seed " << seed << ": " << OutcomeName(m.outcome) << " (" << m.detail
        << ")";
  }
}

// The scenario's own (REALISTIC) loop on the guided initial planner, without
// a trace.
FlightOptions GuidedOnTheScenariosLoop(PlannerMode mode) {
  FlightOptions o;
  o.mode = mode;
  o.record_trace = false;
  o.initial_planner = session::InitialPlannerKind::kGuided;
  return o;
}

// --known_world: with the world's truth in the map before the flight nothing
// is hidden, so the framework never classifies an occlusion; without it the
// same trial does (full_b's wall hides what lies behind it).
TEST(FlightTest, WithTheWorldKnownNoOcclusionIsClassified) {
  Loaded l = Load("full/b.json");
  ASSERT_NE(l.world, nullptr);
  FlightOptions o = GuidedOnTheScenariosLoop(PlannerMode::kFramework);
  auto hidden = FlyTrial(l.scenario, *l.world, o, 1);
  ASSERT_TRUE(hidden.ok()) << hidden.status();
  EXPECT_GT(
      hidden->metrics.partial_occlusions + hidden->metrics.full_occlusions, 0);
  o.known_world = true;
  auto known = FlyTrial(l.scenario, *l.world, o, 1);
  ASSERT_TRUE(known.ok()) << known.status();
  EXPECT_EQ(known->metrics.outcome, Outcome::kSuccess) << known->metrics.detail;
  EXPECT_EQ(known->metrics.partial_occlusions, 0);
  EXPECT_EQ(known->metrics.full_occlusions, 0);
  EXPECT_EQ(known->metrics.switches, 0);
}

// full_a's 12 m wall, known whole, is as wide as the planner's window: the
// way round it lies outside the window, and the planner heads for the
// window's border (window_exit) instead of stopping at the wall.
TEST(FlightTest, AKnownWallAsWideAsTheWindowIsFlownRound) {
  Loaded l = Load("full/a.json");
  ASSERT_NE(l.world, nullptr);
  FlightOptions o = GuidedOnTheScenariosLoop(PlannerMode::kOptimistic);
  o.known_world = true;
  auto r = FlyTrial(l.scenario, *l.world, o, 1);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->metrics.outcome, Outcome::kSuccess) << r->metrics.detail;
}

// The real-map routes (data/maps/fr_079.bt): a missing map fails
// loudly (World::FromScenario returns NotFound naming the file).
TEST(FlightTest, FrameworkFliesTheRealCorridorRoutes) {
  for (const char* file : {"real/corridor.json", "real/corridor_door.json"}) {
    Loaded l = Load(file);
    ASSERT_NE(l.world, nullptr) << file;
    ASSERT_TRUE(l.world->has_voxels()) << file;
    TrialMetrics m = Fly(l, PlannerMode::kFramework, 1);
    EXPECT_EQ(m.outcome, Outcome::kSuccess)
        << file << ": " << OutcomeName(m.outcome) << " (" << m.detail << ")";
  }
}

}  // namespace
}  // namespace blindspot::sim
