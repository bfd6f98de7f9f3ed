"""sample_trajectory() on hand-made trajectories with analytic values (no
server needed; the generated stubs are)."""

import math
import random

import pytest

from blindspot.v1 import types_pb2
from blindspot_client import (bspline_derivative, polynomial_derivative,
                              sample_trajectory)

TOL = 1e-12


def bspline_traj(ctrl, dt, degree, duration=None, start_stamp=0.0):
    n = len(ctrl)
    traj = types_pb2.Trajectory(
        trajectory_id=1, start_stamp_s=start_stamp,
        duration_s=(n - degree) * dt if duration is None else duration)
    seg = traj.segments.add(start_s=0.0)
    seg.bspline.degree = degree
    seg.bspline.knot_span_s = dt
    for q in ctrl:
        seg.bspline.control_points_xyz_m.extend(q)
    return traj


def assert_vec(actual, expected, tol=TOL):
    assert len(actual) == 3
    for a, e in zip(actual, expected):
        assert a == pytest.approx(e, abs=tol, rel=tol), (actual, expected)


def cox_de_boor_basis(i, p, knots, t):
    """N_{i,p}(t) by the Cox-de Boor recursion (half-open spans)."""
    if p == 0:
        return 1.0 if knots[i] <= t < knots[i + 1] else 0.0
    left = right = 0.0
    d1 = knots[i + p] - knots[i]
    d2 = knots[i + p + 1] - knots[i + 1]
    if d1 > 0:
        left = (t - knots[i]) / d1 * cox_de_boor_basis(i, p - 1, knots, t)
    if d2 > 0:
        right = ((knots[i + p + 1] - t) / d2 *
                 cox_de_boor_basis(i + 1, p - 1, knots, t))
    return left + right


def elementary_symmetric(values, m):
    e = [1.0] + [0.0] * m
    for v in values:
        for k in range(m, 0, -1):
            e[k] += e[k - 1] * v
    return e[m]


# ----------------------------------------------------------- B-splines

def test_degree1_is_linear_interpolation():
    ctrl = [(0.0, 0.0, 0.0), (1.0, 2.0, 0.5), (3.0, 2.0, -1.0), (3.0, 5.0, 0.0)]
    dt = 0.5
    traj = bspline_traj(ctrl, dt, 1)
    assert traj.duration_s == pytest.approx(1.5)
    # At the knots the curve passes through the control points.
    for i, q in enumerate(ctrl):
        assert_vec(sample_trajectory(traj, i * dt).position, q)
    # In between: linear interpolation, velocity the slope of the span.
    for span in range(3):
        a, b = ctrl[span], ctrl[span + 1]
        for u in (0.1, 0.25, 0.5, 0.9):
            s = sample_trajectory(traj, (span + u) * dt)
            assert_vec(s.position, [a[k] + u * (b[k] - a[k]) for k in range(3)])
            assert_vec(s.velocity, [(b[k] - a[k]) / dt for k in range(3)])
            assert_vec(s.acceleration, (0.0, 0.0, 0.0))
    # At an inner knot the velocity is the later span's.
    s = sample_trajectory(traj, 1 * dt)
    assert_vec(s.velocity, [(ctrl[2][k] - ctrl[1][k]) / dt for k in range(3)])


def test_cubic_collinear_equally_spaced_moves_at_constant_speed():
    a = (1.0, -2.0, 0.5)
    b = (0.3, 0.1, -0.05)  # control point spacing
    dt = 0.2
    ctrl = [tuple(a[k] + i * b[k] for k in range(3)) for i in range(8)]
    traj = bspline_traj(ctrl, dt, 3)
    assert traj.duration_s == pytest.approx(5 * dt)
    for t in [0.0, 0.05, 0.2, 0.37, 0.6, 0.81, 1.0]:
        s = sample_trajectory(traj, t)
        # Greville abscissa of Q_i is (i - 1) dt: C(t) = a + b (t/dt + 1).
        assert_vec(s.position, [a[k] + b[k] * (t / dt + 1.0) for k in range(3)])
        assert_vec(s.velocity, [b[k] / dt for k in range(3)])
        assert_vec(s.acceleration, (0.0, 0.0, 0.0))
    # Starts near, not at, Q_0 (no clamping).
    assert_vec(sample_trajectory(traj, 0.0).position, ctrl[1])


