"""The controller's nominal model (paper Section II) and its apex-return prediction.

Nominal model: body of mass M on a massless springy leg (stiffness k_model, damping b_model,
free length L) whose foot, once down, is a revolute joint on rigid ground at y = 0 (no foot
mass, no penetration). In stance the hip applies a constant torque tau_s; the body obeys
eqs. (11)-(12) with the foot fixed. The foot leaves when the vertical ground reaction of the
massless foot, F_s cos(gamma) - tau sin(gamma) / l, falls to zero. Flight is ballistic.

predict_apex chains: ballistic flight from a liftoff state to touchdown at angle gamma_td
(body at height L cos(gamma_td)), the stance, and the ballistic flight to the next apex.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from . import ckernel


@dataclass(frozen=True)
class NominalModel:
    """M (kg), L (m), k (N/m), b (N s/m), g (m/s^2) of the nominal stance model."""

    M: float
    L: float
    k: float
    b: float
    g: float


@dataclass(frozen=True)
class BodyState:
    """Body height y (m) and velocity (vx, vy) (m/s)."""

    y: float
    vx: float
    vy: float


@dataclass(frozen=True)
class Prediction:
    """What the nominal model predicts for one gait.

    ok: a touchdown at gamma_td is reachable and the stance ends in a liftoff.
    apex_height (m), apex_vx (m/s): the apex after this stance.
    stance_time (s), l_dot_sq (integral of l_dot^2 over the stance, m^2/s),
    gamma_lo (rad): leg angle at liftoff; liftoff: the body state at liftoff.
    """

    ok: bool
    apex_height: float
    apex_vx: float
    stance_time: float = math.nan
    l_dot_sq: float = math.nan
    gamma_lo: float = math.nan
    liftoff: BodyState | None = None


def _accel(px, py, vx, vy, tau, m: NominalModel):
    """Body acceleration (m/s^2) in stance and l_dot^2 (m^2/s^2), body at (px, py) from the pivot."""
    l = math.sqrt(px * px + py * py)
    sg, cg = -px / l, py / l
    l_dot = (px * vx + py * vy) / l
    F_s = m.k * (m.L - l) - m.b * l_dot
    return (-F_s * sg - tau * cg / l) / m.M, (F_s * cg - tau * sg / l) / m.M - m.g, l_dot * l_dot


def stance_rhs(t, s, tau, m: NominalModel):
    """Body relative to the foot pivot: s = (px, py, vx, vy, integral of l_dot^2)."""
    px, py, vx, vy, _ = s
    ax, ay, q = _accel(px, py, vx, vy, tau, m)
    return [vx, vy, ax, ay, q]


def ground_reaction(s, tau, m: NominalModel) -> float:
    """Vertical force the rigid ground exerts on the massless foot, N."""
    px, py, vx, vy, _ = s
    l = math.sqrt(px * px + py * py)
    sg, cg = -px / l, py / l
    l_dot = (px * vx + py * vy) / l
    F_s = m.k * (m.L - l) - m.b * l_dot
    return F_s * cg - tau * sg / l


def touchdown_state(lo: BodyState, gamma_td: float, m: NominalModel) -> BodyState | None:
    """Ballistic flight from `lo` until the foot at angle gamma_td (leg at L) reaches y = 0,
    descending; None if the body never gets that low... or never high enough."""
    y_td = m.L * math.cos(gamma_td)
    apex = lo.y + max(lo.vy, 0.0) ** 2 / (2 * m.g)
    if apex < y_td:
        return None
    vy2 = lo.vy * lo.vy + 2 * m.g * (lo.y - y_td)
    return BodyState(y_td, lo.vx, -math.sqrt(max(vy2, 0.0)))


STANCE_DT = 2e-3
"""RK4 step of the stance prediction, s: omega dt = sqrt(k / M) dt ~ 0.1 on the nominal robot;
liftoff state within 1e-7 m and 1e-6 m/s of a tight DOP853 solution (tests) at a sixth of its
cost (the controller makes some twenty predictions at every liftoff)."""


def _rk4(s, dt, tau, m):
    """One classical RK4 step of stance_rhs, on plain floats (the controller's hot loop)."""
    px, py, vx, vy, q = s
    h2 = 0.5 * dt
    a1x, a1y, q1 = _accel(px, py, vx, vy, tau, m)
    v2x, v2y = vx + h2 * a1x, vy + h2 * a1y
    a2x, a2y, q2 = _accel(px + h2 * vx, py + h2 * vy, v2x, v2y, tau, m)
    v3x, v3y = vx + h2 * a2x, vy + h2 * a2y
    a3x, a3y, q3 = _accel(px + h2 * v2x, py + h2 * v2y, v3x, v3y, tau, m)
    v4x, v4y = vx + dt * a3x, vy + dt * a3y
    a4x, a4y, q4 = _accel(px + dt * v3x, py + dt * v3y, v4x, v4y, tau, m)
    w = dt / 6.0
    return (px + w * (vx + 2 * v2x + 2 * v3x + v4x), py + w * (vy + 2 * v2y + 2 * v3y + v4y),
            vx + w * (a1x + 2 * a2x + 2 * a3x + a4x), vy + w * (a1y + 2 * a2y + 2 * a3y + a4y),
            q + w * (q1 + 2 * q2 + 2 * q3 + q4))


def _stepper(tau, m: NominalModel):
    """(step, lift): _rk4(s, dt, tau, m) and ground_reaction(s, tau, m) as closures over the
    model's numbers, _accel written out (the same operations in the same order, so the same
    results: tested against _rk4 and ground_reaction; the controller's hot loop)."""
    M, L, k, b, g = m.M, m.L, m.k, m.b, m.g
    sqrt = math.sqrt

    def step(s, dt):
        px, py, vx, vy, q = s
        h2 = 0.5 * dt
        l = sqrt(px * px + py * py)
        sg, cg = -px / l, py / l
        l_dot = (px * vx + py * vy) / l
        F_s = k * (L - l) - b * l_dot
        a1x, a1y, q1 = (-F_s * sg - tau * cg / l) / M, (F_s * cg - tau * sg / l) / M - g, l_dot * l_dot
        v2x, v2y = vx + h2 * a1x, vy + h2 * a1y
        x2, y2 = px + h2 * vx, py + h2 * vy
        l = sqrt(x2 * x2 + y2 * y2)
        sg, cg = -x2 / l, y2 / l
        l_dot = (x2 * v2x + y2 * v2y) / l
        F_s = k * (L - l) - b * l_dot
        a2x, a2y, q2 = (-F_s * sg - tau * cg / l) / M, (F_s * cg - tau * sg / l) / M - g, l_dot * l_dot
        v3x, v3y = vx + h2 * a2x, vy + h2 * a2y
        x3, y3 = px + h2 * v2x, py + h2 * v2y
        l = sqrt(x3 * x3 + y3 * y3)
        sg, cg = -x3 / l, y3 / l
        l_dot = (x3 * v3x + y3 * v3y) / l
        F_s = k * (L - l) - b * l_dot
        a3x, a3y, q3 = (-F_s * sg - tau * cg / l) / M, (F_s * cg - tau * sg / l) / M - g, l_dot * l_dot
        v4x, v4y = vx + dt * a3x, vy + dt * a3y
        x4, y4 = px + dt * v3x, py + dt * v3y
        l = sqrt(x4 * x4 + y4 * y4)
        sg, cg = -x4 / l, y4 / l
        l_dot = (x4 * v4x + y4 * v4y) / l
        F_s = k * (L - l) - b * l_dot
        a4x, a4y, q4 = (-F_s * sg - tau * cg / l) / M, (F_s * cg - tau * sg / l) / M - g, l_dot * l_dot
        w = dt / 6.0
        return (px + w * (vx + 2 * v2x + 2 * v3x + v4x), py + w * (vy + 2 * v2y + 2 * v3y + v4y),
                vx + w * (a1x + 2 * a2x + 2 * a3x + a4x), vy + w * (a1y + 2 * a2y + 2 * a3y + a4y),
                q + w * (q1 + 2 * q2 + 2 * q3 + q4))

    def lift(s):
        px, py, vx, vy, _ = s
        l = sqrt(px * px + py * py)
        sg, cg = -px / l, py / l
        l_dot = (px * vx + py * vy) / l
        F_s = k * (L - l) - b * l_dot
        return F_s * cg - tau * sg / l

    return step, lift


def _locate(s, dt, f, step, f0, f1):
    """The root of f(state) inside the RK4 step of length dt from s (f0 = f(s) > 0 >= f1 at its
    end): secant/bisection on the length of a single RK4 step `step(s, theta)` from s,
    fourth-order accurate. Returns (theta dt, state there)."""
    lo, hi, flo, fhi = 0.0, dt, f0, f1
    theta, state = dt, None
    for _ in range(40):
        theta = hi - fhi * (hi - lo) / (fhi - flo) if fhi != flo else 0.5 * (lo + hi)
        if not lo < theta < hi:
            theta = 0.5 * (lo + hi)
        state = step(s, theta)
        ft = f(state)
        if abs(ft) < 1e-11 or hi - lo < 1e-13:
            break
        if ft > 0:
            lo, flo = theta, ft
        else:
            hi, fhi = theta, ft
    return theta, state


def simulate_stance(td: BodyState, gamma_td: float, tau: float, m: NominalModel, dt: float = STANCE_DT,
                    compiled: bool = True):
    """Integrate the nominal stance from touchdown (RK4, step dt; the liftoff located inside its
    step); returns (ok, T, l_dot_sq, gamma_lo, liftoff). Not ok if the leg collapses below
    0.2 L or no liftoff comes within 2 s. With `compiled` and the compiled kernel loaded
    (controller.ckernel), the kernel runs it, with the same result."""
    s = (-m.L * math.sin(gamma_td), m.L * math.cos(gamma_td), td.vx, td.vy, 0.0)
    if compiled and ckernel._fn is not None:
        out = ckernel.stance(s, tau, m, dt)
        if out is not None:
            if not out[0]:
                return False, math.nan, math.nan, math.nan, None
            _, T, ldsq, px, py, vx, vy = out
            return True, T, ldsq, math.atan2(-px, py), BodyState(py, vx, vy)
    step, lift = _stepper(tau, m)
    isfinite, floor = math.isfinite, 0.2 * m.L
    f0 = lift(s)
    t = 0.0
    while t < 2.0:
        nxt = step(s, dt)
        px, py, vx, vy, q = nxt
        if py < floor or not (isfinite(px) and isfinite(py) and isfinite(vx) and isfinite(vy) and isfinite(q)):
            return False, math.nan, math.nan, math.nan, None
        f1 = lift(nxt)
        if f0 > 0.0 >= f1:
            theta, out = _locate(s, dt, lift, step, f0, f1)
            px, py, vx, vy, ldsq = out
            return True, t + theta, ldsq, math.atan2(-px, py), BodyState(py, vx, vy)
        s, f0, t = nxt, f1, t + dt
    return False, math.nan, math.nan, math.nan, None


def predict_apex(lo: BodyState, gamma_td: float, tau_s: float, m: NominalModel, compiled: bool = True) -> Prediction:
    """Apex after the next stance, from the body state `lo` at the last liftoff (`compiled`:
    simulate_stance's)."""
    td = touchdown_state(lo, gamma_td, m)
    if td is None:
        return Prediction(False, math.nan, math.nan)
    ok, T, ldsq, gamma_lo, out = simulate_stance(td, gamma_td, tau_s, m, compiled=compiled)
    if not ok:
        return Prediction(False, math.nan, math.nan)
    apex = out.y + max(out.vy, 0.0) ** 2 / (2 * m.g)
    return Prediction(True, apex, out.vx, T, ldsq, gamma_lo, out)
