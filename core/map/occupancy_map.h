// OccupancyMap: blindspot's occupancy map. An octomap::OcTree is the map of
// record (probabilistic log-odds fusion, persistence, export); a dense local
// window around the vehicle holds the same log-odds for the cells near it
// plus the occupancy inflated by the vehicle radius, so that planning queries
// (A*, collision checks, segment traversals) never walk the octree.
//
// Storage rules:
//  - Inside the window the window is authoritative: inserts fuse into it
//    directly and mark the touched cells dirty. Dirty cells are written back
//    to the octree when they leave the window (scroll), and on SyncOctree(),
//    octree(), SaveBt(). So after SyncOctree() every window cell agrees with
//    the octree, and a cell that leaves the window and comes back keeps its
//    state.
//  - Outside the window every query falls back to the octree.
//  - The window is a ring buffer over global cell indices: scrolling moves
//    no data; it writes back the slabs that leave and loads the slabs that
//    enter from the octree.
//
// Frames and units: positions are world frame, metres, z up. A global cell
// index is floor(p / resolution_m) per axis (the same grid as the octree's
// keys, which are that index + 2^15).
//
// Usage:
//   OccupancyMapConfig config;                 // paper defaults
//   OccupancyMap map(config);
//   map.MoveWindowTo(vehicle_position_world);  // scrolls if drifted
//   map.InsertPointCloud(points_world, sensor_origin_world);
//   if (map.IsInflatedOccupied(p)) ...
//   auto traversal = map.TraverseSegment(a, b, OccupancyMap::kInflated);
//
// Thread safety: thread-compatible (const methods may run concurrently with
// each other; any non-const call needs exclusive access). OctoMap itself is
// not safe for concurrent writes.
#ifndef BLINDSPOT_CORE_MAP_OCCUPANCY_MAP_H_
#define BLINDSPOT_CORE_MAP_OCCUPANCY_MAP_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/map/local_window.h"

namespace octomap {
class OcTree;
}

