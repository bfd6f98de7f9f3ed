// LocalWindow: the dense ring-buffer grid around the vehicle that every
// planning hot loop reads (OccupancyMap owns one; see occupancy_map.h).
// Cells are addressed by global index (floor(p / resolution) per axis); the
// window covers [origin, origin + size) and maps a global index to storage
// by taking it modulo the size per axis, so scrolling moves no data.
//
// The accessors here are inline and do no bounds checks beyond what they
// state: callers test Contains() first.
//
// Thread safety: thread-compatible.
#ifndef BLINDSPOT_CORE_MAP_LOCAL_WINDOW_H_
#define BLINDSPOT_CORE_MAP_LOCAL_WINDOW_H_

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "core/map/pending_write_backs.h"

namespace blindspot::map {

// The three cell states of the paper: X_free, X_occ, X_unk.
enum class CellState : uint8_t { kUnknown = 0, kFree = 1, kOccupied = 2 };

const char* CellStateName(CellState state);

// Global integer cell index: floor(p / resolution) per axis.
using Index3 = Eigen::Vector3i;

class LocalWindow {
 public:
  LocalWindow() = default;

  // Global index of the window's min corner, and its size in cells.
  const Index3& origin() const { return origin_; }
  const Index3& size() const { return size_; }
  int64_t num_cells() const {
    return int64_t{size_.x()} * size_.y() * size_.z();
  }

  bool Contains(const Index3& g) const {
    const Index3 d = g - origin_;
    return d.x() >= 0 && d.y() >= 0 && d.z() >= 0 && d.x() < size_.x() &&
           d.y() < size_.y() && d.z() < size_.z();
  }
  // True when all cells within `margin` cells of g are in the window.
  bool ContainsWithMargin(const Index3& g, int margin) const {
    const Index3 d = g - origin_;
    return d.x() >= margin && d.y() >= margin && d.z() >= margin &&
           d.x() < size_.x() - margin && d.y() < size_.y() - margin &&
           d.z() < size_.z() - margin;
  }

  // Storage slot of a global index. Precondition: Contains(g).
  int64_t Slot(const Index3& g) const {
    const int x = Wrap(g.x(), size_.x());
    const int y = Wrap(g.y(), size_.y());
    const int z = Wrap(g.z(), size_.z());
    return (int64_t{z} * size_.y() + y) * size_.x() + x;
  }

  // Precondition: Contains(g).
  CellState StateAt(const Index3& g) const {
    return static_cast<CellState>(cells_[Slot(g)].state);
  }
  // Occupied after inflation. Precondition: ContainsWithMargin(g,
  // inflation_cells()); nearer the border use OccupancyMap's exact query.
  bool InflatedAt(const Index3& g) const {
    return cells_[Slot(g)].inflation_count > 0;
  }
  int inflation_cells() const { return inflation_cells_; }
  // The counter behind InflatedAt (tests, diagnostics). Precondition:
  // Contains(g).
  int InflationCountAt(const Index3& g) const {
    return cells_[Slot(g)].inflation_count;
  }

 private:
  friend class OccupancyMap;
  friend class OccupancyMapImpl;  // occupancy_map.cc: fusion, scrolling

  static int Wrap(int v, int n) {
    const int r = v % n;
    return r < 0 ? r + n : r;
  }
  // Wrap(origin + local) from origin_wrap = Wrap(origin) and a local index
  // in [0, n): one conditional subtraction instead of a division.
  static int WrapLocal(int origin_wrap, int local, int n) {
    const int v = origin_wrap + local;
    return v >= n ? v - n : v;
  }
  // Slot(origin_ + local) for a local index inside the window, given
  // Wrap(origin_) per axis.
  int64_t SlotOfLocal(const Index3& local, const Index3& origin_wrap) const {
    const int x = WrapLocal(origin_wrap.x(), local.x(), size_.x());
    const int y = WrapLocal(origin_wrap.y(), local.y(), size_.y());
    const int z = WrapLocal(origin_wrap.z(), local.z(), size_.z());
    return (int64_t{z} * size_.y() + y) * size_.x() + x;
  }

