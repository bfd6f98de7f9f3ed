// OccupancyMap: octree of record plus a dense ring-buffer window. See
// occupancy_map.h for the contract; this file documents the algorithms.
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
//
// Log-odds arithmetic is OctoMap's, in float, with the values the octree
// itself holds (getProbHitLog() etc.), so a window cell and an octree node
// fed the same updates hold bit-identical values. A new cell starts at log
// odds 0, as a new OctoMap node does.
//
// Inflation counters: every window cell counts the occupied window cells
// whose centres lie within inflation_radius_m of its centre. They are
// updated incrementally when a cell enters or leaves the occupied state and
// updated incrementally on a scroll (MoveOrigin). They are exact for cells at
// least inflation_cells() from the window border; elsewhere IsInflatedOccupied
// brute-forces the sphere (window where inside, octree outside).
#include "core/map/occupancy_map.h"

#include <octomap/OcTree.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <sstream>
#include <utility>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "absl/strings/str_cat.h"
#include "core/map/map_internal.h"

namespace blindspot::map {

const char* CellStateName(CellState state) {
  switch (state) {
    case CellState::kUnknown:
      return "unknown";
    case CellState::kFree:
      return "free";
    case CellState::kOccupied:
      return "occupied";
  }
  return "invalid";
}

std::optional<DepthIntegration> ParseDepthIntegration(std::string_view text) {
  if (text == "raycast") return DepthIntegration::kRaycast;
  if (text == "projective") return DepthIntegration::kProjective;
  return std::nullopt;
}

const char* DepthIntegrationName(DepthIntegration integration) {
  switch (integration) {
    case DepthIntegration::kRaycast:
      return "RAYCAST";
    case DepthIntegration::kProjective:
      return "PROJECTIVE";
  }
  return "invalid";
}

// ---------------------------------------------------------------------------
// OccupancyMap
// ---------------------------------------------------------------------------

namespace {

Index3 WindowCells(const OccupancyMapConfig& config) {
  Index3 n;
  for (int i = 0; i < 3; ++i) {
    n[i] = static_cast<int>(
        std::ceil(config.window_size_m[i] / config.resolution_m -
                  kCellRoundingTolerance));
    n[i] = std::max(n[i], 1);
  }
  return n;
}

absl::Status CheckProbability(const char* field, double value, double lo,
                              double hi) {
  if (!(value > lo && value < hi)) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, " must be in (", lo, ", ", hi, "), got ", value));
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status OccupancyMap::ValidateConfig(const OccupancyMapConfig& config) {
  if (!(std::isfinite(config.resolution_m) && config.resolution_m > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("resolution_m must be > 0, got ", config.resolution_m));
  }
  const char* kAxis[3] = {"x", "y", "z"};
  for (int i = 0; i < 3; ++i) {
    const double s = config.window_size_m[i];
    if (!(std::isfinite(s) && s > 0.0)) {
      return absl::InvalidArgumentError(
          absl::StrCat("window_size_m.", kAxis[i], " must be > 0, got ", s));
    }
    if (s / config.resolution_m > kOctreeKeyOffset) {
      return absl::InvalidArgumentError(
          absl::StrCat("window_size_m.", kAxis[i], " must be at most ",
                       kOctreeKeyOffset * config.resolution_m, " m, got ", s));
    }
  }
  const Index3 n = WindowCells(config);
  if (int64_t{n.x()} * n.y() * n.z() > kMaxWindowCells) {
    return absl::InvalidArgumentError(absl::StrCat(
        "window_size_m / resolution_m gives ", int64_t{n.x()} * n.y() * n.z(),
        " cells, more than ", kMaxWindowCells));
  }
  if (!(std::isfinite(config.window_recenter_distance_m) &&
        config.window_recenter_distance_m >= 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("window_recenter_distance_m must be >= 0, got ",
                     config.window_recenter_distance_m));
  }
  if (config.deferred_write_back_cells_per_insert < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("deferred_write_back_cells_per_insert must be >= 0, got ",
                     config.deferred_write_back_cells_per_insert));
  }
  if (config.free_ray_stop_after_seen_cells < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("free_ray_stop_after_seen_cells must be >= 0, got ",
                     config.free_ray_stop_after_seen_cells));
  }
  // Hits must raise and misses lower the occupancy.
  if (auto s = CheckProbability("prob_hit", config.prob_hit, 0.5, 1.0);
      !s.ok()) {
    return s;
  }
  if (auto s = CheckProbability("prob_miss", config.prob_miss, 0.0, 0.5);
      !s.ok()) {
    return s;
  }
  if (auto s = CheckProbability("clamping_min", config.clamping_min, 0.0, 1.0);
      !s.ok()) {
    return s;
  }
  if (auto s = CheckProbability("clamping_max", config.clamping_max, 0.0, 1.0);
      !s.ok()) {
    return s;
  }
  if (!(config.clamping_min < config.clamping_max)) {
    return absl::InvalidArgumentError(
        absl::StrCat("clamping_min must be < clamping_max, got ",
                     config.clamping_min, " >= ", config.clamping_max));
  }
  if (auto s = CheckProbability("occupancy_threshold",
                                config.occupancy_threshold, 0.0, 1.0);
      !s.ok()) {
    return s;
  }
  if (!(std::isfinite(config.max_range_m) && config.max_range_m > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_range_m must be > 0, got ", config.max_range_m));
  }
  if (!(std::isfinite(config.inflation_radius_m) &&
        config.inflation_radius_m >= 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "inflation_radius_m must be >= 0, got ", config.inflation_radius_m));
  }
  if (config.inflation_radius_m / config.resolution_m >
      kMaxInflationRadiusCells) {
    return absl::InvalidArgumentError(absl::StrCat(
        "inflation_radius_m must be at most ",
        kMaxInflationRadiusCells * config.resolution_m, " m (",
        kMaxInflationRadiusCells, " cells), got ", config.inflation_radius_m));
  }
  if (config.depth_integration != DepthIntegration::kRaycast &&
      config.depth_integration != DepthIntegration::kProjective) {
    return absl::InvalidArgumentError(
        absl::StrCat("depth_integration must be RAYCAST or PROJECTIVE, got ",
                     static_cast<int>(config.depth_integration)));
  }
  if (!(std::isfinite(config.depth_noise_std_m) &&
        config.depth_noise_std_m >= 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "depth_noise_std_m must be >= 0, got ", config.depth_noise_std_m));
  }
  if (!(std::isfinite(config.depth_noise_quadratic_per_m) &&
        config.depth_noise_quadratic_per_m >= 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("depth_noise_quadratic_per_m must be >= 0, got ",
                     config.depth_noise_quadratic_per_m));
  }
  if (!config.bounds_m.isEmpty() && !(config.bounds_m.min().allFinite() &&
                                      config.bounds_m.max().allFinite())) {
    return absl::InvalidArgumentError(
        "bounds_m must have finite corners (or be empty for unbounded)");
  }
  return absl::OkStatus();
}

