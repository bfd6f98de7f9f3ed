// Internal to core/map: the grid helpers and OccupancyMapImpl, the mutating
// algorithms on the window and the octree. The per-cell updates every path
// shares (fusion, inflation counters, write-back, the far-endpoint probe)
// are inline here; the rest is defined by concern in ray_casting.cc (ray
// casting), projective_integration.cc (projective depth integration) and
// window_sync.cc (loading, write-back, scrolling, SetRegion, resampling),
// with occupancy_map.cc as the facade. Not part of the library's
// interface: include occupancy_map.h.
#ifndef BLINDSPOT_CORE_MAP_MAP_INTERNAL_H_
#define BLINDSPOT_CORE_MAP_MAP_INTERNAL_H_

#include <octomap/OcTree.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <optional>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "core/map/local_window.h"
#include "core/map/occupancy_map.h"

namespace blindspot::map {

// OctoMap's 16-level keys: key = global index + tree_max_val (2^15).
constexpr int kTreeDepth = 16;  // OctoMap's maximum depth: leaves are cells
constexpr int kOctreeKeyOffset = 1 << 15;
constexpr int kMinIndex = -kOctreeKeyOffset;
constexpr int kMaxIndex = kOctreeKeyOffset - 1;
// Indices are clamped to this before the int cast (avoids UB for far
// points; anything beyond kMaxIndex is off the octree anyway).
constexpr double kIndexClamp = 1 << 30;
// Tolerance, in cells, when rounding metric sizes to whole cells and when
// testing leaf/cell overlaps while resampling .bt leaves.
constexpr double kCellRoundingTolerance = 1e-6;
// Inflation counters are uint16: the sphere of this radius (in cells) has
// about 58,000 cells, below 65,535.
constexpr int kMaxInflationRadiusCells = 24;
// Upper bound on window cells (12 bytes each): 2^27 cells = 1.6 GB.
constexpr int64_t kMaxWindowCells = int64_t{1} << 27;
// A no-return depth pixel is cast as a return at this multiple of
// max_range_m along its pixel ray, i.e. beyond range: free space up to
// max_range_m and no hit.
constexpr double kNoReturnDepthFactor = 2.0;
constexpr double kMillimetresPerMetre = 1000.0;

// Per-scan bit sets over the window's cells by marks index (MarkIndex):
// LocalWindow::seen_bits_ (the cell got its hit or its miss in this scan)
// and endpoint_bits_ (an endpoint of this scan fell in it), cleared at the
// start of each scan. One bit per cell keeps a scan's marks in the core's
// L2 (72 KB each for the default window) when many vehicles share it.
inline void SetBit(uint64_t* bits, int64_t i) {
  bits[i >> 6] |= uint64_t{1} << (i & 63);
}
inline void ClearBit(uint64_t* bits, int64_t i) {
  bits[i >> 6] &= ~(uint64_t{1} << (i & 63));
}
// Bits [first, first + count) of a bitmap (1 <= count <= 64; the run lies
// inside the bitmap): where `mask` has a 1 (bit 0 for `first`), the bit
// becomes the one of `value`; elsewhere it stays.
inline void AssignBitRun(uint64_t* words, int64_t first, int count,
                         uint64_t mask, uint64_t value) {
  if (count < 64) mask &= (uint64_t{1} << count) - 1;
  value &= mask;
  const int64_t word = first >> 6;
  const int offset = static_cast<int>(first & 63);
  words[word] = (words[word] & ~(mask << offset)) | (value << offset);
  if (offset != 0 && offset + count > 64) {
    const int shift = 64 - offset;
    words[word + 1] = (words[word + 1] & ~(mask >> shift)) | (value >> shift);
  }
}

// Clears the bits [first, first + count) of a bitmap (any count; the run
// lies inside the bitmap; nothing for count <= 0). A run of a narrow box
// (a slab a few cells thick: one run a row) takes one or two word stores.
inline void ClearBitRun(uint64_t* words, int64_t first, int count) {
  if (count <= 0) return;
  for (; count > 64; first += 64, count -= 64) {
    AssignBitRun(words, first, 64, ~uint64_t{0}, 0);
  }
  AssignBitRun(words, first, count, ~uint64_t{0}, 0);
}

// The number of set bits, inline: the baseline x86-64 build has no POPCNT
// instruction, and __builtin_popcountll there is a call into libgcc.
inline int CountBits(uint64_t x) {
  x = x - ((x >> 1) & 0x5555555555555555ull);
  x = (x & 0x3333333333333333ull) + ((x >> 2) & 0x3333333333333333ull);
  x = (x + (x >> 4)) & 0x0f0f0f0f0f0f0f0full;
  return static_cast<int>((x * 0x0101010101010101ull) >> 56);
}

// Bits [first, first + count) of a bitmap, bit 0 of the result the bit
// of `first` (1 <= count <= 64; the run lies inside the bitmap).
inline uint64_t BitRun(const uint64_t* words, int64_t first, int count) {
  const int64_t word = first >> 6;
  const int offset = static_cast<int>(first & 63);
  uint64_t bits = words[word] >> offset;
  if (offset != 0 && offset + count > 64)
    bits |= words[word + 1] << (64 - offset);
  return count == 64 ? bits : bits & ((uint64_t{1} << count) - 1);
}

// Sets bit i; returns whether it was clear.
inline bool TestAndSetBit(uint64_t* bits, int64_t i) {
  uint64_t& word = bits[i >> 6];
  const uint64_t bit = uint64_t{1} << (i & 63);
  if (word & bit) return false;
  word |= bit;
  return true;
}

// Far-endpoint table (see OccupancyMapImpl::InsertFar): initial entries, and
// the mask of the packed 3 x 16-bit key below the 16-bit generation.
constexpr size_t kFarTableInitialSize = size_t{1} << 14;
constexpr uint64_t kPackedKeyMask = (uint64_t{1} << 48) - 1;

// floor() to int, clamped to +-kIndexClamp (NaN -> -kIndexClamp). Written
// out because std::floor is a libm call on baseline x86-64 and this runs per
// point.
inline int ToIndex(double scaled) {
  if (!(scaled >= -kIndexClamp)) return static_cast<int>(-kIndexClamp);
  if (scaled > kIndexClamp) return static_cast<int>(kIndexClamp);
  const int truncated = static_cast<int>(scaled);  // rounds toward zero
  return truncated - (scaled < truncated ? 1 : 0);
}

// double -> float -> double. The barrier keeps the rounding: GCC 12's SLP
// vectorizer was seen to drop the float conversion of a vectorized pair of
// coordinates (so a depth image and its float point cloud gave different
// cells).
inline double RoundToFloat(double v) {
  float f = static_cast<float>(v);
#if defined(__GNUC__)
  asm("" : "+x"(f));
#endif
  return f;
}

inline bool KeyInRange(const Index3& g) {
  return g.x() >= kMinIndex && g.x() <= kMaxIndex && g.y() >= kMinIndex &&
         g.y() <= kMaxIndex && g.z() >= kMinIndex && g.z() <= kMaxIndex;
}

inline octomap::OcTreeKey KeyOf(const Index3& g) {
  return octomap::OcTreeKey(
      static_cast<octomap::key_type>(g.x() + kOctreeKeyOffset),
      static_cast<octomap::key_type>(g.y() + kOctreeKeyOffset),
      static_cast<octomap::key_type>(g.z() + kOctreeKeyOffset));
}

inline Index3 IndexOfKey(const octomap::OcTreeKey& k) {
  return Index3(int{k[0]} - kOctreeKeyOffset, int{k[1]} - kOctreeKeyOffset,
                int{k[2]} - kOctreeKeyOffset);
}

// Deletes the leaf of `key` (the cell becomes unknown), as OcTree::deleteNode
// does, but with every inner node it empties freed whole: deleteNode leaves
// an emptied node's children array allocated, and Debian's liboctomap
// (asserts on) aborts when it then deletes that node (OctoMap/octomap#283,
// #287; fix #288 not merged). An emptied node's array is freed by refilling
// it with eight equal leaves and pruning them (pruneNode frees it); an
// emptied root clears the tree (a childless root would read as one known
// block). Pruned blocks on the way are expanded, as deleteNode does. Inner
// occupancy is left stale (the callers mark it so).
inline void DeleteCell(octomap::OcTree* tree, const octomap::OcTreeKey& key) {
  octomap::OcTreeNode* node = tree->getRoot();
  if (node == nullptr) return;
  constexpr unsigned kDepth = 16;
  octomap::OcTreeNode* path[kDepth];
  unsigned child[kDepth];
  for (unsigned d = 0; d < kDepth; ++d) {
    const unsigned pos = octomap::computeChildIdx(key, kDepth - 1 - d);
    if (!tree->nodeChildExists(node, pos)) {
      // A childless inner node other than the root is a pruned block.
      if (tree->nodeHasChildren(node) || node == tree->getRoot()) return;
      tree->expandNode(node);
    }
    path[d] = node;
    child[d] = pos;
    node = tree->getNodeChild(node, pos);
  }
  for (int d = static_cast<int>(kDepth) - 1; d >= 0; --d) {
    octomap::OcTreeNode* parent = path[d];
    tree->deleteNodeChild(parent, child[d]);
    if (tree->nodeHasChildren(parent)) return;
    if (d == 0) {
      tree->clear();  // the root lost its last child
      return;
    }
    for (unsigned i = 0; i < 8; ++i) tree->createNodeChild(parent, i);
    tree->pruneNode(parent);  // frees the array; parent goes next
  }
}

// Writes leaf values into an octree node for node as OctoMap's
// setNodeValue(key, value, /*lazy_eval=*/true) does (OccupancyOcTreeBase.hxx,
// setNodeValue and setNodeValueRecurs: the value clamped, a missing child
// created, a pruned block expanded, inner nodes left stale), but each
// descent starts at the deepest node the previous key's path shares with
// this key's instead of at the root. Keys written in sorted order (the
// pending runs, window rows) share all but the last few levels, so a write
// walks 1-3 levels instead of 16. The tree must not change by other means
// between two Set calls (Invalidate() after any other write). A tree with
// change detection on goes through setNodeValue.
class OctreeLeafWriter {
 public:
  explicit OctreeLeafWriter(octomap::OcTree* tree) : tree_(tree) {}

