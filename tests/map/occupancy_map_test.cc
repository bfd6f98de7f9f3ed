#include "core/map/occupancy_map.h"
#include <gtest/gtest.h>
#include <map>
#include "tests/map/corridor_scene.h"
namespace bm = blindspot::map;
namespace bmt = blindspot::map::testing;
TEST(Map, Diag) {
  bm::OccupancyMapConfig config;
  bm::OccupancyMap map(config);
  map.MoveWindowTo(bmt::MakeCorridorFrame(0).T_world_camera.translation(), true);
  auto peer = bmt::MakePeerTree(config);
  for (int i = 0; i < 8; ++i) {
    auto f = bmt::MakeCorridorFrame(i);
    bm::DepthImageView v; v.intrinsics = f.intrinsics; v.depth_mm = f.depth_mm.data();
    auto st = map.InsertDepthImage(v, f.T_world_camera);
    ASSERT_TRUE(st.ok());
    printf("rays %d noret %d occ %d free %d\n", st->rays, st->no_return, st->occupied_updates, st->free_updates);
    auto cloud = bmt::ToOctomapCloud(bmt::FrameToCloud(f, 4.0));
    auto o = f.T_world_camera.translation();
    peer->insertPointCloud(cloud, octomap::point3d(o.x(), o.y(), o.z()), 4.0, false, true);
  }
  std::unordered_set<uint64_t> cells;
  bmt::CollectCells(map.octree(), &cells);
  bmt::CollectCells(*peer, &cells);
  std::map<std::pair<int,int>, int> hist;
  for (uint64_t packed : cells) {
    octomap::OcTreeKey key(uint16_t(packed >> 32), uint16_t((packed >> 16) & 0xffff), uint16_t(packed & 0xffff));
    bm::Index3 g(int(key[0]) - 32768, int(key[1]) - 32768, int(key[2]) - 32768);
    auto* node = peer->search(key);
    int ps = node == nullptr ? 0 : (peer->isNodeOccupied(node) ? 2 : 1);
    hist[{int(map.State(g)), ps}]++;
  }
  for (auto& [k, n] : hist) printf("mine %d peer %d: %d\n", k.first, k.second, n);
}
