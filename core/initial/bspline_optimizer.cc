#include "core/initial/bspline_optimizer.h"

#include <LBFGS.h>

#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <optional>

#include "core/trajectory/uniform_bspline.h"

namespace blindspot::initial {
namespace {

constexpr int kDegree = 3;  // the planner's splines are cubic

// A rebound anchor: (Q - p).v >= clearance is the wish.
struct Anchor {
  Eigen::Vector3d p;
  Eigen::Vector3d v;
};

// The objective of bspline_optimizer.h over the free control points
// Q_kDegree .. Q_{n-1-kDegree}, flattened 3 per point.
class Objective {
 public:
  Objective(const BsplineOptimizerConfig& config, const OptimizerLimits& limits,
            const Eigen::Matrix3Xd& fixed, double dt,
            const std::vector<std::vector<Anchor>>& anchors)
      : config_(config),
        limits_(limits),
        q_(fixed),
        grad_q_(3, fixed.cols()),
        dt_(dt),
        anchors_(anchors) {}

  double operator()(const Eigen::VectorXd& x, Eigen::VectorXd& grad) {
    const int n = static_cast<int>(q_.cols());
    const int m = n - 2 * kDegree;
    q_.middleCols(kDegree, m) =
        Eigen::Map<const Eigen::Matrix3Xd>(x.data(), 3, m);
    grad_q_.setZero();
    double cost = 0.0;

    // J_s: squared jerk control points.
    const double ls = config_.lambda_smoothness;
    for (int i = 0; i + 3 < n; ++i) {
      const Eigen::Vector3d j =
          q_.col(i + 3) - 3.0 * q_.col(i + 2) + 3.0 * q_.col(i + 1) - q_.col(i);
      cost += ls * j.squaredNorm();
      const Eigen::Vector3d g = 2.0 * ls * j;
      grad_q_.col(i + 3) += g;
      grad_q_.col(i + 2) -= 3.0 * g;
      grad_q_.col(i + 1) += 3.0 * g;
      grad_q_.col(i) -= g;
    }

    // J_d: per-axis excess of velocity and acceleration control points.
    const double ld = config_.lambda_feasibility;
    const double inv_dt = 1.0 / dt_;
    const double inv_dt2 = inv_dt * inv_dt;
    for (int i = 0; i + 1 < n; ++i) {
      const Eigen::Vector3d v = (q_.col(i + 1) - q_.col(i)) * inv_dt;
      for (int ax = 0; ax < 3; ++ax) {
        const double e = std::abs(v[ax]) - limits_.max_speed_mps;
        if (e <= 0.0) continue;
        cost += ld * e * e;
        const double g = 2.0 * ld * e * (v[ax] > 0 ? 1.0 : -1.0) * inv_dt;
        grad_q_(ax, i + 1) += g;
        grad_q_(ax, i) -= g;
      }
    }
    for (int i = 0; i + 2 < n; ++i) {
      const Eigen::Vector3d a =
          (q_.col(i + 2) - 2.0 * q_.col(i + 1) + q_.col(i)) * inv_dt2;
      for (int ax = 0; ax < 3; ++ax) {
        const double e = std::abs(a[ax]) - limits_.max_accel_mps2;
        if (e <= 0.0) continue;
        cost += ld * e * e;
        const double g = 2.0 * ld * e * (a[ax] > 0 ? 1.0 : -1.0) * inv_dt2;
        grad_q_(ax, i + 2) += g;
        grad_q_(ax, i + 1) -= 2.0 * g;
        grad_q_(ax, i) += g;
      }
    }

    // J_c: rebound anchors.
    const double lc = config_.lambda_collision;
    for (int i = kDegree; i < n - kDegree; ++i) {
      for (const Anchor& anchor : anchors_[i]) {
        const double c =
            config_.clearance_m - (q_.col(i) - anchor.p).dot(anchor.v);
        if (c <= 0.0) continue;
        cost += lc * c * c;
        grad_q_.col(i) -= 2.0 * lc * c * anchor.v;
      }
    }

    grad = Eigen::Map<const Eigen::VectorXd>(
        grad_q_.middleCols(kDegree, m).data(), 3 * m);
    if (cost < best_cost_) {
      best_cost_ = cost;
      best_x_ = x;
    }
    return cost;
  }

  const Eigen::VectorXd& best_x() const { return best_x_; }