  void Set(const octomap::OcTreeKey& key, float log_odds) {
    constexpr int kDepth = 16;
    octomap::OcTreeNode* node = tree_->getRoot();
    if (node == nullptr || tree_->isChangeDetectionEnabled()) {
      tree_->setNodeValue(key, log_odds, /*lazy_eval=*/true);
      valid_ = false;
      return;
    }
    log_odds = std::min(std::max(log_odds, tree_->getClampingThresMinLog()),
                        tree_->getClampingThresMaxLog());
    int depth = 0;
    if (valid_) {
      // The nodes at depth d are those of the top d bits of each axis.
      const unsigned diff = static_cast<unsigned>(
          (key[0] ^ last_[0]) | (key[1] ^ last_[1]) | (key[2] ^ last_[2]));
      depth = diff == 0 ? kDepth : __builtin_clz(diff) - (32 - kDepth);
      node = path_[depth];
    }
    // A node on the previous path above its leaf has children, so it is
    // not a pruned block: OctoMap creates the missing child there.
    bool just_created = false;
    for (int d = depth; d < kDepth; ++d) {
      const unsigned pos = octomap::computeChildIdx(key, kDepth - 1 - d);
      bool created = false;
      if (!tree_->nodeChildExists(node, pos)) {
        if (!tree_->nodeHasChildren(node) && !just_created) {
          tree_->expandNode(node);  // a pruned block
        } else {
          tree_->createNodeChild(node, pos);
          created = true;
        }
      }
      just_created = created;
      node = tree_->getNodeChild(node, pos);
      path_[d + 1] = node;
    }
    path_[0] = tree_->getRoot();
    node->setLogOdds(log_odds);
    last_ = key;
    valid_ = true;
  }
  void Invalidate() { valid_ = false; }

 private:
  octomap::OcTree* tree_;
  octomap::OcTreeNode* path_[17] = {};  // path_[d]: the last key's node at d
  octomap::OcTreeKey last_{0, 0, 0};
  bool valid_ = false;
};

// State of a cell in the octree (no window). Unknown = no node.
inline CellState OctreeState(const octomap::OcTree& tree, const Index3& g) {
  if (!KeyInRange(g)) return CellState::kUnknown;
  const octomap::OcTreeNode* node = tree.search(KeyOf(g));
  if (node == nullptr) return CellState::kUnknown;
  return tree.isNodeOccupied(node) ? CellState::kOccupied : CellState::kFree;
}

// 3D DDA (Amanatides & Woo 1987; docs/METHOD.md section 2: segment tests are
// voxel traversals) from point a in cell ca to point b in cell cb. Steps one
// axis at a time, so consecutive cells share a face (no gaps). The number of
// steps per axis is fixed in advance to |cb - ca|, so the walk always ends
// exactly in cb even when rounding would overshoot; the axis order follows
// the ray's boundary crossings with OctoMap's tie-breaking (computeRayKeys).
// Parameter t is the fraction of the segment a -> b.
class GridRay {
 public:
  // Crossing parameters are fixed point (t * kDdaScale in an int64): the
  // per-step compare-select-add chain is then integer, which is several
  // times shorter than in double. 2^-40 of a ray is far below the rounding
  // of its coordinates.
  static constexpr double kDdaScale = double(int64_t{1} << 40);
  static constexpr int64_t kNever = std::numeric_limits<int64_t>::max();
  static constexpr double kDdaClamp = double(int64_t{1} << 61);

