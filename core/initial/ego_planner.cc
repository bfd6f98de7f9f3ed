#include "core/initial/ego_planner.h"

#include <LBFGS.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <sstream>
#include <string>
#include <utility>

#include "absl/strings/str_cat.h"
#include "core/initial/plan_error.h"

namespace blindspot::initial {
namespace {

using Eigen::Matrix3Xd;
using Eigen::Vector3d;
using trajectory::BoundaryState;
using trajectory::UniformBspline;

constexpr int kOrder = 3;            // cubic B-splines (OPT:19, order_ = 3)
constexpr int kEnoughInterval = 2;   // segmentation hysteresis (OPT:48)
constexpr double kFitnessA2 = 25.0;  // fitness ellipsoid (OPT:391)
constexpr double kFitnessB2 = 1.0;
constexpr int kMinInitialPoints = 7;  // MGR:125, MGR:196
// A polynomial initial path is resampled when two samples are farther apart
// than this many control point spacings (MGR:117).
constexpr double kTooFarFactor = 1.5;
// Knot span factor for a start near the target (MGR:65; dead code behind
// the 0.2 m "Close to goal" test, kept for completeness).
constexpr double kNearSpanFactor = 5.0;
constexpr double kSpanFactor = 1.2;

std::string Fmt(const Vector3d& v) {
  return absl::StrCat("(", v.x(), ", ", v.y(), ", ", v.z(), ")");
}

bool AllFinite(const BoundaryState& s) {
  return s.p.allFinite() && s.v.allFinite() && s.a.allFinite();
}

// EGO's getInflateOccupancy cast to bool (spec 4, GMh:319-326): the map's
// inflated occupancy; outside the map bounds counts as occupied (EGO's -1);
// unknown is free. Non-finite or absurdly far points count as occupied.
bool Occupied(const map::OccupancyMap& m, const Vector3d& p) {
  if (!p.allFinite() || p.cwiseAbs().maxCoeff() > 1e6) return true;
  const map::Index3 c = m.IndexOf(p);
  return !m.InBounds(c) || m.IsInflatedOccupied(c);
}

// ---------------------------------------------------------------------------
// Polynomial helpers.

// d-th derivative factor of t^k: k! / (k - d)!.
double FallingFactorial(int k, int d) {
  double r = 1.0;
  for (int i = 0; i < d; ++i) r *= static_cast<double>(k - i);
  return r;
}

// Row r with r * c = d-th derivative at time t of sum_k c_k t^k (k < 6).
Eigen::Matrix<double, 1, 6> DerivativeRow(double t, int d) {
  Eigen::Matrix<double, 1, 6> row = Eigen::Matrix<double, 1, 6>::Zero();
  for (int k = d; k < 6; ++k) {
    row(k) = FallingFactorial(k, d) * std::pow(t, k - d);
  }
  return row;
}

// ---------------------------------------------------------------------------
// Uniform cubic B-spline helpers (UB).

// Sets three consecutive control points q[c0], q[c0+1], q[c0+2] so that the
// uniform cubic B-spline at the knot they share in the middle has position
// p, velocity v and acceleration a: p = (Q0 + 4 Q1 + Q2) / 6,
// v = (Q2 - Q0) / (2 ts), a = (Q0 - 2 Q1 + Q2) / ts^2 (the rows of
// UB:236-249). Used at the start (c0 = 0) and the end (c0 = N - 3).
void SetBoundaryPoints(const Vector3d& p, const Vector3d& v, const Vector3d& a,
                       double ts, int c0, Matrix3Xd* q) {
  const Vector3d q1 = p - a * ts * ts / 6.0;
  q->col(c0 + 1) = q1;
  q->col(c0) = q1 + 0.5 * a * ts * ts - v * ts;
  q->col(c0 + 2) = q1 + 0.5 * a * ts * ts + v * ts;
}

// parameterizeToBspline (UB:211-281) with exact boundaries (a deviation,
// see ego_planner.h): K points at knot times 0, ts, ..., (K-1) ts give
// K + 2 control points; the first three carry (points[0], start_v,
// start_a), the last three (points[K-1], end_v, end_a) exactly, and the
// interior ones fit the interior points by least squares
// ((Q_i + 4 Q_{i+1} + Q_{i+2}) / 6 = p_i). Precondition: K >= 4.
Matrix3Xd FitBspline(double ts, const std::vector<Vector3d>& points,
                     const Vector3d& start_v, const Vector3d& start_a,
                     const Vector3d& end_v, const Vector3d& end_a) {
  const int k_points = static_cast<int>(points.size());
  const int n = k_points + 2;
  Matrix3Xd q = Matrix3Xd::Zero(3, n);
  SetBoundaryPoints(points.front(), start_v, start_a, ts, 0, &q);
  SetBoundaryPoints(points.back(), end_v, end_a, ts, n - kOrder, &q);
  const int free = n - 2 * kOrder;
  if (free <= 0) return q;
  const int rows = k_points - 2;
  Eigen::MatrixXd a = Eigen::MatrixXd::Zero(rows, free);
  Eigen::MatrixXd b = Eigen::MatrixXd::Zero(rows, 3);
  const double w[3] = {1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0};
  for (int e = 0; e < rows; ++e) {
    const int i = e + 1;  // point index
    b.row(e) = points[i].transpose();
    for (int c = 0; c < 3; ++c) {
      const int col = i + c;
      if (col >= kOrder && col < n - kOrder) {
        a(e, col - kOrder) += w[c];
      } else {
        b.row(e) -= w[c] * q.col(col).transpose();
      }
    }
  }
  const Eigen::MatrixXd x = a.colPivHouseholderQr().solve(b);
  q.middleCols(kOrder, free) = x.transpose();
  return q;
}

// De Boor evaluation of a cubic B-spline with an arbitrary (non-decreasing)
// knot vector u (q.cols() + 4 knots) at absolute parameter t, clamped to
// [u_3, u_N]: the lengthened spline of reparamBspline (UB:196-207).
Vector3d EvaluateWithKnots(const Matrix3Xd& q, const Eigen::VectorXd& u,
                           double t) {
  const int n = static_cast<int>(q.cols());
  t = std::clamp(t, u(kOrder), u(n));
  int k = kOrder;
  while (k < n - 1 && t >= u(k + 1)) ++k;
  Vector3d d[kOrder + 1];
  for (int j = 0; j <= kOrder; ++j) d[j] = q.col(j + k - kOrder);
  for (int r = 1; r <= kOrder; ++r) {
    for (int j = kOrder; j >= r; --j) {
      const double lo = u(j + k - kOrder);
      const double hi = u(j + 1 + k - r);
      const double alpha = hi > lo ? (t - lo) / (hi - lo) : 0.0;
      d[j] = (1.0 - alpha) * d[j - 1] + alpha * d[j];
    }
  }
  return d[kOrder];
}

// checkFeasibility (UB:136-194): per-axis velocity and acceleration control
// points against max * (1 + tolerance) + 1e-4; the ratio is
// max(max infeasible |v| / v_max, sqrt(|max infeasible |a|| / a_max)), the
// maxima over violating control points only (-1 when none).
struct Feasibility {
  bool feasible = true;
  double ratio = 0.0;
};
Feasibility CheckFeasibility(const Matrix3Xd& q, double ts, double v_max,
                             double a_max, double tolerance) {
  Feasibility f;
  const int n = static_cast<int>(q.cols());
  const double v_lim = v_max * (1.0 + tolerance) + 1e-4;
  const double a_lim = a_max * (1.0 + tolerance) + 1e-4;
  double max_v = -1.0, max_a = -1.0;
  for (int i = 0; i + 1 < n; ++i) {
    const Vector3d v = (q.col(i + 1) - q.col(i)) / ts;
    if (v.cwiseAbs().maxCoeff() > v_lim) {
      f.feasible = false;
      max_v = std::max(max_v, v.cwiseAbs().maxCoeff());
    }
  }
  for (int i = 0; i + 2 < n; ++i) {
    const Vector3d a =
        (q.col(i + 2) - 2.0 * q.col(i + 1) + q.col(i)) / (ts * ts);
    if (a.cwiseAbs().maxCoeff() > a_lim) {
      f.feasible = false;
      max_a = std::max(max_a, a.cwiseAbs().maxCoeff());
    }
  }
  f.ratio = std::max(max_v / v_max, std::sqrt(std::abs(max_a) / a_max));
  return f;
}

// The post-optimisation collision check (OPT:917-940, 1010-1029): samples
// t in [0, 2/3 T) with the chord-based step T / (|P(T) - P(0)| / res).
// Returns the first occupied sample time, or -1.
double FirstTwoThirdsCollision(const map::OccupancyMap& m, const Matrix3Xd& q,
                               double ts) {
  const UniformBspline spline(q, ts, kOrder);
  const double duration = spline.Duration();
  const double chord = (spline.Position(duration) - spline.Position(0)).norm();
  // A zero chord gives EGO an infinite step: only t = 0 is checked.
  const double step =
      chord > 1e-12 ? duration * m.resolution() / chord : duration;
  for (double t = 0.0; t < duration * 2.0 / 3.0; t += step) {
    if (Occupied(m, spline.Position(t))) return t;
    if (!(step > 0.0)) break;
  }
  return -1.0;
}

// ---------------------------------------------------------------------------
// The optimiser (OPT), for one reboundReplan call.

struct GuidePair {
  Vector3d p;  // base point: the obstacle's edge
  Vector3d v;  // unit direction out of the obstacle
};

enum class ForceStop { kDontStop, kRebound, kError };  // OPTh force_stop_type_

// Thrown from the cost function to end an L-BFGS run, EGO's earlyExit
// (OPT:312-318) returning nonzero.
struct RunCancelled {};

struct OptimizerStats {
  int evaluations = 0;   // cost evaluations (EGO's iter_num_, summed)
  int rebound_runs = 0;  // L-BFGS runs of the rebound loop
  int rebounds = 0;
  int restarts = 0;
  int astar_expansions = 0;
  std::vector<Vector3d> astar_path;  // the first initControlPoints' paths
};

class EgoOptimizer {
 public:
  EgoOptimizer(const EgoPlannerConfig& config, const map::OccupancyMap& map,
               AstarSearch& astar)
      : config_(config), map_(map), astar_(astar) {}

