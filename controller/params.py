"""Validated, frozen parameters of the hopping controller. SI units."""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace

from fmu_common.checks import finite_number as _finite_number

MODE_MP = 0
MODE_XMP = 1
MODE_FIXED = 2


class ControllerParameterError(ValueError):
    """An invalid controller parameter; the message names the parameter and its value."""


@dataclass(frozen=True)
class ControllerParams:
    """mode: MODE_MP, MODE_XMP or MODE_FIXED (open loop).
    gamma_td_fixed: touchdown angle in open loop, rad. tau_s_fixed: stance torque in open loop, N m.
    kp: flight PD gain, N m/rad (eq. 2, 150). kd: flight PD gain, N m s/rad (2.4).
    F_contact: stance detection threshold on the foot force sensor, N (5).
    gamma_max: touchdown angle command limit, rad (15 deg). tau_max: torque command limit, N m.
    M, m, L, k, b, g: the controller's nominal robot model (kg, kg, m, N/m, N s/m, m/s^2).
    ident: x-MP identification of k', b': 0 = consistent with the controller's own stance model
    (default), 1 = the paper's closed forms of eqs. (16), (18)-(20).
    """

    mode: int = MODE_XMP
    gamma_td_fixed: float = 0.0
    tau_s_fixed: float = 0.0
    kp: float = 150.0
    kd: float = 2.4
    F_contact: float = 5.0
    gamma_max: float = math.radians(15.0)
    tau_max: float = 10.0
    M: float = 4.0
    m: float = 0.1
    L: float = 0.30
    k: float = 12000.0
    b: float = 3.0
    g: float = 9.81
    ident: int = 0

    def __post_init__(self):
        if self.ident not in (0, 1) or isinstance(self.ident, bool) or not isinstance(self.ident, numbers.Integral):
            raise ControllerParameterError(
                "controller parameter ident = %r: must be 0 (consistent) or 1 (paper's closed forms)" % (self.ident,))
        if self.mode not in (MODE_MP, MODE_XMP, MODE_FIXED) or isinstance(self.mode, bool):
            raise ControllerParameterError(
                "controller parameter mode = %r: must be 0 (MP), 1 (x-MP) or 2 (fixed)" % (self.mode,))
        positive = ("kp", "F_contact", "gamma_max", "tau_max", "M", "m", "L", "k")
        non_negative = ("kd", "b", "g")
        for name in ("gamma_td_fixed", "tau_s_fixed") + positive + non_negative:
            value = getattr(self, name)
            if not _finite_number(value):
                raise ControllerParameterError("controller parameter %s = %r: must be a finite number" % (name, value))
            if name in positive and not value > 0:
                raise ControllerParameterError("controller parameter %s = %r: must be positive" % (name, value))
            if name in non_negative and not value >= 0:
                raise ControllerParameterError("controller parameter %s = %r: must be non-negative" % (name, value))
        if self.gamma_max >= math.pi / 2:
            raise ControllerParameterError("controller parameter gamma_max = %r: must be below pi/2" % self.gamma_max)

    def replaced(self, **changes) -> "ControllerParams":
        return replace(self, **changes)
