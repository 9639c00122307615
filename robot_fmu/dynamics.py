"""Equations of motion of the two-mass robot, eqs. (11)-(15), as pure functions.

State vector z (named indices in `I`): body (x, y, vx, vy) and foot (x_ft, y_ft, vx_ft, vy_ft),
m and m/s. Conventions (docs/physics.md, section 1): y up; leg angle gamma from the vertical,
positive when the foot is ahead, x_ft = x + l sin(gamma), y_ft = y - l cos(gamma); hip torque
tau > 0 pushes the foot forward, its force tau/l acts on the foot perpendicular to the leg and
the reaction on the body; the leg force F_s = k (L - l) - b l_dot pushes body and foot apart.
"""
from __future__ import annotations

import math
from enum import IntEnum
from typing import NamedTuple

from .params import RobotParams


class I(IntEnum):
    """Indices into the state vector."""

    X = 0
    Y = 1
    VX = 2
    VY = 3
    XF = 4
    YF = 5
    VXF = 6
    VYF = 7


N_STATES = 8


class Leg(NamedTuple):
    """Leg geometry: length l (m), rate l_dot (m/s), angle gamma (rad), rate gamma_dot (rad/s)
    (a named tuple: made at every step, twice as fast as a frozen dataclass)."""

    l: float
    l_dot: float
    gamma: float
    gamma_dot: float


def leg(z) -> Leg:
    """Leg length, angle and their rates from the body and foot coordinates."""
    dx, dy = z[I.XF] - z[I.X], z[I.YF] - z[I.Y]
    dvx, dvy = z[I.VXF] - z[I.VX], z[I.VYF] - z[I.VY]
    l2 = dx * dx + dy * dy
    l = math.sqrt(l2)
    return Leg(l, (dx * dvx + dy * dvy) / l, math.atan2(dx, -dy), (-dy * dvx + dx * dvy) / l2)


def saturate(tau: float, p: RobotParams) -> float:
    """Hip torque after the actuator limit, N m."""
    return min(max(tau, -p.tau_max), p.tau_max)


def leg_force(z, p: RobotParams) -> float:
    """F_s = k (L - l) - b l_dot, N, positive when pushing body and foot apart."""
    lg = leg(z)
    return p.k * (p.L - lg.l) - p.b * lg.l_dot


def derivatives(z, tau: float, F_g: float, held: bool, p: RobotParams) -> list:
    """dz/dt by eqs. (11)-(14) in flight and (11), (12), (15) in stance.

    tau: hip torque already saturated, N m. F_g: vertical ground force on the foot, N.
    held: the foot is held horizontally by static friction (x_ft constant).
    """
    dx, dy = z[I.XF] - z[I.X], z[I.YF] - z[I.Y]
    dvx, dvy = z[I.VXF] - z[I.VX], z[I.VYF] - z[I.VY]
    l = math.sqrt(dx * dx + dy * dy)
    s, c = dx / l, -dy / l
    l_dot = (dx * dvx + dy * dvy) / l
    F_s = p.k * (p.L - l) - p.b * l_dot
    t_l = tau / l
    on_foot_x = F_s * s + t_l * c   # horizontal force of the leg on the foot
    on_foot_y = -F_s * c + t_l * s
    out = [0.0] * N_STATES
    out[I.X], out[I.Y] = z[I.VX], z[I.VY]
    out[I.VX] = -on_foot_x / p.M                       # (11)
    out[I.VY] = -on_foot_y / p.M - p.g                 # (12)
    out[I.XF] = 0.0 if held else z[I.VXF]
    out[I.YF] = z[I.VYF]
    out[I.VXF] = 0.0 if held else on_foot_x / p.m      # (13); held: friction cancels it
    out[I.VYF] = (on_foot_y + F_g) / p.m - p.g         # (14) / (15)
    return out