  // initControlPoints (OPT:37-310, spec 3.2).
  void InitControlPoints(const Matrix3Xd& points, bool first_init);
  // rebound_optimize (OPT:869-972, spec 3.4) from the current points.
  absl::Status ReboundOptimize(double ts);
  // refine_optimize (OPT:974-1042, spec 3.5).
  absl::Status RefineOptimize(const Matrix3Xd& points, double ts,
                              std::vector<Vector3d> ref_points);

  const Matrix3Xd& points() const { return q_; }
  OptimizerStats stats;

 private:
  int n() const { return static_cast<int>(q_.cols()); }
  bool Occ(const Vector3d& p) const { return Occupied(map_, p); }
  bool Astar(Vector3d in, Vector3d out, std::vector<Vector3d>* path);
  // Step 2 to 3 of the pair assignment (OPT:183-307 with init_variant,
  // OPT:750-836 without).
  void AssignPairs(const std::vector<std::pair<int, int>>& segments,
                   const std::vector<std::vector<Vector3d>>& paths,
                   bool init_variant);
  bool PushPair(int j, const Vector3d& r);
  // check_collision_and_rebound (OPT:658-843, spec 3.3).
  void CheckCollisionAndRebound();

  double SmoothnessCost(Matrix3Xd* grad) const;
  double DistanceCost(Matrix3Xd* grad) const;
  double FeasibilityCost(Matrix3Xd* grad) const;
  double FitnessCost(Matrix3Xd* grad) const;
  double ReboundCost(const Eigen::VectorXd& x, Eigen::VectorXd& grad);
  double RefineCost(const Eigen::VectorXd& x, Eigen::VectorXd& grad);
  void SetFree(const Eigen::VectorXd& x) {
    q_.middleCols(kOrder, n() - 2 * kOrder) =
        Eigen::Map<const Matrix3Xd>(x.data(), 3, n() - 2 * kOrder);
  }
  Eigen::VectorXd Free() const {
    const Matrix3Xd mid = q_.middleCols(kOrder, n() - 2 * kOrder);
    return Eigen::Map<const Eigen::VectorXd>(mid.data(), mid.size());
  }
  LBFGSpp::LBFGSParam<double> Param(double g_epsilon) const;

  const EgoPlannerConfig& config_;
  const map::OccupancyMap& map_;
  AstarSearch& astar_;