  GridRay(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Index3& ca,
          const Index3& cb, double resolution_m) {
    num_steps_ = 0;
    for (int i = 0; i < 3; ++i) {
      const int n = cb[i] - ca[i];
      left_[i] = std::abs(n);
      num_steps_ += left_[i];
      step_[i] = (n > 0) - (n < 0);
      const double d = b[i] - a[i];
      if (n == 0) {
        t_max_[i] = kNever;
        t_delta_[i] = 0;
      } else if (d == 0.0 || (d > 0.0) != (n > 0)) {
        // Only reachable through rounding at a cell border: step at once.
        t_max_[i] = 0;
        t_delta_[i] = 0;
      } else {
        const double border = (ca[i] + (n > 0 ? 1 : 0)) * resolution_m;
        const double inv_d = 1.0 / d;
        t_max_[i] = ToFixed((border - a[i]) * inv_d);
        t_delta_[i] = ToFixed(resolution_m * std::abs(inv_d));
      }
    }
  }
  int num_steps() const { return num_steps_; }
  int step(int axis) const { return step_[axis]; }
  int64_t t_max(int axis) const { return t_max_[axis]; }
  int64_t t_delta(int axis) const { return t_delta_[axis]; }
  int left(int axis) const { return left_[axis]; }

  // Smallest of three crossing parameters, ties as OctoMap's computeRayKeys
  // (x only when strictly below y and z, then y when strictly below z).
  static int MinAxis(int64_t tx, int64_t ty, int64_t tz) {
    const bool x_lt_y = tx < ty;
    const int64_t m = x_lt_y ? tx : ty;
    const int dim = x_lt_y ? 0 : 1;
    return m < tz ? dim : 2;
  }

  // Advances to the next cell; returns the axis stepped and the parameter at
  // which the segment enters the new cell. Precondition: steps are left.
  int Next(double* t_entry) {
    const int dim = MinAxis(t_max_[0], t_max_[1], t_max_[2]);
    *t_entry = t_max_[dim] / kDdaScale;
    t_max_[dim] = --left_[dim] == 0 ? kNever : t_max_[dim] + t_delta_[dim];
    return dim;
  }

 private:
  static int64_t ToFixed(double t) {
    return static_cast<int64_t>(
        std::clamp(t * kDdaScale, -kDdaClamp, kDdaClamp));
  }

  int num_steps_;
  int step_[3];
  int left_[3];
  int64_t t_max_[3];
  int64_t t_delta_[3];
};

// Indices of the first / last cell whose centre (i + 0.5) * res lies at or
// above / below v (inv_res = 1 / res); a centre within
// kCellRoundingTolerance cells of v counts as on it (so a box given by a
// cell's own centre selects it).
inline int FirstCentreAtOrAbove(double v, double inv_res) {
  return -ToIndex(-(v * inv_res - 0.5 - kCellRoundingTolerance));
}
inline int LastCentreAtOrBelow(double v, double inv_res) {
  return ToIndex(v * inv_res - 0.5 + kCellRoundingTolerance);
}

// config.bounds_m as cell indices (the cells whose centres are inside),
// inclusive; the whole key range when unbounded.
inline void CellBounds(const OccupancyMapConfig& config, Index3* lo,
                       Index3* hi) {
  *lo = Index3::Constant(kMinIndex);
  *hi = Index3::Constant(kMaxIndex);
  if (config.bounds_m.isEmpty()) return;
  const double inv_res = 1.0 / config.resolution_m;
  for (int i = 0; i < 3; ++i) {
    (*lo)[i] = std::max(
        (*lo)[i], FirstCentreAtOrAbove(config.bounds_m.min()[i], inv_res));
    (*hi)[i] = std::min((*hi)[i],
                        LastCentreAtOrBelow(config.bounds_m.max()[i], inv_res));
  }
}

// Mutating algorithms on the window and the octree. Constructed per call:
// it only caches the fusion constants.
class OccupancyMapImpl {
 public:
  OccupancyMapImpl(const OccupancyMapConfig& config, octomap::OcTree* tree,
                   LocalWindow* window)
      : config_(config),
        tree_(*tree),
        w_(*window),
        res_(config.resolution_m),
        inv_res_(1.0 / config.resolution_m),
        hit_(tree->getProbHitLog()),
        miss_(tree->getProbMissLog()),
        clamp_min_(tree->getClampingThresMinLog()),
        clamp_max_(tree->getClampingThresMaxLog()),
        threshold_(tree->getOccupancyThresLog()),
        bound_lo_(w_.bound_lo_),
        bound_hi_(w_.bound_hi_) {}

  // --- Geometry ------------------------------------------------------------
  // The free functions above on this map's grid.
  int FirstCentreAtOrAbove(double v) const {
    return map::FirstCentreAtOrAbove(v, inv_res_);
  }
  int LastCentreAtOrBelow(double v) const {
    return map::LastCentreAtOrBelow(v, inv_res_);
  }
  Index3 IndexOf(const Eigen::Vector3d& p) const {
    // Same expression as OcTreeBaseImpl::coordToKey: floor(p * (1 / res)).
    return Index3(ToIndex(inv_res_ * p.x()), ToIndex(inv_res_ * p.y()),
                  ToIndex(inv_res_ * p.z()));
  }
  Eigen::Vector3d CenterOf(const Index3& g) const {
    return (g.cast<double>().array() + 0.5).matrix() * res_;
  }
  bool InBounds(const Index3& g) const {
    return (g.array() >= bound_lo_.array()).all() &&
           (g.array() <= bound_hi_.array()).all();
  }
  const Index3& bound_lo() const { return bound_lo_; }
  const Index3& bound_hi() const { return bound_hi_; }

  // --- Cell updates ----------------------------------------------------------
  CellState StateOf(float log_odds) const {
    return log_odds >= threshold_ ? CellState::kOccupied : CellState::kFree;
  }

