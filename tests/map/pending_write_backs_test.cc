#include "core/map/pending_write_backs.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <utility>
#include <vector>

namespace blindspot::map {
namespace {

using Index3 = PendingWriteBacks::Index3;

// Appends the cells of [lo, hi) in (z, y, x) order whose flat index in the
// box is a multiple of `every`, with value = x + 10 y + 100 z.
std::vector<Index3> AppendBox(PendingWriteBacks* p, const Index3& lo,
                              const Index3& hi, int every) {
  std::vector<Index3> cells;
  p->BeginRun(lo, hi);
  int k = 0;
  for (int z = lo.z(); z < hi.z(); ++z) {
    for (int y = lo.y(); y < hi.y(); ++y) {
      for (int x = lo.x(); x < hi.x(); ++x, ++k) {
        if (k % every != 0) continue;
        p->Append(Index3(x, y, z), float(x + 10 * y + 100 * z));
        cells.emplace_back(x, y, z);
      }
    }
  }
  p->EndRun();
  return cells;
}

TEST(PendingWriteBacksTest, FindsEveryAppendedCellAndNoOther) {
  PendingWriteBacks p;
  EXPECT_TRUE(p.empty());
  EXPECT_EQ(p.Find(Index3(0, 0, 0)), nullptr);
  // Negative indices too: the keys are offset as the octree's.
  const std::vector<Index3> a =
      AppendBox(&p, Index3(-3, -2, -1), Index3(0, 2, 1), 2);
  const std::vector<Index3> b =
      AppendBox(&p, Index3(0, -2, -1), Index3(4, 2, 1), 3);
  EXPECT_EQ(p.size(), a.size() + b.size());
  for (const std::vector<Index3>* cells : {&a, &b}) {
    for (const Index3& g : *cells) {
      const float* v = p.Find(g);
      ASSERT_NE(v, nullptr) << g.transpose();
      EXPECT_EQ(*v, float(g.x() + 10 * g.y() + 100 * g.z()));
    }
  }
  // A cell of a run's box that was not appended, and one outside both.
  EXPECT_EQ(p.Find(Index3(-2, -2, -1)), nullptr);
  EXPECT_EQ(p.Find(Index3(9, 0, 0)), nullptr);
}

TEST(PendingWriteBacksTest, TakeRemovesOnce) {
  PendingWriteBacks p;
  AppendBox(&p, Index3(0, 0, 0), Index3(4, 4, 4), 1);
  float value = 0.0f;
  ASSERT_TRUE(p.Take(Index3(1, 2, 3), &value));
  EXPECT_EQ(value, 321.0f);
  EXPECT_FALSE(p.Take(Index3(1, 2, 3), &value));
  EXPECT_EQ(p.Find(Index3(1, 2, 3)), nullptr);
  EXPECT_EQ(p.size(), 63u);
}

TEST(PendingWriteBacksTest, TakeInBoxTakesExactlyTheBoxsCells) {
  PendingWriteBacks p;
  AppendBox(&p, Index3(0, 0, 0), Index3(4, 4, 2), 1);
  AppendBox(&p, Index3(4, 0, 0), Index3(8, 4, 2), 1);
  std::vector<std::pair<Index3, float>> taken;
  p.TakeInBox(Index3(3, 1, 1), Index3(5, 3, 2),
              [&](const Index3& g, float v) { taken.emplace_back(g, v); });
  ASSERT_EQ(taken.size(), 4u);  // x 3..4, y 1..2, z 1
  for (const auto& [g, v] : taken) {
    EXPECT_TRUE(g.x() >= 3 && g.x() < 5 && g.y() >= 1 && g.y() < 3 &&
                g.z() == 1)
        << g.transpose();
    EXPECT_EQ(v, float(g.x() + 10 * g.y() + 100 * g.z()));
    EXPECT_EQ(p.Find(g), nullptr);
  }
  EXPECT_EQ(p.size(), 64u - 4u);
  EXPECT_NE(p.Find(Index3(2, 1, 1)), nullptr);
}

TEST(PendingWriteBacksTest, TakeOldestIsAppendOrderAndSkipsTakenCells) {
  PendingWriteBacks p;
  const std::vector<Index3> a =
      AppendBox(&p, Index3(0, 0, 0), Index3(3, 1, 1), 1);
  const std::vector<Index3> b =
      AppendBox(&p, Index3(0, 5, 0), Index3(3, 6, 1), 1);
  float value;
  ASSERT_TRUE(p.Take(a[1], &value));
  std::vector<Index3> order;
  auto collect = [&](const Index3& g, float) { order.push_back(g); };
  EXPECT_EQ(p.TakeOldest(3, collect), 3u);
  EXPECT_EQ(p.TakeOldest(100, collect), 2u);
  EXPECT_EQ(p.TakeOldest(100, collect), 0u);
  const std::vector<Index3> expected = {a[0], a[2], b[0], b[1], b[2]};
  EXPECT_EQ(order, expected);
  EXPECT_TRUE(p.empty());
  // The queue is usable again after it emptied (buffers reused).
  AppendBox(&p, Index3(0, 0, 0), Index3(2, 1, 1), 1);
  EXPECT_EQ(p.size(), 2u);
  EXPECT_NE(p.Find(Index3(1, 0, 0)), nullptr);
}

TEST(PendingWriteBacksTest, KeepsUnknownMarkers) {
  PendingWriteBacks p;
  p.BeginRun(Index3(0, 0, 0), Index3(1, 1, 1));
  p.Append(Index3(0, 0, 0), std::numeric_limits<float>::quiet_NaN());
  p.EndRun();
  const float* v = p.Find(Index3(0, 0, 0));
  ASSERT_NE(v, nullptr);
  EXPECT_TRUE(std::isnan(*v));
}

TEST(PendingWriteBacksTest, AnEmptyRunLeavesNothing) {
  PendingWriteBacks p;
  p.BeginRun(Index3(0, 0, 0), Index3(5, 5, 5));
  p.EndRun();
  EXPECT_TRUE(p.empty());
  EXPECT_EQ(p.TakeOldest(10, [](const Index3&, float) {}), 0u);
}

}  // namespace
}  // namespace blindspot::map