OccupancyMap::OccupancyMap(const OccupancyMapConfig& config) : config_(config) {
  const absl::Status status = ValidateConfig(config);
  if (!status.ok()) {
    std::fprintf(stderr, "OccupancyMap: invalid config: %s\n",
                 status.ToString().c_str());
    std::abort();
  }
  tree_ = std::make_unique<octomap::OcTree>(config.resolution_m);
  tree_->setProbHit(config.prob_hit);
  tree_->setProbMiss(config.prob_miss);
  tree_->setClampingThresMin(config.clamping_min);
  tree_->setClampingThresMax(config.clamping_max);
  tree_->setOccupancyThres(config.occupancy_threshold);

  window_ = std::make_unique<LocalWindow>();
  LocalWindow& w = *window_;
  w.size_ = WindowCells(config);
  w.origin_ = -w.size_ / 2;  // centred on the world origin
  w.cells_.assign(static_cast<size_t>(w.num_cells()), LocalWindow::Cell{});
  const size_t words = static_cast<size_t>((w.num_cells() + 63) / 64);
  w.seen_bits_.assign(words, 0);
  w.endpoint_bits_.assign(words, 0);
  w.free_clamp_bits_.assign(words, 0);  // every cell unknown

  // Inflation sphere: offsets d with |d| * res <= inflation_radius_m, tested
  // in cell units with a rounding tolerance.
  const double r_cells = config.inflation_radius_m / config.resolution_m;
  const int r = static_cast<int>(std::floor(r_cells + kCellRoundingTolerance));
  const double r2 = r_cells * r_cells + kCellRoundingTolerance;
  w.inflation_cells_ = 0;
  for (int dz = -r; dz <= r; ++dz) {
    for (int dy = -r; dy <= r; ++dy) {
      for (int dx = -r; dx <= r; ++dx) {
        if (double(dx * dx + dy * dy + dz * dz) > r2) continue;
        w.inflation_offsets_.emplace_back(dx, dy, dz);
        w.inflation_slot_offsets_.push_back(
            (int64_t{dz} * w.size_.y() + dy) * w.size_.x() + dx);
        w.inflation_cells_ = std::max(
            {w.inflation_cells_, std::abs(dx), std::abs(dy), std::abs(dz)});
      }
    }
  }
  CellBounds(config, &w.bound_lo_, &w.bound_hi_);
}

