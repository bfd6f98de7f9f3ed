// Projective integration of a depth image (OccupancyMapConfig::
// depth_integration = kProjective): instead of walking every pixel's ray
// through the grid, every cell of the camera's frustum is visited once and
// decided from the image. Anchors: nvblox's projective occupancy integrator
// (nvidia-isaac/nvblox, projective_occupancy_integrator.cu: a voxel nearer
// than the measured depth by more than half a band is free, behind it
// unobserved; pixels with no return count as max range) and D-Map (Cai et
// al., TRO 2023: cells decided from the min / max depth over each cell's
// image footprint, without ray casting).
//
// One frame:
//  1. Hits: the endpoints of the pixels, exactly as the ray-cast path makes
//     them (InsertDepthImage's row loop, AddEndpointCell): the cell of every
//     return within max range and the bounds gets one hit.
//  2. The min-depth pyramid: level 0 is the image in metres with no-return
//     pixels (0, NaN, +inf) as +inf; texel (i, j) of level L is the minimum
//     over the pixels [i 2^L, (i + 1) 2^L) x [j 2^L, (j + 1) 2^L) (clipped to
//     the image), and the top level is one texel. Built once per frame.
//  3. The frustum: the cells whose centre lies in front of the camera,
//     inside the image's pixel rectangle [-0.5, w - 0.5] x [-0.5, h - 0.5]
//     when projected, within max_range_m of the camera and inside the map
//     bounds. Enumerated row by row along x: for a row (y, z) the centres
//     are c0 + t dc in the camera frame, and each of the four side planes,
//     the near plane and the range sphere bounds t analytically (a linear
//     or quadratic inequality), so only the frustum's cells are visited.
//  4. Each frustum cell at camera depth z (of its centre) is freed (one
//     miss) when z + band < min depth over its footprint, band =
//     max(half the cell diagonal, 3 sigma(z)), sigma(z) = depth_noise_std_m
//     + depth_noise_quadratic_per_m z^2. The footprint is a pixel box that
//     contains the projection of the whole cell: with a, b the half extents
//     of the cell along the camera's x (or y) and z axes, every corner
//     projects within fx (a + |x / z| b) / (z - b) pixels of the centre's
//     projection (|n / d - x / z| <= (|n - x| + |x / z| |d - z|) / d for the
//     corner's n in [x - a, x + a], d in [z - b, z + b]); the box is clipped
//     to the image and read at the pyramid level whose texel covers its
//     longer side, which reads at most 2 x 2 texels (a superset of the box:
//     the test is conservative, never freeing a cell a pixel of its
//     footprint sees in front of it, so a thin pole before a wall stays).
//     A cell hit this frame is never freed (as OctoMap: a cell both crossed
//     and hit in one scan gets only the hit). Cells at or behind the
//     surface stay as they are.
//  5. Cells whose corners reach the camera plane (z <= b: the cells within
//     about a cell of the camera) are left alone: their footprint is
//     unbounded. The ray-cast path frees the camera's own cell; here it
//     stays as it was (the vehicle's own cell is freed by the frames that
//     see it from farther away).
//  Frustum cells outside the window are treated as the ray-cast path treats
//  the ray cells outside it: their misses are fused into the octree of
//  record directly (rare with the default window and range).
//
// Cost: one test per frustum cell (about 31,000 for the default 90 x 60
// degree, 4 m camera at 0.1 m), independent of the image size, plus the
// endpoints and the pyramid, which follow the pixels. A cell already at the
// free clamp is skipped before its projection: its miss would change
// nothing (OctoMap's updateNode returns early on a clamped node too).
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "core/map/map_internal.h"

namespace blindspot::map {
namespace {

constexpr float kNoReturn = std::numeric_limits<float>::infinity();
constexpr float kMetresPerMillimetre = 0.001f;

// The min-depth pyramid of one frame, stored level after level in `data`.
class DepthPyramid {
 public:
  static constexpr int kMaxLevels = 20;

