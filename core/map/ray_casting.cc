// Ray-cast inserts of OccupancyMap (occupancy_map.h): point clouds, and
// depth images under map.depth_integration RAYCAST (PROJECTIVE images take
// their endpoints and free space from projective_integration.cc), the
// per-scan endpoint deduplication, the far-endpoint table of the cells
// outside the window, the ray walks and the fusion of the freed cells.
//
// Insertion (one scan), following OctoMap's insertPointCloud(discretize=true)
// semantics but fusing into the dense window instead of hash sets:
//  1. Endpoints. Each point p at distance d from the sensor origin o:
//     - d > max_range_m: the ray is cut at max_range_m; its target is the
//       cell of o + (p - o) * max_range_m / d, which gets no hit;
//     - p outside config.bounds_m (or its cell centre outside): target
//       without a hit;
//     - otherwise the cell of p is a hit target.
//     Targets are deduplicated per endpoint cell: a per-scan bit per
//     window cell, and a table for the cells outside the window (which a
//     depth image skips for endpoints beyond max range: those rays only
//     free cells, and a repeat changes nothing; AddEndpointCell).
//  2. Rays. For every target a 3D DDA runs from o to the target cell's
//     centre (as OctoMap's discretize does) and gives every cell it crosses,
//     except the target cell itself, one miss per scan. Cells marked as hits
//     in step 1 are skipped, so a cell both crossed and hit gets only the
//     hit. Cells outside the bounds are never touched. The walks only mark
//     the window cells they free (LocalWindow::seen_bits_); the misses are
//     fused after the last ray, in storage order (FuseFreedCells).
//  3. Hits are applied to the hit targets (before the window misses of
//     step 2: the two sets of cells are disjoint).
//  Cells outside the window (rare with the default window and range) are
//  collected in octomap::KeySets and fused into the octree directly.
#include <octomap/OcTree.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "absl/strings/str_cat.h"
#include "core/map/map_internal.h"