OccupancyMap::~OccupancyMap() = default;
OccupancyMap::OccupancyMap(OccupancyMap&&) noexcept = default;
OccupancyMap& OccupancyMap::operator=(OccupancyMap&&) noexcept = default;

absl::StatusOr<OccupancyMap> OccupancyMap::Create(
    const OccupancyMapConfig& config) {
  if (absl::Status s = ValidateConfig(config); !s.ok()) return s;
  return OccupancyMap(config);
}

namespace {

// An octree with `config`'s fusion parameters (readBinary sets leaf
// log-odds to the reading tree's clamping values).
std::unique_ptr<octomap::OcTree> ReadingTree(const OccupancyMapConfig& config) {
  auto tree = std::make_unique<octomap::OcTree>(config.resolution_m);
  tree->setProbHit(config.prob_hit);
  tree->setProbMiss(config.prob_miss);
  tree->setClampingThresMin(config.clamping_min);
  tree->setClampingThresMax(config.clamping_max);
  tree->setOccupancyThres(config.occupancy_threshold);
  return tree;
}

}  // namespace

absl::StatusOr<OccupancyMap> OccupancyMap::FromTree(
    std::unique_ptr<octomap::OcTree> source, const OccupancyMapConfig& config) {
  OccupancyMap map(config);
  const double source_res = source->getResolution();
  if (std::abs(source_res - config.resolution_m) <=
      kCellRoundingTolerance * config.resolution_m) {
    map.tree_ = std::move(source);
  } else {
    OccupancyMapImpl(map.config_, map.tree_.get(), map.window_.get())
        .ResampleFrom(*source);
  }
  OccupancyMapImpl(map.config_, map.tree_.get(), map.window_.get()).LoadAll();
  ++map.revision_;
  return map;
}

absl::StatusOr<OccupancyMap> OccupancyMap::FromBtFile(
    const std::string& path, const OccupancyMapConfig& config) {
  if (absl::Status s = ValidateConfig(config); !s.ok()) return s;
  {
    std::ifstream probe(path, std::ios::binary);
    if (!probe.is_open()) {
      return absl::NotFoundError(
          absl::StrCat("cannot open .bt file '", path, "'"));
    }
  }
  std::unique_ptr<octomap::OcTree> source = ReadingTree(config);
  if (!source->readBinary(path)) {
    return absl::DataLossError(
        absl::StrCat("'", path, "' is not a readable OctoMap .bt file"));
  }
  return FromTree(std::move(source), config);
}

absl::StatusOr<OccupancyMap> OccupancyMap::FromBtBytes(
    const std::string& bytes, const OccupancyMapConfig& config) {
  if (absl::Status s = ValidateConfig(config); !s.ok()) return s;
  std::unique_ptr<octomap::OcTree> source = ReadingTree(config);
  std::istringstream in(bytes, std::ios::binary);
  if (bytes.empty() || !source->readBinary(in)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "the ", bytes.size(), " bytes are not a readable OctoMap .bt stream"));
  }
  return FromTree(std::move(source), config);
}

absl::StatusOr<std::string> OccupancyMap::ToBtBytes() {
  SyncOctree();
  std::ostringstream out(std::ios::binary);
  if (!tree_->writeBinaryConst(out)) {
    return absl::InternalError("cannot serialise the map as .bt");
  }
  return std::move(out).str();
}