@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5, 7])
def test_reproduces_polynomials_of_its_degree(degree):
    """Control points from the blossom of f(s) = sum_m c_m s^m (s = t/dt):
    Q_i = f's blossom at the knots (i+1-p .. i); the spline is then f
    exactly, with f' / dt and f'' / dt^2 as derivatives."""
    rng = random.Random(degree)
    dt = 0.3
    n = degree + 4
    coeffs = [[rng.uniform(-1, 1) for _ in range(degree + 1)] for _ in range(3)]

    def blossom(c, args):
        return sum(c[m] * elementary_symmetric(args, m) / math.comb(degree, m)
                   for m in range(degree + 1))

    ctrl = []
    for i in range(n):
        args = [float(i + 1 - degree + j) for j in range(degree)]
        ctrl.append(tuple(blossom(coeffs[k], args) for k in range(3)))
    traj = bspline_traj(ctrl, dt, degree)

    def f(c, s, d):
        return sum(c[m] * math.perm(m, d) * s ** (m - d)
                   for m in range(d, degree + 1)) / dt ** d

    duration = (n - degree) * dt
    for j in range(0, 41):
        t = duration * j / 40.0
        s = t / dt
        sample = sample_trajectory(traj, t)
        assert_vec(sample.position, [f(coeffs[k], s, 0) for k in range(3)], 1e-9)
        assert_vec(sample.velocity, [f(coeffs[k], s, 1) for k in range(3)], 1e-9)
        if degree >= 2:
            assert_vec(sample.acceleration,
                       [f(coeffs[k], s, 2) for k in range(3)], 1e-8)


@pytest.mark.parametrize("degree", [2, 3, 5])
def test_de_boor_matches_cox_de_boor_basis(degree):
    rng = random.Random(10 + degree)
    dt = 0.17
    n = degree + 6
    ctrl = [tuple(rng.uniform(-3, 3) for _ in range(3)) for _ in range(n)]
    knots = [(k - degree) * dt for k in range(n + degree + 1)]
    seg = bspline_traj(ctrl, dt, degree).segments[0].bspline
    duration = (n - degree) * dt
    for j in range(57):
        t = duration * j / 57.0  # below the end: half-open spans apply
        expected = [0.0, 0.0, 0.0]
        for i in range(n):
            w = cox_de_boor_basis(i, degree, knots, t)
            for k in range(3):
                expected[k] += w * ctrl[i][k]
        assert_vec(bspline_derivative(seg, t, 0), expected, 1e-12)
    # Partition of unity: equal control points give a constant at rest.
    const = bspline_traj([(1.5, -2.0, 0.25)] * n, dt, degree)
    s = sample_trajectory(const, 0.3)
    assert_vec(s.position, (1.5, -2.0, 0.25))
    assert_vec(s.velocity, (0.0, 0.0, 0.0))


def test_bspline_derivative_beyond_degree_is_zero_and_time_clamped():
    ctrl = [(0, 0, 0), (1, 0, 0), (2, 1, 0), (4, 1, 1)]
    seg = bspline_traj(ctrl, 0.5, 2).segments[0].bspline
    assert bspline_derivative(seg, 0.3, 3) == (0.0, 0.0, 0.0)
    assert bspline_derivative(seg, -1.0, 0) == bspline_derivative(seg, 0.0, 0)
    assert bspline_derivative(seg, 9.0, 1) == bspline_derivative(seg, 1.0, 1)


@pytest.mark.parametrize("degree,ctrl_count,dt", [
    (0, 3, 0.1), (3, 3, 0.1), (2, 4, 0.0), (2, 4, -1.0)])
def test_malformed_bspline_raises(degree, ctrl_count, dt):
    ctrl = [(float(i), 0.0, 0.0) for i in range(ctrl_count)]
    traj = bspline_traj(ctrl, dt, degree, duration=0.1)
    with pytest.raises(ValueError):
        sample_trajectory(traj, 0.05)


def test_control_points_not_multiple_of_three_raises():
    traj = bspline_traj([(0, 0, 0), (1, 1, 1)], 0.1, 1)
    traj.segments[0].bspline.control_points_xyz_m.append(5.0)
    with pytest.raises(ValueError):
        sample_trajectory(traj, 0.05)


