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
//  1. Hits (AddProjectiveEndpoints, AddProjectiveHit): the endpoint cell of
//     every pixel whose return lies within max range (plus half a cell
//     diagonal) gets one hit, once per scan, unless the cell's centre is
//     beyond max range or outside the bounds: the ray-cast path's rules,
//     computed in float (4 pixels per SSE2 register). Neighbouring pixels in
//     the same cell (to the left; above, above right, two to the right
//     above) are skipped before the per-scan endpoint marks.
//  2. The min-depth table (DepthMinTable): level 0 is the image in metres
//     with no-return pixels (0, NaN, +inf) as +inf; level L holds, per
//     pixel, the minimum over the 2^L x 2^L square starting there (clipped
//     to the image), up to 16 x 16. Built once per frame.
//  3. The frustum: the cells any part of which lies inside the image's
//     pixel rectangle [-0.5, w - 0.5] x [-0.5, h - 0.5] when projected, with
//     the centre in front of the camera, within max_range_m of it and
//     inside the map bounds. Enumerated row by row along x: for a row (y, z)
//     the centres are c0 + t dc in the camera frame, and each of the four
//     side planes (moved out by the cell's support), the near plane and the
//     range sphere bounds t analytically (a linear or quadratic
//     inequality), so only the frustum's cells are visited.
//  4. Each frustum cell at camera depth z (of its centre) is freed (one
//     miss) when z + band < min depth over its footprint, band =
//     max(half the cell diagonal, 3 sigma(z)), sigma(z) = depth_noise_std_m
//     + depth_noise_quadratic_per_m z^2. The footprint is a pixel box that
//     contains the projection of the whole cell: with a, b the half extents
//     of the cell along the camera's x (or y) and z axes, every corner
//     projects within fx (a + |x / z| b) / (z - b) pixels of the centre's
//     projection (|n / d - x / z| <= (|n - x| + |x / z| |d - z|) / d for the
//     corner's n in [x - a, x + a], d in [z - b, z + b]); the box is clipped
//     to the image and its minimum read exactly from the table (overlapping
//     squares). The test is conservative: a cell a pixel of its footprint
//     sees in front of it is not freed, so a thin pole before a wall stays.
//     It runs in two stages: the centre's pixel alone first (a row at a
//     time, vectorized; it rejects most cells behind a surface without
//     touching the window), then, for a cell not already at the free clamp
//     (whose miss would change nothing, as OctoMap's updateNode returns early
//     on a clamped node), the footprint (in a row where a third or more of
//     the cells are left to test, the boxes of the whole row first,
//     vectorized: RowFootprintsRaw). A cell hit this frame is never freed
//     (as OctoMap: a cell both crossed and hit in one scan gets only the
//     hit). Cells at or behind the surface stay as they are.
//  5. Cells whose corners reach the camera plane (z <= b: the cells within
//     about a cell of the camera) are left alone: their footprint is
//     unbounded. The ray-cast path frees the camera's own cell; here it
//     stays as it was (the vehicle's own cell is freed by the frames that
//     see it from farther away).
//  Frustum cells outside the window are treated as the ray-cast path treats
//  the ray cells outside it: their misses are fused into the octree of
//  record directly (rare with the default window and range).
//
// Cost: one centre test per frustum cell (about 31,000 for the default
// 90 x 60 degree, 4 m camera at 0.1 m), independent of the image size, a
// footprint test for the few cells in front of a surface and not yet
// clamped, plus the endpoints and the table, which follow the pixels.
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "core/map/map_internal.h"

namespace blindspot::map {
namespace {

constexpr float kNoReturn = std::numeric_limits<float>::infinity();
// FinishProjective's rows: at most kMaxRowChunks * 64 window cells, and
// the vectorized footprint pass runs on a row where at least
// 1 / kDenseRowShare of its cells are left to test (measured on
// BM_FlightReplay: 1/2, 1/3 and 1/5 against the scalar test alone; 1/3
// gave the lowest update_p99_ms, docs/BENCHMARKS.md).
constexpr int kMaxRowChunks = (kOctreeKeyOffset + 63) / 64;
constexpr int kDenseRowShare = 3;
constexpr float kMetresPerMillimetre = 0.001f;

// The row kernels below are built twice, for AVX2 and for the baseline
// (GCC's target_clones: the loader picks by CPU). Neither enables FMA, so
// both give the same floats.
#define BLINDSPOT_ROW_KERNEL \
  [[gnu::noinline, gnu::target_clones("avx2", "default")]]

// Depth in millimetres to metres, 0 (no return) to +inf.
BLINDSPOT_ROW_KERNEL void MillimetresToMetres(const uint16_t* __restrict mm,
                                              int n, float* __restrict out) {
  // (0 mm gives 0 m, and only 0 does: the select is on the float.)
  for (int i = 0; i < n; ++i) {
    const float metres =
        static_cast<float>(static_cast<int>(mm[i])) * kMetresPerMillimetre;
    out[i] = metres > 0.0f ? metres : kNoReturn;
  }
}

// The min-depth table of one frame, stored level after level in `data`:
// level L holds, for every pixel (u, v), the minimum depth over the square
// [u, u + 2^L) x [v, v + 2^L) clipped to the image (a min pyramid without
// decimation: a 2D sparse table over squares). Level 0 is the image in
// metres with no-return pixels as +inf. Any pixel box is then covered
// exactly by overlapping squares of the level whose edge is the largest
// power of two not above the box's shorter side.
class DepthMinTable {
 public:
  // Squares up to 2^kMaxLevel pixels: a box whose shorter side is longer
  // (cells within about half a metre of a 160x120 camera) is read with more
  // squares of that edge.
  static constexpr int kMaxLevel = 4;

