"""Advance the robot over one communication step (the robot FMU's do_step kernel).

Inside a step of length h the robot integrates eqs. (11)-(15) with classical RK4 substeps.
The ground force comes from the terrain at the start of the step, either held constant (zero-
order hold) or linearised through the terrain's interface Jacobian:
    F(y_ft, vy_ft) = max(0, F_g + dF_dy (y_ft - y_ft0) + dF_dvy (vy_ft - vy_ft0)),
which integrates the contact implicitly across the step. Static friction holds the foot while
the force is at least F_stick (decided per substep); a hold starting stops the foot
horizontally and books its kinetic energy as E_impact.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import dynamics as rd
from .dynamics import I
from .params import RobotParams


@dataclass(frozen=True)
class GroundInput:
    """Terrain outputs at the start of the step: F_g (N) and its partials with respect to the
    foot height (N/m) and vertical velocity (N s/m); zero partials mean zero-order hold."""

    F_g: float
    dF_dy: float = 0.0
    dF_dvy: float = 0.0


@dataclass
class RobotState:
    """Everything the robot carries from step to step: plant state z, the hold flag and the
    cumulative energies (J): leg damping, actuator work, touchdown loss, work of the ground."""

    z: np.ndarray
    held: bool = False
    E_damp: float = 0.0
    E_act: float = 0.0
    E_impact: float = 0.0
    W_ground: float = 0.0
    fallen: str | None = None

    def copy(self) -> "RobotState":
        return RobotState(self.z.copy(), self.held, self.E_damp, self.E_act, self.E_impact,
                          self.W_ground, self.fallen)


def linear_force(yf: float, vyf: float, yf0: float, vyf0: float, g: GroundInput) -> float:
    """The ground force model over the step at foot height yf and velocity vyf, N, clamped at
    zero; (yf0, vyf0) is the foot state the terrain's outputs belong to."""
    F = g.F_g + g.dF_dy * (yf - yf0) + g.dF_dvy * (vyf - vyf0)
    return F if F > 0.0 else 0.0


def ground_force(z, z0, g: GroundInput) -> float:
    """linear_force for state vectors z (now) and z0 (at the start of the step)."""
    return linear_force(z[I.YF], z[I.VYF], z0[I.YF], z0[I.VYF], g)


def _rates(z, tau, yf0, vyf0, ground, held, p):
    """dz/dt of eqs. (11)-(15) on plain floats (the hot loop), plus the energy rates: leg
    damping b l_dot^2, actuator tau gamma_dot, ground work F vy_ft."""
    x, y, vx, vy, xf, yf, vxf, vyf = z
    dx, dy, dvx, dvy = xf - x, yf - y, vxf - vx, vyf - vy
    l2 = dx * dx + dy * dy
    l = math.sqrt(l2)
    s, c = dx / l, -dy / l
    l_dot = (dx * dvx + dy * dvy) / l
    gamma_dot = (-dy * dvx + dx * dvy) / l2
    F_s = p.k * (p.L - l) - p.b * l_dot
    t_l = tau / l
    fx = F_s * s + t_l * c          # leg force on the foot, horizontal
    fy = -F_s * c + t_l * s
    F = linear_force(yf, vyf, yf0, vyf0, ground)
    if held:
        dxf, axf = 0.0, 0.0
    else:
        dxf, axf = vxf, fx / p.m
    rates = (vx, vy, -fx / p.M, -fy / p.M - p.g, dxf, vyf, axf, (fy + F) / p.m - p.g)
    return rates, p.b * l_dot * l_dot, tau * gamma_dot, F * vyf


def _axpy(z, a, k):
    return tuple(zi + a * ki for zi, ki in zip(z, k))


def advance(state: RobotState, tau_command: float, ground: GroundInput, h: float,
            p: RobotParams, max_substep: float = 2e-5) -> RobotState:
    """Return the state after one communication step of h seconds.

    tau_command is saturated to +-tau_max and held over the step. The step is divided into
    ceil(h / max_substep) equal RK4 substeps. A fall ends the step early with `fallen` set.
    """
    s = state.copy()
    if s.fallen:
        return s
    tau = rd.saturate(tau_command, p)
    n_sub = max(1, int(math.ceil(h / max_substep - 1e-9)))
    dt = h / n_sub
    yf0, vyf0 = float(s.z[I.YF]), float(s.z[I.VYF])
    z = tuple(float(v) for v in s.z)
    held = s.held
    for _ in range(n_sub):
        z, held, lost = rd.update_hold(z, held, linear_force(z[I.YF], z[I.VYF], yf0, vyf0, ground), p)
        s.E_impact += lost
        k1, d1, a1, w1 = _rates(z, tau, yf0, vyf0, ground, held, p)
        k2, d2, a2, w2 = _rates(_axpy(z, 0.5 * dt, k1), tau, yf0, vyf0, ground, held, p)
        k3, d3, a3, w3 = _rates(_axpy(z, 0.5 * dt, k2), tau, yf0, vyf0, ground, held, p)
        k4, d4, a4, w4 = _rates(_axpy(z, dt, k3), tau, yf0, vyf0, ground, held, p)
        z = tuple(zi + dt / 6.0 * (a + 2 * b + 2 * c + d) for zi, a, b, c, d in zip(z, k1, k2, k3, k4))
        s.E_damp += dt / 6.0 * (d1 + 2 * d2 + 2 * d3 + d4)
        s.E_act += dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        s.W_ground += dt / 6.0 * (w1 + 2 * w2 + 2 * w3 + w4)
        reason = rd.fall_reason(z, p)
        if reason:
            s.fallen = reason
            break
    s.z, s.held = np.array(z), held
    return s
