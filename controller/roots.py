"""Scalar root finding and bounded minimization for the touchdown-angle search, on plain
floats, so the controller FMU needs nothing beyond the standard library.

`brent_root`: Brent's method (inverse quadratic interpolation, secant and bisection, R. P.
Brent, Algorithms for Minimization without Derivatives, 1973, ch. 4, "zero"), for a bracket
with a sign change. `brent_minimize`: Brent's bounded minimization (golden section with
parabolic steps, ch. 5, "localmin"). Tested against scipy.optimize.brentq and
minimize_scalar(method="bounded") in tests/kernels/test_roots.py.
"""
from __future__ import annotations

import math

EPS = 2.220446049250313e-16


class RootError(ValueError):
    pass


def brent_root(f, a: float, b: float, xtol: float = 1e-12, rtol: float = 4 * EPS, maxiter: int = 200) -> float:
    """A root of f in [a, b], where f(a) and f(b) differ in sign (or one is zero), to within
    xtol + rtol |x|."""
    fa, fb = f(a), f(b)
    if fa == 0.0:
        return a
    if fb == 0.0:
        return b
    if (fa > 0) == (fb > 0):
        raise RootError("f(a) = %r and f(b) = %r have the same sign" % (fa, fb))
    c, fc = a, fa
    d = e = b - a
    for _ in range(maxiter):
        if (fb > 0) == (fc > 0):          # keep the root between b and c
            c, fc = a, fa
            d = e = b - a
        if abs(fc) < abs(fb):             # b is the best estimate
            a, fa = b, fb
            b, fb = c, fc
            c, fc = a, fa
        tol = 2.0 * EPS * abs(b) + 0.5 * (xtol + rtol * abs(b))
        m = 0.5 * (c - b)
        if abs(m) <= tol or fb == 0.0:
            return b
        if abs(e) >= tol and abs(fa) > abs(fb):
            s = fb / fa
            if a == c:                    # secant
                p, q = 2.0 * m * s, 1.0 - s
            else:                         # inverse quadratic interpolation
                q, r = fa / fc, fb / fc
                p = s * (2.0 * m * q * (q - r) - (b - a) * (r - 1.0))
                q = (q - 1.0) * (r - 1.0) * (s - 1.0)
            if p > 0:
                q = -q
            else:
                p = -p
            if 2.0 * p < min(3.0 * m * q - abs(tol * q), abs(e * q)):
                e, d = d, p / q           # accept the interpolation
            else:
                d = e = m                 # bisection
        else:
            d = e = m
        a, fa = b, fb
        b += d if abs(d) > tol else (tol if m > 0 else -tol)
        fb = f(b)
    raise RootError("no convergence in %d iterations" % maxiter)


def brent_minimize(f, lo: float, hi: float, xatol: float = 1e-10, maxiter: int = 500) -> float:
    """The minimizer of f on [lo, hi] (a local one if f is not unimodal), to within about
    xatol."""
    golden = 0.5 * (3.0 - math.sqrt(5.0))
    a, b = lo, hi
    x = w = v = a + golden * (b - a)
    fx = fw = fv = f(x)
    d = e = 0.0
    for _ in range(maxiter):
        mid = 0.5 * (a + b)
        tol1 = math.sqrt(EPS) * abs(x) + xatol / 3.0
        tol2 = 2.0 * tol1
        if abs(x - mid) <= tol2 - 0.5 * (b - a):
            return x
        parabolic = False
        if abs(e) > tol1:                 # try a parabola through x, w, v
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            p = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0:
                p = -p
            q = abs(q)
            if abs(p) < abs(0.5 * q * e) and q * (a - x) < p < q * (b - x):
                e, d = d, p / q
                u = x + d
                if u - a < tol2 or b - u < tol2:
                    d = tol1 if mid >= x else -tol1
                parabolic = True
        if not parabolic:                 # golden section into the larger part
            e = (b - x) if x < mid else (a - x)
            d = golden * e
        u = x + (d if abs(d) >= tol1 else (tol1 if d > 0 else -tol1))
        fu = f(u)
        if fu <= fx:
            if u < x:
                b = x
            else:
                a = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
    return x