absl::StatusOr<OccupancyMap> OccupancyMap::FromOtBytes(
    const std::string& bytes, const OccupancyMapConfig& config) {
  if (absl::Status s = ValidateConfig(config); !s.ok()) return s;
  std::istringstream in(bytes, std::ios::binary);
  std::unique_ptr<octomap::AbstractOcTree> read;
  if (!bytes.empty()) read.reset(octomap::AbstractOcTree::read(in));
  auto* as_octree = dynamic_cast<octomap::OcTree*>(read.get());
  if (as_octree == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat(
        "the ", bytes.size(),
        " bytes are not a readable OctoMap .ot stream of an OcTree"));
  }
  read.release();
  std::unique_ptr<octomap::OcTree> source(as_octree);
  source->setProbHit(config.prob_hit);
  source->setProbMiss(config.prob_miss);
  source->setClampingThresMin(config.clamping_min);
  source->setClampingThresMax(config.clamping_max);
  source->setOccupancyThres(config.occupancy_threshold);
  return FromTree(std::move(source), config);
}

absl::StatusOr<std::string> OccupancyMap::ToOtBytes() {
  SyncOctree();
  std::ostringstream out(std::ios::binary);
  if (!tree_->write(out)) {
    return absl::InternalError("cannot serialise the map as .ot");
  }
  return std::move(out).str();
}

void OccupancyMap::SetWindowOrigin(const Index3& origin) {
  if (origin == window_->origin_) return;
  OccupancyMapImpl(config_, tree_.get(), window_.get()).MoveOrigin(origin);
}

absl::Status OccupancyMap::SaveBt(const std::string& path) {
  SyncOctree();
  // writeBinaryConst: the non-const writeBinary would convert the map of
  // record to maximum likelihood.
  if (!tree_->writeBinaryConst(path)) {
    return absl::InternalError(
        absl::StrCat("cannot write .bt file '", path, "'"));
  }
  return absl::OkStatus();
}

bool OccupancyMap::MoveWindowTo(const Eigen::Vector3d& position_world,
                                bool force) {
  if (!position_world.allFinite()) return false;
  const Eigen::Vector3d drift = position_world - WindowCenter();
  if (!force &&
      drift.cwiseAbs().maxCoeff() <= config_.window_recenter_distance_m) {
    return false;
  }
  OccupancyMapImpl impl(config_, tree_.get(), window_.get());
  const Index3 new_origin = impl.IndexOf(position_world) - window_->size_ / 2;
  if (new_origin == window_->origin_) return false;
  impl.MoveOrigin(new_origin);
  return true;
}

Eigen::Vector3d OccupancyMap::WindowCenter() const {
  return WindowBounds().center();
}

