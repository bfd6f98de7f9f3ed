// The window and the octree of record (map_internal.h, OccupancyMapImpl):
// loading window cells from the octree, writing them back (at once, or
// deferred and flushed a bounded number per insert), scrolling the window
// (MoveOrigin), the inflation counters' recomputation, SetRegion and the
// resampling of a loaded tree onto this grid.
//
// Inflation counters: every window cell counts the occupied window cells
// whose centres lie within inflation_radius_m of its centre. They are
// updated incrementally when a cell enters or leaves the occupied state
// (AdjustInflation) and on a scroll (MoveOrigin). They are exact for cells
// at least inflation_cells() from the window border; elsewhere
// IsInflatedOccupied brute-forces the sphere (window where inside, octree
// outside).
#include <octomap/OcTree.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "core/map/map_internal.h"

namespace blindspot::map {

void OccupancyMapImpl::FlushPending(size_t max_cells) {
  // The runs come in their walk's order (z, y, x ascending), so consecutive
  // keys share most of their octree path.
  OctreeLeafWriter writer(&tree_);
  w_.pending_.TakeOldest(max_cells, [&](const Index3& g, float value) {
    ApplyToOctree(KeyOf(g), value, &writer);
  });
}

void OccupancyMapImpl::FlushPendingAfterInsert() {
  if (w_.pending_.empty()) return;
  FlushPending(std::max<size_t>(
      static_cast<size_t>(config_.deferred_write_back_cells_per_insert),
      (w_.pending_.size() + 3) / 4));
}

void OccupancyMapImpl::LoadAll() {
  LoadBox(w_.origin_, w_.origin_ + w_.size_);
  RecomputeInflation();
}

void OccupancyMapImpl::LoadBox(const Index3& lo, const Index3& hi,
                               std::vector<LoadedCell>* occupied) {
  LoadBoxFromOctree(lo, hi, occupied);
  const Box box{lo, hi};
  LoadPendingInBoxes(&box, 1, occupied);
}

void OccupancyMapImpl::LoadBoxFromOctree(const Index3& lo, const Index3& hi,
                                         std::vector<LoadedCell>* occupied) {
  if ((lo.array() >= hi.array()).any()) return;
  LocalWindow::Cell* const cells = w_.cells_.data();
  // Every cell unknown and clean first: a run of a row at a time, its bits
  // (free clamp, occupied, dirty: all clear for an unknown cell) a word at
  // a time.
  ForEachRunInBox(lo, hi, [&](int64_t first, int count, int, int, int) {
    std::fill(cells + first, cells + first + count, LocalWindow::Cell{});
    ClearBitRun(w_.free_clamp_bits_.data(), first, count);
    ClearBitRun(w_.occupied_bits_.data(), first, count);
    ClearBitRun(w_.dirty_bits_.data(), first, count);
  });
  Index3 klo, khi;  // the part of the box with octree keys, inclusive
  for (int i = 0; i < 3; ++i) {
    klo[i] = std::max(lo[i], kMinIndex);
    khi[i] = std::min(hi[i] - 1, kMaxIndex);
    if (klo[i] > khi[i]) return;
  }
  for (auto it = tree_.begin_leafs_bbx(KeyOf(klo), KeyOf(khi)),
            end = tree_.end_leafs_bbx();
       it != end; ++it) {
    // A leaf at depth d covers 2^(16 - d) cells per axis; its key is
    // that block's centre key.
    const int cells_per_axis = 1 << (kTreeDepth - it.getDepth());
    const octomap::OcTreeKey key = it.getKey();
    Index3 leaf_lo, leaf_hi;
    for (int i = 0; i < 3; ++i) {
      const int base = (int{key[i]} & ~(cells_per_axis - 1)) -
                       static_cast<int>(kOctreeKeyOffset);
      leaf_lo[i] = std::max(base, klo[i]);
      leaf_hi[i] = std::min(base + cells_per_axis - 1, khi[i]);
    }
    const float log_odds = it->getLogOdds();
    const uint8_t state = static_cast<uint8_t>(StateOf(log_odds));
    const bool note =
        occupied != nullptr && state == uint8_t(CellState::kOccupied);
    ForEachInBox(leaf_lo, leaf_hi + Index3::Ones(),
                 [&](const Index3& g, int64_t slot) {
                   cells[slot].log_odds = log_odds;
                   cells[slot].state = state;
                   NoteCachedBits(slot, state, log_odds);
                   if (note) occupied->push_back({g, slot});
                 });
  }
}

void OccupancyMapImpl::LoadPendingInBoxes(const Box* boxes, int num_boxes,
                                          std::vector<LoadedCell>* occupied) {
  // Cells pending since an earlier scroll are newer than the octree: they
  // come back into the window (dirty: the octree still lacks them).
  LocalWindow::Cell* const cells = w_.cells_.data();
  for (int b = 0; b < num_boxes; ++b) {
    w_.pending_.TakeInBox(boxes[b].lo, boxes[b].hi,
                          [&](const Index3& g, float value) {
                            const int64_t slot = w_.Slot(g);
                            LocalWindow::Cell& c = cells[slot];
                            if (std::isnan(value)) {
                              c.state = uint8_t(CellState::kUnknown);
                              c.log_odds = 0.0f;
                            } else {
                              c.log_odds = value;
                              c.state = static_cast<uint8_t>(StateOf(value));
                              if (occupied != nullptr &&
                                  c.state == uint8_t(CellState::kOccupied)) {
                                occupied->push_back({g, slot});
                              }
                            }
                            MarkDirty(slot);
                            NoteCachedBits(slot, c.state, c.log_odds);
                          });
  }
}

void OccupancyMapImpl::Sync() {
  FlushAllPending();
  OctreeLeafWriter writer(&tree_);  // the window's rows in x order
  ForEachWindowCell(
      [&](const Index3& g, int64_t slot) { WriteBack(g, slot, &writer); });
  if (w_.octree_inner_stale_) {
    tree_.updateInnerOccupancy();
    tree_.prune();
    w_.octree_inner_stale_ = false;
  }
}

void OccupancyMapImpl::AdjustInflationInBox(const Index3& g, const Index3& lo,
                                            const Index3& hi, int delta) {
  // A cell farther than the sphere's reach from the box on an axis (the
  // far part of a leaving slab thicker than the radius) adds to none.
  const int r = w_.inflation_cells_;
  if ((g.array() < lo.array() - r).any() ||
      (g.array() >= hi.array() + r).any()) {
    return;
  }
  const Index3& n = w_.size_;
  const Index3& o = w_.origin_;
  LocalWindow::Cell* const cells = w_.cells_.data();
  // A cell q of the box has local index q - o in [0, n): its slot
  // coordinates by LocalWindow::WrapLocal.
  const int ox = LocalWindow::Wrap(o.x(), n.x());
  const int oy = LocalWindow::Wrap(o.y(), n.y());
  const int oz = LocalWindow::Wrap(o.z(), n.z());
  for (const LocalWindow::InflationRow& row : w_.inflation_rows_) {
    const int y = g.y() + row.dy, z = g.z() + row.dz;
    if (y < lo.y() || y >= hi.y() || z < lo.z() || z >= hi.z()) continue;
    const int x0 = std::max(g.x() - row.half_x, lo.x());
    const int x1 = std::min(g.x() + row.half_x, hi.x() - 1);
    if (x0 > x1) continue;
    const int sx = LocalWindow::WrapLocal(ox, x0 - o.x(), n.x());
    const int sy = LocalWindow::WrapLocal(oy, y - o.y(), n.y());
    const int sz = LocalWindow::WrapLocal(oz, z - o.z(), n.z());
    LocalWindow::Cell* const row_cells =
        cells + (int64_t{sz} * n.y() + sy) * n.x();
    const int count = x1 - x0 + 1;
    const int first = std::min(count, n.x() - sx);  // before the wrap
    AddToInflationRun(row_cells + sx, first, delta);
    AddToInflationRun(row_cells, count - first, delta);
  }
}

void OccupancyMapImpl::RecomputeInflation() {
  for (LocalWindow::Cell& c : w_.cells_) c.inflation_count = 0;
  ForEachWindowCell([&](const Index3& g, int64_t slot) {
    if (w_.cells_[slot].state == uint8_t(CellState::kOccupied)) {
      AdjustInflation(g, slot, 1);
    }
  });
}

int OccupancyMapImpl::DifferenceBoxes(const Index3& a, const Index3& b,
                                      const Index3& n, Box out[3]) {
  int count = 0;
  Index3 lo = a, hi = a + n;  // axes < i: overlap; axes > i: all of a
  for (int i = 0; i < 3; ++i) {
    const int a_lo = a[i], a_hi = a[i] + n[i];
    const int b_lo = b[i], b_hi = b[i] + n[i];
    Box box{lo, hi};
    if (a_lo < b_lo) {
      box.lo[i] = a_lo;
      box.hi[i] = b_lo;
      out[count++] = box;
    } else if (a_hi > b_hi) {
      box.lo[i] = b_hi;
      box.hi[i] = a_hi;
      out[count++] = box;
    }
    lo[i] = std::max(a_lo, b_lo);
    hi[i] = std::min(a_hi, b_hi);
  }
  return count;
}

void OccupancyMapImpl::MoveOrigin(const Index3& new_origin) {
  const Index3 old_origin = w_.origin_;
  const Index3& n = w_.size_;
  const Index3 shift = new_origin - old_origin;
  if ((shift.array().abs() >= n.array()).any()) {
    FlushAllPending();
    OctreeLeafWriter writer(&tree_);
    ForEachWindowCell(
        [&](const Index3& g, int64_t slot) { WriteBack(g, slot, &writer); });
    w_.origin_ = new_origin;
    LoadAll();
    return;
  }
  constexpr uint8_t kOcc = uint8_t(CellState::kOccupied);
  LocalWindow::Cell* const cells = w_.cells_.data();
  Box leaving[3], entering[3];
  const int num_leaving = DifferenceBoxes(old_origin, new_origin, n, leaving);
  const int num_entering = DifferenceBoxes(new_origin, old_origin, n, entering);
  // The cells in both windows.
  Index3 stay_lo, stay_hi;
  for (int i = 0; i < 3; ++i) {
    stay_lo[i] = std::max(old_origin[i], new_origin[i]);
    stay_hi[i] = std::min(old_origin[i], new_origin[i]) + n[i];
  }
  // Only the occupied (inflation) and dirty (write-back) cells of the
  // leaving slabs need anything.
  const uint64_t* const occupied_bits = w_.occupied_bits_.data();
  OctreeLeafWriter writer(&tree_);  // deferral off: in the walk's order
  // Each leaving box's dirty cells are one pending run, appended in the
  // walk's order.
  for (int b = 0; b < num_leaving; ++b) {
    if (DeferringWriteBack())
      w_.pending_.BeginRun(leaving[b].lo, leaving[b].hi);
    ForEachMarkedInBox(leaving[b].lo, leaving[b].hi, occupied_bits,
                       w_.dirty_bits_.data(),
                       [&](const Index3& g, int64_t slot) {
                         if (cells[slot].state == kOcc) {
                           // Step 1: only the staying cells' counters.
                           AdjustInflationInBox(g, stay_lo, stay_hi, -1);
                         }
                         DeferWriteBack(g, slot, &writer);
                       });
    if (DeferringWriteBack()) w_.pending_.EndRun();
  }
  w_.origin_ = new_origin;
  std::vector<LoadedCell> loaded;
  for (int b = 0; b < num_entering; ++b) {
    LoadBoxFromOctree(entering[b].lo, entering[b].hi, &loaded);
  }
  LoadPendingInBoxes(entering, num_entering, &loaded);
  // The entering cells that are occupied now, each once (the boxes are
  // disjoint; a cell may be listed by its leaf and by a pending value).
  std::sort(
      loaded.begin(), loaded.end(),
      [](const LoadedCell& a, const LoadedCell& b) { return a.slot < b.slot; });
  for (size_t i = 0; i < loaded.size(); ++i) {
    if (i > 0 && loaded[i].slot == loaded[i - 1].slot) continue;
    if (cells[loaded[i].slot].state == kOcc) {
      AdjustInflation(loaded[i].g, loaded[i].slot, 1);
    }
  }
  // Step 4: staying cells within r of an entering box.
  const int r = w_.inflation_cells_;
  Box band[3];
  for (int b = 0; b < num_entering; ++b) {
    for (int i = 0; i < 3; ++i) {
      band[b].lo[i] = std::max(stay_lo[i], entering[b].lo[i] - r);
      band[b].hi[i] = std::min(stay_hi[i], entering[b].hi[i] + r);
    }
  }
  for (int b = 0; b < num_entering; ++b) {
    if ((band[b].lo.array() >= band[b].hi.array()).any()) continue;
    ForEachMarkedInBox(band[b].lo, band[b].hi, occupied_bits, nullptr,
                       [&](const Index3& g, int64_t) {
                         // Visited in an earlier band?
                         for (int e = 0; e < b; ++e) {
                           if (InBox(g, band[e])) return;
                         }
                         // The entering boxes are disjoint: each entering
                         // cell of the sphere once.
                         for (int e = 0; e < num_entering; ++e) {
                           AdjustInflationInBox(g, entering[e].lo,
                                                entering[e].hi, 1);
                         }
                       });
  }
}

void OccupancyMapImpl::SetRegion(const Eigen::AlignedBox3d& box,
                                 CellState state) {
  if (box.isEmpty()) return;
  Index3 lo, hi;
  for (int i = 0; i < 3; ++i) {
    lo[i] = std::max(bound_lo_[i], FirstCentreAtOrAbove(box.min()[i]));
    hi[i] = std::min(bound_hi_[i], LastCentreAtOrBelow(box.max()[i]));
    if (lo[i] > hi[i]) return;
  }
  const float value = state == CellState::kOccupied ? clamp_max_ : clamp_min_;
  for (int z = lo.z(); z <= hi.z(); ++z) {
    for (int y = lo.y(); y <= hi.y(); ++y) {
      for (int x = lo.x(); x <= hi.x(); ++x) {
        const Index3 g(x, y, z);
        if (w_.Contains(g)) {
          SetWindowCell(g, w_.Slot(g), state, value);
        } else if (state == CellState::kUnknown) {
          DropPending(KeyOf(g));
          DeleteCell(&tree_, KeyOf(g));
          w_.octree_inner_stale_ = true;
        } else {
          DropPending(KeyOf(g));
          tree_.setNodeValue(KeyOf(g), value, /*lazy_eval=*/true);
          w_.octree_inner_stale_ = true;
        }
      }
    }
  }
}

void OccupancyMapImpl::ResampleFrom(const octomap::OcTree& source) {
  const double tol = kCellRoundingTolerance * res_;
  for (auto it = source.begin_leafs(); it != source.end_leafs(); ++it) {
    const float value = it->getLogOdds();
    const double half = 0.5 * it.getSize();
    const octomap::point3d c = it.getCoordinate();
    Index3 lo, hi;
    for (int i = 0; i < 3; ++i) {
      // Cells [j * res, (j + 1) * res) overlapping the leaf with positive
      // volume.
      lo[i] = std::max(kMinIndex, ToIndex((c(i) - half + tol) * inv_res_));
      hi[i] =
          std::min(kMaxIndex,
                   ToIndex(-std::floor(-((c(i) + half - tol) * inv_res_))) - 1);
      hi[i] = std::max(hi[i], lo[i]);
    }
    for (int z = lo.z(); z <= hi.z(); ++z) {
      for (int y = lo.y(); y <= hi.y(); ++y) {
        for (int x = lo.x(); x <= hi.x(); ++x) {
          const octomap::OcTreeKey key = KeyOf(Index3(x, y, z));
          const octomap::OcTreeNode* node = tree_.search(key);
          if (node != nullptr && node->getLogOdds() >= value) continue;
          tree_.setNodeValue(key, value, /*lazy_eval=*/true);
        }
      }
    }
  }
  tree_.updateInnerOccupancy();
  tree_.prune();
}

}  // namespace blindspot::map