  // Adds `delta` to the inflation counters of `count` consecutive cells
  // (uint16 arithmetic, wrapping as the scalar `uint16_t(c + delta)`). With
  // SSE2, two cells a 16-byte add: a cell is 8 bytes, its counter the third
  // 16-bit lane, and the other lanes get 0 added (no carry crosses a lane),
  // so only the counters change.
  static void AddToInflationRun(LocalWindow::Cell* cells, int count,
                                int delta) {
#if defined(__SSE2__)
    static_assert(sizeof(LocalWindow::Cell) == 8 &&
                      offsetof(LocalWindow::Cell, inflation_count) == 4,
                  "AddToInflationRun's lanes assume this layout");
    const short d = static_cast<short>(static_cast<uint16_t>(delta));
    const __m128i add = _mm_set_epi16(0, d, 0, 0, 0, d, 0, 0);
    int i = 0;
    for (; i + 2 <= count; i += 2) {
      __m128i* const p = reinterpret_cast<__m128i*>(cells + i);
      _mm_storeu_si128(p, _mm_add_epi16(_mm_loadu_si128(p), add));
    }
    if (i < count) {
      __m128i* const p = reinterpret_cast<__m128i*>(cells + i);
      _mm_storel_epi64(p, _mm_add_epi16(_mm_loadl_epi64(p), add));
    }
#else
    for (int i = 0; i < count; ++i) {
      cells[i].inflation_count =
          static_cast<uint16_t>(cells[i].inflation_count + delta);
    }
#endif
  }

  // Adds `delta` to the inflation counters of the window cells within the
  // inflation radius of g (g itself included).
  void AdjustInflation(const Index3& g, int64_t slot, int delta) {
    const int r = w_.inflation_cells_;
    const Index3& n = w_.size_;
    const Index3 local = g - w_.origin_;
    bool fast = true;
    for (int i = 0; i < 3 && fast; ++i) {
      const int wrapped = LocalWindow::Wrap(g[i], n[i]);
      fast = local[i] >= r && local[i] < n[i] - r && wrapped >= r &&
             wrapped < n[i] - r;
    }
    if (fast) {
      // The sphere is inside the window and does not wrap: its rows are
      // runs of slots at fixed offsets.
      LocalWindow::Cell* const cells = w_.cells_.data() + slot;
      for (const LocalWindow::InflationRun& run : w_.inflation_runs_) {
        AddToInflationRun(cells + run.first, run.count, delta);
      }
      return;
    }
    AdjustInflationInBox(g, w_.origin_, w_.origin_ + n, delta);
  }

  // Adds `delta` to the inflation counters of the cells within the
  // inflation radius of g that lie in the box [lo, hi) (global indices;
  // precondition: the box is inside the window; g may lie outside it): the
  // sphere a row along x at a time (LocalWindow::inflation_rows_), each row
  // clipped to the box and split where it wraps round the ring buffer, so
  // that only the counters that change are visited. The way near the
  // border, where the sphere leaves the window or wraps, and for a scroll,
  // whose leaving and entering cells all lie there and which changes only
  // the part of a sphere in one region (window_sync.cc, MoveOrigin). Out of
  // line (window_sync.cc), so that AdjustInflation's hot callers stay small
  // enough to inline.
  void AdjustInflationInBox(const Index3& g, const Index3& lo, const Index3& hi,
                            int delta);

  // Keeps LocalWindow::free_clamp_bits_ and occupied_bits_ for a cell just
  // written.
  void NoteCachedBits(int64_t slot, uint8_t state, float log_odds) {
    const uint64_t bit = uint64_t{1} << (slot & 63);
    const size_t i = static_cast<size_t>(slot >> 6);
    uint64_t& clamp = w_.free_clamp_bits_[i];
    if (state == uint8_t(CellState::kFree) && log_odds == clamp_min_) {
      clamp |= bit;
    } else {
      clamp &= ~bit;
    }
    uint64_t& occupied = w_.occupied_bits_[i];
    if (state == uint8_t(CellState::kOccupied)) {
      occupied |= bit;
    } else {
      occupied &= ~bit;
    }
  }
  // The dirty flag (LocalWindow::dirty_bits_).
  void MarkDirty(int64_t slot) { SetBit(w_.dirty_bits_.data(), slot); }
  // Clears the flag; whether it was set.
  bool TakeDirty(int64_t slot) {
    uint64_t* const bits = w_.dirty_bits_.data();
    const bool was = (bits[slot >> 6] >> (slot & 63)) & 1;
    ClearBit(bits, slot);
    return was;
  }
  bool AtFreeClamp(int64_t slot) const {
    return (w_.free_clamp_bits_[static_cast<size_t>(slot >> 6)] >>
            (slot & 63)) &
           1;
  }

  // Sets a window cell's value, maintaining inflation and the dirty flag.
  void SetWindowCell(const Index3& g, int64_t slot, CellState state,
                     float log_odds) {
    LocalWindow::Cell& c = w_.cells_[slot];
    const bool was_occupied = c.state == uint8_t(CellState::kOccupied);
    const bool is_occupied = state == CellState::kOccupied;
    c.state = static_cast<uint8_t>(state);
    c.log_odds = state == CellState::kUnknown ? 0.0f : log_odds;
    MarkDirty(slot);
    NoteCachedBits(slot, c.state, c.log_odds);
    if (was_occupied != is_occupied) {
      AdjustInflation(g, slot, is_occupied ? 1 : -1);
    }
  }

  // One log-odds update of a window cell (OctoMap's updateNodeLogOdds).
  // A known cell the update leaves unchanged (clamped) is not marked dirty:
  // the octree or pending value it was loaded from is still its value, as
  // OctoMap's updateNode returns early on a clamped node.
  void FuseWindowCell(const Index3& g, int64_t slot, float update) {
    if (!UpdateWindowCell(g, slot, update)) return;
    const LocalWindow::Cell& c = w_.cells_[slot];
    MarkDirty(slot);
    NoteCachedBits(slot, c.state, c.log_odds);
  }
  // FuseWindowCell without the cached bits (the caller keeps them, e.g. a
  // word at a time): the cell's new value and state, and the inflation
  // around it when it enters or leaves the occupied state; false when the
  // update leaves the cell as it was.
  bool UpdateWindowCell(const Index3& g, int64_t slot, float update) {
    LocalWindow::Cell& c = w_.cells_[slot];
    const uint8_t old_state = c.state;
    const bool known = old_state != uint8_t(CellState::kUnknown);
    float value = (known ? c.log_odds : 0.0f) + update;
    if (value < clamp_min_) value = clamp_min_;
    if (value > clamp_max_) value = clamp_max_;
    if (known && value == c.log_odds) return false;  // same value and state
    const uint8_t new_state = static_cast<uint8_t>(StateOf(value));
    c.log_odds = value;
    c.state = new_state;
    constexpr uint8_t kOcc = uint8_t(CellState::kOccupied);
    if ((old_state == kOcc) != (new_state == kOcc)) {
      AdjustInflation(g, slot, new_state == kOcc ? 1 : -1);
    }
    return true;
  }