  DepthPyramid(const DepthImageView& image, std::vector<float>* data)
      : data_(*data) {
    const int w = image.intrinsics.width, h = image.intrinsics.height;
    int64_t total = 0;
    int lw = w, lh = h;
    for (levels_ = 0;; ++levels_) {
      width_[levels_] = lw;
      height_[levels_] = lh;
      offset_[levels_] = total;
      total += int64_t{lw} * lh;
      if (lw == 1 && lh == 1) break;
      lw = (lw + 1) / 2;
      lh = (lh + 1) / 2;
    }
    ++levels_;
    data_.resize(static_cast<size_t>(total));
    float* base = data_.data();
    const int64_t n = int64_t{w} * h;
    if (image.depth_mm != nullptr) {
      for (int64_t i = 0; i < n; ++i) {
        const uint16_t mm = image.depth_mm[i];
        base[i] =
            mm > 0 ? static_cast<float>(mm) * kMetresPerMillimetre : kNoReturn;
      }
    } else {
      for (int64_t i = 0; i < n; ++i) {
        const float z = image.depth_m[i];
        // 0, NaN, +inf: no return (the caller rejected negative values).
        base[i] = (z > 0.0f && z <= std::numeric_limits<float>::max())
                      ? z
                      : kNoReturn;
      }
    }
    for (int l = 1; l < levels_; ++l) {
      const float* below = base + offset_[l - 1];
      float* out = base + offset_[l];
      const int bw = width_[l - 1], bh = height_[l - 1];
      for (int j = 0; j < height_[l]; ++j) {
        const float* r0 = below + int64_t{2 * j} * bw;
        const float* r1 = 2 * j + 1 < bh ? r0 + bw : r0;
        for (int i = 0; i < width_[l]; ++i) {
          const int i0 = 2 * i, i1 = std::min(2 * i + 1, bw - 1);
          out[int64_t{j} * width_[l] + i] =
              std::min(std::min(r0[i0], r0[i1]), std::min(r1[i0], r1[i1]));
        }
      }
    }
  }

  int levels() const { return levels_; }

  // Depth of pixel (u, v).
  float At(int u, int v) const {
    return data_[static_cast<size_t>(int64_t{v} * width_[0] + u)];
  }

  // Minimum depth over the pixel box [u0, u1] x [v0, v1] (inclusive, inside
  // the image), or over a superset of it: a box of at most kExactPixels
  // pixels is read pixel by pixel; a larger one at the level whose texel
  // edge 2^level is the largest power of two not above its longer side,
  // where it covers at most 3 x 3 texels (at most 3x its extent per axis,
  // against 4x for the 2 x 2 texels of the next level).
  static constexpr int kExactPixels = 36;
  float MinOver(int u0, int u1, int v0, int v1) const {
    if ((u1 - u0 + 1) * (v1 - v0 + 1) <= kExactPixels) {
      float m = kNoReturn;
      for (int v = v0; v <= v1; ++v) {
        const float* row = data_.data() + int64_t{v} * width_[0];
        for (int u = u0; u <= u1; ++u) m = std::min(m, row[u]);
      }
      return m;
    }
    const int span = std::max(u1 - u0, v1 - v0);  // >= 1 here
    int level = 31 - __builtin_clz(static_cast<unsigned>(span));
    if (level >= levels_) level = levels_ - 1;
    const float* texels = data_.data() + offset_[level];
    const int stride = width_[level];
    float m = kNoReturn;
    for (int j = v0 >> level; j <= v1 >> level; ++j) {
      const float* row = texels + int64_t{j} * stride;
      for (int i = u0 >> level; i <= u1 >> level; ++i) m = std::min(m, row[i]);
    }
    return m;
  }