namespace blindspot::map {

// How InsertDepthImage fuses a depth image (point clouds are always ray
// cast). See projective_integration.cc and docs/ALGORITHM-NOTES.md.
enum class DepthIntegration : uint8_t {
  // Every pixel's ray is walked cell by cell (3D DDA) as for a point cloud:
  // the map equals OctoMap's insertPointCloud of the same points (to the
  // free_ray_stop_after_seen_cells shortcut). The reference path.
  kRaycast = 0,
  // Every cell of the camera frustum is projected into the image once and
  // freed when the minimum depth over its image footprint lies beyond it by
  // the noise band; hits from the endpoints as for kRaycast. Cost follows
  // the frustum's cells, not the pixels.
  kProjective = 1,
};
const char* DepthIntegrationName(DepthIntegration integration);
// "raycast" or "projective" (the command-line spelling); nullopt otherwise.
std::optional<DepthIntegration> ParseDepthIntegration(std::string_view text);

struct OccupancyMapConfig {
  // Voxel edge, metres (docs/METHOD.md section 0: 0.1 m).
  double resolution_m = 0.1;
  // Edge lengths of the dense local window, metres (x, y, z). Rounded up to
  // whole cells.
  Eigen::Vector3d window_size_m{12.0, 12.0, 4.0};
  // The window re-centres on the vehicle when the vehicle is farther than
  // this from the window centre in any axis, metres (hysteresis, so the
  // window does not scroll on every cell the vehicle crosses). A scroll's
  // cost grows with it: 1 m wrote and loaded ~48,000 cells in one update.
  double window_recenter_distance_m = 0.25;
  // Log-odds fusion; OctoMap's defaults.
  double prob_hit = 0.7;
  double prob_miss = 0.4;
  double clamping_min = 0.1192;
  double clamping_max = 0.971;
  double occupancy_threshold = 0.5;
  // Maximum range of inserted rays, metres (sensor range d_s, 4.0 m). A
  // return farther than this, and a no-return pixel, marks free space up to
  // this range along its ray and no occupied cell.
  double max_range_m = 4.0;
  // Inflation radius, metres: vehicle radius plus safety margin. A cell is
  // inflated-occupied when an occupied cell's centre lies within this
  // distance of its centre.
  double inflation_radius_m = 0.25;
  // Free-space rays of an insert are walked from their end back toward the
  // sensor, and a ray stops after this many consecutive cells that earlier
  // rays of the same scan already freed or hit (voxblox's
  // max_consecutive_ray_collisions): the rays of one scan share most of
  // their cells near the sensor, which the exact walk visits once per ray.
  // 0 walks every ray to the sensor, OctoMap's insertPointCloud exactly.
  // Not in the paper (it uses OctoMap); the default 6 keeps the map equal
  // to OctoMap's on 99.9% of the cells either touched on the corridor
  // benchmark frames (docs/BENCHMARKS.md) and costs about 0.8x the exact
  // walk; a cell a ray skips is freed by the rays of the next frames.
  int free_ray_stop_after_seen_cells = 6;
  // Cells that leave the window when it scrolls are written back to the
  // octree over the inserts that follow, at least this many (and at least
  // a quarter of those pending) per insert, instead of all during the
  // scroll: a 1 m scroll through explored space writes ~20,000 cells
  // (~3 ms), which would otherwise land on the one call that moves the
  // window. Queries read the cells still pending. The map's content is the
  // same either way. 0 writes them during the scroll.
  int deferred_write_back_cells_per_insert = 4096;
  // How depth images are fused (point clouds are always ray cast):
  // kProjective, each frustum cell projected once (~3x faster than the
  // ray walk on the default camera, docs/BENCHMARKS.md), or kRaycast,
  // OctoMap's ray casting as the paper uses it, kept as the reference of
  // the tests and benchmarks (docs/ALGORITHM-NOTES.md, "Projective depth
  // integration").
  DepthIntegration depth_integration = DepthIntegration::kProjective;
  // The depth camera's noise model, sigma(d) = depth_noise_std_m +
  // depth_noise_quadratic_per_m * d^2 (d the depth, metres; RealSense D4xx
  // error grows with the square of range). Used only by kProjective: a cell
  // at depth z is freed when the image's depth over its footprint exceeds
  // z by max(half the cell diagonal, 3 sigma(z)).
  double depth_noise_std_m = 0.005;
  double depth_noise_quadratic_per_m = 0.0025;
  // Map bounds, world frame, metres. Points outside are not marked occupied
  // and rays are clipped at the bounds; cells outside are never changed.
  // Empty box (the default) means unbounded.
  Eigen::AlignedBox3d bounds_m;
};

// Pinhole intrinsics of a depth camera, pixels.
struct PinholeIntrinsics {
  int width = 0;
  int height = 0;
  double fx = 0.0;
  double fy = 0.0;
  double cx = 0.0;
  double cy = 0.0;
};

// A depth image borrowed from the caller. Exactly one of the two data
// pointers is set, with width * height entries, row-major. Camera frame is
// the optical frame: z forward along the optical axis, x right, y down.
// The depth is the z coordinate (not the ray length). No-return pixels are
// 0 (uint16), or 0, NaN or +inf (float32).
struct DepthImageView {
  PinholeIntrinsics intrinsics;
  const uint16_t* depth_mm = nullptr;  // uint16 millimetres
  const float* depth_m = nullptr;      // float32 metres
};

// What one insert did, for metrics and tests.
struct InsertStats {
  // Rays cast, after per-voxel deduplication of the endpoints. A depth
  // image's endpoints outside the window and beyond max range are only
  // deduplicated against the neighbouring pixels: such a ray only frees
  // cells, so a repeat changes no cell (about 2 in 100,000 rays).
  int rays = 0;
  int points_in = 0;         // points or pixels received
  int no_return = 0;         // no-return pixels / points beyond max range
  int outside_bounds = 0;    // endpoints outside the map bounds
  int occupied_updates = 0;  // cells given a hit
  int free_updates = 0;      // cells given a miss
  // kProjective depth inserts: cells of the frustum (centre within the
  // image, in front of the camera, within max range and the bounds) that
  // were projected into the image (rays is 0: none are cast).
  int frustum_cells = 0;
};

// Result of walking a segment cell by cell (3D DDA, Amanatides-Woo, no gaps).
struct SegmentHit {
  Index3 cell;            // global index of the cell
  Eigen::Vector3d point;  // where the segment enters that cell, world frame
  double fraction = 0.0;  // in [0, 1] along the segment from its start
};
struct SegmentTraversal {
  std::optional<SegmentHit> first_occupied;  // first occupied cell, if any
  std::optional<SegmentHit> first_unknown;   // first unknown cell, if any
  int cells_visited = 0;
};

class OccupancyMap {
 public:
  // Which occupancy a query means.
  enum Occupancy { kRaw, kInflated };