  // --- Window <-> octree -----------------------------------------------------
  // A dirty cell's value to the octree (`writer` on it; cells in a sorted
  // order share their octree paths).
  void WriteBack(const Index3& g, int64_t slot, OctreeLeafWriter* writer) {
    if (!TakeDirty(slot)) return;
    const LocalWindow::Cell& c = w_.cells_[slot];
    if (!KeyInRange(g)) return;
    ApplyToOctree(
        KeyOf(g),
        c.state == uint8_t(CellState::kUnknown) ? kPendingUnknown : c.log_odds,
        writer);
  }

  // --- Deferred write-back (LocalWindow::pending_, PendingWriteBacks) -------
  static constexpr float kPendingUnknown =
      std::numeric_limits<float>::quiet_NaN();

  // WriteBack of a cell leaving the window in a scroll: into the pending
  // run the scroll opened for its box (cells in the walk's order), or
  // straight to the octree (through `writer`) when deferral is off.
  bool DeferringWriteBack() const {
    return config_.deferred_write_back_cells_per_insert != 0;
  }
  void DeferWriteBack(const Index3& g, int64_t slot, OctreeLeafWriter* writer) {
    if (!DeferringWriteBack()) {
      WriteBack(g, slot, writer);
      return;
    }
    if (!TakeDirty(slot)) return;
    const LocalWindow::Cell& c = w_.cells_[slot];
    if (!KeyInRange(g)) return;
    w_.pending_.Append(g, c.state == uint8_t(CellState::kUnknown)
                              ? kPendingUnknown
                              : c.log_odds);
  }
  // A value (NaN: unknown, the leaf deleted) to the octree through `writer`.
  void ApplyToOctree(const octomap::OcTreeKey& key, float value,
                     OctreeLeafWriter* writer) {
    if (std::isnan(value)) {
      DeleteCell(&tree_, key);
      writer->Invalidate();
    } else {
      writer->Set(key, value);
    }
    w_.octree_inner_stale_ = true;
  }
  // Writes up to `max_cells` pending cells to the octree, oldest first.
  void FlushPending(size_t max_cells);
  void FlushAllPending() { FlushPending(std::numeric_limits<size_t>::max()); }
  // The share of the pending cells one insert writes back.
  void FlushPendingAfterInsert();
  // Before a direct octree update of `key`: its pending value goes first.
  void ResolvePending(const octomap::OcTreeKey& key) {
    float value;
    if (w_.pending_.Take(IndexOfKey(key), &value)) {
      OctreeLeafWriter writer(&tree_);
      ApplyToOctree(key, value, &writer);
    }
  }
  // Before a direct octree write that replaces `key`'s value.
  void DropPending(const octomap::OcTreeKey& key) {
    float value;
    w_.pending_.Take(IndexOfKey(key), &value);
  }
  // The stored (octree or pending) state of a cell outside the window.
  CellState StoredState(const Index3& g) const {
    if (!KeyInRange(g)) return CellState::kUnknown;
    if (const float* value = w_.pending_.Find(g)) {
      return std::isnan(*value) ? CellState::kUnknown : StateOf(*value);
    }
    return OctreeState(tree_, g);
  }

  // Calls fn(g, slot) for every window cell, in storage-friendly order.
  template <typename Fn>
  void ForEachWindowCell(Fn fn) {
    const Index3& o = w_.origin_;
    const Index3& n = w_.size_;
    for (int z = o.z(); z < o.z() + n.z(); ++z) {
      for (int y = o.y(); y < o.y() + n.y(); ++y) {
        const int64_t row = (int64_t{LocalWindow::Wrap(z, n.z())} * n.y() +
                             LocalWindow::Wrap(y, n.y())) *
                            n.x();
        int wx = LocalWindow::Wrap(o.x(), n.x());
        for (int x = o.x(); x < o.x() + n.x(); ++x) {
          fn(Index3(x, y, z), row + wx);
          if (++wx == n.x()) wx = 0;
        }
      }
    }
  }

  void LoadAll();

  // Load() for every cell of window box [lo, hi): all cells become unknown,
  // then the octree's leaves inside the box are copied in. One walk of the
  // part of the tree inside the box instead of one root-to-leaf search per
  // cell (most of a slab entering the window is unknown space, where the
  // walk finds nothing).
  //
  // With `occupied`, the cells it loads as occupied are appended to it
  // (possibly more than once, and possibly cells a later pending value
  // overwrote: callers check the final state), so that a scroll need not
  // scan the entering cells for them.
  struct LoadedCell {
    Index3 g;
    int64_t slot;
  };
  // Loads the window cells of the box [lo, hi) from the octree and from
  // the pending write-backs (LoadBoxFromOctree, then LoadPendingInBoxes),
  // appending the occupied ones to `occupied` when given.
  void LoadBox(const Index3& lo, const Index3& hi,
               std::vector<LoadedCell>* occupied = nullptr);
  void LoadBoxFromOctree(const Index3& lo, const Index3& hi,
                         std::vector<LoadedCell>* occupied);

  void Sync();

  void RecomputeInflation();

  // Calls fn(g, slot) for every cell of the box [lo, hi) (global indices,
  // inside the window), x fastest.
  template <typename Fn>
  void ForEachInBox(const Index3& lo, const Index3& hi, Fn fn) {
    const Index3& n = w_.size_;
    const int wx0 = LocalWindow::Wrap(lo.x(), n.x());
    const LocalWindow::Cell* const cells = w_.cells_.data();
    int wz = LocalWindow::Wrap(lo.z(), n.z());
    for (int z = lo.z(); z < hi.z(); ++z) {
      int wy = LocalWindow::Wrap(lo.y(), n.y());
      for (int y = lo.y(); y < hi.y(); ++y) {
        const int64_t row = (int64_t{wz} * n.y() + wy) * n.x();
        // A box narrow in x walks the cell array with a stride of a row:
        // the row two ahead is fetched while this one is visited.
        if (y + 2 < hi.y()) {
          const int wy2 = wy + 2 < n.y() ? wy + 2 : wy + 2 - n.y();
          __builtin_prefetch(cells + (int64_t{wz} * n.y() + wy2) * n.x() + wx0);
        }
        int wx = wx0;
        for (int x = lo.x(); x < hi.x(); ++x) {
          fn(Index3(x, y, z), row + wx);
          if (++wx == n.x()) wx = 0;
        }
        if (++wy == n.y()) wy = 0;
      }
      if (++wz == n.z()) wz = 0;
    }
  }