# ----------------------------------------------------------- polynomials

def poly_traj(cx, cy, cz, duration, start=0.0):
    traj = types_pb2.Trajectory(duration_s=duration)
    seg = traj.segments.add(start_s=start)
    seg.polynomial.duration_s = duration
    seg.polynomial.coefficients_x.extend(cx)
    seg.polynomial.coefficients_y.extend(cy)
    seg.polynomial.coefficients_z.extend(cz)
    return traj


def test_polynomial_values_and_derivatives():
    cx = [1.0, 2.0, 0.5, 0, 0, 0, 0, 0.01]  # 1 + 2t + 0.5t^2 + 0.01 t^7
    cy = [0.0, 0.0, 0.0, 1.0, 0, 0, 0, 0]   # t^3
    cz = [2.0, 0, 0, 0, 0, 0, 0, 0]         # 2
    traj = poly_traj(cx, cy, cz, 1.5)
    for t in (0.0, 0.4, 1.0, 1.5):
        s = sample_trajectory(traj, t)
        assert_vec(s.position, (1 + 2 * t + 0.5 * t * t + 0.01 * t ** 7,
                                t ** 3, 2.0))
        assert_vec(s.velocity, (2 + t + 0.07 * t ** 6, 3 * t * t, 0.0))
        assert_vec(s.acceleration, (1 + 0.42 * t ** 5, 6 * t, 0.0))
    seg = traj.segments[0].polynomial
    assert_vec(polynomial_derivative(seg, 0.5, 3), (0.01 * 210 * 0.5 ** 4, 6.0, 0.0))
    # Clamped to the segment's own domain.
    assert polynomial_derivative(seg, 2.0, 0) == polynomial_derivative(seg, 1.5, 0)


# ----------------------------------------------------------- piecewise

def test_piecewise_selects_segment_and_holds_after_end():
    # Segment 0: degree-1 spline from (0,0,0) to (1,0,0) over [0, 1].
    # Segment 1 from t = 1: polynomial x = 1 + t', y = t'^2, duration 2.
    traj = bspline_traj([(0, 0, 0), (1, 0, 0)], 1.0, 1, duration=2.5)
    seg = traj.segments.add(start_s=1.0)
    seg.polynomial.duration_s = 2.0
    seg.polynomial.coefficients_x.extend([1, 1, 0, 0, 0, 0, 0, 0])
    seg.polynomial.coefficients_y.extend([0, 0, 1, 0, 0, 0, 0, 0])
    seg.polynomial.coefficients_z.extend([0] * 8)

    assert_vec(sample_trajectory(traj, 0.5).position, (0.5, 0, 0))
    assert_vec(sample_trajectory(traj, 0.5).velocity, (1, 0, 0))
    # At the join: the later segment (acceleration of the polynomial).
    s = sample_trajectory(traj, 1.0)
    assert_vec(s.position, (1, 0, 0))
    assert_vec(s.acceleration, (0, 2, 0))
    s = sample_trajectory(traj, 2.0)  # t' = 1
    assert_vec(s.position, (2, 1, 0))
    assert_vec(s.velocity, (1, 2, 0))
    # At duration_s (inside the last segment): evaluated there.
    s = sample_trajectory(traj, 2.5)  # t' = 1.5
    assert_vec(s.position, (2.5, 2.25, 0))
    assert_vec(s.velocity, (1, 3, 0))
    # After it: the end position at rest.
    s = sample_trajectory(traj, 7.0)
    assert s.t_s == 7.0
    assert_vec(s.position, (2.5, 2.25, 0))
    assert_vec(s.velocity, (0, 0, 0))
    assert_vec(s.acceleration, (0, 0, 0))
    # Before 0: clamped to the start.
    assert_vec(sample_trajectory(traj, -1.0).position, (0, 0, 0))


def test_empty_trajectory_raises():
    with pytest.raises(ValueError):
        sample_trajectory(types_pb2.Trajectory(duration_s=1.0), 0.5)
    traj = types_pb2.Trajectory(duration_s=1.0)
    traj.segments.add(start_s=0.0)  # neither kind set
    with pytest.raises(ValueError):
        sample_trajectory(traj, 0.5)