  // One slot, stored together (array of structs, 8 bytes) so that an
  // update touches one cache line. Whether it changed since the last
  // write-back to the octree is its bit in dirty_bits_.
  struct Cell {
    float log_odds = 0.0f;  // meaningful only where state != kUnknown
    // Number of occupied cells (in the window) within the inflation radius.
    uint16_t inflation_count = 0;
    uint8_t state = 0;  // CellState
  };

  Index3 origin_ = Index3::Zero();
  Index3 size_ = Index3::Zero();
  int inflation_cells_ = 0;
  std::vector<Cell> cells_;  // per slot
  // Per-scan deduplication marks of an insert, one bit per cell by local
  // index (see occupancy_map.cc), kept apart so that ray steps over cells
  // already seen in this scan touch one bit each.
  std::vector<uint64_t> seen_bits_;
  std::vector<uint64_t> endpoint_bits_;
  // One bit per slot: the cell is free at the clamp (state kFree, log-odds
  // clamping_min), where a miss changes nothing. Kept by every write of a
  // cell (occupancy_map.cc), so that the projective insert skips those
  // cells reading 72 KB (the default window) instead of the 4.6 MB of cells.
  std::vector<uint64_t> free_clamp_bits_;
  // One bit per slot each, kept by the same writes: the cell is occupied
  // (a cache of its state), and the cell changed since the last write-back
  // to the octree (the only record of that). A scroll visits only the
  // cells of its slabs whose bits are set (window_sync.cc), reading 72 KB
  // each instead of the cells.
  std::vector<uint64_t> occupied_bits_;
  std::vector<uint64_t> dirty_bits_;
  // Whether the marks may hold bits of an earlier scan (a ray-cast scan
  // leaves them set; a projective scan clears what it set).
  bool marks_dirty_ = false;
  // Projective insert scratch (projective_integration.cc: the min-depth
  // table of the last frame, the endpoint rows, the row tests), kept to
  // avoid allocations per frame.
  std::vector<float> depth_min_table_;
  std::vector<float> projective_rows_;
  std::vector<int> projective_cells_;
  std::vector<uint8_t> projective_fresh_;
  std::vector<int> projective_fresh_u_;
  std::vector<float> projective_row_test_;
  std::vector<double> projective_row_bounds_;
  // Offsets (cells) of the inflation sphere.
  std::vector<Index3> inflation_offsets_;
  // The same sphere as rows along x: the offsets (dx, dy, dz) with
  // |dx| <= half_x, one row per (dy, dz) that has any.
  struct InflationRow {
    int dy, dz, half_x;
  };
  std::vector<InflationRow> inflation_rows_;
  // The rows as slot runs from a cell whose sphere neither leaves the
  // window nor wraps: the row's first slot relative to the cell's, and its
  // length 2 half_x + 1.
  struct InflationRun {
    int64_t first;
    int count;
  };
  std::vector<InflationRun> inflation_runs_;
  // Insert scratch: endpoint cells outside the window, an open-addressing
  // set whose entries carry far_generation_ (see occupancy_map.cc).
  std::vector<uint64_t> far_table_;
  uint16_t far_generation_ = 0;
  bool octree_inner_stale_ = false;  // leaves written without inner update
  // config.bounds_m as cell indices (cells whose centre is inside,
  // inclusive), set by the map's constructor (CellBounds).
  Index3 bound_lo_ = Index3::Zero();
  Index3 bound_hi_ = Index3::Zero();
  // Cells that left the window in a scroll and are not yet written back to
  // the octree (map_internal.h, DeferWriteBack): log-odds, NaN for unknown
  // (the node is deleted). Queries that fall back to the octree read these
  // first.
  PendingWriteBacks pending_;
};

}  // namespace blindspot::map

#endif  // BLINDSPOT_CORE_MAP_LOCAL_WINDOW_H_
