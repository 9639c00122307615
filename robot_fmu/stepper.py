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


def ground_force(z, z0, g: GroundInput) -> float:
    """The ground force model over the step, N, clamped at zero."""
    F = g.F_g + g.dF_dy * (z[I.YF] - z0[I.YF]) + g.dF_dvy * (z[I.VYF] - z0[I.VYF])
    return F if F > 0.0 else 0.0


def _augmented(z, tau, z0, ground, held, p):
    """State derivative plus the energy rates (damping, actuator, ground work)."""
    F = ground_force(z, z0, ground)
    dz = rd.derivatives(z, tau, F, held, p)
    lg = rd.leg(z)
    return dz, p.b * lg.l_dot ** 2, tau * lg.gamma_dot, F * z[I.VYF]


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
    z0 = s.z.copy()
    for _ in range(n_sub):
        F_now = ground_force(s.z, z0, ground)
        s.z, s.held, lost = rd.update_hold(s.z, s.held, F_now, p)
        s.E_impact += lost
        z = s.z
        k1, d1, a1, w1 = _augmented(z, tau, z0, ground, s.held, p)
        k2, d2, a2, w2 = _augmented(z + 0.5 * dt * k1, tau, z0, ground, s.held, p)
        k3, d3, a3, w3 = _augmented(z + 0.5 * dt * k2, tau, z0, ground, s.held, p)
        k4, d4, a4, w4 = _augmented(z + dt * k3, tau, z0, ground, s.held, p)
        s.z = z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        s.E_damp += dt / 6.0 * (d1 + 2 * d2 + 2 * d3 + d4)
        s.E_act += dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        s.W_ground += dt / 6.0 * (w1 + 2 * w2 + 2 * w3 + w4)
        reason = rd.fall_reason(s.z, p)
        if reason:
            s.fallen = reason
            break
    return s