  Matrix3Xd q_;
  std::vector<std::vector<GuidePair>> pairs_;
  double clearance_ = 0.0;
  double ts_ = 1.0;
  double lambda2_ = 0.0;  // new_lambda2_
  int iter_num_ = 0;
  ForceStop force_stop_ = ForceStop::kDontStop;
  std::vector<Vector3d> ref_points_;
};

// AStar::AstarSearch (AS:121-249) through blindspot's AstarSearch: the
// endpoints are first pushed out of occupancy one resolution at a time,
// away from the other endpoint (AS:91-119), within the search margin.
bool EgoOptimizer::Astar(Vector3d in, Vector3d out,
                         std::vector<Vector3d>* path) {
  const double step = map_.resolution();
  const int max_steps = std::max(
      1, static_cast<int>(std::ceil(config_.astar_search_margin_m / step)));
  auto push_out = [&](Vector3d* p, const Vector3d& other) {
    if (!Occ(*p)) return true;
    const Vector3d away = *p - other;
    if (away.norm() < 1e-12) return false;
    const Vector3d dir = away.normalized();
    for (int k = 0; k < max_steps; ++k) {
      *p += dir * step;
      if (!Occ(*p)) return true;
    }
    return false;
  };
  if (!push_out(&in, out) || !push_out(&out, in)) return false;
  absl::StatusOr<AstarResult> result = astar_.Search(map_, in, out);
  if (!result.ok()) return false;
  stats.astar_expansions += result->expansions;
  *path = std::move(result->path_world);
  return path->size() >= 2;
}

// Walks the A* path from its middle node in the direction that changes the
// sign of (A_k - x).n, and returns where the step that changed it crosses
// the plane (A - x).n = 0 (OPT:192-221). None when the walk leaves the path
// (EGO reads past the path's end there).
std::optional<Vector3d> PlaneCrossing(const std::vector<Vector3d>& path,
                                      const Vector3d& x, const Vector3d& n) {
  const int size = static_cast<int>(path.size());
  int id = size / 2;
  double val = (path[id] - x).dot(n);
  const double first_val = val;
  for (;;) {
    const int last = id;
    id += val >= 0 ? -1 : 1;
    if (id < 0 || id >= size) return std::nullopt;
    val = (path[id] - x).dot(n);
    if (val * first_val <= 0 &&
        (std::abs(val) > 0 || std::abs(first_val) > 0)) {
      const Vector3d step = path[id] - path[last];
      const double denom = n.dot(step);
      if (denom == 0.0) return std::nullopt;
      return Vector3d(path[id] + step * (n.dot(x - path[id]) / denom));
    }
  }
}

// From the crossing r march toward Q_j one resolution at a time; one step
// before the first occupied sample (or at Q_j) is the base point, the
// direction is normalize(r - Q_j) (OPT:223-243). False when r is at Q_j.
bool EgoOptimizer::PushPair(int j, const Vector3d& r) {
  const Vector3d qj = q_.col(j);
  const double length = (r - qj).norm();
  if (length <= 1e-5) return false;
  const double res = map_.resolution();
  for (double a = length; a >= 0.0; a -= res) {
    const bool occ = Occ((a / length) * r + (1 - a / length) * qj);
    if (occ || a < res) {
      if (occ) a += res;
      pairs_[j].push_back(
          {(a / length) * r + (1 - a / length) * qj, (r - qj).normalized()});
      return true;
    }
  }
  return false;
}

void EgoOptimizer::AssignPairs(const std::vector<std::pair<int, int>>& segments,
                               const std::vector<std::vector<Vector3d>>& paths,
                               bool init_variant) {
  std::vector<bool> assigned(n(), false);  // cps_.flag_temp
  for (size_t s = 0; s < segments.size(); ++s) {
    const auto [first, second] = segments[s];
    const std::vector<Vector3d>& path = paths[s];
    for (int j = first; j <= second; ++j) assigned[j] = false;
    int got = -1;
    for (int j = first + 1; j < second; ++j) {
      const Vector3d normal = q_.col(j + 1) - q_.col(j - 1);
      const std::optional<Vector3d> r = PlaneCrossing(path, q_.col(j), normal);
      // EGO keeps `got` from an earlier j when this one finds no crossing
      // and then reads an uninitialised intersection point; here such a j
      // gets no pair of its own.
      if (!r) continue;
      got = j;
      assigned[j] = true;
      // The rebound variant cancels a crossing at Q_j itself (OPT:810-813).
      if (!PushPair(j, *r) && !init_variant) got = -1;
    }
    // Corner case of initControlPoints (OPT:246-283): no interior point.
    if (init_variant && second - first == 1) {
      const Vector3d normal = q_.col(second) - q_.col(first);
      const Vector3d mid = (q_.col(second) + q_.col(first)) / 2;
      const std::optional<Vector3d> r = PlaneCrossing(path, mid, normal);
      if (r && (*r - mid).norm() > 0.01) {
        assigned[first] = true;
        pairs_[first].push_back({q_.col(first), (*r - mid).normalized()});
        got = first;
      }
    }
    // Propagation (OPT:285-301): unassigned points copy their neighbour's
    // last pair, outward from the last point that found a crossing (EGO
    // reads an empty list as well; such a neighbour is skipped here).
    if (got < 0) continue;
    for (int j = got + 1; j <= second; ++j) {
      if (!assigned[j] && !pairs_[j - 1].empty()) {
        pairs_[j].push_back(pairs_[j - 1].back());
      }
    }
    for (int j = got - 1; j >= first; --j) {
      if (!assigned[j] && !pairs_[j + 1].empty()) {
        pairs_[j].push_back(pairs_[j + 1].back());
      }
    }
  }
}

void EgoOptimizer::InitControlPoints(const Matrix3Xd& points, bool first_init) {
  if (first_init) {
    clearance_ = config_.dist0_m;
    pairs_.assign(points.cols(), {});
    q_ = points;
  }
  const int count = static_cast<int>(points.cols());
  // Segmentation along the control polygon (OPT:47-100): samples half a
  // cell apart relative to the mean control point spacing.
  const double mean_spacing =
      (points.col(0) - points.col(count - 1)).norm() / (count - 1);
  const double step =
      mean_spacing > 0.0 ? map_.resolution() / mean_spacing / 2 : 1.0;
  std::vector<std::pair<int, int>> segments;
  int in_id = 0, out_id = 0;
  int same_state = kEnoughInterval + 1;
  bool last_occ = false;
  bool got_start = false, got_end = false, got_end_maybe = false;
  // Only the first 2/3 of the control points (OPT:55).
  const int i_end = count - kOrder - (count - 2 * kOrder) / 3;
  for (int i = kOrder; i <= i_end; ++i) {
    for (double a = 1.0; a >= 0.0; a -= step) {
      const bool occ = Occ(a * points.col(i - 1) + (1 - a) * points.col(i));
      if (occ && !last_occ) {
        if (same_state > kEnoughInterval || i == kOrder) {
          in_id = i - 1;
          got_start = true;
        }
        same_state = 0;
        got_end_maybe = false;
      } else if (!occ && last_occ) {
        out_id = i;
        got_end_maybe = true;
        same_state = 0;
      } else {
        ++same_state;
      }
      if (got_end_maybe &&
          (same_state > kEnoughInterval || i == count - kOrder)) {
        got_end_maybe = false;
        got_end = true;
      }
      last_occ = occ;
      if (got_start && got_end) {
        got_start = got_end = false;
        segments.push_back({in_id, out_id});
      }
    }
  }
  // A* per segment (OPT:102-117): any failure returns before any pair is
  // assigned.
  std::vector<std::vector<Vector3d>> paths;
  for (const auto& [first, second] : segments) {
    std::vector<Vector3d> path;
    if (!Astar(points.col(first), points.col(second), &path)) return;
    paths.push_back(std::move(path));
  }
  if (first_init) {
    for (const auto& path : paths) {
      stats.astar_path.insert(stats.astar_path.end(), path.begin(), path.end());
    }
  }
  // The bounds / minimum points block (OPT:119-181) is a no-op
  // (MINIMUM_PERCENT = 0).
  AssignPairs(segments, paths, /*init_variant=*/true);
}

void EgoOptimizer::CheckCollisionAndRebound() {
  const int count = n();
  const int end_idx = count - kOrder;
  const int i_end = end_idx - (end_idx - kOrder) / 3;  // OPT:667
  const double res = map_.resolution();
  std::vector<std::pair<int, int>> segments;
  bool new_obstacle = false;
  for (int i = kOrder - 1; i <= i_end; ++i) {
    bool occ = Occ(q_.col(i));
    // Known obstacle: some pair already has Q_i within a resolution of
    // (or behind) its base point (OPT:674-685).
    if (occ) {
      for (const GuidePair& pair : pairs_[i]) {
        if ((q_.col(i) - pair.p).dot(pair.v) < res) {
          occ = false;
          break;
        }
      }
    }
    if (!occ) continue;
    new_obstacle = true;
    int in_id = 0;  // EGO logs "the drone is in obstacle" and uses 0
    for (int j = i - 1; j >= 0; --j) {
      if (!Occ(q_.col(j))) {
        in_id = j;
        break;
      }
    }
    int j = i + 1;
    for (; j < count; ++j) {
      if (!Occ(q_.col(j))) break;
    }
    if (j >= count) {  // terminal point in an obstacle (OPT:717-723)
      force_stop_ = ForceStop::kError;
      return;
    }
    segments.push_back({in_id, j});
    i = j + 1;  // the loop's ++i follows (OPT:725)
  }
  if (!new_obstacle) return;
  std::vector<std::pair<int, int>> found;
  std::vector<std::vector<Vector3d>> paths;
  for (const auto& [first, second] : segments) {
    std::vector<Vector3d> path;
    if (!Astar(q_.col(first), q_.col(second), &path)) continue;  // dropped
    found.push_back({first, second});
    paths.push_back(std::move(path));
  }
  AssignPairs(found, paths, /*init_variant=*/false);
  force_stop_ = ForceStop::kRebound;
}

// J_s: sum of squared third differences (OPT:413-452, jerk branch).
double EgoOptimizer::SmoothnessCost(Matrix3Xd* grad) const {
  double cost = 0.0;
  for (int i = 0; i + 3 < n(); ++i) {
    const Vector3d jerk =
        q_.col(i + 3) - 3.0 * q_.col(i + 2) + 3.0 * q_.col(i + 1) - q_.col(i);
    cost += jerk.squaredNorm();
    const Vector3d g = 2.0 * jerk;
    grad->col(i) -= g;
    grad->col(i + 1) += 3.0 * g;
    grad->col(i + 2) -= 3.0 * g;
    grad->col(i + 3) += g;
  }
  return cost;
}

// J_c: the piecewise cubic / quadratic rebound cost over the pairs of
// Q_3 .. Q_{N-4} (OPT:342-381 after the rebound check): c = sf - (Q - p).v,
// c^3 for 0 <= c < sf, 3 sf c^2 - 3 sf^2 c + sf^3 beyond.
double EgoOptimizer::DistanceCost(Matrix3Xd* grad) const {
  const double sf = clearance_;
  double cost = 0.0;
  for (int i = kOrder; i < n() - kOrder; ++i) {
    for (const GuidePair& pair : pairs_[i]) {
      const double c = sf - (q_.col(i) - pair.p).dot(pair.v);
      if (c < 0.0) continue;
      if (c < sf) {
        cost += c * c * c;
        grad->col(i) -= 3.0 * c * c * pair.v;
      } else {
        cost += 3.0 * sf * c * c - 3.0 * sf * sf * c + sf * sf * sf;
        grad->col(i) -= (6.0 * sf * c - 3.0 * sf * sf) * pair.v;
      }
    }
  }
  return cost;
}

// J_d: quadratic per-axis excess of velocity differences (scaled by
// 1 / ts^2) and acceleration differences (OPT:579-655, the #else branch).
double EgoOptimizer::FeasibilityCost(Matrix3Xd* grad) const {
  const double ts = ts_;
  const double inv2 = 1.0 / (ts * ts);
  const double v_max = config_.max_speed_mps;
  const double a_max = config_.max_accel_mps2;
  double cost = 0.0;
  for (int i = 0; i + 1 < n(); ++i) {
    const Vector3d v = (q_.col(i + 1) - q_.col(i)) / ts;
    for (int ax = 0; ax < 3; ++ax) {
      double e = 0.0;
      if (v[ax] > v_max) {
        e = v[ax] - v_max;
      } else if (v[ax] < -v_max) {
        e = v[ax] + v_max;
      } else {
        continue;
      }
      cost += e * e * inv2;
      const double g = 2.0 * e * inv2 / ts;
      (*grad)(ax, i) -= g;
      (*grad)(ax, i + 1) += g;
    }
  }
  for (int i = 0; i + 2 < n(); ++i) {
    const Vector3d a = (q_.col(i + 2) - 2.0 * q_.col(i + 1) + q_.col(i)) * inv2;
    for (int ax = 0; ax < 3; ++ax) {
      double e = 0.0;
      if (a[ax] > a_max) {
        e = a[ax] - a_max;
      } else if (a[ax] < -a_max) {
        e = a[ax] + a_max;
      } else {
        continue;
      }
      cost += e * e;
      const double g = 2.0 * e * inv2;
      (*grad)(ax, i) += g;
      (*grad)(ax, i + 1) -= 2.0 * g;
      (*grad)(ax, i + 2) += g;
    }
  }
  return cost;
}

// J_f: the anisotropic fitness to the reference points, for i = 2 .. N-3:
// x = (Q_{i-1} + 4 Q_i + Q_{i+1}) / 6 - ref_{i-1}, v the unit tangent
// ref_i - ref_{i-2}, f = (x.v)^2 / a^2 + |x x v|^2 / b^2 (OPT:383-411).
double EgoOptimizer::FitnessCost(Matrix3Xd* grad) const {
  double cost = 0.0;
  for (int i = kOrder - 1; i <= n() - kOrder; ++i) {
    const Vector3d x = (q_.col(i - 1) + 4.0 * q_.col(i) + q_.col(i + 1)) / 6.0 -
                       ref_points_[i - 1];
    const Vector3d d = ref_points_[i] - ref_points_[i - 2];
    const double len = d.norm();
    if (!(len > 0.0)) continue;  // a zero tangent: no direction to weigh
    const Vector3d v = d / len;
    const double along = x.dot(v);
    const Vector3d across = x.cross(v);
    cost += along * along / kFitnessA2 + across.squaredNorm() / kFitnessB2;
    // d|x x v|^2/dx = 2 v x (x x v).
    const Vector3d df =
        2.0 * along / kFitnessA2 * v + 2.0 / kFitnessB2 * v.cross(across);
    grad->col(i - 1) += df / 6.0;
    grad->col(i) += 4.0 * df / 6.0;
    grad->col(i + 1) += df / 6.0;
  }
  return cost;
}

// combineCostRebound (OPT:1044-1065) + costFunctionRebound (OPT:320-329):
// the rebound check runs inside the collision term (OPT:350-354), before
// its cost; a rebound or error ends the run right after this evaluation.
double EgoOptimizer::ReboundCost(const Eigen::VectorXd& x,
                                 Eigen::VectorXd& grad) {
  SetFree(x);
  Matrix3Xd g_s = Matrix3Xd::Zero(3, n());
  Matrix3Xd g_c = Matrix3Xd::Zero(3, n());
  Matrix3Xd g_d = Matrix3Xd::Zero(3, n());
  const double f_s = SmoothnessCost(&g_s);
  force_stop_ = ForceStop::kDontStop;
  if (iter_num_ > config_.rebound_min_evaluations &&
      f_s / (n() - 2 * kOrder) < config_.rebound_smoothness_gate) {
    CheckCollisionAndRebound();
  }
  const double f_c = DistanceCost(&g_c);
  const double f_d = FeasibilityCost(&g_d);
  const double f = config_.lambda_smoothness * f_s + lambda2_ * f_c +
                   config_.lambda_feasibility * f_d;
  const Matrix3Xd g = config_.lambda_smoothness * g_s + lambda2_ * g_c +
                      config_.lambda_feasibility * g_d;
  const Matrix3Xd g_free = g.middleCols(kOrder, n() - 2 * kOrder);
  grad = Eigen::Map<const Eigen::VectorXd>(g_free.data(), g_free.size());
  ++iter_num_;
  ++stats.evaluations;
  if (force_stop_ != ForceStop::kDontStop) throw RunCancelled{};
  return f;
}

// combineCostRefine (OPT:1067-1091): no collision term.
double EgoOptimizer::RefineCost(const Eigen::VectorXd& x,
                                Eigen::VectorXd& grad) {
  SetFree(x);
  Matrix3Xd g_s = Matrix3Xd::Zero(3, n());
  Matrix3Xd g_f = Matrix3Xd::Zero(3, n());
  Matrix3Xd g_d = Matrix3Xd::Zero(3, n());
  const double f_s = SmoothnessCost(&g_s);
  const double f_f = FitnessCost(&g_f);
  const double f_d = FeasibilityCost(&g_d);
  const double f = config_.lambda_smoothness * f_s +
                   config_.lambda_fitness * f_f +
                   config_.lambda_feasibility * f_d;
  const Matrix3Xd g = config_.lambda_smoothness * g_s +
                      config_.lambda_fitness * g_f +
                      config_.lambda_feasibility * g_d;
  const Matrix3Xd g_free = g.middleCols(kOrder, n() - 2 * kOrder);
  grad = Eigen::Map<const Eigen::VectorXd>(g_free.data(), g_free.size());
  ++iter_num_;
  ++stats.evaluations;
  return f;
}

// EGO's lbfgs parameters (OPT:895-899, LB:942-954): convergence
// |g| <= eps max(1, |x|) is LBFGS++'s |g| <= epsilon or
// |g| <= epsilon_rel |x| with both = eps; no delta test (past = 0).
LBFGSpp::LBFGSParam<double> EgoOptimizer::Param(double g_epsilon) const {
  LBFGSpp::LBFGSParam<double> param;
  param.m = config_.lbfgs_memory;
  param.epsilon = g_epsilon;
  param.epsilon_rel = g_epsilon;
  param.past = 0;
  param.delta = 0.0;
  param.max_iterations = config_.lbfgs_max_iterations;
  param.linesearch = LBFGSpp::LBFGS_LINESEARCH_BACKTRACKING_STRONG_WOLFE;
  param.max_linesearch = config_.lbfgs_max_linesearch;
  param.min_step = 1e-20;
  param.max_step = 1e20;
  param.ftol = 1e-4;
  param.wolfe = 0.9;
  return param;
}

absl::Status EgoOptimizer::ReboundOptimize(double ts) {
  ts_ = ts;
  lambda2_ = config_.lambda_collision;
  const LBFGSpp::LBFGSParam<double> param =
      Param(config_.rebound_gradient_tolerance);
  LBFGSpp::LBFGSSolver<double, LBFGSpp::LineSearchNocedalWright> solver(param);
  auto cost = [this](const Eigen::VectorXd& x, Eigen::VectorXd& grad) {
    return ReboundCost(x, grad);
  };
  int restarts = 0, rebounds = 0;
  bool occ = false, cancelled = false, success = false;
  std::string solver_error;
  do {
    iter_num_ = 0;
    occ = false;
    cancelled = false;
    success = false;
    ++stats.rebound_runs;
    Eigen::VectorXd x = Free();
    double fx = 0.0;
    bool converged = false;
    try {
      solver.minimize(cost, x, fx);
      converged = true;  // CONVERGENCE or MAXIMUMITERATION
    } catch (const RunCancelled&) {
      cancelled = true;  // q_ keeps the last evaluated point (OPT:1047)
      ++rebounds;
      ++stats.rebounds;
    } catch (const std::exception& e) {
      solver_error = e.what();  // solver error: the loop ends (OPT:962-966)
    }
    if (converged) {
      const double t_hit = FirstTwoThirdsCollision(map_, q_, ts_);
      if (t_hit >= 0.0) {
        occ = true;
        if (t_hit <= ts_) {
          return absl::AbortedError(absl::StrCat(
              "the optimised trajectory collides at t = ", t_hit,
              " s, within the first knot span (first 3 control points in "
              "obstacles)"));
        }
        ++restarts;
        ++stats.restarts;
        InitControlPoints(q_, /*first_init=*/false);
        lambda2_ *= 2.0;
      } else {
        success = true;
      }
    }
  } while ((occ && restarts < config_.max_collision_restarts) ||
           (cancelled && force_stop_ == ForceStop::kRebound &&
            rebounds <= config_.max_rebounds));
  if (success) return absl::OkStatus();
  if (!solver_error.empty()) {
    return absl::AbortedError(
        absl::StrCat("L-BFGS solver error: ", solver_error));
  }
  if (occ) {
    return absl::AbortedError(
        absl::StrCat("the optimised trajectory still collides after ", restarts,
                     " collision restarts"));
  }
  if (force_stop_ == ForceStop::kError) {
    return absl::AbortedError(
        "a colliding control point has no free control point after it "
        "(terminal point of the trajectory in an obstacle)");
  }
  return absl::AbortedError(
      absl::StrCat("gave up after ", rebounds, " rebounds"));
}

absl::Status EgoOptimizer::RefineOptimize(const Matrix3Xd& points, double ts,
                                          std::vector<Vector3d> ref_points) {
  q_ = points;
  ts_ = ts;
  ref_points_ = std::move(ref_points);
  iter_num_ = 0;
  const LBFGSpp::LBFGSParam<double> param =
      Param(config_.refine_gradient_tolerance);
  LBFGSpp::LBFGSSolver<double, LBFGSpp::LineSearchNocedalWright> solver(param);
  auto cost = [this](const Eigen::VectorXd& x, Eigen::VectorXd& grad) {
    return RefineCost(x, grad);
  };
  Eigen::VectorXd x = Free();
  double fx = 0.0;
  try {
    solver.minimize(cost, x, fx);
  } catch (const std::exception&) {
    // Solver errors are only logged by EGO (OPT:1005-1008); q_ keeps the
    // last evaluated point.
  }
  // One attempt only: the retry condition is dead (OPT:1031-1037).
  const double t_hit = FirstTwoThirdsCollision(map_, q_, ts_);
  if (t_hit >= 0.0) {
    return absl::AbortedError(absl::StrCat(
        "the refined (re-timed) trajectory hits an obstacle at t = ", t_hit,
        " s"));
  }
  return absl::OkStatus();
}

// Reads a uniform [0, 1) double from the generator (53 random bits), the
// same on every platform.
double Uniform01(std::mt19937_64& rng) {
  return static_cast<double>(rng() >> 11) * 0x1.0p-53;
}

// The local time of the sample of `traj` nearest to p (0.01 s samples).
double NearestTime(const UniformBspline& traj, const Vector3d& p) {
  const double duration = traj.Duration();
  const int steps = std::max(1, static_cast<int>(std::ceil(duration / 0.01)));
  double best_t = 0.0;
  double best_d = std::numeric_limits<double>::infinity();
  for (int k = 0; k <= steps; ++k) {
    const double t = std::min(duration, k * duration / steps);
    const double d = (traj.Position(t) - p).squaredNorm();
    if (d < best_d) {
      best_d = d;
      best_t = t;
    }
  }
  return best_t;
}

}  // namespace

// ---------------------------------------------------------------------------
// EgoPolynomial.

absl::StatusOr<EgoPolynomial> EgoPolynomial::MinimumJerk(
    const std::vector<Vector3d>& waypoints,
    const std::vector<double>& durations, const Vector3d& start_v,
    const Vector3d& start_a, const Vector3d& end_v, const Vector3d& end_a) {
  const int pieces = static_cast<int>(durations.size());
  if (waypoints.size() < 2 ||
      static_cast<int>(waypoints.size()) != pieces + 1) {
    return absl::InvalidArgumentError(
        "MinimumJerk needs >= 2 waypoints and one duration per piece");
  }
  for (const Vector3d& w : waypoints) {
    if (!w.allFinite()) {
      return absl::InvalidArgumentError("MinimumJerk: non-finite waypoint");
    }
  }
  for (double t : durations) {
    if (!(t > 0.0) || !std::isfinite(t)) {
      return absl::InvalidArgumentError(
          absl::StrCat("MinimumJerk: piece duration must be > 0, got ", t));
    }
  }
  if (!start_v.allFinite() || !start_a.allFinite() || !end_v.allFinite() ||
      !end_a.allFinite()) {
    return absl::InvalidArgumentError("MinimumJerk: non-finite derivative");
  }
  // The equality-constrained QP min sum_s c_s' H_s c_s (H_s: the integral
  // of the squared third derivative over piece s) subject to the boundary
  // states, the interior positions and velocity / acceleration continuity,
  // solved through its KKT system (one matrix, three right-hand sides).
  const int unknowns = 6 * pieces;
  const int constraints = 6 + 4 * (pieces - 1);
  const int size = unknowns + constraints;
  Eigen::MatrixXd kkt = Eigen::MatrixXd::Zero(size, size);
  Eigen::MatrixXd rhs = Eigen::MatrixXd::Zero(size, 3);
  for (int s = 0; s < pieces; ++s) {
    const double t = durations[s];
    for (int i = 3; i < 6; ++i) {
      for (int j = 3; j < 6; ++j) {
        const int e = i + j - 5;
        kkt(6 * s + i, 6 * s + j) = 2.0 * FallingFactorial(i, 3) *
                                    FallingFactorial(j, 3) * std::pow(t, e) / e;
      }
    }
  }
  int row = unknowns;
  auto constrain = [&](int piece, double t, int d, const Vector3d& value) {
    const Eigen::Matrix<double, 1, 6> r = DerivativeRow(t, d);
    kkt.block(row, 6 * piece, 1, 6) = r;
    kkt.block(6 * piece, row, 6, 1) = r.transpose();
    rhs.row(row) = value.transpose();
    ++row;
  };
  constrain(0, 0.0, 0, waypoints.front());
  constrain(0, 0.0, 1, start_v);
  constrain(0, 0.0, 2, start_a);
  constrain(pieces - 1, durations.back(), 0, waypoints.back());
  constrain(pieces - 1, durations.back(), 1, end_v);
  constrain(pieces - 1, durations.back(), 2, end_a);
  for (int w = 1; w < pieces; ++w) {
    constrain(w - 1, durations[w - 1], 0, waypoints[w]);
    constrain(w, 0.0, 0, waypoints[w]);
    for (int d = 1; d <= 2; ++d) {
      const Eigen::Matrix<double, 1, 6> end_row =
          DerivativeRow(durations[w - 1], d);
      const Eigen::Matrix<double, 1, 6> start_row = DerivativeRow(0.0, d);
      kkt.block(row, 6 * (w - 1), 1, 6) = end_row;
      kkt.block(row, 6 * w, 1, 6) = -start_row;
      kkt.block(6 * (w - 1), row, 6, 1) = end_row.transpose();
      kkt.block(6 * w, row, 6, 1) = -start_row.transpose();
      ++row;
    }
  }
  const Eigen::FullPivLU<Eigen::MatrixXd> lu(kkt);
  if (!lu.isInvertible()) {
    return absl::InvalidArgumentError("MinimumJerk: singular system");
  }
  const Eigen::MatrixXd x = lu.solve(rhs);
  if (!x.allFinite()) {
    return absl::InvalidArgumentError("MinimumJerk: non-finite solution");
  }
  EgoPolynomial poly;
  for (int s = 0; s < pieces; ++s) {
    Coefficients c;
    for (int k = 0; k < 6; ++k) c.col(k) = x.row(6 * s + k).transpose();
    poly.pieces_.push_back(c);
    poly.durations_.push_back(durations[s]);
    poly.duration_s_ += durations[s];
  }
  return poly;
}

Eigen::Vector3d EgoPolynomial::Derivative(double t, int k) const {
  if (pieces_.empty() || k > 5 || k < 0) return Vector3d::Zero();
  t = std::clamp(t, 0.0, duration_s_);
  int s = 0;
  while (s + 1 < num_pieces() && t > durations_[s]) {
    t -= durations_[s];
    ++s;
  }
  t = std::min(t, durations_[s]);
  return pieces_[s] * DerivativeRow(t, k).transpose();
}

// ---------------------------------------------------------------------------
// Config.

absl::Status ValidateEgoPlannerConfig(const EgoPlannerConfig& c) {
  for (auto [v, name] : std::initializer_list<std::pair<double, const char*>>{
           {c.max_speed_mps, "max_speed_mps"},
           {c.max_accel_mps2, "max_accel_mps2"},
           {c.planning_horizon_m, "planning_horizon_m"},
           {c.control_point_spacing_m, "control_point_spacing_m"},
           {c.dist0_m, "dist0_m"},
           {c.global_piece_length_m, "global_piece_length_m"},
           {c.rebound_gradient_tolerance, "rebound_gradient_tolerance"},
           {c.refine_gradient_tolerance, "refine_gradient_tolerance"},
           {c.rebound_smoothness_gate, "rebound_smoothness_gate"}}) {
    if (!(v > 0.0) || !std::isfinite(v)) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " must be finite and > 0, got ", v));
    }
  }
  for (auto [v, name] : std::initializer_list<std::pair<double, const char*>>{
           {c.feasibility_tolerance, "feasibility_tolerance"},
           {c.lambda_smoothness, "lambda_smoothness"},
           {c.lambda_collision, "lambda_collision"},
           {c.lambda_feasibility, "lambda_feasibility"},
           {c.lambda_fitness, "lambda_fitness"},
           {c.close_to_target_m, "close_to_target_m"},
           {c.astar_search_margin_m, "astar_search_margin_m"}}) {
    if (!(v >= 0.0) || !std::isfinite(v)) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " must be finite and >= 0, got ", v));
    }
  }
  for (auto [v, name] : std::initializer_list<std::pair<int, const char*>>{
           {c.lbfgs_memory, "lbfgs_memory"},
           {c.lbfgs_max_iterations, "lbfgs_max_iterations"},
           {c.lbfgs_max_linesearch, "lbfgs_max_linesearch"},
           {c.astar_max_expansions, "astar_max_expansions"}}) {
    if (v <= 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " must be > 0, got ", v));
    }
  }
  for (auto [v, name] : std::initializer_list<std::pair<int, const char*>>{
           {c.max_collision_restarts, "max_collision_restarts"},
           {c.max_rebounds, "max_rebounds"},
           {c.rebound_min_evaluations, "rebound_min_evaluations"}}) {
    if (v < 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " must be >= 0, got ", v));
    }
  }
  return absl::OkStatus();
}

