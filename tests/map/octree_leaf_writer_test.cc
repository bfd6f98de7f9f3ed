// OctreeLeafWriter against OctoMap's own setNodeValue: the same writes give
// the same tree, node for node (its .ot stream, inner nodes and pruned
// blocks included).
#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "core/map/map_internal.h"

namespace blindspot::map {
namespace {

TEST(AssignBitRunTest, SetsTheMaskedBitsOfARunAndKeepsTheRest) {
  std::mt19937_64 rng(9);
  for (int trial = 0; trial < 2000; ++trial) {
    uint64_t words[3] = {rng(), rng(), rng()};
    uint64_t before[3] = {words[0], words[1], words[2]};
    const int count = 1 + static_cast<int>(rng() % 64);
    const int64_t first = static_cast<int64_t>(rng() % (192 - count + 1));
    const uint64_t mask = rng(), value = rng();
    AssignBitRun(words, first, count, mask, value);
    for (int64_t i = 0; i < 192; ++i) {
      const bool old_bit = (before[i >> 6] >> (i & 63)) & 1;
      const bool new_bit = (words[i >> 6] >> (i & 63)) & 1;
      const int64_t k = i - first;
      const bool assigned = k >= 0 && k < count && ((mask >> k) & 1);
      const bool expected = assigned ? ((value >> k) & 1) : old_bit;
      ASSERT_EQ(new_bit, expected)
          << "first " << first << " count " << count << " bit " << i;
    }
  }
}

TEST(ClearBitRunTest, ClearsTheRunAndKeepsTheRest) {
  // Runs of any length, across several words: the scroll clears a row's
  // run of a slab (a cell or a few) and whole rows of a window wider than
  // 64 cells.
  std::mt19937_64 rng(11);
  constexpr int64_t kBits = 320;
  auto check = [](int64_t first, int count, uint64_t seed) {
    std::mt19937_64 fill(seed);
    uint64_t words[kBits / 64], before[kBits / 64];
    for (int w = 0; w < kBits / 64; ++w) words[w] = before[w] = fill();
    ClearBitRun(words, first, count);
    for (int64_t i = 0; i < kBits; ++i) {
      const bool old_bit = (before[i >> 6] >> (i & 63)) & 1;
      const bool new_bit = (words[i >> 6] >> (i & 63)) & 1;
      const bool cleared = i >= first && i < first + count;
      ASSERT_EQ(new_bit, cleared ? false : old_bit)
          << "first " << first << " count " << count << " bit " << i;
    }
  };
  for (const int count : {1, 63, 64, 65, 128, 129, 256}) {
    for (const int64_t first : {0, 1, 63, 64}) check(first, count, rng());
  }
  for (int trial = 0; trial < 2000; ++trial) {
    const int64_t first = static_cast<int64_t>(rng() % kBits);
    const int count = 1 + static_cast<int>(rng() % (kBits - first));
    check(first, count, rng());
  }
  check(100, 0, rng());  // nothing
}

TEST(CountBitsTest, CountsEveryBit) {
  EXPECT_EQ(CountBits(0), 0);
  EXPECT_EQ(CountBits(~uint64_t{0}), 64);
  EXPECT_EQ(CountBits(0x8000000000000001ull), 2);
  std::mt19937_64 rng(5);
  for (int i = 0; i < 1000; ++i) {
    const uint64_t x = rng();
    int expected = 0;
    for (int b = 0; b < 64; ++b) expected += (x >> b) & 1;
    ASSERT_EQ(CountBits(x), expected) << x;
  }
}

std::string Stream(const octomap::OcTree& tree) {
  std::ostringstream out;
  tree.write(out);
  return out.str();
}

// A write (a value) or a deletion (NaN) of one key.
struct Op {
  octomap::OcTreeKey key;
  float value;
};

// Sorted runs through boxes (one straddles the key space's middle, 32768,
// where two keys share only the root), a repeat, a few keys in random
// order and deletions among them.
std::vector<Op> Ops() {
  std::vector<Op> ops;
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> value(-2.5f, 3.0f);
  auto box = [&](int x0, int y0, int z0, int nx, int ny, int nz) {
    for (int z = z0; z < z0 + nz; ++z) {
      for (int y = y0; y < y0 + ny; ++y) {
        for (int x = x0; x < x0 + nx; ++x) {
          ops.push_back({octomap::OcTreeKey(x, y, z), value(rng)});
        }
      }
    }
  };
  box(32760, 32764, 32766, 12, 6, 4);  // across 32768 on every axis
  box(1000, 2000, 3000, 5, 5, 5);
  box(32800, 32800, 32800, 9, 3, 2);       // into the pruned block below
  ops.push_back(ops[17]);                  // a key again, later
  ops.push_back({ops.back().key, 0.25f});  // and at once
  // Deletions of written cells (the pruned block's too), followed by
  // writes of the same cell at once (every other one) and of a neighbour.
  for (size_t i = 0; i < 60; i += 7) {
    const octomap::OcTreeKey k = ops[i].key;
    ops.push_back({k, std::numeric_limits<float>::quiet_NaN()});
    if (i % 2 == 0) ops.push_back({k, 1.0f});
    ops.push_back({octomap::OcTreeKey(k[0] + 1, k[1], k[2]), -0.5f});
  }
  // Written, deleted and written again: the writer must not resume on the
  // deleted leaf.
  const octomap::OcTreeKey again(32770, 32771, 32772);
  ops.push_back({again, 0.7f});
  ops.push_back({again, std::numeric_limits<float>::quiet_NaN()});
  ops.push_back({again, 0.9f});
  for (int x = 32801; x < 32805; ++x) {
    ops.push_back({octomap::OcTreeKey(x, 32803, 32803),
                   std::numeric_limits<float>::quiet_NaN()});
  }
  box(32800, 32802, 32803, 6, 2, 1);
  std::uniform_int_distribution<int> key(32700, 32900);
  for (int i = 0; i < 200; ++i) {
    const octomap::OcTreeKey k(key(rng), key(rng), key(rng));
    const bool erase = i % 9 == 0;
    ops.push_back({k, erase ? std::numeric_limits<float>::quiet_NaN()
                            : value(rng) * 10.0f});  // some beyond the clamp
  }
  box(32760, 32764, 32766, 3, 2, 2);  // back over cells deleted above
  return ops;
}

// The tree both writers start from: some leaves and a pruned 8^3 block.
octomap::OcTree StartTree() {
  octomap::OcTree tree(0.1);
  for (int z = 32800; z < 32808; ++z) {
    for (int y = 32800; y < 32808; ++y) {
      for (int x = 32800; x < 32808; ++x) {
        tree.setNodeValue(octomap::OcTreeKey(x, y, z), 1.5f, true);
      }
    }
  }
  tree.setNodeValue(octomap::OcTreeKey(32770, 32770, 32770), -1.0f, true);
  tree.updateInnerOccupancy();
  tree.prune();
  return tree;
}

TEST(OctreeLeafWriterTest, GivesTheTreeSetNodeValueGives) {
  const std::vector<Op> ops = Ops();
  octomap::OcTree reference = StartTree();
  octomap::OcTree written = StartTree();
  const size_t start_size = reference.size();
  ASSERT_LT(start_size, 8u * 8u * 8u);  // the block is pruned
  OctreeLeafWriter writer(&written);
  int deleted = 0;  // deletions of a cell that was known
  for (const Op& op : ops) {
    if (std::isnan(op.value)) {
      deleted += reference.search(op.key) != nullptr;
      DeleteCell(&reference, op.key);
      DeleteCell(&written, op.key);
      writer.Invalidate();
    } else {
      reference.setNodeValue(op.key, op.value, /*lazy_eval=*/true);
      writer.Set(op.key, op.value);
    }
  }
  EXPECT_GE(deleted, 10);
  EXPECT_GT(reference.size(), start_size);
  EXPECT_EQ(written.size(), reference.size());
  EXPECT_EQ(Stream(written), Stream(reference));  // inner nodes stale alike
  reference.updateInnerOccupancy();
  written.updateInnerOccupancy();
  EXPECT_EQ(Stream(written), Stream(reference));
  // Spot checks of the leaves: clamped values.
  const octomap::OcTreeNode* big = nullptr;
  for (const Op& op : ops) {
    if (!std::isnan(op.value) && op.value > 5.0f) {
      big = written.search(op.key);
      if (big != nullptr) break;
    }
  }
  ASSERT_NE(big, nullptr);
  EXPECT_FLOAT_EQ(big->getLogOdds(), written.getClampingThresMaxLog());
}

// Deleting every cell empties the tree (DeleteCell clears it); the writer,
// invalidated, starts it again.
TEST(OctreeLeafWriterTest, WritesAfterTheTreeWasEmptied) {
  octomap::OcTree reference(0.1), written(0.1);
  OctreeLeafWriter writer(&written);
  std::vector<octomap::OcTreeKey> keys;
  for (int x = 32766; x < 32771; ++x) keys.emplace_back(x, 32768, 32767);
  for (const octomap::OcTreeKey& k : keys) {
    reference.setNodeValue(k, 0.5f, true);
    writer.Set(k, 0.5f);
  }
  for (const octomap::OcTreeKey& k : keys) {
    DeleteCell(&reference, k);
    DeleteCell(&written, k);
    writer.Invalidate();
  }
  ASSERT_EQ(written.getRoot(), nullptr);
  ASSERT_EQ(reference.getRoot(), nullptr);
  for (const octomap::OcTreeKey& k : keys) {
    reference.setNodeValue(k, -1.0f, true);
    writer.Set(k, -1.0f);
  }
  EXPECT_EQ(written.size(), reference.size());
  EXPECT_EQ(Stream(written), Stream(reference));
}

TEST(OctreeLeafWriterTest, StartsAnEmptyTree) {
  octomap::OcTree reference(0.1), written(0.1);
  OctreeLeafWriter writer(&written);
  for (int x = 32765; x < 32772; ++x) {
    const octomap::OcTreeKey k(x, 32768, 32767);
    reference.setNodeValue(k, 0.5f, true);
    writer.Set(k, 0.5f);
  }
  EXPECT_EQ(written.size(), reference.size());
  EXPECT_EQ(Stream(written), Stream(reference));
}

}  // namespace
}  // namespace blindspot::map