 private:
  const BsplineOptimizerConfig& config_;
  const OptimizerLimits& limits_;
  Eigen::Matrix3Xd q_;
  Eigen::Matrix3Xd grad_q_;
  double dt_;
  const std::vector<std::vector<Anchor>>& anchors_;
  double best_cost_ = std::numeric_limits<double>::infinity();
  Eigen::VectorXd best_x_;
};

// Nearest point to x on the polyline.
Eigen::Vector3d NearestOnPolyline(const std::vector<Eigen::Vector3d>& line,
                                  const Eigen::Vector3d& x) {
  Eigen::Vector3d best = line.front();
  double best_d2 = (x - best).squaredNorm();
  for (size_t i = 1; i < line.size(); ++i) {
    const Eigen::Vector3d a = line[i - 1];
    const Eigen::Vector3d ab = line[i] - a;
    const double len2 = ab.squaredNorm();
    const double s =
        len2 > 0.0 ? std::clamp((x - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
    const Eigen::Vector3d c = a + s * ab;
    const double d2 = (x - c).squaredNorm();
    if (d2 < best_d2) {
      best_d2 = d2;
      best = c;
    }
  }
  return best;
}

bool Blocked(const map::OccupancyMap& map, const Eigen::Vector3d& p,
             bool unknown_is_occupied) {
  const map::Index3 cell = map.IndexOf(p);
  if (!map.InBounds(cell) || map.IsInflatedOccupied(cell)) return true;
  return unknown_is_occupied && map.State(cell) == map::CellState::kUnknown;
}

bool BlockedCell(const map::OccupancyMap& map, const map::Index3& cell,
                 bool unknown_is_occupied) {
  if (!map.InBounds(cell) || map.IsInflatedOccupied(cell)) return true;
  return unknown_is_occupied && map.State(cell) == map::CellState::kUnknown;
}

// Whether all cells (`all` true) or any cell (`all` false) meeting the
// axis-aligned box [lo, hi] are blocked.
bool BoxBlocked(const map::OccupancyMap& map, const Eigen::Vector3d& lo,
                const Eigen::Vector3d& hi, bool unknown_is_occupied, bool all) {
  const map::Index3 c0 = map.IndexOf(lo);
  const map::Index3 c1 = map.IndexOf(hi);
  for (int z = c0.z(); z <= c1.z(); ++z) {
    for (int y = c0.y(); y <= c1.y(); ++y) {
      for (int x = c0.x(); x <= c1.x(); ++x) {
        const bool blocked =
            BlockedCell(map, map::Index3(x, y, z), unknown_is_occupied);
        if (blocked != all) return !all;
      }
    }
  }
  return all;
}

}  // namespace

double BsplineOptimizer::UnavoidableCollision(
    const map::OccupancyMap& map, const Eigen::Vector3d& p,
    const Eigen::Vector3d& v, const Eigen::Vector3d& a, double accel_limit_mps2,
    double min_duration_s, bool unknown_is_occupied, double sample_dt_s) {
  if (!(sample_dt_s > 0.0) || !(min_duration_s >= sample_dt_s)) return -1.0;
  const Eigen::Vector3d a_bound =
      a.cwiseAbs().cwiseMax(Eigen::Vector3d::Constant(accel_limit_mps2));
  // Grown by a rounding margin, so that a box edge on a cell border also
  // counts the cell beyond it (conservative both ways).
  const double rounding_m = 1e-9 * map.resolution();
  auto box = [&](double t, Eigen::Vector3d* lo, Eigen::Vector3d* hi) {
    const Eigen::Vector3d c = p + v * t;
    const Eigen::Vector3d h =
        (0.5 * t * t) * a_bound + Eigen::Vector3d::Constant(rounding_m);
    *lo = c - h;
    *hi = c + h;
  };
  Eigen::Vector3d lo, hi;
  box(sample_dt_s, &lo, &hi);
  if (BoxBlocked(map, lo, hi, unknown_is_occupied, /*all=*/false)) {
    return -1.0;  // the leading exemption may still apply
  }
  const int samples =
      static_cast<int>(std::floor(min_duration_s / sample_dt_s));
  for (int k = 2; k <= samples; ++k) {
    const double t = k * sample_dt_s;
    box(t, &lo, &hi);
    if (BoxBlocked(map, lo, hi, unknown_is_occupied, /*all=*/true)) return t;
  }
  return -1.0;
}

double BsplineOptimizer::FirstCollision(const map::OccupancyMap& map,
                                        const Eigen::Matrix3Xd& control_points,
                                        double knot_span_s,
                                        bool unknown_is_occupied,
                                        double sample_dt_s,
                                        std::vector<double>* all_times) {
  if (all_times) all_times->clear();
  const trajectory::UniformBspline spline(control_points, knot_span_s, kDegree);
  const double duration = spline.Duration();
  const int steps =
      std::max(1, static_cast<int>(std::ceil(duration / sample_dt_s)));
  double first = -1.0;
  Eigen::Vector3d a = spline.Position(0.0);
  // A start inside inflation (not in a raw occupied cell) may leave it
  // (OccupancyMap::EscapeFloorM): while the spline stays in that inflation,
  // known (or unknown counting free) and in bounds, crossing no raw
  // occupied cell, it may come no nearer an occupied cell than it has been
  // (the floor rises with every sample, less the rounding allowance, so
  // the session's check from any later point of it agrees).
  //
  // With unknown counting as occupied (conservative), a start in an
  // unknown cell clear of inflation (the vehicle's own cells are often
  // unobserved) may leave the unknown it starts in: while the spline stays
  // in unknown cells clear of inflation and in bounds, crossing no raw
  // occupied cell; out of it, unknown and inflation are blocked again (as
  // before the inflation escape's review fix, 8fba0be, which dropped it).
  enum class Lead { kNone, kInflation, kUnknown };
  Lead lead = Lead::kNone;
  if (map.IsInflatedOccupied(a)) {
    if (map.State(a) != map::CellState::kOccupied) lead = Lead::kInflation;
  } else if (unknown_is_occupied && map.State(a) == map::CellState::kUnknown) {
    lead = Lead::kUnknown;
  }
  double lead_floor = lead == Lead::kInflation ? map.EscapeFloorM(a) : 0.0;
  // Whether the cell of `a` is blocked, when known. A step that starts and
  // ends in one cell visits only that cell (TraverseSegment walks the cells
  // from a's to b's), so it hits exactly when that cell is blocked: known
  // after a step that ended there free, or after a one-cell step there.
  // Such steps are not traversed again (slow splines take many samples per
  // cell); the result is the same as traversing every step.
  map::Index3 cell_a = map.IndexOf(a);
  // Whether cell_a is known to be blocked (known) and is (blocked); two
  // bools rather than an optional<bool>, which GCC 12 warns about.
  bool cell_a_known = false, cell_a_blocked = false;
  for (int k = 1; k <= steps; ++k) {
    const double t = std::min(duration, k * sample_dt_s);
    const Eigen::Vector3d b = spline.Position(t);
    const map::Index3 cell_b = map.IndexOf(b);
    if (lead != Lead::kNone) {
      // Both stay only in bounds; the inflation stretch, in conservative
      // mode, only in known cells.
      const bool unknown_b = map.State(cell_b) == map::CellState::kUnknown;
      bool stays;
      if (lead == Lead::kUnknown) {
        stays =
            map.InBounds(cell_b) && unknown_b &&
            !map.IsInflatedOccupied(cell_b) &&
            !map.TraverseSegment(a, b, map::OccupancyMap::kRaw).first_occupied;
      } else {
        stays = map.InBounds(cell_b) && !(unknown_is_occupied && unknown_b) &&
                map.StepEscape(a, b, &lead_floor) ==
                    map::OccupancyMap::EscapeStep::kStays;
      }
      if (stays) {
        a = b;
        cell_a = cell_b;
        continue;
      }
      lead = Lead::kNone;
      if (!Blocked(map, b, unknown_is_occupied)) {
        a = b;
        cell_a = cell_b;
        cell_a_known = true;
        cell_a_blocked = false;
        continue;  // this step leaves what the start lies in
      }
    }
    const bool one_cell = cell_a == cell_b;
    bool hit;
    if (one_cell && cell_a_known) {
      hit = cell_a_blocked;
    } else {
      const map::SegmentTraversal tr =
          map.TraverseSegment(a, b, map::OccupancyMap::kInflated);
      // Leaving the map bounds (the flyable volume) counts as a collision.
      hit = tr.first_occupied.has_value() ||
            (unknown_is_occupied && tr.first_unknown.has_value()) ||
            !map.InBounds(cell_b);
      cell_a_known = !hit || one_cell;
      cell_a_blocked = hit;
    }
    if (hit) {
      if (first < 0.0) first = t;
      if (!all_times) return first;
      all_times->push_back(t);
    }
    a = b;
    cell_a = cell_b;
  }
  return first;
}

OptimizeResult BsplineOptimizer::Optimize(
    const map::OccupancyMap& map,
    const std::vector<Eigen::Vector3d>& guide_world,
    Eigen::Matrix3Xd control_points, double knot_span_s,
    const OptimizerLimits& limits) const {
  OptimizeResult result;
  const int n = static_cast<int>(control_points.cols());
  const int m = n - 2 * kDegree;
  const double sample_dt = limits.collision_sample_dt_s;
  std::vector<std::vector<Anchor>> anchors(n);

  LBFGSpp::LBFGSParam<double> param;
  param.epsilon_rel = config_.gradient_tolerance;
  param.epsilon = 1e-8;
  // Stop when the cost improved by less than relative_cost_tolerance over
  // the last 3 iterations.
  param.past = 3;
  param.delta = config_.relative_cost_tolerance;
  param.max_iterations = config_.max_iterations;
  param.linesearch = LBFGSpp::LBFGS_LINESEARCH_BACKTRACKING_STRONG_WOLFE;
  LBFGSpp::LBFGSSolver<double, LBFGSpp::LineSearchNocedalWright> solver(param);

  std::vector<double> hits;
  for (int round = 0; round < std::max(1, config_.max_rebound_rounds);
       ++round) {
    if (m > 0) {
      Objective objective(config_, limits, control_points, knot_span_s,
                          anchors);
      Eigen::VectorXd x = Eigen::Map<const Eigen::VectorXd>(
          control_points.middleCols(kDegree, m).data(), 3 * m);
      double fx = 0.0;
      try {
        result.iterations += solver.minimize(objective, x, fx);
      } catch (const std::exception&) {
        // Line search could not progress: keep the best point evaluated.
      }
      if (objective.best_x().size() == x.size()) x = objective.best_x();
      control_points.middleCols(kDegree, m) =
          Eigen::Map<const Eigen::Matrix3Xd>(x.data(), 3, m);
    }
    result.rounds = round + 1;
    FirstCollision(map, control_points, knot_span_s, limits.unknown_is_occupied,
                   sample_dt, &hits);
    if (hits.empty()) {
      result.collision_free = true;
      break;
    }
    if (m <= 0) break;
    // Rebound: one anchor per affected free control point and round.
    const trajectory::UniformBspline spline(control_points, knot_span_s,
                                            kDegree);
    std::vector<bool> anchored(n, false);
    for (double t : hits) {
      const int span = std::clamp(static_cast<int>(std::floor(t / knot_span_s)),
                                  0, n - kDegree - 1);
      // Nothing to anchor when every free point of the span has its pair
      // for this round: skip the surface search.
      bool any_open = false;
      for (int i = std::max(span, kDegree);
           i <= std::min(span + kDegree, n - kDegree - 1); ++i) {
        any_open = any_open || !anchored[i];
      }
      if (!any_open) continue;
      const Eigen::Vector3d x = spline.Position(t);
      const Eigen::Vector3d g = NearestOnPolyline(guide_world, x);
      const Eigen::Vector3d dir = g - x;
      const double len = dir.norm();
      if (len < 1e-9) continue;
      const Eigen::Vector3d v = dir / len;
      // Surface: where the ray from x toward the guide leaves the obstacle.
      const double step = 0.25 * map.resolution();
      Eigen::Vector3d p = g;
      for (double s = 0.0; s <= len; s += step) {
        const Eigen::Vector3d y = x + s * v;
        if (!Blocked(map, y, limits.unknown_is_occupied)) {
          p = y;
          break;
        }
      }
      for (int i = span; i <= span + kDegree; ++i) {
        if (i < kDegree || i >= n - kDegree || anchored[i]) continue;
        anchored[i] = true;
        anchors[i].push_back({p, v});
        ++result.anchor_pairs;
      }
    }
  }
  result.control_points = std::move(control_points);
  return result;
}

}  // namespace blindspot::initial
