// AstarSearch: grid A* on the occupancy map's dense local window
// (docs/METHOD.md section 1): 26-connected, octile distance heuristic,
// inflated occupied cells blocked, unknown cells free by default
// (optimistic, as EGO-Planner) or blocked (the conservative baseline).
//
// Node storage is allocated once per window size (mapped zeroed from the
// system, no fill pass) and reused across calls through a generation stamp,
// so a search performs no per-node heap allocation. The search is limited by a
// number of expansions and by a search volume: the box around start and goal
// grown by search_margin_m, intersected with the window and the map bounds.
//
// Usage:
//   AstarSearch astar(AstarConfig{});
//   absl::StatusOr<AstarResult> path = astar.Search(map, start_w, goal_w);
//
// Thread safety: not thread-safe (owns the reusable node storage); use one
// instance per vehicle.
#ifndef BLINDSPOT_CORE_INITIAL_ASTAR_H_
#define BLINDSPOT_CORE_INITIAL_ASTAR_H_

#include <Eigen/Core>
#include <cstdint>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "core/map/occupancy_map.h"

namespace blindspot::initial {

struct AstarConfig {
  // Expansions before giving up with PlanError::kSearchLimit.
  int max_expansions = 100000;
  // The search volume: box around start and goal grown by this, metres.
  double search_margin_m = 6.0;
  // Heuristic multiplier (weighted A*): the path found costs at most this
  // many times the optimum, and far fewer cells are expanded in 3D
  // corridors, where an admissible heuristic (1.0) ties over the whole
  // corridor cross-section. Pruning and the B-spline optimization straighten
  // the result. Measured on BM_PlanInitial (docs/BENCHMARKS.md): 16.7k
  // expansions at 1.001, 512 at 2.0, same trajectory duration.
  double heuristic_weight = 2.0;
  // Treat unknown cells as occupied (the conservative baseline, docs/METHOD.md
  // section 7).
  bool unknown_is_occupied = false;
  // Level-first search, metres: A* first searches only the altitudes
  // between the start's and the goal's grown by this band; the full 3D
  // volume is searched only when that cannot reach the goal. Prefers a
  // level way over climbing across the unseen (optimistically free) top of
  // a wall. Negative disables it (one 3D search).
  double level_band_m = 0.5;
};

struct AstarResult {
  // Cell centres from the start cell to the goal cell; the first and last
  // entries are the exact start and goal positions.
  std::vector<Eigen::Vector3d> path_world;
  // False for a partial result (allow_partial): the path ends at the
  // expanded cell nearest to the goal instead.
  bool reached_goal = true;
  int expansions = 0;
  double length_m = 0.0;
};

class AstarSearch {
 public:
  explicit AstarSearch(const AstarConfig& config) : config_(config) {}

  const AstarConfig& config() const { return config_; }

  // Errors (see plan_error.h): kStartOutsideMap when start is outside the
  // window; kStartInObstacle when the start cell is raw-occupied;
  // kNoPath, kSearchLimit. A start inside inflated (not raw) occupancy is
  // allowed to leave it: cells within the inflation distance of the start
  // that are only inflated and no nearer an occupied cell than the start
  // (OccupancyMap::EscapeFloorM) are passable, entered only from inflated
  // cells, so the path never enters inflation again once out of it. The
  // goal must be passable (the caller moves it, see InitialPlanner). With
  // allow_partial, a search that cannot reach the goal (volume exhausted,
  // expansion limit, or goal not passable) returns the path to the expanded
  // cell nearest to the goal (by the heuristic), unless that is the start
  // cell itself.
  absl::StatusOr<AstarResult> Search(const map::OccupancyMap& map,
                                     const Eigen::Vector3d& start_world,
                                     const Eigen::Vector3d& goal_world,
                                     bool allow_partial = false);

  // A* from start toward `toward_world` (which may lie outside the window)
  // that ends at the first cell it expands in the window's border band:
  // within inflation_cells() + 2 cells of a vertical face of the window
  // (cells nearer the face are not passable for the exact inflation test).
  // Level first, as Search. The same start errors as Search; kNoPath when
  // no border cell is reachable, kSearchLimit after max_expansions.
  absl::StatusOr<AstarResult> SearchToBorder(
      const map::OccupancyMap& map, const Eigen::Vector3d& start_world,
      const Eigen::Vector3d& toward_world);

  // Whether the planner may enter `cell` under this configuration
  // (inflated-free, in bounds, in the window, and known when
  // unknown_is_occupied).
  bool Passable(const map::OccupancyMap& map, const map::Index3& cell) const;

 private:
  // Search and SearchToBorder: the level band first, then the full volume
  // when the level search cannot reach its goal.
  absl::StatusOr<AstarResult> LevelFirst(const map::OccupancyMap& map,
                                         const Eigen::Vector3d& start_world,
                                         const Eigen::Vector3d& goal_world,
                                         bool allow_partial, bool to_border);
  // One search; `level` confines it to the level band (see AstarConfig);
  // `to_border` ends it at the window's border band (SearchToBorder), with
  // goal_world only steering it.
  absl::StatusOr<AstarResult> SearchIn(const map::OccupancyMap& map,
                                       const Eigen::Vector3d& start_world,
                                       const Eigen::Vector3d& goal_world,
                                       bool allow_partial, bool level,
                                       bool to_border);

  // Trivial, so that all-zero bytes are a valid node: stamp 0 is no
  // generation, i.e. not reached yet. The cell is not stored; it follows
  // from the slot and the window's origin (CellOfSlot in astar.cc).
  struct Node {
    float g;
    int32_t parent;  // slot of the parent node, -1 for the start
    uint32_t stamp;  // generation in which the node was reached
    bool closed;
  };
  // Zeroed node storage mapped from the system with MAP_POPULATE: the
  // pages come zeroed and mapped at allocation, with no fill pass over the
  // ~0.6 M slots of a window (which cost 20-40 ms of page faults on the
  // first search); lazily faulted pages were tried and spread that cost
  // over later plans instead.
  class NodeStorage {
   public:
    NodeStorage() = default;
    NodeStorage(NodeStorage&& other) noexcept;
    NodeStorage& operator=(NodeStorage&& other) noexcept;
    ~NodeStorage();
    // Replaces the storage with `count` zeroed nodes; false when the
    // system has no memory (the storage is then empty).
    bool Reset(int64_t count);
    int64_t size() const { return count_; }
    Node& operator[](int64_t i) { return nodes_[i]; }

   private:
    void Release();
    Node* nodes_ = nullptr;
    int64_t count_ = 0;
    size_t bytes_ = 0;
  };

  // The nodes of the searches on this thread: one per window slot (of the
  // largest window searched here), stamped with the generation of the
  // search that reached them. Per thread, not per search object: a
  // search needs them only while it runs, so the server's vehicles share
  // their workers' (one 16-byte node per window cell, 9.2 MB for the
  // default window, instead of 9.2 MB per vehicle mapped at its first
  // plan).
  struct NodeScratch {
    NodeStorage nodes;
    uint32_t generation = 0;
  };
  static NodeScratch& ThreadNodeScratch();

  AstarConfig config_;
  std::vector<std::pair<float, int32_t>> open_;  // heap of (f, slot)
};

}  // namespace blindspot::initial

#endif  // BLINDSPOT_CORE_INITIAL_ASTAR_H_