// ---------------------------------------------------------------------------
// EgoPlanner.

namespace {
AstarConfig EgoAstarConfig(const EgoPlannerConfig& c) {
  AstarConfig a;
  a.max_expansions = c.astar_max_expansions;
  a.search_margin_m = c.astar_search_margin_m;
  a.heuristic_weight = 1.0001;    // EGO's tie breaker (ASh)
  a.unknown_is_occupied = false;  // unknown is free (spec 4)
  a.level_band_m = -1.0;          // one 3D search
  return a;
}
}  // namespace

EgoPlanner::EgoPlanner(const EgoPlannerConfig& config)
    : config_(config), astar_(EgoAstarConfig(config)) {
  memory_.rng.seed(config.random_seed);
}

absl::Status EgoPlanner::SetGlobalReference(const BoundaryState& start,
                                            const Vector3d& goal) {
  if (!start.p.allFinite() || !start.v.allFinite() || !goal.allFinite()) {
    return absl::InvalidArgumentError(
        "global reference: start and goal must be finite");
  }
  const double dist = (goal - start.p).norm();
  if (dist < 1e-6) {
    return absl::InvalidArgumentError(absl::StrCat(
        "global reference: the goal ", Fmt(goal), " is at the start"));
  }
  // Straight line split into floor(d / 4) + 1 equal pieces when d > 4 m
  // (MGR:379-399).
  std::vector<Vector3d> points = {start.p};
  if (dist > config_.global_piece_length_m) {
    const int pieces =
        static_cast<int>(std::floor(dist / config_.global_piece_length_m)) + 1;
    for (int j = 1; j < pieces; ++j) {
      const double f = static_cast<double>(j) / pieces;
      points.push_back(start.p * (1.0 - f) + goal * f);
    }
  }
  points.push_back(goal);
  // Piece times length / max_vel, the first and the last doubled (the same
  // piece twice when there is one) (MGR:408-415).
  std::vector<double> times;
  for (size_t i = 0; i + 1 < points.size(); ++i) {
    times.push_back((points[i + 1] - points[i]).norm() / config_.max_speed_mps);
  }
  times.front() *= 2.0;
  times.back() *= 2.0;
  // Start velocity = odometry, start acceleration 0, at rest at the goal
  // (FSM:120, MGR:417-423).
  absl::StatusOr<EgoPolynomial> poly =
      EgoPolynomial::MinimumJerk(points, times, start.v, Vector3d::Zero(),
                                 Vector3d::Zero(), Vector3d::Zero());
  if (!poly.ok()) return poly.status();
  memory_.reference = *std::move(poly);
  memory_.reference_start = start;
  memory_.goal = goal;
  memory_.has_reference = true;
  memory_.last_progress_time_s = 0.0;  // setGlobalTraj (PC:36-49)
  memory_.local_target = EgoLocalTarget{start.p, Vector3d::Zero(), false};
  memory_.have_new_target = true;  // FSM:136-138
  return absl::OkStatus();
}