  // Precondition: config is valid (see ValidateConfig); otherwise the
  // constructor aborts. Use Create() at boundaries.
  explicit OccupancyMap(const OccupancyMapConfig& config);
  ~OccupancyMap();
  OccupancyMap(OccupancyMap&&) noexcept;
  OccupancyMap& operator=(OccupancyMap&&) noexcept;
  OccupancyMap(const OccupancyMap&) = delete;
  OccupancyMap& operator=(const OccupancyMap&) = delete;

  // InvalidArgument naming the field when a field is out of range.
  static absl::Status ValidateConfig(const OccupancyMapConfig& config);
  static absl::StatusOr<OccupancyMap> Create(const OccupancyMapConfig& config);

  // Loads a .bt file as the map of record. When the file's resolution
  // differs from config.resolution_m the leaves are resampled onto this
  // map's grid (a cell takes the highest log-odds of the leaves it
  // overlaps). NotFound naming the path when it cannot be read.
  static absl::StatusOr<OccupancyMap> FromBtFile(
      const std::string& path, const OccupancyMapConfig& config);
  // Writes the map of record (after SyncOctree) as a .bt file.
  absl::Status SaveBt(const std::string& path);
  // The same with the .bt bytes in memory (the service's ExportMap and
  // ImportMap, persistence). FromBtBytes: InvalidArgument when `bytes` is
  // not a readable OctoMap .bt stream. Cost: one pass over the tree.
  static absl::StatusOr<OccupancyMap> FromBtBytes(
      const std::string& bytes, const OccupancyMapConfig& config);
  absl::StatusOr<std::string> ToBtBytes();
  // The map of record (after SyncOctree) as OctoMap's full-probability .ot
  // stream (AbstractOcTree::write): every leaf keeps its exact log-odds, so
  // FromOtBytes(ToOtBytes()) fuses later updates exactly as this map would
  // (persistence). Far larger than the .bt (a float per node; about 16x for
  // a map of 100 scans). FromOtBytes:
  // InvalidArgument when `bytes` is not a readable .ot stream of an OcTree;
  // the tree takes `config`'s fusion parameters. Cost: one pass over the
  // tree.
  static absl::StatusOr<OccupancyMap> FromOtBytes(
      const std::string& bytes, const OccupancyMapConfig& config);
  absl::StatusOr<std::string> ToOtBytes();

  const OccupancyMapConfig& config() const { return config_; }
  double resolution() const { return config_.resolution_m; }
  // Bumped by every change: insert, SetRegion, load. Scrolling is not a
  // change of the map and leaves it alone.
  uint64_t revision() const { return revision_; }
  // Raises the revision to at least `revision` (a replaced or restored map
  // continues its predecessor's count, so revisions never go backwards).
  void AdvanceRevision(uint64_t revision) {
    if (revision > revision_) revision_ = revision;
  }

