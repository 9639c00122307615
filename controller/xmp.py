"""Gait bookkeeping and control laws of the hopping controller (paper Sections II and IV).

The controller sees only sensor signals (`Sensors`). It is in stance while the foot force
sensor reads F_g > F_contact (the paper's 5 N threshold); gait timing t_td, t_lo comes from
these crossings. Each gait j runs apex -> flight -> touchdown -> stance -> liftoff -> apex;
`hop` counts liftoffs.

Two ways to drive it, both ending in the same transition methods:
- an event-driven engine (the monolithic reference) calls on_touchdown / on_liftoff / on_apex
  at the located crossings and torque() in between;
- a sampled host (the controller FMU) calls sample(t, sensors) once per step, which detects the
  crossings from consecutive samples.

Modes: MODE_FIXED (open loop: fixed touchdown angle servoed by the flight PD, constant stance
torque) now; MP and x-MP plan gamma_td and tau_s in the same hooks (plan_flight, plan_stance).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .params import MODE_FIXED, ControllerParams

FLIGHT = 0
STANCE = 1


@dataclass(frozen=True)
class Sensors:
    """Sensor signals, SI units, in the robot's conventions: body height y and velocity
    (vx, vy); leg angle gamma and rate; leg length l and rate; foot height, velocity; the foot
    force sensor F_g (N)."""

    y: float
    vx: float
    vy: float
    gamma: float
    gamma_dot: float
    l: float
    l_dot: float
    foot_y: float
    foot_vx: float
    foot_vy: float
    F_g: float


def flight_pd_torque(gamma_td: float, gamma: float, gamma_dot: float, kp: float, kd: float) -> float:
    """Flight servo of the leg angle, eq. (2): tau_f = kp (gamma_td - gamma) - kd gamma_dot, N m."""
    return kp * (gamma_td - gamma) - kd * gamma_dot


def clamp(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)


class GaitController:
    """Phase machine and torque law shared by every mode; the open-loop policy by default."""

    def __init__(self, params: ControllerParams | None = None):
        self.p = params or ControllerParams(mode=MODE_FIXED)
        self.reset()

    def reset(self) -> None:
        self.phase = FLIGHT
        self.hop = 0
        self.t_td = math.nan
        self.t_lo = math.nan
        self.apex_height = math.nan
        self.apex_vx = math.nan
        self.n_apex = 0
        self.prev_vy = math.nan
        self.gamma_td = clamp(self.p.gamma_td_fixed, self.p.gamma_max)
        self.tau_s = clamp(self.p.tau_s_fixed, self.p.tau_max)

    # --- control law -------------------------------------------------------------------
    def torque(self, s: Sensors) -> float:
        """Hip torque command, N m: the flight PD in flight, constant tau_s in stance."""
        if self.phase == STANCE:
            tau = self.tau_s
        else:
            tau = flight_pd_torque(self.gamma_td, s.gamma, s.gamma_dot, self.p.kp, self.p.kd)
        return clamp(tau, self.p.tau_max)

    def in_contact(self, s: Sensors) -> bool:
        """Foot force sensor reads a contact."""
        return s.F_g > self.p.F_contact

    # --- transitions (called at located crossings, or by sample) -------------------------
    def on_touchdown(self, t: float, s: Sensors) -> None:
        self.phase = STANCE
        self.t_td = t
        self.plan_stance(t, s)

    def on_liftoff(self, t: float, s: Sensors) -> None:
        self.phase = FLIGHT
        self.t_lo = t
        self.hop += 1
        self.plan_flight(t, s)

    def on_apex(self, t: float, s: Sensors) -> None:
        self.apex_height = s.y
        self.apex_vx = s.vx
        self.n_apex += 1

    # --- policy hooks (open loop: fixed values) -----------------------------------------
    def plan_flight(self, t: float, s: Sensors) -> None:
        """At liftoff: choose gamma_td for the coming touchdown (eq. 1)."""
        self.gamma_td = clamp(self.p.gamma_td_fixed, self.p.gamma_max)

    def plan_stance(self, t: float, s: Sensors) -> None:
        """At touchdown: fix tau_s for this stance (eq. 3)."""
        self.tau_s = clamp(self.p.tau_s_fixed, self.p.tau_max)

    # --- sampled host --------------------------------------------------------------------
    def sample(self, t: float, s: Sensors) -> float:
        """Detect touchdown, liftoff and apex from this sample and the previous one, then
        return the torque command for the coming step."""
        contact = self.in_contact(s)
        if self.phase == FLIGHT and contact:
            self.on_touchdown(t, s)
        elif self.phase == STANCE and not contact:
            self.on_liftoff(t, s)
        elif self.phase == FLIGHT and self.prev_vy > 0.0 >= s.vy:
            self.on_apex(t, s)
        self.prev_vy = s.vy
        return self.torque(s)