EgoPlannerState EgoPlanner::State() const {
  EgoPlannerState s;
  s.has_reference = memory_.has_reference;
  s.reference_start = memory_.reference_start;
  s.goal = memory_.goal;
  s.last_progress_time_s = memory_.last_progress_time_s;
  s.local_target = memory_.local_target;
  s.have_new_target = memory_.have_new_target;
  s.continuous_failures = memory_.continuous_failures;
  s.previous = memory_.previous;
  std::ostringstream rng;
  rng << memory_.rng;
  s.rng_state = rng.str();
  return s;
}

absl::Status EgoPlanner::RestoreState(const EgoPlannerState& s) {
  if (!std::isfinite(s.last_progress_time_s) || s.last_progress_time_s < 0.0) {
    return absl::InvalidArgumentError(
        "last_progress_time_s must be finite and >= 0");
  }
  if (!s.local_target.p.allFinite() || !s.local_target.v.allFinite()) {
    return absl::InvalidArgumentError("local_target must be finite");
  }
  if (s.continuous_failures < 0) {
    return absl::InvalidArgumentError("continuous_failures must be >= 0");
  }
  std::mt19937_64 rng;
  if (!s.rng_state.empty()) {
    std::istringstream in(s.rng_state);
    in >> rng;
    if (in.fail()) {
      return absl::InvalidArgumentError("rng_state is not an mt19937_64 state");
    }
  } else {
    rng.seed(config_.random_seed);
  }
  // Re-plan the reference on a copy, so that a bad state changes nothing.
  EgoPlanner restored(config_);
  if (s.has_reference) {
    if (absl::Status st =
            restored.SetGlobalReference(s.reference_start, s.goal);
        !st.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat("reference: ", st.message()));
    }
  }
  memory_.has_reference = restored.memory_.has_reference;
  memory_.reference_start = restored.memory_.reference_start;
  memory_.reference = std::move(restored.memory_.reference);
  memory_.goal = s.has_reference ? s.goal : Vector3d::Zero();
  memory_.last_progress_time_s = s.last_progress_time_s;
  memory_.local_target = s.local_target;
  memory_.have_new_target = s.have_new_target;
  memory_.continuous_failures = s.continuous_failures;
  memory_.previous = s.previous;
  memory_.rng = rng;
  return absl::OkStatus();
}