  DepthMinTable(const DepthImageView& image, std::vector<float>* data)
      : data_(*data),
        width_(image.intrinsics.width),
        height_(image.intrinsics.height),
        plane_(int64_t{width_} * height_) {
    const int max_side = std::min(width_, height_);
    levels_ = 1;
    while (levels_ <= kMaxLevel && (1 << levels_) <= max_side) ++levels_;
    data_.resize(static_cast<size_t>(plane_ * levels_));
    float* base = data_.data();
    if (image.depth_mm != nullptr) {
      MillimetresToMetres(image.depth_mm, static_cast<int>(plane_), base);
    } else {
      for (int64_t i = 0; i < plane_; ++i) {
        const float z = image.depth_m[i];
        // 0, NaN, +inf: no return (the caller rejected negative values).
        base[i] = (z > 0.0f && z <= std::numeric_limits<float>::max())
                      ? z
                      : kNoReturn;
      }
    }
    for (int l = 1; l < levels_; ++l) {
      const int h = 1 << (l - 1);
      const float* below = base + plane_ * (l - 1);
      float* out = base + plane_ * l;
      for (int v = 0; v < height_; ++v) {
        const float* r0 = below + int64_t{v} * width_;
        const float* r1 = v + h < height_ ? r0 + int64_t{h} * width_ : r0;
        float* o = out + int64_t{v} * width_;
        const int split = std::max(0, width_ - h);
        for (int u = 0; u < split; ++u) {
          o[u] =
              std::min(std::min(r0[u], r0[u + h]), std::min(r1[u], r1[u + h]));
        }
        for (int u = split; u < width_; ++u) o[u] = std::min(r0[u], r1[u]);
      }
    }
  }

  const float* data() const { return data_.data(); }
  int levels() const { return levels_; }
  int64_t plane() const { return plane_; }

  // Depth of pixel (u, v).
  float At(int u, int v) const {
    return data_[static_cast<size_t>(int64_t{v} * width_ + u)];
  }

  // Whether every pixel of the box [u0, u1] x [v0, v1] (inclusive, inside
  // the image) sees beyond `near` (depth > near, no return counting as
  // +inf): the minimum over the box, exactly, read as overlapping squares
  // of the level whose edge is the largest power of two not above the
  // box's shorter side: the four corners' squares when two a side cover
  // it, else row by row, stopping at the first square that does not.
  bool AllBeyond(int u0, int u1, int v0, int v1, float near) const {
    const int side = std::min(u1 - u0, v1 - v0) + 1;
    int level = 31 - __builtin_clz(static_cast<unsigned>(side));
    if (level >= levels_) level = levels_ - 1;
    const int s = 1 << level;
    const float* texels = data_.data() + plane_ * level;
    if (std::max(u1 - u0, v1 - v0) < 2 * s) {
      // Two squares a side cover the box (the usual case: a cell's
      // footprint is nearly square): the four corners' squares, read
      // without branches (the loop's early exit mispredicts).
      const float* row0 = texels + int64_t{v0} * width_;
      const float* row1 = texels + int64_t{v1 - s + 1} * width_;
      const int ub = u1 - s + 1;
      const float m =
          std::min(std::min(row0[u0], row0[ub]), std::min(row1[u0], row1[ub]));
      return near < m;
    }
    // Squares starting at v0, v0 + s, ... and the last at v1 - s + 1.
    for (int v = v0;; v += s) {
      const int vv = std::min(v, v1 - s + 1);
      const float* row = texels + int64_t{vv} * width_;
      for (int u = u0;; u += s) {
        if (!(near < row[std::min(u, u1 - s + 1)])) return false;
        if (u + s > u1) break;
      }
      if (v + s > v1) break;
    }
    return true;
  }

