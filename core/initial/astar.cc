#include "core/initial/astar.h"

#include <sys/mman.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <functional>

#include "absl/strings/str_cat.h"
#include "core/initial/plan_error.h"

namespace blindspot::initial {
namespace {

using map::Index3;

// The 26 neighbour offsets and their lengths in cells.
struct Neighbour {
  Index3 offset;
  float length;
  bool diagonal;  // more than one axis changes
};

// Whether the cells swept by the diagonal move cell -> cell + offset (all
// cells differing from `cell` in a non-empty proper subset of the moved
// axes) are passable.
template <typename Passable>
bool DiagonalClear(const Index3& cell, const Index3& offset,
                   const Passable& passable) {
  for (int mask = 1; mask < 7; ++mask) {
    Index3 d = Index3::Zero();
    bool proper = false;
    for (int ax = 0; ax < 3; ++ax) {
      if ((mask >> ax) & 1) d[ax] = offset[ax];
    }
    if (d == Index3::Zero() || d == offset) continue;
    // Only subsets of the moved axes.
    for (int ax = 0; ax < 3; ++ax) {
      if (((mask >> ax) & 1) && offset[ax] == 0) proper = true;
    }
    if (proper) continue;  // duplicates a subset with fewer axes
    if (!passable(cell + d)) return false;
  }
  return true;
}

const std::array<Neighbour, 26>& Neighbours() {
  static const std::array<Neighbour, 26> kNeighbours = [] {
    std::array<Neighbour, 26> n{};
    int k = 0;
    for (int dz = -1; dz <= 1; ++dz) {
      for (int dy = -1; dy <= 1; ++dy) {
        for (int dx = -1; dx <= 1; ++dx) {
          if (dx == 0 && dy == 0 && dz == 0) continue;
          n[k].offset = Index3(dx, dy, dz);
          n[k].length =
              static_cast<float>(std::sqrt(dx * dx + dy * dy + dz * dz));
          n[k].diagonal = std::abs(dx) + std::abs(dy) + std::abs(dz) > 1;
          ++k;
        }
      }
    }
    return n;
  }();
  return kNeighbours;
}

// Octile distance in 3D, in cells: the length of the shortest
// 26-connected path in an empty grid.
float Octile(const Index3& a, const Index3& b) {
  std::array<int, 3> d = {std::abs(a.x() - b.x()), std::abs(a.y() - b.y()),
                          std::abs(a.z() - b.z())};
  std::sort(d.begin(), d.end());  // d[0] <= d[1] <= d[2]
  constexpr float kSqrt2 = 1.41421356f;
  constexpr float kSqrt3 = 1.73205081f;
  return kSqrt3 * d[0] + kSqrt2 * (d[1] - d[0]) + (d[2] - d[1]);
}

// The global index of the window cell stored in `slot`: the inverse of
// LocalWindow::Slot over the cells the window contains.
Index3 CellOfSlot(const map::LocalWindow& window, int64_t slot) {
  const Index3& size = window.size();
  const Index3& origin = window.origin();
  const int64_t plane = int64_t{size.x()} * size.y();
  const int s[3] = {static_cast<int>(slot % size.x()),
                    static_cast<int>((slot / size.x()) % size.y()),
                    static_cast<int>(slot / plane)};
  Index3 cell;
  for (int ax = 0; ax < 3; ++ax) {
    // The cell g in [origin, origin + size) with g = s (mod size).
    int d = (s[ax] - origin[ax]) % size[ax];
    if (d < 0) d += size[ax];
    cell[ax] = origin[ax] + d;
  }
  return cell;
}

using HeapEntry = std::pair<float, int32_t>;
struct HeapGreater {
  bool operator()(const HeapEntry& a, const HeapEntry& b) const {
    return a.first > b.first;
  }
};

}  // namespace

AstarSearch::NodeStorage::NodeStorage(NodeStorage&& other) noexcept
    : nodes_(other.nodes_), count_(other.count_), bytes_(other.bytes_) {
  other.nodes_ = nullptr;
  other.count_ = 0;
  other.bytes_ = 0;
}

AstarSearch::NodeStorage& AstarSearch::NodeStorage::operator=(
    NodeStorage&& other) noexcept {
  if (this != &other) {
    Release();
    std::swap(nodes_, other.nodes_);
    std::swap(count_, other.count_);
    std::swap(bytes_, other.bytes_);
  }
  return *this;
}

AstarSearch::NodeStorage::~NodeStorage() { Release(); }

void AstarSearch::NodeStorage::Release() {
  if (nodes_ != nullptr) munmap(nodes_, bytes_);
  nodes_ = nullptr;
  count_ = 0;
  bytes_ = 0;
}

AstarSearch::NodeScratch& AstarSearch::ThreadNodeScratch() {
  thread_local NodeScratch scratch;
  return scratch;
}

bool AstarSearch::NodeStorage::Reset(int64_t count) {
  Release();
  if (count <= 0) return true;
  const size_t bytes = static_cast<size_t>(count) * sizeof(Node);
  // Anonymous private mappings read as zero: all-zero nodes are unreached.
  // Populated at once: one batch is far cheaper than a page fault per page
  // first touched by later searches.
  void* p = mmap(nullptr, bytes, PROT_READ | PROT_WRITE,
                 MAP_PRIVATE | MAP_ANONYMOUS | MAP_POPULATE, -1, 0);
  if (p == MAP_FAILED) return false;
  nodes_ = static_cast<Node*>(p);
  count_ = count;
  bytes_ = bytes;
  return true;
}

bool AstarSearch::Passable(const map::OccupancyMap& map,
                           const Index3& cell) const {
  const map::LocalWindow& window = map.window();
  if (!window.Contains(cell) || !map.InBounds(cell)) return false;
  if (config_.unknown_is_occupied &&
      window.StateAt(cell) == map::CellState::kUnknown) {
    return false;
  }
  if (window.ContainsWithMargin(cell, window.inflation_cells())) {
    return !window.InflatedAt(cell);
  }
  return !map.IsInflatedOccupied(cell);
}

absl::StatusOr<AstarResult> AstarSearch::Search(
    const map::OccupancyMap& map, const Eigen::Vector3d& start_world,
    const Eigen::Vector3d& goal_world, bool allow_partial) {
  return LevelFirst(map, start_world, goal_world, allow_partial,
                    /*to_border=*/false);
}

absl::StatusOr<AstarResult> AstarSearch::SearchToBorder(
    const map::OccupancyMap& map, const Eigen::Vector3d& start_world,
    const Eigen::Vector3d& toward_world) {
  return LevelFirst(map, start_world, toward_world, /*allow_partial=*/false,
                    /*to_border=*/true);
}

absl::StatusOr<AstarResult> AstarSearch::LevelFirst(
    const map::OccupancyMap& map, const Eigen::Vector3d& start_world,
    const Eigen::Vector3d& goal_world, bool allow_partial, bool to_border) {
  // Level first: a search confined to the altitudes of start and goal
  // (grown by level_band_m); only when it cannot reach the goal, the full
  // 3D search. Unknown space above a wall's seen part is free for the
  // optimistic planner, so an unconstrained search would often climb over
  // walls whose tops it has never seen when a level way exists.
  if (config_.level_band_m >= 0.0) {
    absl::StatusOr<AstarResult> level =
        SearchIn(map, start_world, goal_world, allow_partial, true, to_border);
    if (level.ok() && level->reached_goal) return level;
    if (!level.ok() && GetPlanError(level.status()) != PlanError::kNoPath &&
        GetPlanError(level.status()) != PlanError::kSearchLimit) {
      return level;  // start or goal errors: the full search fails alike
    }
    const int level_expansions = level.ok() ? level->expansions : 0;
    absl::StatusOr<AstarResult> full =
        SearchIn(map, start_world, goal_world, allow_partial, false, to_border);
    if (full.ok()) full->expansions += level_expansions;
    return full;
  }
  return SearchIn(map, start_world, goal_world, allow_partial, false,
                  to_border);
}

absl::StatusOr<AstarResult> AstarSearch::SearchIn(
    const map::OccupancyMap& map, const Eigen::Vector3d& start_world,
    const Eigen::Vector3d& goal_world, bool allow_partial, bool level,
    bool to_border) {
  const map::LocalWindow& window = map.window();
  const Index3 start = map.IndexOf(start_world);
  const Index3 goal = map.IndexOf(goal_world);
  if (!window.Contains(start) || !map.InBounds(start)) {
    return MakePlanError(PlanError::kStartOutsideMap,
                         absl::StrCat("start (", start_world.x(), ", ",
                                      start_world.y(), ", ", start_world.z(),
                                      ") is outside the local window or map "
                                      "bounds"));
  }
  if (map.State(start) == map::CellState::kOccupied) {
    return MakePlanError(
        PlanError::kStartInObstacle,
        absl::StrCat("start (", start_world.x(), ", ", start_world.y(), ", ",
                     start_world.z(), ") lies in an occupied cell"));
  }
  if (!to_border && !allow_partial && !Passable(map, goal)) {
    return MakePlanError(PlanError::kNoPath,
                         "goal cell is not passable (occupied after inflation,"
                         " outside the window or bounds, or unknown in "
                         "conservative mode)");
  }

  // Search volume: box around start and goal grown by the margin, in cells,
  // intersected with the window.
  const int margin =
      static_cast<int>(std::ceil(config_.search_margin_m / map.resolution()));
  Index3 lo = start.cwiseMin(goal) - Index3::Constant(margin);
  Index3 hi = start.cwiseMax(goal) + Index3::Constant(margin);
  if (level) {
    const int band =
        static_cast<int>(std::ceil(config_.level_band_m / map.resolution()));
    lo.z() = std::min(start.z(), goal.z()) - band;
    hi.z() = std::max(start.z(), goal.z()) + band;
  }
  lo = lo.cwiseMax(window.origin());
  hi = hi.cwiseMin(window.origin() + window.size() - Index3::Ones());

  // Cells only inflated (not raw occupied) are passable near the start so a
  // vehicle brushing a wall can leave it.
  // Only when the start itself is inflated: a free start must not walk
  // into inflation (the path would end in it, or graze it).
  const int escape_cells =
      map.IsInflatedOccupied(start) ? window.inflation_cells() + 1 : -1;
  // An escape cell is no nearer an occupied cell than the start cell, and
  // is entered only from another inflated cell (below): the guide leaves
  // the start's inflation and never enters inflation again
  // (OccupancyMap::EscapeFloorM).
  const double escape_floor =
      escape_cells >= 0 ? map.EscapeFloorM(map.CenterOf(start)) : 0.0;
  auto passable = [&](const Index3& c) {
    if (Passable(map, c)) return true;
    if ((c - start).cwiseAbs().maxCoeff() > escape_cells) return false;
    if (map.OccupiedDistanceInReachM(map.CenterOf(c)) < escape_floor) {
      return false;
    }
    if (config_.unknown_is_occupied &&
        window.StateAt(c) == map::CellState::kUnknown) {
      return false;
    }
    return map.InBounds(c) && map.State(c) != map::CellState::kOccupied;
  };

  NodeScratch& scratch = ThreadNodeScratch();
  NodeStorage& nodes = scratch.nodes;
  if (nodes.size() < window.num_cells()) {
    if (!nodes.Reset(window.num_cells())) {
      return absl::ResourceExhaustedError(
          absl::StrCat("A* could not allocate ", window.num_cells(),
                       " nodes for the local window"));
    }
    scratch.generation = 0;
  }
  if (++scratch.generation == 0) {  // wrapped: clear the stamps once
    for (int64_t i = 0; i < nodes.size(); ++i) nodes[i].stamp = 0;
    scratch.generation = 1;
  }
  const uint32_t generation = scratch.generation;
  open_.clear();

  const float w = static_cast<float>(config_.heuristic_weight);
  const int32_t start_slot = static_cast<int32_t>(window.Slot(start));
  // SearchToBorder: goal_world only steers (it may lie outside the window);
  // the search ends in the border band, cells within `band` of a vertical
  // face.
  const int32_t goal_slot =
      to_border ? -1 : static_cast<int32_t>(window.Slot(goal));
  const int band = window.inflation_cells() + 2;
  auto on_border = [&](const Index3& c) {
    const Index3 d = c - window.origin();
    return d.x() <= band || d.y() <= band ||
           d.x() >= window.size().x() - 1 - band ||
           d.y() >= window.size().y() - 1 - band;
  };
  nodes[start_slot] = Node{0.0f, -1, generation, false};
  open_.push_back({w * Octile(start, goal), start_slot});

  int expansions = 0;
  bool found = false;
  int32_t found_slot = goal_slot;
  int32_t nearest_slot = start_slot;  // expanded cell nearest to the goal
  float nearest_h = Octile(start, goal);
  while (!open_.empty()) {
    std::pop_heap(open_.begin(), open_.end(), HeapGreater{});
    const int32_t slot = open_.back().second;
    open_.pop_back();
    Node& node = nodes[slot];
    if (node.closed) continue;  // stale heap entry
    node.closed = true;
    if (slot == goal_slot) {
      found = true;
      break;
    }
    const Index3 cell = CellOfSlot(window, slot);
    if (to_border && slot != start_slot && on_border(cell)) {
      found = true;
      found_slot = slot;
      break;
    }
    if (const float h = Octile(cell, goal); h < nearest_h) {
      nearest_h = h;
      nearest_slot = slot;
    }
    if (++expansions > config_.max_expansions) {
      if (allow_partial) break;
      return MakePlanError(
          PlanError::kSearchLimit,
          absl::StrCat("A* stopped after max_expansions = ",
                       config_.max_expansions, " without reaching the goal"));
    }
    const float g = node.g;
    // passable() of the 26 neighbours, evaluated at most once per
    // expansion: the diagonal checks below re-test face and edge
    // neighbours. -1 = not evaluated yet. Same results as calling
    // passable() each time (the map does not change during a search).
    std::array<int8_t, 27> passable_near;
    passable_near.fill(-1);
    auto passable_cached = [&](const Index3& c) {
      const Index3 d = c - cell;
      int8_t& known =
          passable_near[(d.x() + 1) + 3 * (d.y() + 1) + 9 * (d.z() + 1)];
      if (known < 0) known = passable(c) ? 1 : 0;
      return known == 1;
    };
    const bool cell_free = escape_cells >= 0 && Passable(map, cell);
    for (const Neighbour& nb : Neighbours()) {
      const Index3 next = cell + nb.offset;
      if ((next.array() < lo.array()).any() ||
          (next.array() > hi.array()).any()) {
        continue;
      }
      // Out of the start's inflation, no way back into inflation.
      if (cell_free && !Passable(map, next)) continue;
      const int32_t next_slot = static_cast<int32_t>(window.Slot(next));
      Node& n = nodes[next_slot];
      const float next_g = g + nb.length;
      if (n.stamp == generation) {
        if (n.closed || next_g >= n.g) continue;
      } else {
        if (!passable_cached(next)) {
          // Mark as closed so the cell is tested once per search.
          n = Node{0.0f, -1, generation, true};
          continue;
        }
      }
      // No corner cutting: a diagonal move must not squeeze between
      // blocked cells, so every cell it sweeps (those differing from
      // `cell` in a proper subset of its axes) must be passable too. Else
      // the path grazes inflated cells and no spline near it is free.
      if (nb.diagonal && !DiagonalClear(cell, nb.offset, passable_cached)) {
        continue;
      }
      n.g = next_g;
      n.parent = slot;
      n.stamp = generation;
      n.closed = false;
      open_.push_back({next_g + w * Octile(next, goal), next_slot});
      std::push_heap(open_.begin(), open_.end(), HeapGreater{});
    }
  }
  const bool partial = !found && allow_partial && nearest_slot != start_slot;
  if (!found && !partial) {
    return MakePlanError(
        PlanError::kNoPath,
        absl::StrCat("A* found no path after ", expansions,
                     " expansions within the search volume (margin ",
                     config_.search_margin_m, " m)"));
  }

  AstarResult result;
  result.expansions = expansions;
  result.reached_goal = found;
  for (int32_t slot = found ? found_slot : nearest_slot; slot != -1;
       slot = nodes[slot].parent) {
    result.path_world.push_back(map.CenterOf(CellOfSlot(window, slot)));
  }
  std::reverse(result.path_world.begin(), result.path_world.end());
  result.path_world.front() = start_world;
  if (found && !to_border) {
    if (result.path_world.size() == 1) {
      result.path_world.push_back(goal_world);
    } else {
      result.path_world.back() = goal_world;
    }
  }
  for (size_t i = 1; i < result.path_world.size(); ++i) {
    result.length_m += (result.path_world[i] - result.path_world[i - 1]).norm();
  }
  return result;
}

}  // namespace blindspot::initial