EgoLocalTarget EgoPlanner::LocalTarget(const Vector3d& replan_start_p) {
  // Precondition violated: no reference.
  if (!memory_.has_reference) return memory_.local_target;
  const double duration = memory_.reference.Duration();
  const double t_step =
      config_.planning_horizon_m / 20.0 / config_.max_speed_mps;  // FSM:508
  double dist_min = std::numeric_limits<double>::infinity();
  double dist_min_t = 0.0;
  double t = memory_.last_progress_time_s;
  for (; t < duration; t += t_step) {
    const Vector3d pos = memory_.reference.Position(t);
    const double dist = (pos - replan_start_p).norm();
    // Guard (FSM:515-524): the first sample is already beyond the horizon.
    if (t < memory_.last_progress_time_s + 1e-5 &&
        dist > config_.planning_horizon_m) {
      return memory_.local_target;
    }
    if (dist < dist_min) {
      dist_min = dist;
      dist_min_t = t;
    }
    if (dist >= config_.planning_horizon_m) {
      memory_.local_target.p = pos;
      memory_.local_target.is_final_goal = false;
      // The closest sample (FSM:533).
      memory_.last_progress_time_s = dist_min_t;
      break;
    }
  }
  if (t > duration) {  // the last global point (FSM:537-540)
    memory_.local_target.p = memory_.goal;
    memory_.local_target.is_final_goal = true;
  }
  // FSM:542-552: zero within the braking distance of the goal, else the
  // reference's velocity at the final scan time (no scaling).
  const double braking = config_.max_speed_mps * config_.max_speed_mps /
                         (2.0 * config_.max_accel_mps2);
  if ((memory_.goal - memory_.local_target.p).norm() < braking) {
    memory_.local_target.v = Vector3d::Zero();
  } else {
    memory_.local_target.v = memory_.reference.Velocity(t);
  }
  return memory_.local_target;
}