Eigen::AlignedBox3d OccupancyMap::WindowBounds() const {
  const Eigen::Vector3d lo = window_->origin_.cast<double>() * resolution();
  const Eigen::Vector3d hi =
      (window_->origin_ + window_->size_).cast<double>() * resolution();
  return Eigen::AlignedBox3d(lo, hi);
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

absl::Status OccupancyMap::VerifyWindowCaches() const {
  const LocalWindow& w = *window_;
  const float clamp_min = tree_->getClampingThresMinLog();
  for (int64_t slot = 0; slot < w.num_cells(); ++slot) {
    const LocalWindow::Cell& c = w.cells_[static_cast<size_t>(slot)];
    const bool expected =
        c.state == uint8_t(CellState::kFree) && c.log_odds == clamp_min;
    const bool bit =
        (w.free_clamp_bits_[static_cast<size_t>(slot >> 6)] >> (slot & 63)) & 1;
    if (bit != expected) {
      return absl::InternalError(absl::StrCat(
          "window slot ", slot, ": free-clamp bit ", bit, ", cell ",
          CellStateName(static_cast<CellState>(c.state)), " log-odds ",
          c.log_odds));
    }
  }
  return absl::OkStatus();
}

void OccupancyMap::SetRegion(const Eigen::AlignedBox3d& box_world,
                             CellState state) {
  OccupancyMapImpl(config_, tree_.get(), window_.get())
      .SetRegion(box_world, state);
  ++revision_;
}

Index3 OccupancyMap::IndexOf(const Eigen::Vector3d& p_world) const {
  const double inv_res = 1.0 / config_.resolution_m;
  return Index3(ToIndex(inv_res * p_world.x()), ToIndex(inv_res * p_world.y()),
                ToIndex(inv_res * p_world.z()));
}

Eigen::Vector3d OccupancyMap::CenterOf(const Index3& cell) const {
  return (cell.cast<double>().array() + 0.5).matrix() * config_.resolution_m;
}

bool OccupancyMap::InWindow(const Index3& cell) const {
  return window_->Contains(cell);
}

bool OccupancyMap::InBounds(const Index3& cell) const {
  const LocalWindow& w = *window_;  // bounds cached by the constructor
  return (cell.array() >= w.bound_lo_.array()).all() &&
         (cell.array() <= w.bound_hi_.array()).all();
}

CellState OccupancyMap::State(const Index3& cell) const {
  if (window_->Contains(cell)) return window_->StateAt(cell);
  if (window_->pending_.empty()) return OctreeState(*tree_, cell);
  return OccupancyMapImpl(config_, tree_.get(), window_.get())
      .StoredState(cell);
}

bool OccupancyMap::IsInflatedOccupied(const Index3& cell) const {
  const LocalWindow& w = *window_;
  if (w.ContainsWithMargin(cell, w.inflation_cells_)) return w.InflatedAt(cell);
  for (const Index3& offset : w.inflation_offsets_) {
    if (State(Index3(cell + offset)) == CellState::kOccupied) return true;
  }
  return false;
}

SegmentTraversal OccupancyMap::TraverseSegment(const Eigen::Vector3d& a_world,
                                               const Eigen::Vector3d& b_world,
                                               Occupancy kind) const {
  SegmentTraversal result;
  if (!a_world.allFinite() || !b_world.allFinite()) return result;
  const Index3 ca = IndexOf(a_world);
  const Index3 cb = IndexOf(b_world);
  GridRay ray(a_world, b_world, ca, cb, config_.resolution_m);
  Index3 g = ca;
  double t = 0.0;
  const int n = ray.num_steps();
  for (int k = 0;; ++k) {
    ++result.cells_visited;
    const CellState state = State(g);
    const bool occupied =
        kind == kRaw ? state == CellState::kOccupied : IsInflatedOccupied(g);
    const double f = std::clamp(t, 0.0, 1.0);
    if (occupied && !result.first_occupied) {
      result.first_occupied =
          SegmentHit{g, a_world + f * (b_world - a_world), f};
    }
    if (state == CellState::kUnknown && !result.first_unknown) {
      result.first_unknown =
          SegmentHit{g, a_world + f * (b_world - a_world), f};
    }
    if ((result.first_occupied && result.first_unknown) || k == n) break;
    const int d = ray.Next(&t);
    g[d] += ray.step(d);
  }
  return result;
}

std::optional<Eigen::Vector3d> OccupancyMap::NearestOccupied(
    const Eigen::Vector3d& p_world, double radius_m) const {
  if (!p_world.allFinite() || !(radius_m >= 0.0)) return std::nullopt;
  const double res = config_.resolution_m;
  const Index3 c = IndexOf(p_world);
  // Cells of shell k (Chebyshev distance k from c) have centres at least
  // (k - 0.5) * res from any point of cell c.
  const int max_shell = static_cast<int>(std::ceil(radius_m / res + 0.5));
  double best_d2 = radius_m * radius_m;
  std::optional<Index3> best;
  // Per axis, for offsets -max_shell..max_shell: the offset from p to the
  // cell centre (the terms of CenterOf(g) - p, same arithmetic), and the
  // cell's ring-buffer stride contribution or -1 outside the window. A cell
  // whose three contributions are >= 0 is read straight from the window's
  // storage; others go through State() (the octree).
  const LocalWindow& w = *window_;
  const int span = 2 * max_shell + 1;
  std::vector<double> e[3];
  std::vector<int64_t> part[3];
  const int64_t stride[3] = {1, w.size_.x(),
                             int64_t{w.size_.x()} * w.size_.y()};
  for (int i = 0; i < 3; ++i) {
    e[i].resize(span);
    part[i].resize(span);
    for (int d = -max_shell; d <= max_shell; ++d) {
      const int g = c[i] + d;
      e[i][d + max_shell] = (double(g) + 0.5) * res - p_world[i];
      const int local = g - w.origin_[i];
      part[i][d + max_shell] =
          local >= 0 && local < w.size_[i]
              ? LocalWindow::Wrap(g, w.size_[i]) * stride[i]
              : -1;
    }
  }
  const LocalWindow::Cell* cells = w.cells_.data();
  constexpr uint8_t kOcc = static_cast<uint8_t>(CellState::kOccupied);
  // Lower bounds of d2 are compared with this slack so that rounding can
  // never skip a cell the exact comparison would take.
  constexpr double kSkipSlack = 1.0 + 1e-9;
  auto consider = [&](int dx, int dy, int dz) {
    const int ix = dx + max_shell, iy = dy + max_shell, iz = dz + max_shell;
    const int64_t px = part[0][ix], py = part[1][iy], pz = part[2][iz];
    bool occupied;
    if ((px | py | pz) >= 0) {
      occupied = cells[px + py + pz].state == kOcc;
    } else {
      occupied = State(Index3(c.x() + dx, c.y() + dy, c.z() + dz)) ==
                 CellState::kOccupied;
    }
    if (!occupied) return;
    const double d2 =
        Eigen::Vector3d(e[0][ix], e[1][iy], e[2][iz]).squaredNorm();
    if (d2 <= best_d2 && (!best || d2 < best_d2)) {
      best_d2 = d2;
      best = Index3(c.x() + dx, c.y() + dy, c.z() + dz);
    }
  };
  // Same visiting order as the plain shell scan (ties keep the first cell
  // found), with rows skipped whose y-z distance alone exceeds the best.
  for (int k = 0; k <= max_shell; ++k) {
    const double min_d = std::max(0.0, (k - 0.5) * res);
    if (min_d * min_d > best_d2) break;
    for (int dz = -k; dz <= k; ++dz) {
      const double ez = e[2][dz + max_shell];
      if (ez * ez > best_d2 * kSkipSlack) continue;
      for (int dy = -k; dy <= k; ++dy) {
        const double ey = e[1][dy + max_shell];
        if (ey * ey + ez * ez > best_d2 * kSkipSlack) continue;
        const bool face = std::abs(dz) == k || std::abs(dy) == k;
        if (face) {
          for (int dx = -k; dx <= k; ++dx) consider(dx, dy, dz);
        } else {
          consider(-k, dy, dz);
          if (k != 0) consider(k, dy, dz);
        }
      }
    }
  }
  if (!best) return std::nullopt;
  return CenterOf(*best);
}

void OccupancyMap::SyncOctree() {
  OccupancyMapImpl(config_, tree_.get(), window_.get()).Sync();
  write_back_owed_ = false;  // nothing is pending
}

size_t OccupancyMap::PendingWriteBackCells() const {
  return window_->pending_.size();
}

void OccupancyMap::WriteBackOwedCells() {
  if (!write_back_owed_) return;
  write_back_owed_ = false;
  OccupancyMapImpl(config_, tree_.get(), window_.get())
      .FlushPendingAfterInsert();
}

void OccupancyMap::BeginInsert() {
  WriteBackOwedCells();  // the previous insert's share, if nobody ran it
}

void OccupancyMap::EndInsert() {
  write_back_owed_ = PendingWriteBackCells() > 0;
  if (write_back_in_insert_) WriteBackOwedCells();
  ++revision_;
}

const octomap::OcTree& OccupancyMap::octree() {
  SyncOctree();
  return *tree_;
}

uint64_t OccupancyMap::KnownLeaves() const { return tree_->getNumLeafNodes(); }

uint64_t OccupancyMap::MemoryBytes() const {
  const LocalWindow& w = *window_;
  const uint64_t window_bytes =
      w.cells_.capacity() * sizeof(LocalWindow::Cell) +
      (w.seen_bits_.capacity() + w.endpoint_bits_.capacity()) *
          sizeof(uint64_t) +
      w.inflation_offsets_.capacity() * sizeof(Index3) +
      w.inflation_slot_offsets_.capacity() * sizeof(int64_t) +
      w.far_table_.capacity() * sizeof(uint64_t) +
      w.pending_.capacity() * (sizeof(std::pair<uint64_t, float>) + 1) +
      w.pending_order_.capacity() * sizeof(uint64_t);
  return tree_->memoryUsage() + window_bytes;
}

}  // namespace blindspot::map
