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

from scipy.integrate import solve_ivp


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


def stance_rhs(t, s, tau, m: NominalModel):
    """Body relative to the foot pivot: s = (px, py, vx, vy, integral of l_dot^2)."""
    px, py, vx, vy, _ = s
    l = math.hypot(px, py)
    sg, cg = -px / l, py / l
    l_dot = (px * vx + py * vy) / l
    F_s = m.k * (m.L - l) - m.b * l_dot
    ax = (-F_s * sg - tau * cg / l) / m.M
    ay = (F_s * cg - tau * sg / l) / m.M - m.g
    return [vx, vy, ax, ay, l_dot * l_dot]


def ground_reaction(s, tau, m: NominalModel) -> float:
    """Vertical force the rigid ground exerts on the massless foot, N."""
    px, py, vx, vy, _ = s
    l = math.hypot(px, py)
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


MAX_EVALUATIONS = 100_000
"""Most right-hand-side evaluations one predicted stance may take (a normal one takes < 5000)."""


class _OverBudget(Exception):
    pass


def simulate_stance(td: BodyState, gamma_td: float, tau: float, m: NominalModel, rtol: float = 1e-10):
    """Integrate the nominal stance from touchdown; returns (ok, T, l_dot_sq, gamma_lo, liftoff)."""
    s0 = [-m.L * math.sin(gamma_td), m.L * math.cos(gamma_td), td.vx, td.vy, 0.0]

    def lift(t, s, *_):
        return ground_reaction(s, tau, m)
    lift.terminal, lift.direction = True, -1

    def collapse(t, s, *_):
        return s[1] - 0.2 * m.L
    collapse.terminal, collapse.direction = True, -1

    evaluations = [0]

    def rhs(t, s, *args):
        # a bounded effort: a normal stance takes < 5000 evaluations; absurd parameters
        # (k = 1e300 N/m) would make the step size collapse and the planner hang
        evaluations[0] += 1
        if evaluations[0] > MAX_EVALUATIONS:
            raise _OverBudget
        return stance_rhs(t, s, *args)

    try:
        sol = solve_ivp(rhs, (0.0, 2.0), s0, args=(tau, m), events=[lift, collapse], rtol=rtol,
                        atol=1e-12, method="DOP853", max_step=5e-3)
    except _OverBudget:
        return False, math.nan, math.nan, math.nan, None
    if sol.status != 1 or not len(sol.t_events[0]):
        return False, math.nan, math.nan, math.nan, None
    T = sol.t_events[0][0]
    px, py, vx, vy, ldsq = sol.y_events[0][0]
    return True, T, ldsq, math.atan2(-px, py), BodyState(py, vx, vy)


def predict_apex(lo: BodyState, gamma_td: float, tau_s: float, m: NominalModel) -> Prediction:
    """Apex after the next stance, from the body state `lo` at the last liftoff."""
    td = touchdown_state(lo, gamma_td, m)
    if td is None:
        return Prediction(False, math.nan, math.nan)
    ok, T, ldsq, gamma_lo, out = simulate_stance(td, gamma_td, tau_s, m)
    if not ok:
        return Prediction(False, math.nan, math.nan)
    apex = out.y + max(out.vy, 0.0) ** 2 / (2 * m.g)
    return Prediction(True, apex, out.vx, T, ldsq, gamma_lo, out)
