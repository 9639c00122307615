"""Validated, frozen parameters of the hopping controller. SI units."""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace

from fmu_common.checks import finite_number as _finite_number

MODE_MP = 0
MODE_XMP = 1
MODE_FIXED = 2


SWITCHES = {
    "ident": "0 = consistent with the stance model, 1 = the paper's closed forms",
    "meters": "0 = sums of the sensor samples, 1 = the host's energy meters",
    "servo_loss": "1 = the flight servo's work counts as a loss in eq. 25, 0 = as published",
    "apex_target": "1 = the energy target at the apex in eq. 25, 0 = as published",
    "apex_correction": "1 = eq. 1 aims off by the last apex prediction error, 0 = as published",
    "td_friction": "1 = E_gdis of eq. 21 includes the touchdown friction loss, 0 = as published",
}
"""The 0/1 switches: the identification form, the integrals, and each departure from the paper."""

DEPARTURES = ("servo_loss", "apex_target", "apex_correction", "td_friction")
"""The x-MP's departures from the paper's recipe, each on (1) by default."""

PAPER_RECIPE = {"ident": 1, "servo_loss": 0, "apex_target": 0, "apex_correction": 0, "td_friction": 0}
"""The controller switches of the x-MP exactly as the paper writes it (with the terrain's
ye_rule = 1, eq. 10 as printed)."""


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
    meters: gait integrals (eqs. 21, 22 and the servo work): 0 = trapezoidal sums of the sensor
    samples, 1 = the host's energy meters (set_integrals: exact at any step; the default, as every
    scenario runs).

    Departures from the paper's x-MP (each 1 = ours, the default; 0 = as published). They act in
    the x-MP only (mode 1), except td_friction, which also changes the E_gdis the MP reports:
    servo_loss: eq. (25) counts minus the flight servo's work of the last flight as a loss of
        the gait (the PD brakes the leg swing; the paper's losses are E_gdis + E_damp only).
    apex_target: eq. (25) aims the liftoff energy at E_des (23) plus what the last flight lost
        between liftoff and apex, so that the apex, where (23) is defined, gets E_des (the paper:
        E_des - E_lo).
    apex_correction: eq. (1) solves for the apex h_des - (measured - predicted apex of the last
        gait) (the paper: h_des).
    td_friction: E_gdis of eq. (21) includes the foot's horizontal kinetic energy lost at
        touchdown, 1/2 m vx_ft^2 (the paper: |integral of F_g y_ft_dot| only).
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
    meters: int = 1
    servo_loss: int = 1
    apex_target: int = 1
    apex_correction: int = 1
    td_friction: int = 1

    def __post_init__(self):
        for name, meaning in SWITCHES.items():
            value = getattr(self, name)
            if value not in (0, 1) or isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise ControllerParameterError("controller parameter %s = %r: must be 0 or 1 (%s)" % (name, value, meaning))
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

    def replaced(self, **changes) -> ControllerParams:
        return replace(self, **changes)