absl::StatusOr<InitialPlan> EgoPlanner::PlanOnce(
    const map::OccupancyMap& map, const BoundaryState& start,
    const EgoLocalTarget& target, EgoInitialGuess guess,
    const trajectory::Trajectory* previous, double previous_t_s) {
  if (!AllFinite(start) || !target.p.allFinite() || !target.v.allFinite()) {
    return MakePlanError(PlanError::kInvalidRequest,
                         "start state and local target must be finite");
  }
  if (guess == EgoInitialGuess::kPreviousTrajectory &&
      (previous == nullptr || !(previous->Duration() > 0.0) ||
       !std::isfinite(previous_t_s))) {
    return MakePlanError(PlanError::kInvalidRequest,
                         "the previous-trajectory guess needs a previous "
                         "trajectory and a finite time on it");
  }
  auto fail = [this](PlanError error, const std::string& message) {
    ++memory_.continuous_failures;  // MGR:57, 169, 231, 258
    return MakePlanError(error, message);
  };
  const double v_max = config_.max_speed_mps;
  const double a_max = config_.max_accel_mps2;
  const double spacing = config_.control_point_spacing_m;

  // Step 0 (MGR:54-59).
  const double dist = (start.p - target.p).norm();
  if (dist < config_.close_to_target_m) {
    return fail(PlanError::kInvalidRequest,
                absl::StrCat("Close to goal: the start ", Fmt(start.p),
                             " is within ", config_.close_to_target_m,
                             " m of the local target ", Fmt(target.p)));
  }
  // Step 1: the initial knot span (MGR:65).
  double ts = spacing / v_max * (dist > 0.1 ? kSpanFactor : kNearSpanFactor);

  // Step 2: the initial path (MGR:69-209).
  std::vector<Vector3d> points;
  bool use_polynomial = guess != EgoInitialGuess::kPreviousTrajectory;
  const bool random = guess == EgoInitialGuess::kRandomPolynomial;
  for (bool regenerate = true; regenerate;) {
    regenerate = false;
    points.clear();
    if (use_polynomial) {
      // (A) Time allocation (MGR:82-83).
      const double t_total =
          v_max * v_max / a_max > dist
              ? std::sqrt(dist / a_max)
              : (dist - v_max * v_max / a_max) / v_max + 2 * v_max / a_max;
      absl::StatusOr<EgoPolynomial> poly;
      if (!random) {
        poly =
            EgoPolynomial::MinimumJerk({start.p, target.p}, {t_total}, start.v,
                                       start.a, target.v, Vector3d::Zero());
      } else {
        // The random mid point (MGR:89-103), its spread growing with the
        // consecutive failures.
        const Vector3d d = start.p - target.p;
        Vector3d h = d.cross(Vector3d::UnitZ());
        h = h.norm() > 1e-9 ? Vector3d(h.normalized()) : Vector3d::UnitX();
        const Vector3d w = d.cross(h).normalized();
        const double gain =
            -0.978 / (memory_.continuous_failures + 0.989) + 0.989;
        const double u1 = Uniform01(memory_.rng);
        const double u2 = Uniform01(memory_.rng);
        const Vector3d mid = (start.p + target.p) / 2 +
                             (u1 - 0.5) * dist * h * 0.8 * gain +
                             (u2 - 0.5) * dist * w * 0.4 * gain;
        poly = EgoPolynomial::MinimumJerk({start.p, mid, target.p},
                                          {t_total / 2, t_total / 2}, start.v,
                                          start.a, target.v, Vector3d::Zero());
      }
      if (!poly.ok()) {
        return fail(
            PlanError::kInvalidRequest,
            absl::StrCat("initial polynomial: ", poly.status().message()));
      }
      // Sampling (MGR:105-126): shrink ts until no two samples are more
      // than 1.5 spacings apart and there are >= 7 of them.
      ts *= 1.5;
      int samples = 0;
      for (;;) {
        ts /= 1.5;
        if (!(ts > 1e-6)) {
          return fail(PlanError::kInvalidRequest,
                      "initial polynomial cannot be sampled densely enough");
        }
        samples = 0;
        bool too_far = false;
        Vector3d last = poly->Position(0);
        for (double t = 0; t < t_total; t += ts) {
          const Vector3d pt = poly->Position(t);
          if ((last - pt).norm() > spacing * kTooFarFactor) {
            too_far = true;
            break;
          }
          last = pt;
          ++samples;
        }
        if (!too_far && samples >= kMinInitialPoints) break;
      }
      // Deviation (see ego_planner.h): the grid is shrunk to end exactly
      // at the polynomial's end, which becomes the last point.
      ts = t_total / samples;
      for (int k = 0; k <= samples; ++k) {
        points.push_back(poly->Position(std::min(t_total, k * ts)));
      }
    } else {
      // (B) From the previous trajectory (MGR:132-208).
      const double duration = previous->Duration();
      const double t_cur = std::clamp(previous_t_s, 0.0, duration);
      std::vector<Vector3d> polyline;
      std::vector<double> arc = {0.0};
      double t = t_cur;
      for (; t < duration + 1e-3; t += ts) {
        polyline.push_back(previous->Position(t));
        if (t > t_cur) {
          arc.push_back(
              arc.back() +
              (polyline.back() - polyline[polyline.size() - 2]).norm());
        }
      }
      t -= ts;
      const Vector3d end_p = previous->Position(t);
      const double poly_time = (end_p - target.p).norm() / v_max * 2;
      if (poly_time > ts) {
        absl::StatusOr<EgoPolynomial> poly = EgoPolynomial::MinimumJerk(
            {end_p, target.p}, {poly_time}, previous->Velocity(t),
            previous->Acceleration(t), target.v, Vector3d::Zero());
        if (!poly.ok()) {
          return fail(
              PlanError::kInvalidRequest,
              absl::StrCat("extension polynomial: ", poly.status().message()));
        }
        for (double tp = ts; tp < poly_time; tp += ts) {
          polyline.push_back(poly->Position(tp));
          arc.push_back(
              arc.back() +
              (polyline.back() - polyline[polyline.size() - 2]).norm());
        }
      }
      // Resampling by arc length, the target appended (MGR:175-196).
      double cps_dist = spacing * 1.5;
      do {
        cps_dist /= 1.5;
        points.clear();
        double s = 0.0;
        size_t id = 0;
        while (id + 1 < arc.size() && s <= arc.back()) {
          if (s >= arc[id] && s < arc[id + 1]) {
            const double f = (s - arc[id]) / (arc[id + 1] - arc[id]);
            points.push_back(f * polyline[id + 1] + (1 - f) * polyline[id]);
            s += cps_dist;
          } else {
            ++id;
          }
        }
        points.push_back(target.p);
      } while (static_cast<int>(points.size()) < kMinInitialPoints &&
               cps_dist > 1e-4);
      if (static_cast<int>(points.size()) < kMinInitialPoints) {
        return fail(PlanError::kInvalidRequest,
                    "the previous trajectory gives too short an initial "
                    "path");
      }
      // An abnormally long initial path: the polynomial instead
      // (MGR:203-207).
      if (points.size() > config_.planning_horizon_m / spacing * 3) {
        use_polynomial = true;
        regenerate = true;
      }
    }
  }
  // The boundary states are the start and the target (see ego_planner.h).
  points.front() = start.p;
  points.back() = target.p;

  InitialPlan plan;
  plan.local_goal = target.p;
  plan.reached_final_goal = target.is_final_goal;
  plan.guide_path = points;

  // Step 3: B-spline fit (MGR:212), boundary derivatives
  // [start v, target v, start a, 0] (MGR:127-130, 198-201).
  Matrix3Xd q =
      FitBspline(ts, points, start.v, start.a, target.v, Vector3d::Zero());

  // Steps 4-5: guidance pairs and rebound optimisation (MGR:215, 226).
  EgoOptimizer optimizer(config_, map, astar_);
  optimizer.InitControlPoints(q, /*first_init=*/true);
  const absl::Status rebound = optimizer.ReboundOptimize(ts);
  auto fill_stats = [&]() {
    plan.optimizer_iterations = optimizer.stats.evaluations;
    plan.rebound_rounds = optimizer.stats.rebound_runs;
    plan.astar_expansions = optimizer.stats.astar_expansions;
    plan.astar_path = optimizer.stats.astar_path;
  };
  fill_stats();
  if (!rebound.ok()) {
    return fail(
        PlanError::kOptimizerFailed,
        absl::StrCat("rebound optimisation failed: ", rebound.message()));
  }
  q = optimizer.points();

  // Step 6: feasibility check and refinement (MGR:240-260).
  const Feasibility feasibility =
      CheckFeasibility(q, ts, v_max, a_max, config_.feasibility_tolerance);
  if (!feasibility.feasible) {
    // reparamBspline (MGR:463-482): lengthen the interior knots by the
    // ratio (UB:196-207), resample at N - 2 uniform times and refit.
    const int n = static_cast<int>(q.cols());
    Eigen::VectorXd u(n + kOrder + 1);
    for (int i = 0; i < u.size(); ++i) u(i) = (i - kOrder) * ts;
    const int last = static_cast<int>(u.size()) - 1;
    const int num1 = 5, num2 = last - 5;
    if (num2 > num1) {
      const double delta = (feasibility.ratio - 1.0) * (u(num2) - u(num1));
      const double t_inc = delta / (num2 - num1);
      for (int i = num1 + 1; i <= num2; ++i) u(i) += (i - num1) * t_inc;
      for (int i = num2 + 1; i <= last; ++i) u(i) += delta;
    }
    const double duration = u(n) - u(kOrder);
    const int seg_num = n - kOrder;
    const double dt = duration / seg_num;
    std::vector<Vector3d> samples;
    for (int k = 0; k <= seg_num; ++k) {  // N - 2 points, 0 .. duration
      samples.push_back(EvaluateWithKnots(q, u, u(kOrder) + k * dt));
    }
    samples.front() = start.p;
    samples.back() = target.p;
    const Matrix3Xd refit =
        FitBspline(dt, samples, start.v, start.a, target.v, Vector3d::Zero());
    // Reference points of the fitness term (MGR:442-445).
    const UniformBspline refit_spline(refit, dt, kOrder);
    std::vector<Vector3d> ref;
    const double ref_step = refit_spline.Duration() / (refit.cols() - kOrder);
    for (int k = 0; k <= refit.cols() - kOrder; ++k) {
      ref.push_back(refit_spline.Position(k * ref_step));
    }
    ++plan.time_reallocations;
    const absl::Status refined = optimizer.RefineOptimize(refit, dt, ref);
    plan.optimizer_iterations = optimizer.stats.evaluations;
    if (!refined.ok()) {
      return fail(PlanError::kOptimizerFailed, std::string(refined.message()));
    }
    q = optimizer.points();
    ts = dt;
  }

  // Step 7 (MGR:265-271).
  plan.trajectory = UniformBspline(std::move(q), ts, kOrder);
  memory_.continuous_failures = 0;
  return plan;
}