def friction_force(z, tau: float, held: bool, p: RobotParams, lg: Leg | None = None) -> float:
    """Horizontal force the ground must exert to hold the foot, N, from eq. (13) with
    x_ft'' = 0; zero when the foot is not held. `lg`: leg(z), if the caller has it."""
    if not held:
        return 0.0
    lg = leg(z) if lg is None else lg
    F_s = p.k * (p.L - lg.l) - p.b * lg.l_dot
    return -(F_s * math.sin(lg.gamma) + tau / lg.l * math.cos(lg.gamma))


def mechanical_energy(z, p: RobotParams, leg_length: float | None = None) -> float:
    """Kinetic + gravitational + leg spring energy, J (zero potential at y = 0); `leg_length`
    (m) if the caller has it already."""
    x, y, vx, vy, xf, yf, vxf, vyf = z
    kin = 0.5 * p.M * (vx * vx + vy * vy) + 0.5 * p.m * (vxf * vxf + vyf * vyf)
    pot = p.g * (p.M * y + p.m * yf)
    l = leg(z).l if leg_length is None else leg_length
    return kin + pot + 0.5 * p.k * (p.L - l) ** 2


def damping_power(z, p: RobotParams) -> float:
    """Power dissipated in the leg damper, b l_dot^2, W."""
    return p.b * leg(z).l_dot ** 2


def actuator_power(z, tau: float) -> float:
    """Power of the hip torque, tau gamma_dot, W."""
    return tau * leg(z).gamma_dot


def hold(z, p: RobotParams):
    """Stance begins: static friction stops the foot horizontally.
    Returns the new state (a tuple for a tuple, else a copy of the same kind: list or array)
    and the kinetic energy lost, 1/2 m vx_ft^2, J (E_impact)."""
    lost = 0.5 * p.m * z[I.VXF] ** 2
    out = list(z) if isinstance(z, tuple) else z.copy()
    out[I.VXF] = 0.0
    return (tuple(out) if isinstance(z, tuple) else out), lost


def update_hold(z, held: bool, F_g: float, p: RobotParams):
    """Static friction rule (docs/physics.md, section 3): the foot is held while F_g >= F_stick.
    Returns (state, held, touchdown loss in J); holding starts by zeroing vx_ft."""
    if not held and F_g >= p.F_stick:
        z, lost = hold(z, p)
        return z, True, lost
    return z, held and F_g >= p.F_stick, 0.0


def apex_state(x0: float, y0: float, vx0: float, gamma0: float, p: RobotParams) -> list:
    """Initial apex state: body at (x0, y0) moving at (vx0, 0), leg at free length L and angle
    gamma0, the foot moving with the body."""
    z = [0.0] * N_STATES
    z[I.X], z[I.Y], z[I.VX] = x0, y0, vx0
    z[I.XF] = x0 + p.L * math.sin(gamma0)
    z[I.YF] = y0 - p.L * math.cos(gamma0)
    z[I.VXF] = vx0
    return z


def fall_reason(z, p: RobotParams, tol: float = 0.0, lg: Leg | None = None) -> str | None:
    """Why the robot counts as fallen in state z, or None while it is fine. `tol` widens each
    limit slightly, for a state located exactly on one (an event root). `lg`: leg(z), if the
    caller has it."""
    if not all(map(math.isfinite, z)):
        return "non-finite state %s" % (list(map(float, z)),)
    if z[I.Y] < p.y_fall + tol:
        return "body height y = %.4g m below y_fall = %.4g m" % (z[I.Y], p.y_fall)
    lg = leg(z) if lg is None else lg
    if abs(lg.gamma) > p.gamma_fall - tol:
        return "leg angle gamma = %.4g rad beyond gamma_fall = %.4g rad" % (lg.gamma, p.gamma_fall)
    if lg.l < p.l_min_ratio * p.L + tol:
        return "leg length l = %.4g m below %.3g L (spring bottomed out)" % (lg.l, p.l_min_ratio)
    return None