  // --- Window placement -----------------------------------------------------
  // Re-centres the window on `position_world` when it has drifted more than
  // window_recenter_distance_m from the centre (or always, if force).
  // Returns true when the window moved. Cost: proportional to the cells
  // that leave and enter (inflation counters are updated incrementally);
  // none on a map nothing was ever written to (a vehicle's first frame).
  bool MoveWindowTo(const Eigen::Vector3d& position_world, bool force = false);
  Eigen::Vector3d WindowCenter() const;
  // Puts the window's lowest cell at `origin` (global index), as
  // window().origin() reported it: restores a saved placement exactly.
  void SetWindowOrigin(const Index3& origin);
  Eigen::AlignedBox3d WindowBounds() const;  // metres, world frame

  // --- Inserts
  // ---------------------------------------------------------------- Fuses one
  // scan: every cell a ray crosses gets a miss, the cell of each endpoint gets
  // a hit (a cell both crossed and hit in one scan gets only the hit, as
  // OctoMap's insertPointCloud). Endpoints are deduplicated per voxel first
  // (OctoMap's discretize=true). Rays are cut at max_range_m. InvalidArgument
  // when a coordinate is not finite (nothing is changed).
  absl::StatusOr<InsertStats> InsertPointCloud(
      const std::vector<Eigen::Vector3f>& points_world,
      const Eigen::Vector3d& sensor_origin_world);
  // Same, for a depth image seen from pose T_world_camera (optical frame).
  // InvalidArgument when the intrinsics or data are inconsistent.
  absl::StatusOr<InsertStats> InsertDepthImage(
      const DepthImageView& image, const Eigen::Isometry3d& T_world_camera);

  // Sets every cell whose centre lies in `box` to `state` with the clamped
  // log-odds (kUnknown deletes the knowledge). For built maps in tests,
  // demos and ground-truth seeding.
  void SetRegion(const Eigen::AlignedBox3d& box_world, CellState state);

  // --- Queries (window first, octree outside it)
  // -------------------------------
  Index3 IndexOf(const Eigen::Vector3d& p_world) const;
  Eigen::Vector3d CenterOf(const Index3& cell) const;
  bool InWindow(const Index3& cell) const;
  bool InBounds(const Index3& cell) const;  // inside config.bounds_m

  CellState State(const Index3& cell) const;
  CellState State(const Eigen::Vector3d& p_world) const {
    return State(IndexOf(p_world));
  }
  // Occupied after inflation by inflation_radius_m. Exact anywhere (near
  // the window border it also looks at the octree).
  bool IsInflatedOccupied(const Index3& cell) const;
  bool IsInflatedOccupied(const Eigen::Vector3d& p_world) const {
    return IsInflatedOccupied(IndexOf(p_world));
  }
  bool IsOccupied(const Index3& cell, Occupancy kind) const {
    return kind == kRaw ? State(cell) == CellState::kOccupied
                        : IsInflatedOccupied(cell);
  }

  // Walks a -> b through every cell it touches (3D DDA), reporting the first
  // occupied (raw or inflated) and the first unknown cell. Stops early once
  // both are found.
  SegmentTraversal TraverseSegment(const Eigen::Vector3d& a_world,
                                   const Eigen::Vector3d& b_world,
                                   Occupancy kind = kRaw) const;

  // Centre of the (raw) occupied cell nearest to p within radius_m, if any.
  std::optional<Eigen::Vector3d> NearestOccupied(const Eigen::Vector3d& p_world,
                                                 double radius_m) const;

