// Map update benchmarks: BM_UpdateMapDepth/{160x120,320x240} (OccupancyMap::
// InsertDepthImage, projective integration, the default),
// BM_UpdateMapDepthRaycast/{160x120,320x240} (the ray-cast depth path) and
// their peer BM_OctomapInsertPointCloud/{160x120,320x240} (a plain
// octomap::OcTree, insertPointCloud(..., maxrange = 4 m, lazy_eval = false,
// discretize = true)) on the same synthetic corridor frames (see
// tests/map/corridor_scene.h), 0.1 m resolution. Both cycle through the same
// frames so each iteration inserts into an evolving map.
//
// BM_WindowScroll: one 1 m window scroll (see there).
//
// Counters: points per frame; for BM_UpdateMapDepthRaycast also
// agreement_pct, the share of cells touched by either map on which both
// agree after one pass over the frames (the target is >= 99 %; tests/map
// checks it too); for BM_UpdateMapDepth frustum_cells per frame.
#include <benchmark/benchmark.h>

#include <map>
#include <utility>
#include <vector>

#include "core/map/occupancy_map.h"
#include "tests/map/corridor_scene.h"

namespace {

namespace bm = blindspot::map;
namespace bmt = blindspot::map::testing;

constexpr int kNumFrames = 8;

// The frames of one size, made once.
const std::vector<bmt::CorridorFrame>& Frames(int width, int height) {
  static std::map<std::pair<int, int>, std::vector<bmt::CorridorFrame>>*
      frames =
          new std::map<std::pair<int, int>, std::vector<bmt::CorridorFrame>>();
  std::vector<bmt::CorridorFrame>& f = (*frames)[{width, height}];
  if (f.empty()) {
    for (int i = 0; i < kNumFrames; ++i) {
      f.push_back(bmt::MakeCorridorFrame(i, width, height));
    }
  }
  return f;
}
const std::vector<bmt::CorridorFrame>& Frames() { return Frames(320, 240); }

bm::OccupancyMap MakeMap(const bm::OccupancyMapConfig& config) {
  bm::OccupancyMap map(config);
  map.MoveWindowTo(Frames()[0].T_world_camera.translation(), /*force=*/true);
  return map;
}

bm::DepthImageView View(const bmt::CorridorFrame& f) {
  bm::DepthImageView view;
  view.intrinsics = f.intrinsics;
  view.depth_mm = f.depth_mm.data();
  return view;
}

// InsertDepthImage with `integration` on the frames of one size, cycling
// through them (an evolving map, as in flight). Counters: points, and for
// the ray-cast path agreement_pct with OctoMap after one pass; for the
// projective path frustum_cells per frame.
void UpdateMapDepth(benchmark::State& state, bm::DepthIntegration integration,
                    int width, int height) {
  bm::OccupancyMapConfig config;
  config.depth_integration = integration;
  const auto& frames = Frames(width, height);
  bm::OccupancyMap map = MakeMap(config);
  size_t i = 0;
  int64_t frustum_cells = 0;
  for (auto _ : state) {
    const bmt::CorridorFrame& f = frames[i++ % frames.size()];
    auto stats = map.InsertDepthImage(View(f), f.T_world_camera);
    if (!stats.ok()) {
      state.SkipWithError(std::string(stats.status().message()).c_str());
      return;
    }
    frustum_cells += stats->frustum_cells;
    benchmark::DoNotOptimize(stats->rays);
  }
  state.counters["points"] = width * height;
  if (integration == bm::DepthIntegration::kProjective) {
    state.counters["frustum_cells"] =
        static_cast<double>(frustum_cells) / static_cast<double>(i);
    return;
  }
  // Agreement with OctoMap after one pass over the frames (not timed).
  bm::OccupancyMap fresh = MakeMap(config);
  auto peer = bmt::MakePeerTree(config);
  for (const bmt::CorridorFrame& f : frames) {
    (void)fresh.InsertDepthImage(View(f), f.T_world_camera);
    const auto cloud =
        bmt::ToOctomapCloud(bmt::FrameToCloud(f, config.max_range_m));
    const Eigen::Vector3d o = f.T_world_camera.translation();
    peer->insertPointCloud(cloud, octomap::point3d(o.x(), o.y(), o.z()),
                           config.max_range_m, /*lazy_eval=*/false,
                           /*discretize=*/true);
  }
  state.counters["agreement_pct"] =
      bmt::CompareWithPeer(fresh, *peer).percent();
}
BENCHMARK_CAPTURE(UpdateMapDepth, projective_160x120,
                  bm::DepthIntegration::kProjective, 160, 120)
    ->Name("BM_UpdateMapDepth/160x120")
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(UpdateMapDepth, projective_320x240,
                  bm::DepthIntegration::kProjective, 320, 240)
    ->Name("BM_UpdateMapDepth/320x240")
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(UpdateMapDepth, raycast_160x120,
                  bm::DepthIntegration::kRaycast, 160, 120)
    ->Name("BM_UpdateMapDepthRaycast/160x120")
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(UpdateMapDepth, raycast_320x240,
                  bm::DepthIntegration::kRaycast, 320, 240)
    ->Name("BM_UpdateMapDepthRaycast/320x240")
    ->Unit(benchmark::kMillisecond);

// OctoMap's insertPointCloud on the same frames as points.
void OctomapInsertPointCloud(benchmark::State& state, int width, int height) {
  const bm::OccupancyMapConfig config;
  std::vector<octomap::Pointcloud> clouds;
  std::vector<octomap::point3d> origins;
  for (const bmt::CorridorFrame& f : Frames(width, height)) {
    clouds.push_back(
        bmt::ToOctomapCloud(bmt::FrameToCloud(f, config.max_range_m)));
    const Eigen::Vector3d o = f.T_world_camera.translation();
    origins.emplace_back(o.x(), o.y(), o.z());
  }
  auto tree = bmt::MakePeerTree(config);
  size_t i = 0;
  for (auto _ : state) {
    const size_t k = i++ % clouds.size();
    tree->insertPointCloud(clouds[k], origins[k], config.max_range_m,
                           /*lazy_eval=*/false, /*discretize=*/true);
  }
  state.counters["points"] = width * height;
}
BENCHMARK_CAPTURE(OctomapInsertPointCloud, 160x120, 160, 120)
    ->Name("BM_OctomapInsertPointCloud/160x120")
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(OctomapInsertPointCloud, 320x240, 320, 240)
    ->Name("BM_OctomapInsertPointCloud/320x240")
    ->Unit(benchmark::kMillisecond);

// Scrolling the window by `step_m` (alternately forward and back, so the
// map stays near the inserted frames): write-back of the slab that leaves,
// load of the slab that enters, inflation upkeep. Default 12 x 12 x 4 m
// window, after one pass over the corridor frames.
void WindowScroll(benchmark::State& state, const Eigen::Vector3d& step_m) {
  const bm::OccupancyMapConfig config;
  bm::OccupancyMap map = MakeMap(config);
  for (const bmt::CorridorFrame& f : Frames()) {
    (void)map.InsertDepthImage(View(f), f.T_world_camera);
  }
  // From a cell centre, so that a step of one cell moves the window by
  // exactly one (the window's centre lies on a cell boundary).
  const Eigen::Vector3d a =
      map.WindowCenter() + Eigen::Vector3d::Constant(0.5 * config.resolution_m);
  const Eigen::Vector3d b = a + step_m;
  bool forward = true;
  for (auto _ : state) {
    benchmark::DoNotOptimize(map.MoveWindowTo(forward ? b : a, /*force=*/true));
    forward = !forward;
  }
}
// 1 m along x.
void BM_WindowScroll(benchmark::State& state) {
  WindowScroll(state, Eigen::Vector3d(1.0, 0.0, 0.0));
}
BENCHMARK(BM_WindowScroll)->Unit(benchmark::kMillisecond);
// One cell along x and along y: the same 4,800 cells, but x is the
// window's fastest axis, so a slab across it is one cell in each of its
// 4,800 rows, and along y 40 runs of 120 cells. The per-row work is the
// x slab's cost (docs/BENCHMARKS.md).
BENCHMARK_CAPTURE(WindowScroll, x_1cell, Eigen::Vector3d(0.1, 0.0, 0.0))
    ->Name("BM_WindowScroll1Cell/x")
    ->Unit(benchmark::kMicrosecond);
BENCHMARK_CAPTURE(WindowScroll, y_1cell, Eigen::Vector3d(0.0, 0.1, 0.0))
    ->Name("BM_WindowScroll1Cell/y")
    ->Unit(benchmark::kMicrosecond);

}  // namespace