 private:
  std::vector<float>& data_;
  int levels_ = 0;
  int width_[kMaxLevels + 1] = {};
  int height_[kMaxLevels + 1] = {};
  int64_t offset_[kMaxLevels + 1] = {};
};

// Interval of t with a + b t >= 0, intersected into [*lo, *hi].
inline void ClipLinear(double a, double b, double* lo, double* hi) {
  if (b > 0.0) {
    *lo = std::max(*lo, -a / b);
  } else if (b < 0.0) {
    *hi = std::min(*hi, -a / b);
  } else if (a < 0.0) {
    *lo = 1.0;
    *hi = 0.0;
  }
}

}  // namespace

void OccupancyMapImpl::FinishProjective(const DepthImageView& image,
                                        const Eigen::Isometry3d& T_world_camera,
                                        Scan* scan) {
  // 1. Hits (window cells keep their mark until the end: no miss for them).
  for (const Target& t : scan->targets) {
    if (!t.hit) continue;
    ++scan->stats.occupied_updates;
    if (w_.Contains(t.cell)) {
      FuseWindowCell(t.cell, w_.Slot(t.cell), hit_);
    } else {
      ResolvePending(KeyOf(t.cell));
      tree_.updateNode(KeyOf(t.cell), hit_, /*lazy_eval=*/true);
      w_.octree_inner_stale_ = true;
    }
  }
  scan->stats.rays = 0;

  // 2. The pyramid.
  const DepthPyramid pyramid(image, &w_.depth_pyramid_);
  const PinholeIntrinsics& k = image.intrinsics;

  // 3. The frustum. Camera frame: c = R^T (p - o).
  const Eigen::Matrix3d rt = T_world_camera.linear().transpose();
  const Eigen::Vector3d o = T_world_camera.translation();
  const double range = config_.max_range_m;
  // Side planes: x >= kx_lo z, x <= kx_hi z, y >= ky_lo z, y <= ky_hi z.
  const double kx_lo = (-0.5 - k.cx) / k.fx,
               kx_hi = (k.width - 0.5 - k.cx) / k.fx;
  const double ky_lo = (-0.5 - k.cy) / k.fy,
               ky_hi = (k.height - 0.5 - k.cy) / k.fy;
  // The frustum's bounding box in the world: the camera, the image border's
  // rays at full range (sampled; the box is padded by a cell, more than the
  // sampling misses of the spherical cap), and each axis direction that is
  // inside the image at full range.
  Eigen::AlignedBox3d box;
  box.extend(o);
  const Eigen::Matrix3d r = T_world_camera.linear();
  constexpr int kBorderSamples = 32;
  for (int s = 0; s <= kBorderSamples; ++s) {
    const double f = static_cast<double>(s) / kBorderSamples;
    const double xs[4] = {kx_lo + f * (kx_hi - kx_lo),
                          kx_lo + f * (kx_hi - kx_lo), kx_lo, kx_hi};
    const double ys[4] = {ky_lo, ky_hi, ky_lo + f * (ky_hi - ky_lo),
                          ky_lo + f * (ky_hi - ky_lo)};
    for (int e = 0; e < 4; ++e) {
      box.extend(o +
                 r * Eigen::Vector3d(xs[e], ys[e], 1.0).normalized() * range);
    }
  }
  for (int i = 0; i < 3; ++i) {
    for (const double sign : {-1.0, 1.0}) {
      const Eigen::Vector3d q = rt.col(i) * sign;  // camera frame of +-e_i
      if (q.z() > 0.0 && q.x() >= kx_lo * q.z() && q.x() <= kx_hi * q.z() &&
          q.y() >= ky_lo * q.z() && q.y() <= ky_hi * q.z()) {
        box.extend(o + sign * range * Eigen::Vector3d::Unit(i));
      }
    }
  }
  Index3 lo = IndexOf(box.min()) - Index3::Ones();
  Index3 hi = IndexOf(box.max()) + Index3::Ones();
  for (int i = 0; i < 3; ++i) {
    lo[i] = std::max(lo[i], bound_lo_[i]);
    hi[i] = std::min(hi[i], bound_hi_[i]);
    if (lo[i] > hi[i]) {
      for (const int64_t m : scan->marked) {
        ClearBit(w_.endpoint_bits_.data(), m);
        ClearBit(w_.seen_bits_.data(), m);
      }
      return;
    }
  }

  // Half extents of a cell along the camera axes.
  const double half = 0.5 * res_;
  const double ax = half * rt.row(0).cwiseAbs().sum();
  const double ay = half * rt.row(1).cwiseAbs().sum();
  const double az = half * rt.row(2).cwiseAbs().sum();
  const double half_diagonal = half * std::sqrt(3.0);
  const double sigma0 = config_.depth_noise_std_m;
  const double sigma2 = config_.depth_noise_quadratic_per_m;
  const double fx = k.fx, fy = k.fy, cx = k.cx, cy = k.cy;
  const int u_max = k.width - 1, v_max = k.height - 1;
  const double range2 = range * range;
  // Camera-frame centre of cell (0, 0, 0) and the steps per index.
  const Eigen::Vector3d c000 = rt * (Eigen::Vector3d::Constant(half) - o);
  const Eigen::Vector3d dcx = rt.col(0) * res_, dcy = rt.col(1) * res_,
                        dcz = rt.col(2) * res_;
  // Cells nearer than this to the camera plane (corner depth <= 1 mm) are
  // left alone (step 5).
  const double min_depth = az + 1e-3;
  // A cell is in the frustum when any part of it is inside the side planes
  // (as a ray through its edge would touch it): each plane a.c >= 0 moved
  // out by the cell's support |a_x| ax + |a_y| ay + |a_z| az.
  const double pad_x_lo = ax + std::abs(kx_lo) * az;
  const double pad_x_hi = ax + std::abs(kx_hi) * az;
  const double pad_y_lo = ay + std::abs(ky_lo) * az;
  const double pad_y_hi = ay + std::abs(ky_hi) * az;

  LocalWindow::Cell* const cells = w_.cells_.data();
  const uint64_t* const hit_bits = w_.seen_bits_.data();
  const Index3& wo = w_.origin_;
  const Index3& wn = w_.size_;
  constexpr uint8_t kFreeState = uint8_t(CellState::kFree);
  int frustum_cells = 0, free_updates = 0;

  // Whether the cell at camera frame c is freed by this image.
  // Whether the cell at camera frame c is freed by this image. The cheap
  // test first: the pixel of the centre is in the footprint, so a cell
  // behind the surface there (most of those the frustum holds) fails on it
  // alone, before the footprint is computed.
  const float* const depth0 = w_.depth_pyramid_.data();
  const int width = k.width;
  auto frees = [&](const Eigen::Vector3d& c) {
    const double z = c.z();
    if (!(z > min_depth)) return false;
    const double inv_z = 1.0 / z;
    const double xz = c.x() * inv_z, yz = c.y() * inv_z;
    const double u = fx * xz + cx, v = fy * yz + cy;
    const double near =
        z + std::max(half_diagonal, 3.0 * (sigma0 + sigma2 * z * z));
    // Pixel i covers [i - 0.5, i + 0.5); u + 0.5 >= 0 is the centre's
    // pixel's condition, so truncation is the floor there.
    const double us = u + 0.5, vs = v + 0.5;
    if (us >= 0.0 && vs >= 0.0) {
      const int uc = static_cast<int>(us), vc = static_cast<int>(vs);
      if (uc <= u_max && vc <= v_max &&
          !(near < depth0[int64_t{vc} * width + uc])) {
        return false;
      }
    }
    const double inv_near = 1.0 / (z - az);
    const double hu = fx * (ax + std::abs(xz) * az) * inv_near;
    const double hv = fy * (ay + std::abs(yz) * az) * inv_near;
    const int u0 = std::max(0, static_cast<int>(std::floor(us - hu)));
    const int u1 = std::min(u_max, static_cast<int>(std::floor(us + hu)));
    const int v0 = std::max(0, static_cast<int>(std::floor(vs - hv)));
    const int v1 = std::min(v_max, static_cast<int>(std::floor(vs + hv)));
    if (u0 > u1 || v0 > v1) return false;  // outside the image
    return near < pyramid.MinOver(u0, u1, v0, v1);
  };

  for (int gz = lo.z(); gz <= hi.z(); ++gz) {
    for (int gy = lo.y(); gy <= hi.y(); ++gy) {
      // The row's centres: c(t) = base + t dcx, t the x index.
      const Eigen::Vector3d base = c000 + gy * dcy + gz * dcz;
      double t_lo = lo.x(), t_hi = hi.x();
      ClipLinear(base.z() - min_depth, dcx.z(), &t_lo, &t_hi);
      ClipLinear(base.x() - kx_lo * base.z() + pad_x_lo,
                 dcx.x() - kx_lo * dcx.z(), &t_lo, &t_hi);
      ClipLinear(kx_hi * base.z() - base.x() + pad_x_hi,
                 kx_hi * dcx.z() - dcx.x(), &t_lo, &t_hi);
      ClipLinear(base.y() - ky_lo * base.z() + pad_y_lo,
                 dcx.y() - ky_lo * dcx.z(), &t_lo, &t_hi);
      ClipLinear(ky_hi * base.z() - base.y() + pad_y_hi,
                 ky_hi * dcx.z() - dcx.y(), &t_lo, &t_hi);
      if (t_lo > t_hi) continue;
      // |base + t dcx|^2 <= range^2, |dcx| = res.
      const double qa = res_ * res_, qb = 2.0 * base.dot(dcx),
                   qc = base.squaredNorm() - range2;
      const double disc = qb * qb - 4.0 * qa * qc;
      if (disc < 0.0) continue;
      const double root = std::sqrt(disc);
      t_lo = std::max(t_lo, (-qb - root) / (2.0 * qa));
      t_hi = std::min(t_hi, (-qb + root) / (2.0 * qa));
      if (t_lo > t_hi) continue;
      const int x_lo = static_cast<int>(std::ceil(t_lo));
      const int x_hi = static_cast<int>(std::floor(t_hi));
      if (x_lo > x_hi) continue;
      frustum_cells += x_hi - x_lo + 1;
      const bool row_in_window =
          static_cast<unsigned>(gy - wo.y()) < static_cast<unsigned>(wn.y()) &&
          static_cast<unsigned>(gz - wo.z()) < static_cast<unsigned>(wn.z());
      // The row's window part [w_lo, w_hi] (empty when the row is outside).
      const int w_lo = row_in_window ? std::max(x_lo, wo.x()) : x_hi + 1;
      const int w_hi =
          row_in_window ? std::min(x_hi, wo.x() + wn.x() - 1) : x_lo - 1;
      // Cells outside the window: misses into the octree (rare).
      for (int gx = x_lo; gx <= x_hi; ++gx) {
        if (gx >= w_lo && gx <= w_hi) {
          gx = w_hi;
          continue;
        }
        if (!frees(base + gx * dcx)) continue;
        const octomap::OcTreeKey key = KeyOf(Index3(gx, gy, gz));
        if (!scan->out_hits.count(key)) scan->out_misses.insert(key);
      }
      if (w_lo > w_hi) continue;
      const int64_t row_slot =
          (int64_t{LocalWindow::Wrap(gz, wn.z())} * wn.y() +
           LocalWindow::Wrap(gy, wn.y())) *
          wn.x();
      const int64_t row_mark = MarkIndex(Index3(0, gy - wo.y(), gz - wo.z()));
      int wx = LocalWindow::Wrap(w_lo, wn.x());
      Eigen::Vector3d c = base + w_lo * dcx;
      for (int gx = w_lo; gx <= w_hi;
           ++gx, wx = wx + 1 == wn.x() ? 0 : wx + 1, c += dcx) {
        const int64_t slot = row_slot + wx;
        const LocalWindow::Cell& cell = cells[slot];
        // At the free clamp a miss changes nothing.
        if (cell.state == kFreeState && cell.log_odds == clamp_min_) continue;
        if (!frees(c)) continue;
        const int64_t mark = row_mark + (gx - wo.x());
        if (hit_bits[mark >> 6] & (uint64_t{1} << (mark & 63))) continue;
        ++free_updates;
        FuseWindowCell(Index3(gx, gy, gz), slot, miss_);
      }
    }
  }
  scan->stats.frustum_cells = frustum_cells;
  scan->stats.free_updates += free_updates;
  for (const octomap::OcTreeKey& key : scan->out_misses) {
    ++scan->stats.free_updates;
    ResolvePending(key);
    tree_.updateNode(key, miss_, /*lazy_eval=*/true);
    w_.octree_inner_stale_ = true;
  }
  // The marks this scan set (endpoint cells, hits), cleared.
  for (const int64_t m : scan->marked) {
    ClearBit(w_.endpoint_bits_.data(), m);
    ClearBit(w_.seen_bits_.data(), m);
  }
}

}  // namespace blindspot::map