  // Inflation escape (docs/ALGORITHM-NOTES.md, "A start inside inflation
  // may only leave it"): a path that starts inside inflation (not in a raw
  // occupied cell) is not colliding while it stays in that inflation and
  // comes no nearer the occupied cells there: at every sample its distance
  // to the nearest raw occupied cell centre is at least EscapeFloorM of
  // every sample before. Out of the start's inflation, entering inflation
  // again is a collision.
  // The distance from p to the nearest raw occupied cell centre, metres,
  // when one lies within inflation_radius_m plus one resolution (the reach
  // of inflation); +infinity otherwise.
  double OccupiedDistanceInReachM(const Eigen::Vector3d& p_world) const;
  // The distance less a rounding allowance of kEscapeToleranceCells:
  // flying parallel to a wall, the distance to the nearest cell centre
  // ripples by under a quarter cell wherever it is above 0.9 cells.
  double EscapeFloorM(const Eigen::Vector3d& start_world) const {
    return OccupiedDistanceInReachM(start_world) -
           kEscapeToleranceCells * resolution();
  }
  static constexpr double kEscapeToleranceCells = 0.25;
  // One step a -> b of such a path while it is still in its start's
  // inflation, `*floor_m` the floor so far (EscapeFloorM of the start,
  // raised to b's when it stays): kViolates when the step crosses a raw
  // occupied cell or b comes nearer than the floor, kLeaves when b is out
  // of inflation, kStays otherwise.
  enum class EscapeStep { kStays, kLeaves, kViolates };
  EscapeStep StepEscape(const Eigen::Vector3d& a_world,
                        const Eigen::Vector3d& b_world, double* floor_m) const;

  // For tests and debugging: InternalError naming the first window cell
  // whose cached per-cell datum (LocalWindow's free-clamp and occupied
  // bits) differs from its value recomputed from the cell. Cost: one pass
  // over the window.
  absl::Status VerifyWindowCaches() const;

  // The dense window, for hot loops that need inline per-cell access
  // (A*, candidate sampling). Valid until the next non-const call.
  const LocalWindow& window() const { return *window_; }

  // --- Map of record
  // ------------------------------------------------------------- Writes dirty
  // window cells and the cells pending since a scroll back to the octree.
  void SyncOctree();
  // Cells that left the window and wait to be written back to the octree
  // (see deferred_write_back_cells_per_insert).
  size_t PendingWriteBackCells() const;
  // Where an insert's share of that write-back runs (the map's content is
  // the same either way). By default at the end of the insert. With
  // `false`, the insert leaves it owed (WriteBackOwed() is then true) for
  // the caller to run later with WriteBackOwedCells(), off the insert's
  // critical path (the server: after the reply); an insert that finds its
  // predecessor's share still owed runs it first, so the cells pending stay
  // bounded either way.
  void set_write_back_in_insert(bool in_insert) {
    write_back_in_insert_ = in_insert;
  }
  bool WriteBackOwed() const { return write_back_owed_; }
  void WriteBackOwedCells();
  // The octree, synced first.
  const octomap::OcTree& octree();
  // Leaves of the octree (known cells: free or occupied; a pruned block
  // counts once). Cells not yet written back (in the window, or pending
  // after a scroll) are not counted: call SyncOctree() first for the
  // current figure. Cost: one tree traversal.
  uint64_t KnownLeaves() const;
  // Bytes of the map: the octree's (OcTree::memoryUsage) and the dense
  // window's storage. Cost: one tree traversal.
  uint64_t MemoryBytes() const;

 private:
  // The map of record `source` (resampled when its resolution differs).
  static absl::StatusOr<OccupancyMap> FromTree(
      std::unique_ptr<octomap::OcTree> source,
      const OccupancyMapConfig& config);

  // Around every insert: the write-back share the previous insert still
  // owes; then this insert's share (now, or owed) and the revision.
  void BeginInsert();
  void EndInsert();
  // Moves the window's origin. On a map nothing was ever written to
  // (revision 0, no octree node, nothing pending: every window cell is
  // unknown with no inflation, as constructed) only the origin moves:
  // the scroll would clear cells that are clear. That scroll is a
  // vehicle's first frame's, from the world origin to the vehicle: 0.08
  // - 0.14 ms of clearing, most of it cells the frame never touches
  // (BM_FlightReplay, docs/BENCHMARKS.md).
  void MoveOrigin(const Index3& origin);

  OccupancyMapConfig config_;
  std::unique_ptr<octomap::OcTree> tree_;
  std::unique_ptr<LocalWindow> window_;
  uint64_t revision_ = 0;
  bool write_back_in_insert_ = true;
  bool write_back_owed_ = false;
};

}  // namespace blindspot::map

#endif  // BLINDSPOT_CORE_MAP_OCCUPANCY_MAP_H_
