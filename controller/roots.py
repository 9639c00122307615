"""Brent's root finder and bounded minimizer in plain Python, so that the controller FMU needs
nothing beyond the standard library (and does not pay scipy.optimize's half second of start-up).

`brentq` follows scipy's brentq (scipy/optimize/Zeros/brentq.c, BSD licence: R. P. Brent's
method, inverse quadratic interpolation with bisection safeguards) operation for operation, so
it returns the same root after the same function calls (tested against scipy.optimize.brentq).
`brent_minimize`: Brent's bounded minimization (golden section with parabolic steps, R. P.
Brent, Algorithms for Minimization without Derivatives, 1973, ch. 5, "localmin"), tested against
scipy.optimize.minimize_scalar(method="bounded").
"""
from __future__ import annotations

import math

EPS = 2.220446049250313e-16
RTOL_MIN = 4 * EPS
"""The smallest rtol scipy admits (four machine epsilons)."""


def _div(a, b):
    """a / b with IEEE semantics for b == 0 (as the C original computes it)."""
    try:
        return a / b
    except ZeroDivisionError:
        if a == 0.0 or a != a:
            return math.nan
        return math.copysign(math.inf, a) * math.copysign(1.0, b)


def brentq(f, xa: float, xb: float, xtol: float = 2e-12, rtol: float = RTOL_MIN, maxiter: int = 100,
           fa: float | None = None, fb: float | None = None) -> float:
    """A root of f in [xa, xb] (f(xa), f(xb) of opposite signs) to within xtol + rtol |x|, as
    scipy.optimize.brentq(f, xa, xb, xtol, rtol, maxiter) finds it. `fa`, `fb`: f(xa) and f(xb)
    if the caller has them already (they are not evaluated again). ValueError when f is NaN or
    has the same sign at both ends; RuntimeError after maxiter iterations."""
    xpre, xcur = xa, xb
    xblk = fblk = spre = scur = 0.0
    fpre = f(xpre) if fa is None else fa
    if fpre != fpre:
        raise ValueError("brentq: f(%r) is NaN" % (xpre,))
    fcur = f(xcur) if fb is None else fb
    if fcur != fcur:
        raise ValueError("brentq: f(%r) is NaN" % (xcur,))
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    if (math.copysign(1.0, fpre) < 0) == (math.copysign(1.0, fcur) < 0):
        raise ValueError("brentq: f(a) and f(b) must have different signs")
    for _ in range(maxiter):
        if fpre != 0 and fcur != 0 and (math.copysign(1.0, fpre) < 0) != (math.copysign(1.0, fcur) < 0):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:
                stry = _div(-fcur * (xcur - xpre), fcur - fpre)
            else:
                dpre = _div(fpre - fcur, xpre - xcur)
                dblk = _div(fblk - fcur, xblk - xcur)
                stry = _div(-fcur * (fblk * dblk - fpre * dpre), dblk * dpre * (fblk - fpre))
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):
                spre, scur = scur, stry
            else:
                spre = scur = sbis
        else:
            spre = scur = sbis
        xpre, fpre = xcur, fcur
        if abs(scur) > delta:
            xcur += scur
        else:
            xcur += delta if sbis > 0 else -delta
        fcur = f(xcur)
        if fcur != fcur:
            raise ValueError("brentq: f(%r) is NaN" % (xcur,))
    raise RuntimeError("brentq: no convergence after %d iterations" % maxiter)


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
        if abs(e) > tol1 and math.isfinite(fx + fw + fv):   # try a parabola through x, w, v (none
            # through an infinite value: it would be NaN, and refused below, with numpy's warning)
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