absl::StatusOr<InitialPlan> EgoPlanner::Plan(const map::OccupancyMap& map,
                                             const BoundaryState& start,
                                             const Vector3d& goal_world) {
  return PlanWithFirstGuess(map, start, goal_world, nullptr, 0.0);
}

absl::StatusOr<InitialPlan> EgoPlanner::PlanAlong(
    const map::OccupancyMap& map, const BoundaryState& start,
    const Vector3d& goal_world, const trajectory::Trajectory& flown,
    double flown_t_s) {
  return PlanWithFirstGuess(map, start, goal_world, &flown, flown_t_s);
}

absl::StatusOr<InitialPlan> EgoPlanner::PlanWithFirstGuess(
    const map::OccupancyMap& map, const BoundaryState& start,
    const Vector3d& goal_world, const trajectory::Trajectory* flown,
    double flown_t_s) {
  if (!AllFinite(start) || !goal_world.allFinite()) {
    return MakePlanError(PlanError::kInvalidRequest,
                         "start p, v, a and the goal must be finite");
  }
  // The start checks of every initial planner, so that a bad start gets
  // the same typed error whichever plans; EGO itself would fail in the
  // optimiser ("first 3 control points in obstacles").
  if (absl::Status s = CheckPlanStart(map, start.p); !s.ok()) return s;
  if (!memory_.has_reference || (goal_world - memory_.goal).norm() > 1e-9) {
    if (absl::Status s = SetGlobalReference(start, goal_world); !s.ok()) {
      return MakePlanError(PlanError::kInvalidRequest, s.message());
    }
  }
  const EgoLocalTarget target = LocalTarget(start.p);
  // planFromCurrentTraj's attempts (FSM:358-372); a pending new target
  // makes the first one polynomial (FSM:426), the same call as the second,
  // which is then not repeated.
  std::vector<EgoInitialGuess> guesses;
  double previous_t = 0.0;
  const trajectory::Trajectory* previous =
      flown != nullptr ? flown
                       : (memory_.previous ? &*memory_.previous : nullptr);
  if (previous != nullptr && !memory_.have_new_target) {
    previous_t =
        flown != nullptr ? flown_t_s : NearestTime(*memory_.previous, start.p);
    guesses.push_back(EgoInitialGuess::kPreviousTrajectory);
  }
  guesses.push_back(EgoInitialGuess::kPolynomial);
  guesses.push_back(EgoInitialGuess::kRandomPolynomial);
  memory_.have_new_target = false;  // FSM:427
  absl::Status last;
  for (EgoInitialGuess guess : guesses) {
    absl::StatusOr<InitialPlan> plan =
        PlanOnce(map, start, target, guess, previous, previous_t);
    if (plan.ok()) {
      switch (guess) {
        case EgoInitialGuess::kPreviousTrajectory:
          plan->initial_guess =
              flown != nullptr ? "the flown trajectory" : "the last plan";
          break;
        case EgoInitialGuess::kPolynomial:
          plan->initial_guess = "polynomial";
          break;
        case EgoInitialGuess::kRandomPolynomial:
          plan->initial_guess = "random polynomial";
          break;
      }
      memory_.previous = plan->trajectory;
      return plan;
    }
    last = plan.status();
  }
  return last;
}

}  // namespace blindspot::initial
