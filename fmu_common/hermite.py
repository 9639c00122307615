"""The cubic Hermite curve between two samples, for kernels that look between their samples.

On s in [0, 1] the curve through (y0, slope m0) and (y1, slope m1), slopes per unit s (a rate
times the interval: m = h dy/dt):
    y(s) = (2 s^3 - 3 s^2 + 1) y0 + (s^3 - 2 s^2 + s) m0 + (-2 s^3 + 3 s^2) y1 + (s^3 - s^2) m1.
The terrain locates a maximum compression and integrates its damping along it; the controller
finds the body's lowest point in stance on it.
"""
from __future__ import annotations

import math


def value(s: float, y0: float, m0: float, y1: float, m1: float) -> float:
    """y(s)."""
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * m1


def slope(s: float, y0: float, m0: float, y1: float, m1: float) -> float:
    """dy/ds at s (divide by the interval for the rate)."""
    s2 = s * s
    return (6 * s2 - 6 * s) * y0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * y1 + (3 * s2 - 2 * s) * m1


def stationary_points(y0: float, m0: float, y1: float, m1: float) -> list:
    """The roots of dy/ds = qa s^2 + qb s + qc, anywhere on the line (the caller keeps those
    in its interval): none, one (a degenerate quadratic) or two. In the form without
    cancellation, q = -(qb + sign(qb) sqrt(disc)) / 2, roots q / qa and qc / q: a curve that is
    nearly a parabola (qa a rounding error: a body in free flight) keeps its one root to the
    last digits."""
    qa = 6.0 * y0 + 3.0 * m0 - 6.0 * y1 + 3.0 * m1
    qb = -6.0 * y0 - 4.0 * m0 + 6.0 * y1 - 2.0 * m1
    qc = m0
    if qa == 0.0:
        return [-qc / qb] if qb != 0.0 else []
    disc = qb * qb - 4.0 * qa * qc
    if disc < 0.0:
        return []
    q = -0.5 * (qb + math.copysign(math.sqrt(disc), qb))
    return [q / qa, qc / q] if q != 0.0 else [0.0, 0.0]


def first_stationary_point(y0: float, m0: float, y1: float, m1: float) -> float | None:
    """The first s in [0, 1] where the curve is stationary (a peak or a bottom between the two
    samples), or None."""
    inside = [s for s in stationary_points(y0, m0, y1, m1) if 0.0 <= s <= 1.0]
    return min(inside) if inside else None