  // Calls fn(first, count, x0, y, z) for the rows of the box [lo, hi)
  // (global indices, inside the window) as runs of consecutive slots: the
  // cells x0 .. x0 + count - 1 of row (y, z) are the slots first ..
  // first + count - 1. A row is one run, or two where it wraps around the
  // ring buffer. In ForEachInBox's order (x fastest).
  template <typename Fn>
  void ForEachRunInBox(const Index3& lo, const Index3& hi, Fn fn) {
    const Index3& n = w_.size_;
    const int len = hi.x() - lo.x();
    if (len <= 0) return;
    const int wx0 = LocalWindow::Wrap(lo.x(), n.x());
    const int len1 = std::min(len, n.x() - wx0);
    ForEachRowOfBox(lo, hi, wx0, [&](int64_t first, int y, int z) {
      fn(first, len1, lo.x(), y, z);
      if (len1 < len) fn(first - wx0, len - len1, lo.x() + len1, y, z);
    });
  }

  // Calls fn(slot, y, z) for the rows (y, z) of the box [lo, hi) (global
  // indices, inside the window) in ForEachRunInBox's order, `slot` the
  // slot of the row's x-slot `wx`. The rows' slots are stepped, not
  // recomputed (a slab across x has a run in every row of the window).
  template <typename Fn>
  void ForEachRowOfBox(const Index3& lo, const Index3& hi, int wx, Fn fn) {
    const Index3& n = w_.size_;
    int wz = LocalWindow::Wrap(lo.z(), n.z());
    const int wy0 = LocalWindow::Wrap(lo.y(), n.y());
    for (int z = lo.z(); z < hi.z(); ++z) {
      const int64_t plane = int64_t{wz} * n.y() * n.x() + wx;
      int wy = wy0;
      int64_t row = plane + int64_t{wy} * n.x();
      for (int y = lo.y(); y < hi.y(); ++y) {
        fn(row, y, z);
        row += n.x();
        if (++wy == n.y()) {
          wy = 0;
          row = plane;
        }
      }
      if (++wz == n.z()) wz = 0;
    }
  }

  // Calls fn(g, slot) for the cells of the box [lo, hi) (global indices,
  // inside the window) whose bit is set in `bits_a` or in `bits_b` (bit
  // masks over the slots, as LocalWindow's per-slot bits; bits_b may be
  // null), in ForEachInBox's order (x fastest). Reads the masks, not the
  // cells: a box narrow in x costs a word or two a row.
  template <typename Fn>
  void ForEachMarkedInBox(const Index3& lo, const Index3& hi,
                          const uint64_t* bits_a, const uint64_t* bits_b,
                          Fn fn) {
    const Index3& n = w_.size_;
    const int len = hi.x() - lo.x();
    const int wx0 = LocalWindow::Wrap(lo.x(), n.x());
    // (No bits_b: bits_a twice, so that the loops test nothing for it.)
    const uint64_t* const bits_or = bits_b != nullptr ? bits_b : bits_a;
    if (len > 0 && len <= 64 && wx0 + len <= n.x()) {
      // A slab across x (a scroll's: a few cells in each of the window's
      // rows): one run of at most 64 bits a row, without the general
      // path's chunk loop and split at the wrap.
      ForEachRowOfBox(lo, hi, wx0, [&](int64_t first, int y, int z) {
        uint64_t m = BitRun(bits_a, first, len) | BitRun(bits_or, first, len);
        while (m != 0) {
          const int i = __builtin_ctzll(m);
          m &= m - 1;
          fn(Index3(lo.x() + i, y, z), first + i);
        }
      });
      return;
    }
    ForEachRunInBox(lo, hi,
                    [&](int64_t first, int count, int x0, int y, int z) {
                      for (int i0 = 0; i0 < count; i0 += 64) {
                        const int chunk = std::min(64, count - i0);
                        const uint64_t m0 = BitRun(bits_a, first + i0, chunk) |
                                            BitRun(bits_or, first + i0, chunk);
                        uint64_t m = m0;
                        while (m != 0) {
                          const int i = i0 + __builtin_ctzll(m);
                          m &= m - 1;
                          fn(Index3(x0 + i, y, z), first + i);
                        }
                      }
                    });
  }

  // The cells of window `a` (origin a, size n) that are not in window `b`
  // (origin b), as up to three disjoint boxes [lo, hi): per axis i, the
  // cells whose index on axis i is outside b's range while the axes before
  // i are inside it. Precondition: the windows overlap.
  struct Box {
    Index3 lo, hi;
  };
  static int DifferenceBoxes(const Index3& a, const Index3& b, const Index3& n,
                             Box out[3]);
  static bool InBox(const Index3& g, const Box& box) {
    return (g.array() >= box.lo.array()).all() &&
           (g.array() < box.hi.array()).all();
  }
  // The pending write-backs of cells in the (disjoint) boxes come back
  // into the window: the pending runs whose boxes meet them are read.
  void LoadPendingInBoxes(const Box* boxes, int num_boxes,
                          std::vector<LoadedCell>* occupied);

  // Scrolls the window. Cost proportional to the cells that leave and enter
  // (plus the occupied cells within the inflation radius of the entering
  // ones), not to the window: only the slabs that change are visited, and
  // the inflation counters are updated incrementally to exactly the values
  // RecomputeInflation() would give:
  //  1. occupied cells leaving: -1 on the staying cells around them only
  //     (AdjustInflationInBox; leaving cells are reset on load anyway, so
  //     a leaving cell deeper in the slab than the radius costs nothing);
  //  2. leaving cells are written back (dirty ones; steps 1 and 2 visit
  //     the leaving cells whose occupied or dirty bit is set, reading the
  //     bit masks, not the cells), the origin moves, entering cells are
  //     loaded (counter 0);
  //  3. occupied cells entering: +1 around them (staying and entering);
  //  4. occupied staying cells within the radius of an entering cell (by
  //     their occupied bits): +1 on the entering cells around them only.
  // A move by a window size or more on any axis reloads everything.
  void MoveOrigin(const Index3& new_origin);

  // --- Queries
  // -----------------------------------------------------------------
  CellState State(const Index3& g) const {
    if (w_.Contains(g)) return w_.StateAt(g);
    return StoredState(g);
  }

  bool InflatedBruteForce(const Index3& g) const {
    for (const Index3& offset : w_.inflation_offsets_) {
      if (State(Index3(g + offset)) == CellState::kOccupied) return true;
    }
    return false;
  }

  bool IsInflated(const Index3& g) const {
    if (w_.ContainsWithMargin(g, w_.inflation_cells_)) return w_.InflatedAt(g);
    return InflatedBruteForce(g);
  }

