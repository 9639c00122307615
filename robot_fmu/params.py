"""Validated, frozen parameters of the two-mass robot (paper Section IV, Fig. 6). SI units."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from fmu_common.checks import finite_number as _finite_number


@dataclass(frozen=True)
class InitialState:
    """The initial apex: body at (x0, y0) in m with forward speed vx0 in m/s and vertical
    velocity 0, the leg at free length and angle gamma0 in rad (foot ahead > 0)."""

    x0: float = 0.0
    y0: float = 0.32
    vx0: float = 1.0
    gamma0: float = 0.0


class RobotParameterError(ValueError):
    """An invalid robot parameter; the message names the parameter and its value."""


@dataclass(frozen=True)
class RobotParams:
    """M: body mass, kg (> 0). m: foot mass, kg (> 0). L: leg free length, m (> 0).
    k: leg spring stiffness, N/m (> 0). b: leg damping, N s/m (>= 0). g: gravity, m/s^2 (>= 0).
    tau_max: hip torque limit, N m (> 0); commands are saturated to +-tau_max.
    F_stick: static friction holds the foot horizontally while F_g >= F_stick, N (> 0).
    y_fall: the robot has fallen when the body is lower than this, m.
    gamma_fall: ... or when |gamma| exceeds this, rad (in (0, pi/2)).
    l_min_ratio: ... or when the leg is shorter than l_min_ratio * L (spring bottomed out).
    """

    M: float = 4.0
    m: float = 0.1
    L: float = 0.30
    k: float = 12000.0
    b: float = 3.0
    g: float = 9.81
    tau_max: float = 10.0
    F_stick: float = 5.0
    y_fall: float = 0.1
    gamma_fall: float = 1.0
    l_min_ratio: float = 0.3

    def __post_init__(self):
        rules = {
            "M": (lambda v: v > 0, "must be positive and finite"),
            "m": (lambda v: v > 0, "must be positive and finite"),
            "L": (lambda v: v > 0, "must be positive and finite"),
            "k": (lambda v: v > 0, "must be positive and finite"),
            "b": (lambda v: v >= 0, "must be non-negative and finite"),
            "g": (lambda v: v >= 0, "must be non-negative and finite"),
            "tau_max": (lambda v: v > 0, "must be positive and finite"),
            "F_stick": (lambda v: v > 0, "must be positive and finite"),
            "y_fall": (lambda v: True, "must be finite"),
            "gamma_fall": (lambda v: 0 < v < math.pi / 2, "must be in (0, pi/2)"),
            "l_min_ratio": (lambda v: 0 < v < 1, "must be in (0, 1)"),
        }
        for name, (ok, rule) in rules.items():
            value = getattr(self, name)
            good = _finite_number(value)
            if not (good and ok(value)):
                raise RobotParameterError("robot parameter %s = %r: %s" % (name, value, rule))

    def replaced(self, **changes) -> RobotParams:
        return replace(self, **changes)
