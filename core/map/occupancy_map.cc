// OccupancyMap: octree of record plus a dense ring-buffer window. See
// occupancy_map.h for the contract; this file documents the algorithms.
//
// The algorithms live by concern: ray_casting.cc (point clouds and
// ray-cast depth images: endpoints, the far-endpoint table, ray walks),
// projective_integration.cc (projective depth images), window_sync.cc (the
// window and the octree: loading, write-back, scrolling, inflation
// recomputation, SetRegion, resampling); map_internal.h holds the shared
// cell updates and declares OccupancyMapImpl.
//
// Log-odds arithmetic is OctoMap's, in float, with the values the octree
// itself holds (getProbHitLog() etc.), so a window cell and an octree node
// fed the same updates hold bit-identical values. A new cell starts at log
// odds 0, as a new OctoMap node does.
//
// Inflation counters: see window_sync.cc.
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
  w.occupied_bits_.assign(words, 0);
  w.dirty_bits_.assign(words, 0);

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
        w.inflation_cells_ = std::max(
            {w.inflation_cells_, std::abs(dx), std::abs(dy), std::abs(dz)});
      }
    }
  }
  // The rows: the offsets come z, y, then x ascending, a row's x from
  // -half_x to half_x (the test is symmetric and monotone in |dx|).
  for (const Index3& d : w.inflation_offsets_) {
    if (w.inflation_rows_.empty() || w.inflation_rows_.back().dy != d.y() ||
        w.inflation_rows_.back().dz != d.z()) {
      w.inflation_rows_.push_back({d.y(), d.z(), 0});
    }
    w.inflation_rows_.back().half_x =
        std::max(w.inflation_rows_.back().half_x, d.x());
  }
  for (const LocalWindow::InflationRow& row : w.inflation_rows_) {
    w.inflation_runs_.push_back(
        {(int64_t{row.dz} * w.size_.y() + row.dy) * w.size_.x() - row.half_x,
         2 * row.half_x + 1});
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
  MoveOrigin(origin);
}

void OccupancyMap::MoveOrigin(const Index3& origin) {
  if (revision_ == 0 && tree_->size() == 0 && window_->pending_.empty()) {
    window_->origin_ = origin;
    return;
  }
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
  const Index3 new_origin = IndexOf(position_world) - window_->size_ / 2;
  if (new_origin == window_->origin_) return false;
  MoveOrigin(new_origin);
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

absl::Status OccupancyMap::VerifyWindowCaches() const {
  const LocalWindow& w = *window_;
  const float clamp_min = tree_->getClampingThresMinLog();
  for (int64_t slot = 0; slot < w.num_cells(); ++slot) {
    const LocalWindow::Cell& c = w.cells_[static_cast<size_t>(slot)];
    const bool expected =
        c.state == uint8_t(CellState::kFree) && c.log_odds == clamp_min;
    const size_t word = static_cast<size_t>(slot >> 6);
    const int shift = static_cast<int>(slot & 63);
    const bool bit = (w.free_clamp_bits_[word] >> shift) & 1;
    if (bit != expected) {
      return absl::InternalError(absl::StrCat(
          "window slot ", slot, ": free-clamp bit ", bit, ", cell ",
          CellStateName(static_cast<CellState>(c.state)), " log-odds ",
          c.log_odds));
    }
    const bool occupied = c.state == uint8_t(CellState::kOccupied);
    const bool occupied_bit = (w.occupied_bits_[word] >> shift) & 1;
    if (occupied_bit != occupied) {
      return absl::InternalError(absl::StrCat(
          "window slot ", slot, ": occupied bit ", occupied_bit, ", cell ",
          CellStateName(static_cast<CellState>(c.state))));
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

double OccupancyMap::OccupiedDistanceInReachM(
    const Eigen::Vector3d& p_world) const {
  const std::optional<Eigen::Vector3d> nearest =
      NearestOccupied(p_world, config_.inflation_radius_m + resolution());
  return nearest ? (*nearest - p_world).norm()
                 : std::numeric_limits<double>::infinity();
}

OccupancyMap::EscapeStep OccupancyMap::StepEscape(
    const Eigen::Vector3d& a_world, const Eigen::Vector3d& b_world,
    double* floor_m) const {
  if (TraverseSegment(a_world, b_world, kRaw).first_occupied) {
    return EscapeStep::kViolates;
  }
  if (!IsInflatedOccupied(b_world)) return EscapeStep::kLeaves;
  const double d = OccupiedDistanceInReachM(b_world);
  if (d < *floor_m) return EscapeStep::kViolates;
  *floor_m = std::max(*floor_m, d - kEscapeToleranceCells * resolution());
  return EscapeStep::kStays;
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
      (w.seen_bits_.capacity() + w.endpoint_bits_.capacity() +
       w.free_clamp_bits_.capacity() + w.occupied_bits_.capacity() +
       w.dirty_bits_.capacity()) *
          sizeof(uint64_t) +
      w.inflation_offsets_.capacity() * sizeof(Index3) +
      w.inflation_runs_.capacity() * sizeof(LocalWindow::InflationRun) +
      w.inflation_rows_.capacity() * sizeof(LocalWindow::InflationRow) +
      w.far_table_.capacity() * sizeof(uint64_t) + w.pending_.MemoryBytes();
  return tree_->memoryUsage() + window_bytes;
}

}  // namespace blindspot::map
