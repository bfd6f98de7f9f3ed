// The two depth paths judged against the world (issue 16, "Quality, judged
// against the truth"): recorded flights of shipped scenarios (box worlds)
// and of the real-map corridor are replayed through a session's UpdateMap
// once with map.depth_integration RAYCAST and once PROJECTIVE, and each map
// is compared with the world's geometry (core/sim/map_truth.h). Asserted:
// no unambiguous world-occupied cell FREE in the projective map (the target
// says "either map"; the ray-cast map has one on full/a, printed), and the
// projective map finds at least 99% of the ray-cast map's occupied cells.
// Printed: the share of the ray-cast map's unambiguous free cells the
// projective map frees (the target, 98%, is not met everywhere yet).
#include "core/sim/map_truth.h"

#include <gtest/gtest.h>

#include <iostream>
#include <string>

#include "client/load/recorded_flight.h"
#include "convert/convert.h"
#include "core/session/vehicle_session.h"
#include "core/sim/scenario.h"
#include "core/sim/world.h"

namespace blindspot {
namespace {

struct Replayed {
  sim::MapTruth truth;
  int64_t frustum_cells = 0;
};

// Replays every frame of `flight` through a fresh session whose map fuses
// depth images with `integration`.
Replayed Replay(const load::RecordedFlight& flight, const sim::World& world,
                map::DepthIntegration integration) {
  absl::StatusOr<session::SessionConfig> config =
      convert::ToSessionConfig(flight.config, session::SessionConfig{});
  EXPECT_TRUE(config.ok()) << config.status();
  config->map.depth_integration = integration;
  auto session = session::VehicleSession::Create(*config);
  EXPECT_TRUE(session.ok()) << session.status();
  Replayed out;
  for (const load::RecordedFrame& f : flight.frames) {
    convert::OwnedSensorFrame frame;
    EXPECT_TRUE(
        convert::ToSensorFrame(f.image, convert::FrameLimits{}, &frame).ok());
    auto result = (*session)->UpdateMap(frame.frame(), f.t_s);
    EXPECT_TRUE(result.ok()) << result.status();
    if (result.ok()) out.frustum_cells += result->stats.frustum_cells;
  }
  // The window's per-cell caches agree with the cells after a flight.
  EXPECT_TRUE((*session)->map().VerifyWindowCaches().ok());
  out.truth = sim::CompareMapWithWorld(&(*session)->mutable_map(), world);
  return out;
}

struct Case {
  const char* scenario;
};

class MapTruthTest : public ::testing::TestWithParam<Case> {};

TEST_P(MapTruthTest, ProjectiveMatchesTheWorldAsWellAsRayCasting) {
  const std::string path =
      std::string(BLINDSPOT_SOURCE_DIR) + "/scenarios/" + GetParam().scenario;
  absl::StatusOr<sim::v1::Scenario> scenario = sim::LoadScenarioFile(path);
  ASSERT_TRUE(scenario.ok()) << scenario.status();
  const std::string dir = path.substr(0, path.rfind('/'));
  absl::StatusOr<sim::World> world = sim::World::FromScenario(*scenario, dir);
  ASSERT_TRUE(world.ok()) << world.status();
  load::RecordOptions options;
  options.max_flight_s = 8.0;  // bounded test time; the map is what counts
  absl::StatusOr<load::RecordedFlight> flight =
      load::RecordFlight(*scenario, *world, options, /*seed=*/1);
  ASSERT_TRUE(flight.ok()) << flight.status();
  ASSERT_GT(flight->frames.size(), 10u);

  const Replayed ray = Replay(*flight, *world, map::DepthIntegration::kRaycast);
  const Replayed proj =
      Replay(*flight, *world, map::DepthIntegration::kProjective);
  const char* name = GetParam().scenario;
  const double free_ratio =
      static_cast<double>(proj.truth.unambiguous_free_free) /
      static_cast<double>(ray.truth.unambiguous_free_free);
  std::cout << name << " RAYCAST: " << ray.truth.DebugString() << "\n"
            << name << " PROJECTIVE: " << proj.truth.DebugString() << "\n"
            << name
            << " projective / ray-cast unambiguous free cells: " << free_ratio
            << "\n";
  EXPECT_GT(proj.frustum_cells, 0);
  // Something was mapped, or the comparison below would be empty.
  ASSERT_GT(ray.truth.unambiguous_free_free, 1000);
  ASSERT_GT(ray.truth.OccupiedFound(), 100);
  // The ray-cast path is the reference, not held to this: its rays end at
  // noisy endpoints and can cross an obstacle's inside (1 cell on full/a,
  // printed above).
  EXPECT_EQ(proj.truth.unambiguous_occupied_free, 0);
  // The free-cell ratio (target: >= 0.98) is printed, not asserted: it is
  // 0.977-1.008 on these box-world flights and about 0.91 on the real-map
  // corridor, so the target is open (issue 16; docs/ALGORITHM-NOTES.md,
  // "Projective depth integration", for the measured cause).
  EXPECT_GT(free_ratio, 0.0);
  EXPECT_GE(proj.truth.OccupiedFound(), 0.99 * ray.truth.OccupiedFound());
}

INSTANTIATE_TEST_SUITE_P(Flights, MapTruthTest,
                         ::testing::Values(Case{"partial/route_1.json"},
                                           Case{"partial/route_4.json"},
                                           Case{"full/a.json"},
                                           Case{"real/corridor.json"}),
                         [](const ::testing::TestParamInfo<Case>& info) {
                           std::string name = info.param.scenario;
                           name = name.substr(0, name.find('.'));
                           for (char& c : name) {
                             if (c == '/') c = '_';
                           }
                           return name;
                         });

}  // namespace
}  // namespace blindspot