namespace blindspot::map {

void OccupancyMapImpl::BeginScan(const Eigen::Vector3d& origin,
                                 size_t num_points, Scan* scan,
                                 bool projective) {
  if (!projective || w_.marks_dirty_) {
    std::fill(w_.seen_bits_.begin(), w_.seen_bits_.end(), 0);
    std::fill(w_.endpoint_bits_.begin(), w_.endpoint_bits_.end(), 0);
  }
  w_.marks_dirty_ = !projective;
  scan->origin = origin;
  scan->origin_cell = IndexOf(origin);
  scan->max_range_m = config_.max_range_m;
  scan->last_cell = Index3::Constant(std::numeric_limits<int>::min());
  for (int i = 0; i < 3; ++i) {
    const int n = w_.size_[i];
    scan->window_wrap[i] = LocalWindow::Wrap(w_.origin_[i], n);
    scan->fast_lo[i] = std::max(w_.origin_[i], bound_lo_[i]);
    const int hi = std::min(w_.origin_[i] + n - 1, bound_hi_[i]);
    scan->fast_extent[i] =
        hi >= scan->fast_lo[i]
            ? static_cast<unsigned>(hi - scan->fast_lo[i] + 1)
            : 0u;
  }
  // About a third of a depth image's pixels become rays.
  if (!projective) scan->targets.reserve(num_points / 2);
  // Endpoint cells outside the window: open-addressing set, entries
  // (generation << 48) | packed key, so it is never cleared between scans.
  // Starts small (it is probed once per far endpoint, and a table that
  // stays in cache matters more than its load) and doubles when half full.
  if (w_.far_table_.empty()) w_.far_table_.assign(kFarTableInitialSize, 0);
  if (++w_.far_generation_ == 0) {
    std::fill(w_.far_table_.begin(), w_.far_table_.end(), 0);
    w_.far_generation_ = 1;
  }
}

void OccupancyMapImpl::GrowFarTable() {
  std::vector<uint64_t> old(w_.far_table_.size() * 2, 0);
  old.swap(w_.far_table_);
  for (const uint64_t e : old) {
    if ((e >> 48) == w_.far_generation_) FarProbe(e);
  }
}

void OccupancyMapImpl::AddEndpoint(const Eigen::Vector3d& p, Scan* scan) {
  const Index3 cell = IndexOf(p);
  if (cell == scan->last_cell) return;  // neighbouring pixels, same voxel
  scan->last_cell = cell;
  AddEndpointCell(p, cell, scan);
}

void OccupancyMapImpl::AddEndpointCell(const Eigen::Vector3d& p,
                                       const Index3& cell, Scan* scan,
                                       bool dedup_cut_far) {
  const Eigen::Vector3d& o = scan->origin;
  int64_t window_mark = -1;  // marks index when in the window
  if (!KeyInRange(cell)) {
    // Beyond the octree (kilometres away): only its direction matters.
    const Eigen::Vector3d diff = p - o;
    const Eigen::Vector3d cut = o + diff * (scan->max_range_m / diff.norm());
    scan->targets.push_back(Target{IndexOf(cut), false, cut});
    return;
  }
  const Index3 local = cell - w_.origin_;
  const bool in_window =
      static_cast<unsigned>(local.x()) < unsigned(w_.size_.x()) &&
      static_cast<unsigned>(local.y()) < unsigned(w_.size_.y()) &&
      static_cast<unsigned>(local.z()) < unsigned(w_.size_.z());
  if (in_window) {
    // Most endpoints repeat one of this scan: the bit test comes first.
    window_mark = MarkIndex(local);
    if (!TestAndSetBit(w_.endpoint_bits_.data(), window_mark)) return;
  }
  const Eigen::Vector3d centre = CenterOf(cell);
  const Eigen::Vector3d diff = centre - o;
  const double d2 = diff.squaredNorm();
  const bool beyond_range = d2 > scan->max_range_m * scan->max_range_m;
  if (!in_window && (dedup_cut_far || !beyond_range) &&
      !InsertFar(cell, scan)) {
    return;
  }
  if (beyond_range) {
    // Cut at max range: free space up to there, no hit.
    const Eigen::Vector3d cut = o + diff * (scan->max_range_m / std::sqrt(d2));
    PushMissTarget(IndexOf(cut), cut, scan);
    return;
  }
  if (!InBounds(cell)) {
    ++scan->stats.outside_bounds;
    PushMissTarget(cell, centre, scan);
    return;
  }
  if (window_mark >= 0) {
    SetBit(w_.seen_bits_.data(), window_mark);
  } else {
    scan->out_hits.insert(KeyOf(cell));
  }
  scan->targets.push_back(Target{cell, true, centre});
}

void OccupancyMapImpl::PushMissTarget(const Index3& cell,
                                      const Eigen::Vector3d& end, Scan* scan) {
  if (!InBounds(cell) && InBounds(scan->origin_cell)) {
    if (std::optional<Eigen::Vector3d> cut = CutAtBounds(scan->origin, end)) {
      const Index3 cut_cell = IndexOf(*cut);
      if (!InBounds(cut_cell)) {
        scan->targets.push_back(Target{cut_cell, false, *cut});
        return;
      }
    }
  }
  scan->targets.push_back(Target{cell, false, end});
}

void OccupancyMapImpl::CountPoint(const Eigen::Vector3d& p, Scan* scan) const {
  if ((p - scan->origin).squaredNorm() >
      scan->max_range_m * scan->max_range_m) {
    ++scan->stats.no_return;
  }
}

void OccupancyMapImpl::CastRay(const Target& t, Scan* scan) {
  const Index3& oc = scan->origin_cell;
  // Cells after the origin cell to visit (the target cell is excluded):
  // the walk takes |target - origin| steps per axis.
  const int n_cells = (t.cell - oc).cwiseAbs().sum() - 1;
  if (n_cells < 0) return;
  const int stop_after = config_.free_ray_stop_after_seen_cells;
  if (stop_after > 0 && CastRayFastBack(t, stop_after, scan)) return;
  const GridRay ray(scan->origin, t.end, oc, t.cell, res_);
  if (CastRayFast(ray, t.cell, n_cells, scan)) return;

  const int* lo = scan->fast_lo;
  const unsigned* extent = scan->fast_extent;
  int gx = oc.x(), gy = oc.y(), gz = oc.z();
  const int sx = ray.step(0), sy = ray.step(1), sz = ray.step(2);
  int64_t tx = ray.t_max(0), ty = ray.t_max(1), tz = ray.t_max(2);
  const int64_t dx = ray.t_delta(0), dy = ray.t_delta(1), dz = ray.t_delta(2);
  int left_x = ray.left(0), left_y = ray.left(1), left_z = ray.left(2);
  uint64_t* const seen = w_.seen_bits_.data();

  for (int k = 0; k <= n_cells; ++k) {
    if (k > 0) {
      // GridRay::Next written out with scalar state.
      const int dim = GridRay::MinAxis(tx, ty, tz);
      const bool bx = dim == 0, by = dim == 1, bz = dim == 2;
      gx += bx ? sx : 0;
      gy += by ? sy : 0;
      gz += bz ? sz : 0;
      left_x -= bx;
      left_y -= by;
      left_z -= bz;
      tx = bx ? (left_x == 0 ? GridRay::kNever : tx + dx) : tx;
      ty = by ? (left_y == 0 ? GridRay::kNever : ty + dy) : ty;
      tz = bz ? (left_z == 0 ? GridRay::kNever : tz + dz) : tz;
    }
    if (static_cast<unsigned>(gx - lo[0]) < extent[0] &&
        static_cast<unsigned>(gy - lo[1]) < extent[1] &&
        static_cast<unsigned>(gz - lo[2]) < extent[2]) {
      // Its miss is fused by FuseFreedCells.
      SetBit(seen, MarkIndex(Index3(gx, gy, gz) - w_.origin_));
    } else {
      MissOutsideFastBox(gx, gy, gz, scan);
    }
  }
}

bool OccupancyMapImpl::CastRayFastBack(const Target& t, int stop_after,
                                       Scan* scan) {
  const Index3& oc = scan->origin_cell;
  int outside_axis;
  if (!InFastBox(oc, t.cell, *scan, &outside_axis)) return false;
  const GridRay ray(t.end, scan->origin, t.cell, oc, res_);
  const int num_steps = ray.num_steps();
  if (num_steps <= 0) return true;
  int64_t t_fin[3];
  if (!PureArgminWalk(ray, t_fin)) return false;
  // A target beyond the box: the first step must leave it along that axis.
  if (outside_axis >= 0) {
    for (int i = 0; i < 3; ++i) {
      if (i != outside_axis && ray.left(i) > 0 &&
          ray.t_max(i) <= ray.t_max(outside_axis)) {
        return false;
      }
    }
  }
  FastWalk walk(ray, MarkIndex(t.cell - w_.origin_), w_.size_);
  uint64_t* const seen_bits = w_.seen_bits_.data();
  int seen = 0;
  for (int left = num_steps; left > 0; --left) {
    walk.Step();
    // A new cell (its miss is fused by FuseFreedCells) resets the count.
    seen = TestAndSetBit(seen_bits, walk.index) ? 0 : seen + 1;
    if (seen >= stop_after) break;
  }
  return true;
}

bool OccupancyMapImpl::InFastBox(const Index3& oc, const Index3& end,
                                 const Scan& scan, int* outside_axis) {
  *outside_axis = -1;
  for (int i = 0; i < 3; ++i) {
    if (static_cast<unsigned>(oc[i] - scan.fast_lo[i]) >= scan.fast_extent[i]) {
      return false;
    }
    const int64_t rel = int64_t{end[i]} - scan.fast_lo[i];
    if (static_cast<uint64_t>(rel) < scan.fast_extent[i]) continue;
    if (*outside_axis >= 0 ||
        (rel != -1 && rel != int64_t{scan.fast_extent[i]})) {
      return false;
    }
    *outside_axis = i;
  }
  return true;
}

bool OccupancyMapImpl::PureArgminWalk(const GridRay& ray, int64_t t_fin[3]) {
  int64_t t_last = std::numeric_limits<int64_t>::min();
  for (int i = 0; i < 3; ++i) {
    t_fin[i] = std::numeric_limits<int64_t>::min();
    if (ray.left(i) == 0) continue;
    // Keeps the sums below in int64 (normal rays: t <= 2^40).
    if (ray.t_delta(i) <= 0 || ray.t_delta(i) > kFastDdaMaxT ||
        ray.t_max(i) > kFastDdaMaxT || ray.left(i) > kFastDdaMaxSteps) {
      return false;
    }
    t_fin[i] = ray.t_max(i) + (ray.left(i) - 1) * ray.t_delta(i);
    t_last = std::max(t_last, t_fin[i]);
  }
  for (int i = 0; i < 3; ++i) {
    if (ray.left(i) == 0) continue;  // t_max is kNever
    if (ray.t_max(i) + ray.left(i) * ray.t_delta(i) <= t_last) return false;
  }
  return true;
}

bool OccupancyMapImpl::CastRayFast(const GridRay& ray, const Index3& target,
                                   int n_cells, Scan* scan) {
  const Index3& oc = scan->origin_cell;
  // The target may lie one cell beyond the fast box in one axis when that
  // axis takes the walk's last step: every visited cell is then inside.
  int outside_axis;
  if (!InFastBox(oc, target, *scan, &outside_axis)) return false;
  int64_t t_fin[3];
  if (!PureArgminWalk(ray, t_fin)) return false;
  if (outside_axis >= 0) {
    for (int i = 0; i < 3; ++i) {
      if (i != outside_axis && t_fin[i] >= t_fin[outside_axis]) return false;
    }
  }
  // The loop keeps only the marks index and the crossing state live (so
  // it stays in registers); FuseFreedCells fuses the cells it marks.
  FastWalk walk(ray, MarkIndex(oc - w_.origin_), w_.size_);
  uint64_t* const seen_bits = w_.seen_bits_.data();
  for (int left = n_cells;; --left) {
    SetBit(seen_bits, walk.index);
    if (left == 0) break;
    walk.Step();
  }
  return true;
}

void OccupancyMapImpl::FuseFreedCells(Scan* scan) {
  const int nx = w_.size_.x(), ny = w_.size_.y(), nz = w_.size_.z();
  const uint64_t* const bits = w_.seen_bits_.data();
  for (int lz = 0; lz < nz; ++lz) {
    const int64_t slot_z =
        int64_t{nx} * ny * LocalWindow::Wrap(lz + scan->window_wrap[2], nz);
    for (int ly = 0; ly < ny; ++ly) {
      const int64_t row = MarkIndex(Index3(0, ly, lz));
      const int64_t slot_row =
          slot_z +
          int64_t{nx} * LocalWindow::Wrap(ly + scan->window_wrap[1], ny);
      // Bits [row, row + nx) of the marks, a word at a time.
      for (int64_t i = row; i < row + nx;) {
        const int shift = static_cast<int>(i & 63);
        uint64_t word = bits[i >> 6] >> shift;
        const int64_t span = std::min<int64_t>(64 - shift, row + nx - i);
        if (span < 64) word &= (uint64_t{1} << span) - 1;
        while (word != 0) {
          const int lx = static_cast<int>(i - row) + __builtin_ctzll(word);
          word &= word - 1;
          int wx = lx + scan->window_wrap[0];
          if (wx >= nx) wx -= nx;
          ++scan->stats.free_updates;
          FuseWindowCell(w_.origin_ + Index3(lx, ly, lz), slot_row + wx, miss_);
        }
        i += span;
      }
    }
  }
}

void OccupancyMapImpl::FinishScan(Scan* scan) {
  scan->stats.rays = static_cast<int>(scan->targets.size());
  for (const Target& t : scan->targets) CastRay(t, scan);
  // Hits, then the misses: no ray freed a hit cell (AddEndpointCell
  // marked it first), so the two sets are disjoint and their order does
  // not matter. A window hit's mark goes with its hit, so the marks left
  // are the cells FuseFreedCells frees.
  for (const Target& t : scan->targets) {
    if (!t.hit) continue;
    ++scan->stats.occupied_updates;
    if (w_.Contains(t.cell)) {
      ClearBit(w_.seen_bits_.data(), MarkIndex(t.cell - w_.origin_));
      FuseWindowCell(t.cell, w_.Slot(t.cell), hit_);
    } else {
      ResolvePending(KeyOf(t.cell));
      tree_.updateNode(KeyOf(t.cell), hit_, /*lazy_eval=*/true);
      w_.octree_inner_stale_ = true;
    }
  }
  FuseFreedCells(scan);
  for (const octomap::OcTreeKey& key : scan->out_misses) {
    if (scan->out_hits.count(key)) continue;
    ++scan->stats.free_updates;
    ResolvePending(key);
    tree_.updateNode(key, miss_, /*lazy_eval=*/true);
    w_.octree_inner_stale_ = true;
  }
}

absl::StatusOr<InsertStats> OccupancyMap::InsertPointCloud(
    const std::vector<Eigen::Vector3f>& points_world,
    const Eigen::Vector3d& sensor_origin_world) {
  OccupancyMapImpl impl(config_, tree_.get(), window_.get());
  // Validate everything before touching the map.
  if (absl::Status s =
          impl.CheckSensorOrigin(sensor_origin_world, "sensor_origin_world");
      !s.ok()) {
    return s;
  }
  for (size_t i = 0; i < points_world.size(); ++i) {
    if (!points_world[i].allFinite()) {
      return absl::InvalidArgumentError(
          absl::StrCat("points_world[", i, "] is not finite"));
    }
  }
  BeginInsert();
  OccupancyMapImpl::Scan scan;
  impl.BeginScan(sensor_origin_world, points_world.size(), &scan);
  scan.stats.points_in = static_cast<int>(points_world.size());
  for (const Eigen::Vector3f& p : points_world) {
    const Eigen::Vector3d p_world = p.cast<double>();
    impl.CountPoint(p_world, &scan);
    impl.AddEndpoint(p_world, &scan);
  }
  impl.FinishScan(&scan);
  EndInsert();
  return scan.stats;
}

absl::StatusOr<InsertStats> OccupancyMap::InsertDepthImage(
    const DepthImageView& image, const Eigen::Isometry3d& T_world_camera) {
  const PinholeIntrinsics& k = image.intrinsics;
  if (k.width <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("intrinsics.width must be > 0, got ", k.width));
  }
  if (k.height <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("intrinsics.height must be > 0, got ", k.height));
  }
  if (!(std::isfinite(k.fx) && k.fx > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("intrinsics.fx must be > 0, got ", k.fx));
  }
  if (!(std::isfinite(k.fy) && k.fy > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("intrinsics.fy must be > 0, got ", k.fy));
  }
  if (!std::isfinite(k.cx)) {
    return absl::InvalidArgumentError(
        absl::StrCat("intrinsics.cx must be finite, got ", k.cx));
  }
  if (!std::isfinite(k.cy)) {
    return absl::InvalidArgumentError(
        absl::StrCat("intrinsics.cy must be finite, got ", k.cy));
  }
  if ((image.depth_mm == nullptr) == (image.depth_m == nullptr)) {
    return absl::InvalidArgumentError(
        "exactly one of depth_mm and depth_m must be set");
  }
  if (!T_world_camera.matrix().allFinite()) {
    return absl::InvalidArgumentError("T_world_camera must be finite");
  }
  const Eigen::Matrix3d rotation = T_world_camera.linear();
  const double orthonormality_error =
      (rotation.transpose() * rotation - Eigen::Matrix3d::Identity())
          .cwiseAbs()
          .maxCoeff();
  if (orthonormality_error > kCellRoundingTolerance) {
    return absl::InvalidArgumentError(
        absl::StrCat("T_world_camera rotation is not orthonormal (error ",
                     orthonormality_error, ")"));
  }
  OccupancyMapImpl impl(config_, tree_.get(), window_.get());
  const Eigen::Vector3d origin = T_world_camera.translation();
  if (absl::Status s =
          impl.CheckSensorOrigin(origin, "T_world_camera.translation");
      !s.ok()) {
    return s;
  }
  const int64_t num_pixels = int64_t{k.width} * k.height;
  if (image.depth_m != nullptr) {
    for (int64_t i = 0; i < num_pixels; ++i) {
      if (image.depth_m[i] < 0.0f) {
        return absl::InvalidArgumentError(absl::StrCat(
            "depth_m[", i, "] is negative (", image.depth_m[i], ")"));
      }
    }
  }

  BeginInsert();
  OccupancyMapImpl::Scan scan;
  const bool projective =
      config_.depth_integration == DepthIntegration::kProjective;
  impl.BeginScan(origin, static_cast<size_t>(num_pixels), &scan, projective);
  scan.stats.points_in = static_cast<int>(num_pixels);
  if (projective) {
    impl.AddProjectiveEndpoints(image, T_world_camera, &scan);
    impl.FinishProjective(image, T_world_camera, &scan);
    EndInsert();
    return scan.stats;
  }
  const double no_return_depth_m = kNoReturnDepthFactor * config_.max_range_m;
  // Each pixel becomes the world point p = R p_cam + t rounded to float,
  // p_cam = ((u - cx) / fx * z, (v - cy) / fy * z, z), evaluated in the
  // order tests/map/corridor_scene.h FrameToCloud uses, so a depth image and
  // the equivalent point cloud give bit-identical maps.
  std::vector<double> ray_x(static_cast<size_t>(k.width));
  for (int u = 0; u < k.width; ++u) ray_x[u] = (u - k.cx) / k.fx;
  const Eigen::Matrix3d r = T_world_camera.linear();
  // Three passes per row. The first two are branch-free loops over the
  // pixels that only do arithmetic into row arrays (world point rounded to
  // float; its cell and the range count), which the compiler vectorizes;
  // the third deduplicates and hands new cells to AddEndpointCell.
  //
  // Image-space deduplication: neighbouring pixels mostly fall in the same
  // voxel (a 0.1 m voxel at 2 m spans about 8 x 8 pixels here), so before
  // the per-scan marks (a random access into the window) a pixel's cell is
  // compared with the cell of the pixel to its left and of the pixel above
  // it. Both were handed to AddEndpointCell earlier in this scan (or equal
  // one that was), which would skip them again or, for an endpoint outside
  // the window beyond max range, cast a ray that frees no new cell; so
  // skipping them changes nothing. Cells off the octree's key range are not
  // deduplicated by AddEndpointCell and never enter `above` (kNoCell
  // instead); `left` is AddEndpoint's last_cell (kept across rows, as for a
  // point cloud).
  const size_t width = static_cast<size_t>(k.width);
  const Index3 kNoCell = Index3::Constant(std::numeric_limits<int>::min());
  // Previous row's cells (kNoCell where off the key range), per axis.
  std::vector<int> above(3 * width, std::numeric_limits<int>::min());
  int* const ax = above.data();
  int* const ay = ax + width;
  int* const az = ay + width;
  std::vector<uint8_t> fresh(width);
  // Row scratch, structure of arrays: x, y, z of the float points, then of
  // the cells.
  std::vector<float> row_p(3 * width);
  // Each axis has one slot in front: the last cell of the previous row.
  std::vector<int> row_cell(3 * (width + 1), std::numeric_limits<int>::min());
  float* const px = row_p.data();
  float* const py = px + width;
  float* const pz = py + width;
  int* const cx = row_cell.data() + 1;
  int* const cy = cx + width + 1;
  int* const cz = cy + width + 1;
  const double max_range2 = config_.max_range_m * config_.max_range_m;
  const double inv_res = 1.0 / config_.resolution_m;
  const double ox = origin.x(), oy = origin.y(), oz = origin.z();
  const double r00 = r(0, 0), r01 = r(0, 1), r02 = r(0, 2);
  const double r10 = r(1, 0), r11 = r(1, 1), r12 = r(1, 2);
  const double r20 = r(2, 0), r21 = r(2, 1), r22 = r(2, 2);
  // ToIndex without branches (vectorizable): clamp (NaN -> low), truncate,
  // step down when truncation rounded up.
  auto floor_index = [](double scaled) {
    scaled = std::max(-kIndexClamp, scaled);  // NaN -> -kIndexClamp
    scaled = std::min(kIndexClamp, scaled);
    const int truncated = static_cast<int>(scaled);
    return truncated - (scaled < truncated ? 1 : 0);
  };
  for (int v = 0; v < k.height; ++v) {
    const double ray_y = (v - k.cy) / k.fy;
    const int64_t row = int64_t{v} * k.width;
    if (image.depth_mm != nullptr) {
      const uint16_t* row_mm = image.depth_mm + row;
      for (size_t u = 0; u < width; ++u) {
        double z = row_mm[u] / kMillimetresPerMetre;
        z = z > 0.0 ? z : no_return_depth_m;
        const double xc = ray_x[u] * z, yc = ray_y * z;
        // Written out so that the summation order is fixed (see above);
        // the float stores are the rounding.
        px[u] = static_cast<float>(r00 * xc + r01 * yc + r02 * z + ox);
        py[u] = static_cast<float>(r10 * xc + r11 * yc + r12 * z + oy);
        pz[u] = static_cast<float>(r20 * xc + r21 * yc + r22 * z + oz);
      }
    } else {
      const float* row_m = image.depth_m + row;
      for (size_t u = 0; u < width; ++u) {
        double z = row_m[u];
        // 0, NaN, +inf: no return.
        z = (z > 0.0 && z <= std::numeric_limits<double>::max())
                ? z
                : no_return_depth_m;
        const double xc = ray_x[u] * z, yc = ray_y * z;
        px[u] = static_cast<float>(r00 * xc + r01 * yc + r02 * z + ox);
        py[u] = static_cast<float>(r10 * xc + r11 * yc + r12 * z + oy);
        pz[u] = static_cast<float>(r20 * xc + r21 * yc + r22 * z + oz);
      }
    }
    int no_return = 0;
    size_t u0 = 0;
#if defined(__SSE2__)
    {
      // The loop below, two pixels at a time (SSE2 is baseline x86-64;
      // GCC does not vectorize the scalar form). Same operations in the same
      // order, so bit-identical: float -> double, range test, then
      // floor_index as max / min / truncate / step down.
      const __m128d v_ox = _mm_set1_pd(ox), v_oy = _mm_set1_pd(oy),
                    v_oz = _mm_set1_pd(oz);
      const __m128d v_r2 = _mm_set1_pd(max_range2);
      const __m128d v_inv = _mm_set1_pd(inv_res);
      const __m128d v_lo = _mm_set1_pd(-kIndexClamp);
      const __m128d v_hi = _mm_set1_pd(kIndexClamp);
      __m128i v_nr = _mm_setzero_si128();
      // maxpd returns its second operand when either is NaN: NaN -> low.
      auto floor2 = [&](__m128d scaled) {
        scaled = _mm_min_pd(_mm_max_pd(scaled, v_lo), v_hi);
        const __m128i t = _mm_cvttpd_epi32(scaled);
        const __m128d lt = _mm_cmplt_pd(scaled, _mm_cvtepi32_pd(t));
        const __m128i lt32 =
            _mm_shuffle_epi32(_mm_castpd_si128(lt), _MM_SHUFFLE(2, 0, 2, 0));
        return _mm_add_epi32(t, lt32);  // lt32 is -1 where rounded up
      };
      auto load2 = [](const float* f) {
        return _mm_cvtps_pd(_mm_castsi128_ps(
            _mm_loadl_epi64(reinterpret_cast<const __m128i*>(f))));
      };
      for (; u0 + 2 <= width; u0 += 2) {
        const __m128d x = load2(px + u0), y = load2(py + u0),
                      z = load2(pz + u0);
        const __m128d dx = _mm_sub_pd(x, v_ox), dy = _mm_sub_pd(y, v_oy),
                      dz = _mm_sub_pd(z, v_oz);
        const __m128d d2 =
            _mm_add_pd(_mm_add_pd(_mm_mul_pd(dx, dx), _mm_mul_pd(dy, dy)),
                       _mm_mul_pd(dz, dz));
        v_nr = _mm_sub_epi64(v_nr, _mm_castpd_si128(_mm_cmpgt_pd(d2, v_r2)));
        _mm_storel_epi64(reinterpret_cast<__m128i*>(cx + u0),
                         floor2(_mm_mul_pd(v_inv, x)));
        _mm_storel_epi64(reinterpret_cast<__m128i*>(cy + u0),
                         floor2(_mm_mul_pd(v_inv, y)));
        _mm_storel_epi64(reinterpret_cast<__m128i*>(cz + u0),
                         floor2(_mm_mul_pd(v_inv, z)));
      }
      alignas(16) int64_t nr[2];
      _mm_store_si128(reinterpret_cast<__m128i*>(nr), v_nr);
      no_return += static_cast<int>(nr[0] + nr[1]);
    }
#endif
    for (size_t u = u0; u < width; ++u) {
      const double x = px[u], y = py[u], z = pz[u];
      const double dx = x - ox, dy = y - oy, dz = z - oz;
      no_return += dx * dx + dy * dy + dz * dz > max_range2;  // CountPoint
      cx[u] = floor_index(inv_res * x);                       // IndexOf
      cy[u] = floor_index(inv_res * y);
      cz[u] = floor_index(inv_res * z);
    }
    scan.stats.no_return += no_return;
    // Branch-free flag and `above` passes (vectorized), then the calls.
    for (size_t u = 0; u < width; ++u) {
      const bool same_left =
          (cx[u] == cx[u - 1]) & (cy[u] == cy[u - 1]) & (cz[u] == cz[u - 1]);
      const bool same_up =
          (cx[u] == ax[u]) & (cy[u] == ay[u]) & (cz[u] == az[u]);
      fresh[u] = !(same_left | same_up);
    }
    for (size_t u = 0; u < width; ++u) {
      const bool in = (cx[u] >= kMinIndex) & (cx[u] <= kMaxIndex) &
                      (cy[u] >= kMinIndex) & (cy[u] <= kMaxIndex) &
                      (cz[u] >= kMinIndex) & (cz[u] <= kMaxIndex);
      ax[u] = in ? cx[u] : kNoCell.x();
      ay[u] = in ? cy[u] : kNoCell.y();
      az[u] = in ? cz[u] : kNoCell.z();
    }
    for (size_t u = 0; u < width; ++u) {
      if (!fresh[u]) continue;
      impl.AddEndpointCell(Eigen::Vector3d(px[u], py[u], pz[u]),
                           Index3(cx[u], cy[u], cz[u]), &scan,
                           /*dedup_cut_far=*/false);
    }
    cx[-1] = cx[width - 1];
    cy[-1] = cy[width - 1];
    cz[-1] = cz[width - 1];
  }
  impl.FinishScan(&scan);
  EndInsert();
  return scan.stats;
}

}  // namespace blindspot::map
