"""Evaluation of a blindspot.v1.Trajectory on the client side.

The server sends trajectories as segments (types.proto): uniform B-splines
and 7th-order polynomials on one local time axis. sample_trajectory()
evaluates position, velocity and acceleration at a local time so that a
client can fly exactly what the server sends, without the server's samples.

Conventions, as in types.proto and core/trajectory:
  - B-spline of degree p >= 1, n >= p + 1 control points Q_i, knot span dt:
    knots u_k = (k - p) dt for k = 0 .. n + p, defined on [0, (n - p) dt];
    evaluated with de Boor's algorithm (any degree). Its derivative is the
    B-spline of degree p - 1 with control points (Q_{i+1} - Q_i) / dt.
  - Polynomial: p(t) = sum_k c_k t^k per axis on [0, duration_s].
  - A segment is flown from its start_s until the next one's start_s; at a
    join the later segment applies. Local segment time is clamped to the
    segment's own domain.
  - Trajectory time t is clamped below at 0; for 0 <= t <= duration_s the
    segments are evaluated; after duration_s the vehicle holds the end
    position at rest (velocity and acceleration zero).

Pure Python (no numpy); works on the generated message classes or on any
object with the same attribute names.
"""

import bisect
import collections
import math

__all__ = [
    "Sample",
    "sample_trajectory",
    "bspline_derivative",
    "polynomial_derivative",
]

# t_s: local time; position, velocity, acceleration: (x, y, z) tuples.
Sample = collections.namedtuple(
    "Sample", ["t_s", "position", "velocity", "acceleration"])

_ZERO = (0.0, 0.0, 0.0)


def _triples(flat, field):
    flat = list(flat)
    if len(flat) % 3 != 0:
        raise ValueError("%s: length %d is not a multiple of 3" %
                         (field, len(flat)))
    return [(float(flat[i]), float(flat[i + 1]), float(flat[i + 2]))
            for i in range(0, len(flat), 3)]


def _de_boor(ctrl, degree, dt, t):
    """Point of the uniform B-spline (knots u_k = (k - degree) dt) at t.

    ctrl: list of (x, y, z); len(ctrl) >= degree + 1; degree >= 0. t is
    clamped to the domain [0, (len(ctrl) - degree) dt]; t at the end falls
    in the last span (as core/trajectory/uniform_bspline.cc does).
    """
    n = len(ctrl)
    p = degree
    num_spans = n - p
    x = min(max(t / dt, 0.0), float(num_spans))
    span = min(int(math.floor(x)), num_spans - 1)  # 0 .. num_spans - 1
    tc = min(max(t, 0.0), num_spans * dt)  # the clamped time
    s = span + p  # knot interval [u_s, u_{s+1}), p <= s <= n - 1

    def knot(k):
        return (k - p) * dt

    d = [list(ctrl[j + s - p]) for j in range(p + 1)]
    for r in range(1, p + 1):
        for j in range(p, r - 1, -1):
            i = j + s - p
            denom = knot(i + p + 1 - r) - knot(i)
            alpha = (tc - knot(i)) / denom
            a0 = 1.0 - alpha
            dj, dj1 = d[j], d[j - 1]
            d[j] = [a0 * dj1[0] + alpha * dj[0],
                    a0 * dj1[1] + alpha * dj[1],
                    a0 * dj1[2] + alpha * dj[2]]
    return (d[p][0], d[p][1], d[p][2])


def bspline_derivative(segment, t, k=0):
    """k-th derivative of a v1.BsplineSegment at segment-local time t."""
    p = int(segment.degree)
    dt = float(segment.knot_span_s)
    ctrl = _triples(segment.control_points_xyz_m, "control_points_xyz_m")
    if p < 1:
        raise ValueError("bspline degree must be >= 1, got %d" % p)
    if not (dt > 0.0) or not math.isfinite(dt):
        raise ValueError("bspline knot_span_s must be finite and > 0")
    if len(ctrl) < p + 1:
        raise ValueError("bspline of degree %d needs >= %d control points, "
                         "got %d" % (p, p + 1, len(ctrl)))
    if k < 0:
        raise ValueError("derivative order must be >= 0")
    if k > p:
        return _ZERO
    if math.isnan(t):
        return (math.nan,) * 3
    # The derivative spline: degree p - k, control points differenced k times.
    for _ in range(k):
        ctrl = [((b[0] - a[0]) / dt, (b[1] - a[1]) / dt, (b[2] - a[2]) / dt)
                for a, b in zip(ctrl[:-1], ctrl[1:])]
    # Its domain is [0, (n - k - (p - k)) dt] = [0, (n - p) dt], unchanged.
    return _de_boor(ctrl, p - k, dt, t)


def _poly_axis(coefficients, t, k):
    acc = 0.0
    for m in range(len(coefficients) - 1, k - 1, -1):
        factor = 1.0
        for j in range(k):
            factor *= (m - j)
        acc = acc * t + coefficients[m] * factor
    return acc


def polynomial_derivative(segment, t, k=0):
    """k-th derivative of a v1.PolynomialSegment at segment-local time t."""
    duration = float(segment.duration_s)
    if not (duration >= 0.0):
        raise ValueError("polynomial duration_s must be >= 0")
    if k < 0:
        raise ValueError("derivative order must be >= 0")
    if math.isnan(t):
        return (math.nan,) * 3
    tc = min(max(t, 0.0), duration)
    return (_poly_axis(list(segment.coefficients_x), tc, k),
            _poly_axis(list(segment.coefficients_y), tc, k),
            _poly_axis(list(segment.coefficients_z), tc, k))


def _segment_kind(seg):
    which = None
    if hasattr(seg, "WhichOneof"):
        which = seg.WhichOneof("kind")
    else:  # duck-typed: whichever attribute is set
        if getattr(seg, "bspline", None) is not None:
            which = "bspline"
        elif getattr(seg, "polynomial", None) is not None:
            which = "polynomial"
    if which == "bspline":
        return bspline_derivative, seg.bspline
    if which == "polynomial":
        return polynomial_derivative, seg.polynomial
    raise ValueError("trajectory segment has neither bspline nor polynomial")


def sample_trajectory(traj, t):
    """Position, velocity and acceleration of a v1.Trajectory at local time t.

    Returns a Sample(t_s, position, velocity, acceleration) of (x, y, z)
    tuples. Raises ValueError for a trajectory without segments or with a
    malformed segment.
    """
    segments = list(traj.segments)
    if not segments:
        raise ValueError("trajectory has no segments")
    t = float(t)
    duration = float(traj.duration_s)
    if math.isnan(t):
        nan3 = (math.nan,) * 3
        return Sample(t, nan3, nan3, nan3)
    hold = t > duration
    tc = min(max(t, 0.0), duration)
    starts = [float(s.start_s) for s in segments]
    # The last segment whose start is <= tc (at a join: the later one).
    i = max(0, bisect.bisect_right(starts, tc) - 1)
    evaluate, seg = _segment_kind(segments[i])
    local = tc - starts[i]
    position = evaluate(seg, local, 0)
    if hold:
        return Sample(t, position, _ZERO, _ZERO)
    return Sample(t, position, evaluate(seg, local, 1), evaluate(seg, local, 2))