  // --- Inserts
  // -------------------------------------------------------------------
  struct Target {
    Index3 cell;          // the ray's last cell (excluded from the misses)
    bool hit;             // the last cell gets a hit
    Eigen::Vector3d end;  // where the ray ends
  };
  struct Scan {
    Eigen::Vector3d origin;
    Index3 origin_cell;
    Index3 window_wrap;  // Wrap(window origin), per axis
    Index3 last_cell;    // endpoint cell of the previous point
    // Window ∩ bounds per axis as [fast_lo, fast_lo + fast_extent).
    int fast_lo[3];
    unsigned fast_extent[3];
    size_t far_count = 0;  // entries in the far-endpoint table this scan
    double max_range_m = 0.0;
    // A projective depth insert (projective_integration.cc) keeps the marks
    // index of every window cell it marks, so that the marks are cleared by
    // what the scan touched instead of over the window (ClearScanMarks).
    std::vector<int64_t> marked;
    std::vector<Target> targets;
    // Out-of-window ray cells (rare): deduplicated in key sets.
    octomap::KeySet out_hits, out_misses;
    InsertStats stats;
  };

  // Checks that every cell within max range of `origin` has an octree key.
  absl::Status CheckSensorOrigin(const Eigen::Vector3d& origin,
                                 const char* field) const {
    if (!origin.allFinite()) {
      return absl::InvalidArgumentError(
          absl::StrCat(field, " must be finite, got (", origin.x(), ", ",
                       origin.y(), ", ", origin.z(), ")"));
    }
    const int reach =
        static_cast<int>(std::ceil(config_.max_range_m * inv_res_)) + 2;
    const Index3 c = IndexOf(origin);
    for (int i = 0; i < 3; ++i) {
      if (c[i] - reach < kMinIndex || c[i] + reach > kMaxIndex) {
        return absl::InvalidArgumentError(absl::StrCat(
            field, " is outside the map's addressable range (|coordinate| < ",
            (kOctreeKeyOffset - reach) * res_, " m)"));
      }
    }
    return absl::OkStatus();
  }

  // A ray-cast scan clears the marks over the whole window first and leaves
  // them set; a projective scan (`projective`) clears them only after a
  // ray-cast scan and leaves them clear (Scan::marked). Only a ray-cast scan
  // collects targets.
  void BeginScan(const Eigen::Vector3d& origin, size_t num_points, Scan* scan,
                 bool projective = false);

  // An octree key packed into 48 bits (the far-endpoint table's entries).
  static uint64_t PackKey(const octomap::OcTreeKey& k) {
    return (uint64_t{k[0]} << 32) | (uint64_t{k[1]} << 16) | uint64_t{k[2]};
  }
  // Inserts a key into this scan's far-endpoint set; false if present.
  bool InsertFar(const Index3& cell, Scan* scan) {
    const uint64_t packed = PackKey(KeyOf(cell));
    const uint64_t entry = (uint64_t{w_.far_generation_} << 48) | packed;
    if (!FarProbe(entry)) return false;
    if (2 * ++scan->far_count > w_.far_table_.size()) GrowFarTable();
    return true;
  }
  // Finds or inserts `entry`; false if it was present.
  bool FarProbe(uint64_t entry) {
    const size_t mask = w_.far_table_.size() - 1;
    const uint64_t packed = entry & kPackedKeyMask;
    // Fibonacci hashing of the packed key.
    size_t i =
        static_cast<size_t>((packed * 0x9E3779B97F4A7C15ull) >> 20) & mask;
    for (;; i = (i + 1) & mask) {
      uint64_t& e = w_.far_table_[i];
      if (e == entry) return false;
      if ((e >> 48) != w_.far_generation_) {
        e = entry;
        return true;
      }
    }
  }
  void GrowFarTable();

  // Step 1 for one point (see the file comment). OctoMap's discretize: the
  // point is replaced by its cell's centre, which decides range and bounds.
  void AddEndpoint(const Eigen::Vector3d& p, Scan* scan);
  // AddEndpoint after the cheap same-as-previous test; `cell` is
  // IndexOf(p). With `dedup_cut_far` false, an endpoint cell outside the
  // window whose centre is beyond max range is not looked up in the
  // far-endpoint table: its ray is cut and only frees cells, so casting it
  // again changes nothing (the walk marks the same cells, or stops early on
  // them), and the caller has already skipped the repeats it can see
  // cheaply (a depth image: the pixels to the left and above).
  void AddEndpointCell(const Eigen::Vector3d& p, const Index3& cell, Scan* scan,
                       bool dedup_cut_far = true);

  // A ray that only frees cells (no hit). A ray that leaves the map
  // bounds is cut where it does: its end moves into the first cell beyond
  // the bounds it enters, which is then its (excluded) target. The cells it
  // walks are those of the full ray inside the bounds (cells outside the
  // bounds are never changed), and CastRayFast can take it.
  void PushMissTarget(const Index3& cell, const Eigen::Vector3d& end,
                      Scan* scan);
  // The point of segment o -> e halfway between where it leaves the cell
  // grid's bounds box and its next cell-boundary crossing after that (so
  // well inside the first cell beyond the bounds). nullopt when o -> e does
  // not leave the box (rounding) or o is outside it.
  std::optional<Eigen::Vector3d> CutAtBounds(const Eigen::Vector3d& o,
                                             const Eigen::Vector3d& e) const {
    const Eigen::Vector3d d = e - o;
    double t_exit = 1.0;
    for (int i = 0; i < 3; ++i) {
      if (d[i] == 0.0) continue;
      const double face =
          d[i] > 0.0 ? (bound_hi_[i] + 1) * res_ : bound_lo_[i] * res_;
      const double t = (face - o[i]) / d[i];
      if (!(t >= 0.0)) return std::nullopt;
      t_exit = std::min(t_exit, t);
    }
    if (!(t_exit < 1.0)) return std::nullopt;
    // Next cell-boundary crossing after t_exit, any axis.
    const Eigen::Vector3d q = o + t_exit * d;
    double t_next = 1.0;
    for (int i = 0; i < 3; ++i) {
      if (d[i] == 0.0) continue;
      const double c = q[i] * inv_res_;
      // The boundary ahead of q in this axis, strictly beyond q's own
      // boundary when q lies on one.
      double b = d[i] > 0.0 ? std::floor(c) + 1.0 : std::ceil(c) - 1.0;
      const double t = t_exit + (b * res_ - q[i]) / d[i];
      if (t > t_exit) t_next = std::min(t_next, t);
    }
    return o + (0.5 * (t_exit + t_next)) * d;
  }

  // Per-point statistics (before deduplication).
  void CountPoint(const Eigen::Vector3d& p, Scan* scan) const;

  // Gives the cells from the origin cell up to (excluding) the target cell a
  // miss. The hot loop: GridRay's walk written out with scalar state and
  // selects, slot and in-window tests updated incrementally; the compact
  // mark array is the only memory most steps touch.
  void CastRay(const Target& t, Scan* scan);

