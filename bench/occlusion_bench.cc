// Benchmarks of the occlusion framework's stages (issue: "The
// occlusion-aware framework"), on the large-wall world: a 6 m wall across
// the line to the goal, the space in front of it known, everything behind
// unknown, so detection takes its longest path (the full branch) and
// candidates are generated and evaluated for FULL occlusion.
#include <benchmark/benchmark.h>

#include "core/occlusion/candidates.h"
#include "core/occlusion/detection.h"
#include "core/session/vehicle_session.h"
#include "tests/session/wall_world.h"

namespace {

using Eigen::AlignedBox3d;
using Eigen::Vector3d;
using namespace blindspot;

struct WallScene {
  std::unique_ptr<session::VehicleSession> session;
  session::VehicleState state;
  const Vector3d goal{8, 0, 1};

  WallScene() {
    session = std::move(*session::VehicleSession::Create(
        testing::WallWorldConfig(session::PlannerMode::kFramework)));
    testing::SeedWallWorld(&session->mutable_map());
    state.p = Vector3d(0, 0, 1);
    auto plan = session->PlanInitial(state, goal);
    if (!plan.ok()) std::abort();
  }
  const trajectory::PiecewiseTrajectory& active() const {
    return *session->active_trajectory();
  }
};

void BM_ClassifyOcclusion(benchmark::State& st) {
  WallScene scene;
  const occlusion::OcclusionConfig& config = scene.session->config().occlusion;
  int full = 0;
  for (auto _ : st) {
    occlusion::OcclusionResult r =
        occlusion::ClassifyOcclusion(scene.session->map(), scene.active(), 0.0,
                                     scene.state.p, scene.goal, config);
    full += r.occlusion_class == occlusion::OcclusionClass::kFull;
    benchmark::DoNotOptimize(r);
  }
  st.counters["full_fraction"] = static_cast<double>(full) / st.iterations();
}
BENCHMARK(BM_ClassifyOcclusion)->Unit(benchmark::kMicrosecond);

void BM_GenerateCandidates(benchmark::State& st) {
  WallScene scene;
  const occlusion::OcclusionConfig& config = scene.session->config().occlusion;
  const occlusion::OcclusionResult det =
      occlusion::ClassifyOcclusion(scene.session->map(), scene.active(), 0.0,
                                   scene.state.p, scene.goal, config);
  int count = 0;
  for (auto _ : st) {
    auto set =
        occlusion::GenerateCandidates(scene.session->map(), scene.active(), det,
                                      scene.goal, std::nullopt, config);
    if (set.ok()) count = static_cast<int>(set->candidates.size());
    benchmark::DoNotOptimize(set);
  }
  st.counters["candidates"] = count;
}
BENCHMARK(BM_GenerateCandidates)->Unit(benchmark::kMicrosecond);

void BM_EvaluateCandidates(benchmark::State& st) {
  WallScene scene;
  const occlusion::OcclusionConfig& config = scene.session->config().occlusion;
  const occlusion::OcclusionResult det =
      occlusion::ClassifyOcclusion(scene.session->map(), scene.active(), 0.0,
                                   scene.state.p, scene.goal, config);
  auto set =
      occlusion::GenerateCandidates(scene.session->map(), scene.active(), det,
                                    scene.goal, std::nullopt, config);
  if (!set.ok()) {
    st.SkipWithError(std::string(set.status().message()).c_str());
    return;
  }
  occlusion::CandidateSet copy;
  for (auto _ : st) {
    copy = *set;  // fresh states each time
    occlusion::EvaluateCandidates(scene.session->map(), scene.state.p, config,
                                  &copy);
    benchmark::DoNotOptimize(copy);
  }
  st.counters["candidates"] = static_cast<double>(copy.candidates.size());
  st.counters["primary"] =
      copy.num_in_state(occlusion::CandidateState::kPrimary);
}
BENCHMARK(BM_EvaluateCandidates)->Unit(benchmark::kMicrosecond);

// One full cycle without a map update: the live set is evaluated and the
// switching decision taken (keep), which is the steady state between
// detections; detection runs when no set is live.
void BM_Step(benchmark::State& st) {
  WallScene scene;
  session::VehicleState state = scene.state;
  for (auto _ : st) {
    auto r = scene.session->Step(nullptr, state);
    if (!r.ok()) {
      st.SkipWithError(std::string(r.status().message()).c_str());
      return;
    }
    benchmark::DoNotOptimize(r);
  }
  st.counters["candidates_live"] = scene.session->candidates().has_value();
}
BENCHMARK(BM_Step)->Unit(benchmark::kMicrosecond);

}  // namespace