 private:
  std::vector<float>& data_;
  const int width_, height_;
  const int64_t plane_;
  int levels_ = 1;
};

// One row of AddProjectiveEndpoints: the world points p = o + z (b + xn
// c0) of the pixels and their cells (floor(p / res)), kNoCell in x where
// the pixel gives no hit (no return, or beyond `reach2` squared); counts
// the no-return pixels and those beyond `range2` squared.
constexpr int kNoCell = std::numeric_limits<int>::min();
BLINDSPOT_ROW_KERNEL void RowPoints(
    const float* __restrict xn, const float* __restrict depth, size_t width,
    const Eigen::Vector3f& o, const Eigen::Vector3f& b,
    const Eigen::Vector3f& c0, float yn2, float range2, float reach2,
    float inv_res, float* __restrict px, float* __restrict py,
    float* __restrict pz, int* __restrict cx, int* __restrict cy,
    int* __restrict cz, int* no_return) {
  const float ox = o.x(), oy = o.y(), oz = o.z();
  const float bx = b.x(), by = b.y(), bz = b.z();
  const float c0x = c0.x(), c0y = c0.y(), c0z = c0.z();
  int count = 0;
  for (size_t u = 0; u < width; ++u) {
    const float z = depth[u];
    const float d2 = z * z * (yn2 + xn[u] * xn[u]);
    const int returned = z > 0.0f;
    const int in_range = d2 <= range2;
    const int in_reach = d2 <= reach2;
    count += 1 - (returned & in_range);
    px[u] = ox + z * (bx + xn[u] * c0x);
    py[u] = oy + z * (by + xn[u] * c0y);
    pz[u] = oz + z * (bz + xn[u] * c0z);
    const float sx = px[u] * inv_res, sy = py[u] * inv_res,
                sz = pz[u] * inv_res;
    const int tx = static_cast<int>(sx), ty = static_cast<int>(sy),
              tz = static_cast<int>(sz);
    // Truncation rounded up (negative values): one less.
    const int fx = tx - static_cast<int>(sx < static_cast<float>(tx));
    const int mask = -(returned & in_reach);  // all ones: a hit candidate
    cx[u] = (fx & mask) | (kNoCell & ~mask);
    cy[u] = ty - static_cast<int>(sy < static_cast<float>(ty));
    cz[u] = tz - static_cast<int>(sz < static_cast<float>(tz));
  }
  *no_return += count;
}

// The centre test of FinishProjective over one row of cells (camera frame
// c0 + i dc, i < n): per cell its projection, z + band, and whether it
// passes (in front of the camera and not behind the surface seen at its
// centre's pixel). Written as branch-free loops that GCC vectorizes; the
// depth lookup is a gather from a clamped index.
struct CentreParams {
  float fx, fy, us_offset, vs_offset, half_diagonal, sigma0_3, sigma2_3,
      min_depth;
  int u_max, v_max, width;
};
struct RowScratch {
  RowScratch(int n, std::vector<float>* storage) {
    storage->resize(static_cast<size_t>(12) * (n + 1));
    float* p = storage->data();
    z = p;
    xz = z + n + 1;
    yz = xz + n + 1;
    us = yz + n + 1;
    vs = us + n + 1;
    near = vs + n + 1;
    pass = reinterpret_cast<int*>(near + n + 1);
    index = pass + n + 1;
    code = index + n + 1;
    corner = code + n + 1;
    du = corner + n + 1;
    dv = du + n + 1;
  }
  float *z, *xz, *yz, *us, *vs, *near;
  int *pass, *index, *code, *corner, *du, *dv;
};
// (Restrict pointers as parameters: GCC 12 does not vectorize the loops
// through restrict locals loaded from a struct.)
BLINDSPOT_ROW_KERNEL void RowCentresRaw(
    float x0, float y0, float z0, float dx, float dy, float dz, int n,
    const CentreParams& k, const float* __restrict depth,
    float* __restrict z_out, float* __restrict xz_out, float* __restrict yz_out,
    float* __restrict us_out, float* __restrict vs_out,
    float* __restrict near_out, int* __restrict index, int* __restrict pass) {
  const float fx = k.fx, fy = k.fy, us_offset = k.us_offset,
              vs_offset = k.vs_offset, sigma0_3 = k.sigma0_3,
              sigma2_3 = k.sigma2_3, half_diagonal = k.half_diagonal;
  for (int i = 0; i < n; ++i) {
    const float fi = static_cast<float>(i);
    const float z = z0 + fi * dz;
    const float inv_z = 1.0f / z;
    const float xz = (x0 + fi * dx) * inv_z, yz = (y0 + fi * dy) * inv_z;
    z_out[i] = z;
    xz_out[i] = xz;
    yz_out[i] = yz;
    us_out[i] = fx * xz + us_offset;
    vs_out[i] = fy * yz + vs_offset;
    const float band = sigma0_3 + sigma2_3 * z * z;
    near_out[i] = z + (band > half_diagonal ? band : half_diagonal);
  }
  for (int i = 0; i < n; ++i) {
    const float us = us_out[i], vs = vs_out[i];
    // The centre's pixel (us, vs >= 0: truncation is the floor), clamped
    // into the image for the lookup; `inside` says whether it is real.
    const int uc = static_cast<int>(us > 0.0f ? us : 0.0f);
    const int vc = static_cast<int>(vs > 0.0f ? vs : 0.0f);
    const int inside =
        (us >= 0.0f) & (vs >= 0.0f) & (uc <= k.u_max) & (vc <= k.v_max);
    const int ucc = uc < k.u_max ? uc : k.u_max;
    const int vcc = vc < k.v_max ? vc : k.v_max;
    index[i] = vcc * k.width + ucc;
    pass[i] = (z_out[i] > k.min_depth) & (1 - inside);  // completed below
  }
  for (int i = 0; i < n; ++i) {
    // Outside the image: the footprint test decides; inside: the centre's
    // pixel must see beyond z + band.
    const int in_front = near_out[i] < depth[index[i]];
    const int valid = z_out[i] > k.min_depth;
    pass[i] = pass[i] | (valid & in_front);
  }
}
void RowCentres(float x0, float y0, float z0, float dx, float dy, float dz,
                int n, const CentreParams& k, const float* depth,
                const RowScratch& rs) {
  RowCentresRaw(x0, y0, z0, dx, dy, dz, n, k, depth, rs.z, rs.xz, rs.yz, rs.us,
                rs.vs, rs.near, rs.index, rs.pass);
}

// The footprint box's edges: max(0, floor(x)) and min(hi, floor(x)) for
// finite x, in float. An edge beyond the image's far side only has to stay
// beyond it (the box is empty then either way), so x is clamped before the
// conversion and never overflows.
inline int FloorAtLeast0(float x, int hi) {
  const float top = static_cast<float>(hi + 1);
  return static_cast<int>(x < 0.0f ? 0.0f : (x > top ? top : x));
}
inline int FloorAtMost(float x, int hi) {
  // (Selects only, so that a row kernel vectorizes it, and the conversion
  // only of a value in [-1, hi]; NaN gives hi.)
  const float top = static_cast<float>(hi);
  return static_cast<int>(x < 0.0f ? -1.0f : (x < top ? x : top));
}

// The footprint boxes of FinishProjective's test (step 4) for every cell of
// the row RowCentresRaw last filled (z .. near), computed without branches
// so that GCC vectorizes it: code[i] is 1 when two squares a side of the
// box's level cover the box (the usual case: a cell's footprint is nearly
// square), the table's four corner squares then at corner[i] + {0,
// du[i]} + {0, dv[i]} (offsets into DepthMinTable's data); 0 when the box
// is empty (outside the image); 2 when it needs more squares (cells within
// about half a metre of a 160x120 camera, and long thin boxes):
// DepthMinTable::AllBeyond decides those. For the cells with z > min_depth
// it computes, float for float, the box and level the scalar test
// (footprint_frees in FinishProjective, then AllBeyond) does; other cells
// get 0 (they never pass the centre test). The table is read where a cell
// is tested, not here: most cells of a row fail the centre test.
struct FootprintParams {
  float fx, fy, ax, ay, az, min_depth;
  int u_max, v_max, width, top_level, plane;
};
BLINDSPOT_ROW_KERNEL void RowFootprintsRaw(
    int n, const FootprintParams& k, const float* __restrict z_in,
    const float* __restrict xz_in, const float* __restrict yz_in,
    const float* __restrict us_in, const float* __restrict vs_in,
    int* __restrict code, int* __restrict corner, int* __restrict du_out,
    int* __restrict dv_out) {
  const float fx = k.fx, fy = k.fy, ax = k.ax, ay = k.ay, az = k.az;
  // (Locals: GCC vectorizes the loop only with the parameters hoisted.)
  const int u_max = k.u_max, v_max = k.v_max, width = k.width;
  const int plane = k.plane, top_level = k.top_level;
  const float min_depth = k.min_depth;
  for (int i = 0; i < n; ++i) {
    const float z_i = z_in[i];
    const int valid = z_i > min_depth;
    // Finite stand-ins where the cell is not valid (its code is 0): its
    // projection may be infinite or NaN (z = 0), and no float is converted
    // to int out of range.
    const float z = valid ? z_i : min_depth + 1.0f;
    const float xz = valid ? xz_in[i] : 0.0f, yz = valid ? yz_in[i] : 0.0f;
    const float us = valid ? us_in[i] : 0.0f, vs = valid ? vs_in[i] : 0.0f;
    const float inv_near = 1.0f / (z - az);
    const float axz = xz < 0.0f ? -xz : xz;
    const float ayz = yz < 0.0f ? -yz : yz;
    const float hu = fx * (ax + axz * az) * inv_near;
    const float hv = fy * (ay + ayz * az) * inv_near;
    const int u0 = FloorAtLeast0(us - hu, u_max);
    const int u1 = FloorAtMost(us + hu, u_max);
    const int v0 = FloorAtLeast0(vs - hv, v_max);
    const int v1 = FloorAtMost(vs + hv, v_max);
    const int du = u1 - u0, dv = v1 - v0;
    const int nonempty = valid & (du >= 0) & (dv >= 0);
    // AllBeyond's level: floor(log2(shorter side)), at most top_level.
    const int side = (du < dv ? du : dv) + 1;
    int level = (side >= 2) + (side >= 4) + (side >= 8) + (side >= 16);
    level = level < top_level ? level : top_level;
    const int s = 1 << level;
    const int longer = du > dv ? du : dv;
    const int covered = longer < 2 * s;
    code[i] = nonempty * (covered ? 1 : 2);
    // The squares at (u0, v0), (u1 - s + 1, v0), (u0, v1 - s + 1) and
    // (u1 - s + 1, v1 - s + 1) of the level.
    corner[i] = nonempty ? level * plane + v0 * width + u0 : 0;
    du_out[i] = nonempty ? du - s + 1 : 0;
    dv_out[i] = nonempty ? (dv - s + 1) * width : 0;
  }
}

// The frustum's extent along x of the rows (gy0 + j, gz), j < count, of
// FinishProjective (step 3): per row, the centres c(t) = base + t dcx with
// base = c000 + gy dcy + gz dcz, t in [t_lo0, t_hi0] clipped by the near
// plane, the four padded side planes and the range sphere; t_lo = 1,
// t_hi = 0 for a row with none. Each constraint a + b t >= 0 has a b that
// is the same for every row; its sign says which bound it clips (> 0:
// lower, < 0: upper, 0: none, or all of the row when a < 0). The same
// double operations in the same order as a row at a time, so the bounds
// are bit for bit those of the scalar code; written without branches (and
// with bool flags: int ones keep GCC from it) so that GCC vectorizes the
// divisions and the square root across rows (with -fno-math-errno, set
// for this file in core/map/CMakeLists.txt: std::sqrt's errno otherwise
// keeps it scalar; the argument is never negative).
struct RowBoundsParams {
  double c000[3], dcx[3], dcy[3], dcz[3];
  double min_depth, kx_lo, kx_hi, ky_lo, ky_hi;
  double pad_x_lo, pad_x_hi, pad_y_lo, pad_y_hi;
  double b[5];  // the constraints' b: near plane, x lo, x hi, y lo, y hi
  double qa, range2, t_lo0, t_hi0;
};
BLINDSPOT_ROW_KERNEL void RowBounds(const RowBoundsParams& params, int gz,
                                    int gy0, int count, double* __restrict t_lo,
                                    double* __restrict t_hi) {
  const RowBoundsParams k = params;  // a local copy: no aliasing
  constexpr double kInf = std::numeric_limits<double>::infinity();
  const double gzd = static_cast<double>(gz);
  for (int j = 0; j < count; ++j) {
    const double gy = static_cast<double>(gy0 + j);
    const double bx = k.c000[0] + gy * k.dcy[0] + gzd * k.dcz[0];
    const double by = k.c000[1] + gy * k.dcy[1] + gzd * k.dcz[1];
    const double bz = k.c000[2] + gy * k.dcy[2] + gzd * k.dcz[2];
    double lo = k.t_lo0, hi = k.t_hi0;
    bool empty = false;
    // std::max(lo, r) for a lower bound, std::min(hi, r) for an upper one
    // (a bound of +-inf changes nothing); written out per constraint, as
    // a loop over them keeps GCC from vectorizing.
    auto clip = [&](int c, double a_c) {
      const double r = -a_c / k.b[c];
      const double r_lo = k.b[c] > 0.0 ? r : -kInf;
      const double r_hi = k.b[c] < 0.0 ? r : kInf;
      lo = lo < r_lo ? r_lo : lo;
      hi = r_hi < hi ? r_hi : hi;
      empty = empty | ((k.b[c] == 0.0) & (a_c < 0.0));
    };
    clip(0, bz - k.min_depth);
    clip(1, bx - k.kx_lo * bz + k.pad_x_lo);
    clip(2, k.kx_hi * bz - bx + k.pad_x_hi);
    clip(3, by - k.ky_lo * bz + k.pad_y_lo);
    clip(4, k.ky_hi * bz - by + k.pad_y_hi);
    empty = empty | (lo > hi);
    // |base + t dcx|^2 <= range^2.
    const double qb = 2.0 * (bx * k.dcx[0] + by * k.dcx[1] + bz * k.dcx[2]);
    const double qc = (bx * bx + by * by + bz * bz) - k.range2;
    const double disc = qb * qb - 4.0 * k.qa * qc;
    empty = empty | (disc < 0.0);
    const double root = std::sqrt(disc < 0.0 ? 0.0 : disc);
    const double r_lo = (-qb - root) / (2.0 * k.qa);
    const double r_hi = (-qb + root) / (2.0 * k.qa);
    lo = lo < r_lo ? r_lo : lo;
    hi = r_hi < hi ? r_hi : hi;
    t_lo[j] = empty ? 1.0 : lo;
    t_hi[j] = empty ? 0.0 : hi;
  }
}

}  // namespace

void OccupancyMapImpl::AddProjectiveHit(const Index3& cell, Scan* scan) {
  if (!KeyInRange(cell)) return;
  const Index3 local = cell - w_.origin_;
  const bool in_window = w_.Contains(cell);
  if (in_window) {
    const int64_t mark = MarkIndex(local);
    if (!TestAndSetBit(w_.endpoint_bits_.data(), mark)) return;
    scan->marked.push_back(mark);
  } else if (!InsertFar(cell, scan)) {
    return;
  }
  const double d2 = (CenterOf(cell) - scan->origin).squaredNorm();
  if (d2 > scan->max_range_m * scan->max_range_m) return;
  if (!InBounds(cell)) {
    ++scan->stats.outside_bounds;
    return;
  }
  ++scan->stats.occupied_updates;
  if (in_window) {
    // (The slot without Slot's divisions.)
    FuseWindowCell(cell, w_.SlotOfLocal(local, scan->window_wrap), hit_);
    return;
  }
  const octomap::OcTreeKey key = KeyOf(cell);
  scan->out_hits.insert(key);
  ResolvePending(key);
  tree_.updateNode(key, hit_, /*lazy_eval=*/true);
  w_.octree_inner_stale_ = true;
}

void OccupancyMapImpl::AddProjectiveEndpoints(
    const DepthImageView& image, const Eigen::Isometry3d& T_world_camera,
    Scan* scan) {
  const PinholeIntrinsics& k = image.intrinsics;
  const size_t width = static_cast<size_t>(k.width);
  const Eigen::Matrix3f r = T_world_camera.linear().cast<float>();
  const Eigen::Vector3f o = T_world_camera.translation().cast<float>();
  const float range2 =
      static_cast<float>(config_.max_range_m * config_.max_range_m);
  const double reach = config_.max_range_m + 0.5 * std::sqrt(3.0) * res_;
  const float reach2 = static_cast<float>(reach * reach);
  const float inv_res = static_cast<float>(inv_res_);
  // Row scratch (structure of arrays), in the window's scratch vector.
  std::vector<float>& scratch = w_.projective_rows_;
  scratch.resize(5 * width);
  float* const xn = scratch.data();  // (u - cx) / fx
  float* const depth = xn + width;
  float* const px = depth + width;
  float* const py = px + width;
  float* const pz = py + width;
  std::vector<int>& cells = w_.projective_cells_;
  // x, y, z of this row's cells (one slot in front: the previous pixel),
  // then of the row above (and two slots behind: beyond its last pixel);
  // kNoCell where a pixel gives no hit.
  const size_t stride = width + 3;
  cells.assign(6 * stride, kNoCell);
  int* const cx = cells.data() + 1;
  int* const cy = cx + stride;
  int* const cz = cy + stride;
  int* const ax = cz + stride;
  int* const ay = ax + stride;
  int* const az = ay + stride;
  for (size_t u = 0; u < width; ++u) {
    xn[u] = static_cast<float>((static_cast<double>(u) - k.cx) / k.fx);
  }
  w_.projective_fresh_.resize(width);
  w_.projective_fresh_u_.resize(width + 1);
  int no_return = 0;
  for (int v = 0; v < k.height; ++v) {
    const float yn = static_cast<float>((v - k.cy) / k.fy);
    const int64_t row = int64_t{v} * k.width;
    if (image.depth_mm != nullptr) {
      const uint16_t* mm = image.depth_mm + row;
      for (size_t u = 0; u < width; ++u) {
        depth[u] = static_cast<float>(mm[u]) * kMetresPerMillimetre;
      }
    } else {
      const float* m = image.depth_m + row;
      for (size_t u = 0; u < width; ++u) {
        // NaN and +inf are no return (0); negative values were rejected.
        depth[u] = m[u] <= std::numeric_limits<float>::max() ? m[u] : 0.0f;
      }
    }
    // World point p = o + z R (xn, yn, 1): the row's part of R (xn, yn, 1)
    // once, then per pixel. Simple loops over restrict pointers, which GCC
    // vectorizes (4 floats per SSE2 register).
    const Eigen::Vector3f b = r.col(1) * yn + r.col(2);
    const float yn2 = 1.0f + yn * yn;
    RowPoints(xn, depth, width, o, b, r.col(0).eval(), yn2, range2, reach2,
              inv_res, px, py, pz, cx, cy, cz, &no_return);
    // Branch-free flags (the left neighbour, the ones above, above right
    // and two to the right above), then the calls. Along a row of an image
    // of a surface a cell's pixels are one run, so the left neighbour
    // leaves the first pixel of each run; the row above holds it unless
    // the cell's edge runs down to the left, by up to two pixels a row
    // here (a third of the calls on route_1's flights).
    uint8_t* const fresh = w_.projective_fresh_.data();
    for (size_t u = 0; u < width; ++u) {
      const bool same_left =
          (cx[u] == cx[u - 1]) & (cy[u] == cy[u - 1]) & (cz[u] == cz[u - 1]);
      const bool same_up =
          (cx[u] == ax[u]) & (cy[u] == ay[u]) & (cz[u] == az[u]);
      const bool same_up_right =
          (cx[u] == ax[u + 1]) & (cy[u] == ay[u + 1]) & (cz[u] == az[u + 1]);
      const bool same_up_right2 =
          (cx[u] == ax[u + 2]) & (cy[u] == ay[u + 2]) & (cz[u] == az[u + 2]);
      fresh[u] = (cx[u] != kNoCell) &
                 !(same_left | same_up | same_up_right | same_up_right2);
    }
    // The fresh pixels' indices, compacted without branches (the flags are
    // unpredictable), then the calls.
    int* const fresh_u = w_.projective_fresh_u_.data();
    size_t n = 0;
    for (size_t u = 0; u < width; ++u) {
      fresh_u[n] = static_cast<int>(u);
      n += fresh[u];
    }
    for (size_t i = 0; i < n; ++i) {
      const int u = fresh_u[i];
      AddProjectiveHit(Index3(cx[u], cy[u], cz[u]), scan);
    }
    std::copy(cx - 1, cx + width, ax - 1);
    std::copy(cy - 1, cy + width, ay - 1);
    std::copy(cz - 1, cz + width, az - 1);
    cx[-1] = kNoCell;
  }
  scan->stats.no_return += no_return;
}

void OccupancyMapImpl::FinishProjective(const DepthImageView& image,
                                        const Eigen::Isometry3d& T_world_camera,
                                        Scan* scan) {
  // 1. The hits were fused by AddProjectiveHit; their marks stay until the
  // end (no miss for them).
  scan->stats.rays = 0;

  // 2. The min-depth table.
  const DepthMinTable min_table(image, &w_.depth_min_table_);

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
      ClearScanMarks(*scan);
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

  const uint64_t* const hit_bits = w_.endpoint_bits_.data();
  uint64_t* const clamp_bits = w_.free_clamp_bits_.data();
  uint64_t* const dirty_bits = w_.dirty_bits_.data();
  uint64_t* const occupied_bits = w_.occupied_bits_.data();
  const LocalWindow::Cell* const cells = w_.cells_.data();
  constexpr uint8_t kOccupiedState = uint8_t(CellState::kOccupied);
  const Index3& wo = w_.origin_;
  const Index3& wn = w_.size_;
  int frustum_cells = 0, free_updates = 0;

  // The test of a cell at camera frame c, in two stages (RowCentres, then
  // footprint_frees): the pixel of the cell's centre (in the footprint)
  // alone, which rejects most cells behind a surface (most of those the
  // frustum holds) without touching the window; then the whole footprint.
  // In float: camera-frame coordinates within max range of the camera, so
  // float's 2^-24 relative rounding is far below a micrometre.
  const float* const depth0 = w_.depth_min_table_.data();
  const float fxf = static_cast<float>(fx), fyf = static_cast<float>(fy);
  const float axf = static_cast<float>(ax), ayf = static_cast<float>(ay),
              azf = static_cast<float>(az);
  CentreParams centre_params;
  centre_params.fx = fxf;
  centre_params.fy = fyf;
  centre_params.us_offset = static_cast<float>(cx + 0.5);
  centre_params.vs_offset = static_cast<float>(cy + 0.5);
  centre_params.half_diagonal = static_cast<float>(half_diagonal);
  centre_params.sigma0_3 = static_cast<float>(3.0 * sigma0);
  centre_params.sigma2_3 = static_cast<float>(3.0 * sigma2);
  centre_params.min_depth = static_cast<float>(min_depth);
  centre_params.u_max = u_max;
  centre_params.v_max = v_max;
  centre_params.width = k.width;
  RowScratch rs(wn.x(), &w_.projective_row_test_);
  const float* const table = min_table.data();
  FootprintParams footprint_params;
  footprint_params.fx = fxf;
  footprint_params.fy = fyf;
  footprint_params.ax = axf;
  footprint_params.ay = ayf;
  footprint_params.az = azf;
  footprint_params.min_depth = centre_params.min_depth;
  footprint_params.u_max = u_max;
  footprint_params.v_max = v_max;
  footprint_params.width = k.width;
  footprint_params.top_level = min_table.levels() - 1;
  // (The kernel's table offsets are int: an image of more than about 400
  // million pixels takes the scalar test.)
  const bool footprint_kernel = min_table.plane() * min_table.levels() <=
                                int64_t{std::numeric_limits<int>::max()};
  footprint_params.plane =
      footprint_kernel ? static_cast<int>(min_table.plane()) : 0;
  // The footprint test of cell i of the row RowCentres last filled `rs`
  // with.
  auto footprint_frees = [&](int i) {
    const float inv_near = 1.0f / (rs.z[i] - azf);
    const float hu = fxf * (axf + std::abs(rs.xz[i]) * azf) * inv_near;
    const float hv = fyf * (ayf + std::abs(rs.yz[i]) * azf) * inv_near;
    const float us = rs.us[i], vs = rs.vs[i];
    const int u0 = FloorAtLeast0(us - hu, u_max);
    const int u1 = FloorAtMost(us + hu, u_max);
    const int v0 = FloorAtLeast0(vs - hv, v_max);
    const int v1 = FloorAtMost(vs + hv, v_max);
    if (u0 > u1 || v0 > v1) return false;  // outside the image
    return min_table.AllBeyond(u0, u1, v0, v1, rs.near[i]);
  };
  // Both stages for one cell (outside the window, before the row's window
  // part reuses `rs`).
  auto frees = [&](const Eigen::Vector3d& c) {
    RowCentres(static_cast<float>(c.x()), static_cast<float>(c.y()),
               static_cast<float>(c.z()), 0.0f, 0.0f, 0.0f, 1, centre_params,
               depth0, rs);
    return rs.pass[0] && footprint_frees(0);
  };

  // The rows' x ranges, a plane of rows (all gy at one gz) at a time.
  RowBoundsParams bounds;
  for (int i = 0; i < 3; ++i) {
    bounds.c000[i] = c000[i];
    bounds.dcx[i] = dcx[i];
    bounds.dcy[i] = dcy[i];
    bounds.dcz[i] = dcz[i];
  }
  bounds.min_depth = min_depth;
  bounds.kx_lo = kx_lo;
  bounds.kx_hi = kx_hi;
  bounds.ky_lo = ky_lo;
  bounds.ky_hi = ky_hi;
  bounds.pad_x_lo = pad_x_lo;
  bounds.pad_x_hi = pad_x_hi;
  bounds.pad_y_lo = pad_y_lo;
  bounds.pad_y_hi = pad_y_hi;
  // a + b t >= 0 per constraint, b from dcx (the row direction):
  // z >= min_depth, x >= kx_lo z - pad, x <= kx_hi z + pad, likewise y.
  bounds.b[0] = dcx.z();
  bounds.b[1] = dcx.x() - kx_lo * dcx.z();
  bounds.b[2] = kx_hi * dcx.z() - dcx.x();
  bounds.b[3] = dcx.y() - ky_lo * dcx.z();
  bounds.b[4] = ky_hi * dcx.z() - dcx.y();
  bounds.qa = res_ * res_;  // |dcx|^2
  bounds.range2 = range2;
  bounds.t_lo0 = lo.x();
  bounds.t_hi0 = hi.x();
  const int num_rows = hi.y() - lo.y() + 1;
  std::vector<double>& row_bounds = w_.projective_row_bounds_;
  row_bounds.resize(static_cast<size_t>(2 * num_rows));
  double* const row_t_lo = row_bounds.data();
  double* const row_t_hi = row_t_lo + num_rows;

  for (int gz = lo.z(); gz <= hi.z(); ++gz) {
    RowBounds(bounds, gz, lo.y(), num_rows, row_t_lo, row_t_hi);
    for (int gy = lo.y(); gy <= hi.y(); ++gy) {
      // ceil and floor (an empty row's 1 > 0 stays empty).
      const int x_lo = -ToIndex(-row_t_lo[gy - lo.y()]);
      const int x_hi = ToIndex(row_t_hi[gy - lo.y()]);
      if (x_lo > x_hi) continue;
      // The row's centres: c(t) = base + t dcx, t the x index.
      const Eigen::Vector3d base = c000 + gy * dcy + gz * dcz;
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
      const Eigen::Vector3d c0 = base + w_lo * dcx;
      const int n = w_hi - w_lo + 1;
      // Pass 1 (vectorized): the centre test of every cell of the row.
      RowCentres(static_cast<float>(c0.x()), static_cast<float>(c0.y()),
                 static_cast<float>(c0.z()), static_cast<float>(dcx.x()),
                 static_cast<float>(dcx.y()), static_cast<float>(dcx.z()), n,
                 centre_params, depth0, rs);
      // Pass 2, 64 cells at a time as bit masks: the cells that pass the
      // centre test, are not at the free clamp (where a miss changes
      // nothing; a bit per cell, read a word at a time: the cells
      // themselves are mostly not in the cache) and got no hit this scan.
      // The row's slots run from row_slot + wx to the window's end in x,
      // then wrap to row_slot; its marks run from row_mark + (w_lo -
      // wo.x()).
      uint64_t todo[kMaxRowChunks];
      int todo_cells = 0;
      const int chunks = (n + 63) / 64;
      for (int c = 0; c < chunks; ++c) {
        const int i0 = 64 * c;
        const int count = std::min(64, n - i0);
        uint64_t t = 0;
        for (int b = 0; b < count; ++b) {
          t |= static_cast<uint64_t>(rs.pass[i0 + b]) << b;  // 0 or 1
        }
        const int w0 = LocalWindow::WrapLocal(wx, i0, wn.x());
        const int first_run = std::min(count, wn.x() - w0);
        uint64_t clamped = BitRun(clamp_bits, row_slot + w0, first_run);
        if (first_run < count) {
          clamped |= BitRun(clamp_bits, row_slot, count - first_run)
                     << first_run;
        }
        t &= ~clamped;
        t &= ~BitRun(hit_bits, row_mark + (w_lo + i0 - wo.x()), count);
        todo[c] = t;
        todo_cells += CountBits(t);
      }
      if (todo_cells == 0) continue;
      // Pass 3, the footprint test of those cells. In a row where many
      // are left (the frustum's new space: a flight's first frames, a
      // corner) the footprint boxes of the whole row first, vectorized
      // (RowFootprintsRaw), then the four squares' minimum read per cell;
      // else the scalar test per cell, whose arithmetic would cost more
      // there than the cells tested.
      const bool dense = footprint_kernel && kDenseRowShare * todo_cells >= n;
      if (dense) {
        RowFootprintsRaw(n, footprint_params, rs.z, rs.xz, rs.yz, rs.us, rs.vs,
                         rs.code, rs.corner, rs.du, rs.dv);
      }
      for (int c = 0; c < chunks; ++c) {
        const int i0 = 64 * c;
        uint64_t frees = 0;
        if (dense) {
          for (uint64_t rest = todo[c]; rest != 0; rest &= rest - 1) {
            const int b = __builtin_ctzll(rest);
            const int i = i0 + b;
            const int code = rs.code[i];
            bool beyond;
            if (code == 1) {
              // AllBeyond's two-squares case, from the boxes of pass 3.
              const float* const t = table + rs.corner[i];
              const int du = rs.du[i], dv = rs.dv[i];
              beyond = rs.near[i] < std::min(std::min(t[0], t[du]),
                                             std::min(t[dv], t[dv + du]));
            } else {
              beyond = code == 2 && footprint_frees(i);
            }
            frees |= static_cast<uint64_t>(beyond) << b;
          }
        } else {
          for (uint64_t rest = todo[c]; rest != 0; rest &= rest - 1) {
            const int b = __builtin_ctzll(rest);
            frees |= static_cast<uint64_t>(footprint_frees(i0 + b)) << b;
          }
        }
        free_updates += CountBits(frees);
        const int w0 = LocalWindow::WrapLocal(wx, i0, wn.x());
        // The misses: FuseWindowCell's update of each cell, with its cached
        // bits (dirty, free clamp, occupied) collected as masks and written
        // a word at a time after the chunk.
        uint64_t changed = 0, at_clamp = 0, occupied = 0;
        for (uint64_t rest = frees; rest != 0; rest &= rest - 1) {
          const int b = __builtin_ctzll(rest);
          const int w = LocalWindow::WrapLocal(w0, b, wn.x());
          if (!UpdateWindowCell(Index3(w_lo + i0 + b, gy, gz), row_slot + w,
                                miss_)) {
            continue;
          }
          // NoteCachedBits' rule (a miss leaves no cell unknown).
          const LocalWindow::Cell& c = cells[row_slot + w];
          const uint64_t bit = uint64_t{1} << b;
          changed |= bit;
          if (c.state == kOccupiedState) {
            occupied |= bit;
          } else if (c.log_odds == clamp_min_) {
            at_clamp |= bit;
          }
        }
        if (changed == 0) continue;
        const int count = std::min(64, n - i0);
        const int first_run = std::min(count, wn.x() - w0);
        auto assign = [&](int64_t at, int len, int shift) {
          const uint64_t mask = changed >> shift;
          AssignBitRun(dirty_bits, at, len, mask, ~uint64_t{0});
          AssignBitRun(clamp_bits, at, len, mask, at_clamp >> shift);
          AssignBitRun(occupied_bits, at, len, mask, occupied >> shift);
        };
        assign(row_slot + w0, first_run, 0);
        if (first_run < count) assign(row_slot, count - first_run, first_run);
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
  ClearScanMarks(*scan);
}

}  // namespace blindspot::map
