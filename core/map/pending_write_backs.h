// PendingWriteBacks: the cells that left the dense window in a scroll and are
// not yet written back to the octree of record (occupancy_map.h,
// deferred_write_back_cells_per_insert).
//
// A scroll appends the dirty cells of each leaving box as one run, in the
// order the scroll walks them (global z, then y, then x, ascending): an
// append is a store, with no hashing. A cell is in at most one run while it
// is pending (a cell leaves the window again only after it came back, which
// took it out). Lookups of one cell test the runs' boxes and binary-search
// the runs that contain it; the cells of an entering box are found in the
// runs whose boxes meet it; the write-back takes the oldest runs first. A
// cell pending again after it came back is written back at its newer place
// in the queue (the hash map and order list this replaced wrote its newest
// value at its first place): the same values reach the octree, in another
// order, and every query reads the same state either way.
//
// Thread safety: thread-compatible.
#ifndef BLINDSPOT_CORE_MAP_PENDING_WRITE_BACKS_H_
#define BLINDSPOT_CORE_MAP_PENDING_WRITE_BACKS_H_

#include <Eigen/Core>
#include <algorithm>
#include <cassert>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <utility>
#include <vector>

namespace blindspot::map {

class PendingWriteBacks {
 public:
  using Index3 = Eigen::Vector3i;

  // Opens a run for cells of the box [lo, hi) (global indices); Append then
  // adds its cells in ascending (z, y, x) order, and EndRun closes it.
  void BeginRun(const Index3& lo, const Index3& hi) {
    Run run;
    run.lo = lo;
    run.hi = hi;
    if (!spare_.empty()) {
      run.entries = std::move(spare_.back());
      spare_.pop_back();
      run.entries.clear();
    }
    runs_.push_back(std::move(run));
    open_ = true;
  }
  // `g` must lie in the open run's box, after the cells appended before
  // it in (z, y, x) order, and must not be pending already.
  void Append(const Index3& g, float value) {
    assert(open_);
    Run& run = runs_.back();
    const uint64_t key = SortKey(g);
    assert(run.entries.empty() || run.entries.back().key < key);
    run.entries.push_back({key, value, true});
    ++run.live;
    ++live_;
  }
  void EndRun() {
    assert(open_);
    open_ = false;
    if (runs_.back().entries.empty()) Recycle(runs_.size() - 1);
  }

  bool empty() const { return live_ == 0; }
  size_t size() const { return live_; }

  // The pending value of `g`, or null when it is not pending.
  const float* Find(const Index3& g) const {
    if (live_ == 0) return nullptr;
    for (const Run& run : runs_) {
      const size_t i = Lookup(run, g);
      if (i != kNone) return &run.entries[i].value;
    }
    return nullptr;
  }
  // Takes `g` out; true (and its value) when it was pending.
  bool Take(const Index3& g, float* value) {
    if (live_ == 0) return false;
    for (Run& run : runs_) {
      const size_t i = Lookup(run, g);
      if (i == kNone) continue;
      *value = run.entries[i].value;
      Kill(&run, &run.entries[i]);
      return true;
    }
    return false;
  }

  // Takes out every pending cell of the box [lo, hi), calling fn(g, value)
  // for each.
  template <typename Fn>
  void TakeInBox(const Index3& lo, const Index3& hi, Fn fn) {
    if (live_ == 0) return;
    for (Run& run : runs_) {
      if (run.live == 0 || !BoxesMeet(run.lo, run.hi, lo, hi)) continue;
      for (Entry& e : run.entries) {
        if (!e.live) continue;
        const Index3 g = IndexOf(e.key);
        if ((g.array() < lo.array()).any() || (g.array() >= hi.array()).any()) {
          continue;
        }
        fn(g, e.value);
        Kill(&run, &e);
      }
    }
  }