  // CastRayFast walked the other way, from the target back to the origin
  // cell, stopping after `stop_after` consecutive cells that this scan has
  // already seen (freed or hit): voxblox's max_consecutive_ray_collisions.
  // The rays of one scan share their cells near the sensor, so most of a
  // ray's walk is over cells an earlier ray already freed. Same conditions
  // as CastRayFast (for the reversed ray); false (nothing touched) when they
  // do not hold.
  bool CastRayFastBack(const Target& t, int stop_after, Scan* scan);

  // The fast walks' shared conditions. InFastBox: the origin cell `oc` is
  // in the fast box (window ∩ bounds) and `end` is too, or lies one cell
  // beyond it in one axis (*outside_axis, else -1: a ray cut at the bounds,
  // PushMissTarget); the caller then checks that this axis takes the step
  // that leaves the box.
  static bool InFastBox(const Index3& oc, const Index3& end, const Scan& scan,
                        int* outside_axis);
  // Condition (2) of CastRayFast for `ray`: no axis can take more crossings
  // than it has steps, so the walk is the argmin over the three crossing
  // parameters alone, and the sums stay in int64. t_fin[i]: axis i's last
  // crossing (int64 min for an axis without steps).
  static constexpr int64_t kFastDdaMaxT = int64_t{1} << 52;
  static constexpr int kFastDdaMaxSteps = 1 << 9;
  static bool PureArgminWalk(const GridRay& ray, int64_t t_fin[3]);
  // The fast walks' state: the marks index of the current cell and the
  // crossing parameters, stepped by GridRay::MinAxis with its tie-breaking
  // written as branches (kept in registers by the callers' loops).
  struct FastWalk {
    FastWalk(const GridRay& ray, int64_t start_index, const Index3& size)
        : index(start_index),
          tx(ray.t_max(0)),
          ty(ray.t_max(1)),
          tz(ray.t_max(2)),
          dx(ray.t_delta(0)),
          dy(ray.t_delta(1)),
          dz(ray.t_delta(2)),
          ms0(ray.step(0)),
          ms1(ray.step(1) * int64_t{size.x()}),
          ms2(ray.step(2) * int64_t{size.x()} * size.y()) {}
    void Step() {
      if (tx < ty) {
        if (tx < tz) {
          index += ms0;
          tx += dx;
        } else {
          index += ms2;
          tz += dz;
        }
      } else if (ty < tz) {
        index += ms1;
        ty += dy;
      } else {
        index += ms2;
        tz += dz;
      }
    }
    int64_t index;
    int64_t tx, ty, tz;
    const int64_t dx, dy, dz;
    const int64_t ms0, ms1, ms2;
  };

  // Index of a window cell (local = g - window origin) in the per-scan
  // marks. The marks are scratch of one scan, during which the window does
  // not move, so they are laid out by local index without the ring-buffer
  // wrap: a ray's walk then steps through them by constant strides.
  int64_t MarkIndex(const Index3& local) const {
    return local.x() + int64_t{w_.size_.x()} *
                           (local.y() + int64_t{w_.size_.y()} * local.z());
  }

  // CastRay's common case, the same walk with less work per step. Applies
  // when (1) every cell of the walk is in the window and in bounds: the walk
  // is monotone per axis from the origin cell to the target cell, so this
  // holds when both are in window ∩ bounds; and (2) no axis can take more
  // crossings than it has steps: each axis' first crossing beyond its count
  // comes after every allowed crossing of every axis (with rounding, a
  // crossing can fall just short of the segment end; then this returns false
  // and the checked walk runs). Under (2) GridRay's per-axis step counting
  // never triggers, so the walk is the argmin over the three crossing
  // parameters alone; under (1) it needs no bounds or wrap tests. The walk
  // tracks only an index into the marks (per-axis strides) and marks the
  // cells it crosses; FuseFreedCells decodes them. Returns false (having
  // touched nothing) when it does not apply.
  bool CastRayFast(const GridRay& ray, const Index3& target, int n_cells,
                   Scan* scan);
  // Step 2's misses of the window cells: every cell the walks marked in
  // seen_bits_ except the hits (whose marks FinishScan clears first), in
  // marks order row by row, so the cells are read almost in storage order
  // (the ring buffer's wrap splits a row at most once per axis) instead of
  // in the walks' scattered order. Each cell gets one miss, as before; the
  // misses of different cells commute.
  void FuseFreedCells(Scan* scan);

  // The rare part of CastRay's checked walk, kept out of its loop.
  [[gnu::noinline]] void MissOutsideFastBox(int gx, int gy, int gz,
                                            Scan* scan) {
    const Index3 cell(gx, gy, gz);
    // Either out of bounds (never touched) or outside the window (fused
    // into the octree at the end of the scan).
    if (!InBounds(cell) || w_.Contains(cell)) return;
    scan->out_misses.insert(KeyOf(cell));
  }

  // --- Projective depth integration (projective_integration.cc) -------------
  // The insert of a depth image after its endpoints were added to a
  // projective scan: hits, then the frustum's free cells, then the marks
  // cleared. See projective_integration.cc.
  void FinishProjective(const DepthImageView& image,
                        const Eigen::Isometry3d& T_world_camera, Scan* scan);
  // Clears the endpoint marks a projective scan set (Scan::marked).
  void ClearScanMarks(const Scan& scan) {
    for (const int64_t m : scan.marked) ClearBit(w_.endpoint_bits_.data(), m);
  }
  // Step 1 of a projective insert: the hit endpoints of the pixels (returns
  // whose point lies within max range plus half a cell diagonal; the others
  // are only counted in stats.no_return), each cell handed to
  // AddEndpointCell once per run of equal cells to its left and above.
  // One endpoint cell of a projective insert: its hit, once per scan (the
  // endpoint marks deduplicate it; they also keep the cell from being
  // freed by this scan), unless its centre is beyond max range or outside
  // the bounds (AddEndpointCell's rules).
  void AddProjectiveHit(const Index3& cell, Scan* scan);
  void AddProjectiveEndpoints(const DepthImageView& image,
                              const Eigen::Isometry3d& T_world_camera,
                              Scan* scan);

  void FinishScan(Scan* scan);

  // --- SetRegion
  // -----------------------------------------------------------------
  void SetRegion(const Eigen::AlignedBox3d& box, CellState state);

  // --- Resampling a loaded tree onto this grid -------------------------------
  void ResampleFrom(const octomap::OcTree& source);

 private:
  const OccupancyMapConfig& config_;
  octomap::OcTree& tree_;
  LocalWindow& w_;
  const double res_;
  const double inv_res_;
  const float hit_, miss_, clamp_min_, clamp_max_, threshold_;
  Index3 bound_lo_, bound_hi_;
};

}  // namespace blindspot::map

#endif  // BLINDSPOT_CORE_MAP_MAP_INTERNAL_H_
