// Map update benchmarks: BM_UpdateMapDepth/320x240 (OccupancyMap::
// InsertDepthImage) and its peer BM_OctomapInsertPointCloud/320x240 (a plain
// octomap::OcTree, insertPointCloud(..., maxrange = 4 m, lazy_eval = false,
// discretize = true)) on the same synthetic corridor frames (see
// tests/map/corridor_scene.h), 0.1 m resolution. Both cycle through the same
// frames so each iteration inserts into an evolving map.
//
// BM_WindowScroll: one 1 m window scroll (see there).
//
// Counters: points per frame; for BM_UpdateMapDepth also agreement_pct, the
// share of cells touched by either map on which both agree after one pass
// over the frames (the target is >= 99 %; tests/map checks it too).
#include <benchmark/benchmark.h>

#include <vector>

#include "core/map/occupancy_map.h"
#include "tests/map/corridor_scene.h"

namespace {

namespace bm = blindspot::map;
namespace bmt = blindspot::map::testing;

constexpr int kNumFrames = 8;
constexpr int kWidth = 320;
constexpr int kHeight = 240;

const std::vector<bmt::CorridorFrame>& Frames() {
  static const auto* frames = [] {
    auto* f = new std::vector<bmt::CorridorFrame>();
    for (int i = 0; i < kNumFrames; ++i) {
      f->push_back(bmt::MakeCorridorFrame(i, kWidth, kHeight));
    }
    return f;
  }();
  return *frames;
}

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

void BM_UpdateMapDepth(benchmark::State& state) {
  const bm::OccupancyMapConfig config;
  const auto& frames = Frames();
  bm::OccupancyMap map = MakeMap(config);
  size_t i = 0;
  for (auto _ : state) {
    const bmt::CorridorFrame& f = frames[i++ % frames.size()];
    auto stats = map.InsertDepthImage(View(f), f.T_world_camera);
    if (!stats.ok()) {
      state.SkipWithError(std::string(stats.status().message()).c_str());
      return;
    }
    benchmark::DoNotOptimize(stats->rays);
  }
  state.counters["points"] = kWidth * kHeight;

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
BENCHMARK(BM_UpdateMapDepth)
    ->Name("BM_UpdateMapDepth/320x240")
    ->Unit(benchmark::kMillisecond);

void BM_OctomapInsertPointCloud(benchmark::State& state) {
  const bm::OccupancyMapConfig config;
  std::vector<octomap::Pointcloud> clouds;
  std::vector<octomap::point3d> origins;
  for (const bmt::CorridorFrame& f : Frames()) {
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
  state.counters["points"] = kWidth * kHeight;
}
BENCHMARK(BM_OctomapInsertPointCloud)
    ->Name("BM_OctomapInsertPointCloud/320x240")
    ->Unit(benchmark::kMillisecond);

// Scrolling the window by 1 m along x (alternately forward and back, so the
// map stays near the inserted frames): write-back of the slab that leaves,
// load of the slab that enters, inflation upkeep. Default 12 x 12 x 4 m
// window, after one pass over the corridor frames.
void BM_WindowScroll(benchmark::State& state) {
  const bm::OccupancyMapConfig config;
  bm::OccupancyMap map = MakeMap(config);
  for (const bmt::CorridorFrame& f : Frames()) {
    (void)map.InsertDepthImage(View(f), f.T_world_camera);
  }
  const Eigen::Vector3d a = map.WindowCenter();
  const Eigen::Vector3d b = a + Eigen::Vector3d(1.0, 0.0, 0.0);
  bool forward = true;
  for (auto _ : state) {
    benchmark::DoNotOptimize(map.MoveWindowTo(forward ? b : a, /*force=*/true));
    forward = !forward;
  }
}
BENCHMARK(BM_WindowScroll)->Unit(benchmark::kMillisecond);

}  // namespace