  // Takes out up to `max_cells` pending cells, oldest first, calling
  // fn(g, value) for each; returns how many.
  template <typename Fn>
  size_t TakeOldest(size_t max_cells, Fn fn) {
    size_t taken = 0;
    while (taken < max_cells && !runs_.empty()) {
      Run& run = runs_.front();
      if (run.live == 0) {
        Recycle(0);
        continue;
      }
      while (taken < max_cells && run.next < run.entries.size()) {
        Entry& e = run.entries[run.next++];
        if (!e.live) continue;
        fn(IndexOf(e.key), e.value);
        Kill(&run, &e);
        ++taken;
      }
      if (run.next < run.entries.size()) break;
      Recycle(0);
    }
    // Runs emptied by lookups or loads at the back of the queue (one
    // emptied in the middle waits until it is at the front; lookups skip
    // it).
    while (!runs_.empty() && runs_.back().live == 0) Recycle(runs_.size() - 1);
    return taken;
  }

  // Heap bytes held (entries of the runs and of the spare buffers).
  uint64_t MemoryBytes() const {
    uint64_t bytes = 0;
    for (const Run& run : runs_) bytes += run.entries.capacity();
    for (const auto& s : spare_) bytes += s.capacity();
    return bytes * sizeof(Entry) + runs_.size() * sizeof(Run);
  }

 private:
  // Packed (z, y, x), each offset into 16 bits as the octree's keys are:
  // ascending keys are ascending (z, y, x).
  static constexpr int kOffset = 1 << 15;
  static uint64_t SortKey(const Index3& g) {
    return (uint64_t(uint16_t(g.z() + kOffset)) << 32) |
           (uint64_t(uint16_t(g.y() + kOffset)) << 16) |
           uint64_t(uint16_t(g.x() + kOffset));
  }
  static Index3 IndexOf(uint64_t key) {
    return Index3(int(key & 0xffff) - kOffset,
                  int((key >> 16) & 0xffff) - kOffset,
                  int((key >> 32) & 0xffff) - kOffset);
  }
  static bool BoxesMeet(const Index3& a_lo, const Index3& a_hi,
                        const Index3& b_lo, const Index3& b_hi) {
    return (a_lo.array() < b_hi.array()).all() &&
           (b_lo.array() < a_hi.array()).all();
  }

  struct Entry {
    uint64_t key;
    float value;
    bool live;
  };
  struct Run {
    Index3 lo, hi;
    std::vector<Entry> entries;  // ascending keys
    size_t next = 0;             // the write-back's cursor
    size_t live = 0;
  };

  // The index of g's live entry in `run`, or kNone.
  static constexpr size_t kNone = ~size_t{0};
  static size_t Lookup(const Run& run, const Index3& g) {
    if (run.live == 0 || (g.array() < run.lo.array()).any() ||
        (g.array() >= run.hi.array()).any()) {
      return kNone;
    }
    const uint64_t key = SortKey(g);
    auto it =
        std::lower_bound(run.entries.begin(), run.entries.end(), key,
                         [](const Entry& e, uint64_t k) { return e.key < k; });
    if (it == run.entries.end() || it->key != key || !it->live) return kNone;
    return static_cast<size_t>(it - run.entries.begin());
  }
  void Kill(Run* run, Entry* e) {
    e->live = false;
    --run->live;
    --live_;
  }
  // Drops run i (empty or consumed), keeping its buffer for a later run.
  void Recycle(size_t i) {
    if (runs_[i].entries.capacity() > 0 && spare_.size() < kMaxSpare) {
      spare_.push_back(std::move(runs_[i].entries));
    }
    runs_.erase(runs_.begin() + static_cast<std::ptrdiff_t>(i));
  }
  static constexpr size_t kMaxSpare = 4;

  std::deque<Run> runs_;  // oldest first
  std::vector<std::vector<Entry>> spare_;
  size_t live_ = 0;
  bool open_ = false;  // between BeginRun and EndRun
};

}  // namespace blindspot::map

#endif  // BLINDSPOT_CORE_MAP_PENDING_WRITE_BACKS_H_
