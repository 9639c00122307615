"""Plants the reference engine can put on the terrain: the two-mass robot and a ball.

A plant exposes its state size, the foot (the point that touches the ground), its equations of
motion with a given hip torque and ground force, its energies, the static-friction hold and its
fall test. The robot delegates to robot_fmu.dynamics; the ball is a point mass whose "foot" is
the ball itself (the paper's Fig. 4 experiment).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.xmp import Sensors
from robot_fmu import dynamics as rd
from robot_fmu.params import RobotParams
from robot_fmu.sensors import SensorParams, measure


class RobotPlant:
    """The two-mass robot of eqs. (11)-(15)."""

    name = "robot"
    n_states = rd.N_STATES
    n_fall_margins = 3
    has_actuator = True

    def __init__(self, params: RobotParams | None = None, sensors: SensorParams | None = None):
        self.p = params or RobotParams()
        self.F_stick = self.p.F_stick
        self.sensor_params = sensors if sensors is not None and not sensors.ideal else None

    def foot(self, z):
        """(x_ft, y_ft, vx_ft, vy_ft) of the foot, m and m/s."""
        return z[rd.I.XF], z[rd.I.YF], z[rd.I.VXF], z[rd.I.VYF]

    def body_vy(self, z):
        return z[rd.I.VY]

    def derivatives(self, z, tau, F_g, held):
        return rd.derivatives(z, tau, F_g, held, self.p)

    def saturate(self, tau):
        return rd.saturate(tau, self.p)

    def mechanical_energy(self, z):
        return rd.mechanical_energy(z, self.p)

    def damping_power(self, z):
        return rd.damping_power(z, self.p)

    def actuator_power(self, z, tau):
        return rd.actuator_power(z, tau)

    def leg_rate_sq(self, z):
        return rd.leg(z).l_dot ** 2

    def hold(self, z):
        return rd.hold(z, self.p)

    def friction_force(self, z, tau, held):
        return rd.friction_force(z, tau, held, self.p)

    def fall_reason(self, z, tol=0.0):
        return rd.fall_reason(z, self.p, tol)

    def fall_margins(self, z):
        """Functions that cross zero downward when the robot falls (for event location)."""
        lg = rd.leg(z)
        return (z[rd.I.Y] - self.p.y_fall, self.p.gamma_fall - abs(lg.gamma), lg.l - self.p.l_min_ratio * self.p.L)

    def sensors(self, z, F_g, t=None) -> Sensors:
        """What the controller reads: the true signals, or at time t (s) the readings of the
        robot FMU's sensor model (robot_fmu/sensors.py, the same draws at the same times)."""
        lg = rd.leg(z)
        gamma, vx, vy, vxf, vyf = lg.gamma, z[rd.I.VX], z[rd.I.VY], z[rd.I.VXF], z[rd.I.VYF]
        if self.sensor_params is not None and t is not None:
            F_g, gamma, vx, vy, vxf, vyf = measure(F_g, gamma, vx, vy, vxf, vyf, t, self.sensor_params)
        return Sensors(z[rd.I.Y], vx, vy, gamma, lg.gamma_dot, lg.l, lg.l_dot, z[rd.I.YF], vxf, vyf, F_g)

    def force_reading(self, F_g, t):
        """The foot force sensor's reading of F_g at time t, N."""
        if self.sensor_params is None:
            return F_g
        return measure(F_g, 0.0, 0.0, 0.0, 0.0, 0.0, t, self.sensor_params)[0]


@dataclass(frozen=True)
class BallParams:
    """A point mass m (kg) under gravity g (m/s^2)."""

    m: float = 1.0
    g: float = 9.81


class BallPlant:
    """A ball (point mass): state (x, y, vx, vy); the ball is its own foot and never held."""

    name = "ball"
    n_states = 4
    n_fall_margins = 0
    has_actuator = False
    F_stick = math.inf

    def __init__(self, params: BallParams | None = None):
        self.p = params or BallParams()

    def foot(self, z):
        return z[0], z[1], z[2], z[3]

    def body_vy(self, z):
        return z[3]

    def derivatives(self, z, tau, F_g, held):
        return np.array([z[2], z[3], 0.0, F_g / self.p.m - self.p.g])

    def saturate(self, tau):
        return 0.0

    def mechanical_energy(self, z):
        return 0.5 * self.p.m * (z[2] ** 2 + z[3] ** 2) + self.p.m * self.p.g * z[1]

    def damping_power(self, z):
        return 0.0

    def actuator_power(self, z, tau):
        return 0.0

    def leg_rate_sq(self, z):
        return 0.0

    def hold(self, z):
        return np.array(z, dtype=float), 0.0

    def friction_force(self, z, tau, held):
        return 0.0

    def fall_reason(self, z, tol=0.0):
        return None if all(math.isfinite(v) for v in z) else "non-finite state"

    def fall_margins(self, z):
        return ()

    def sensors(self, z, F_g, t=None) -> Sensors:
        return Sensors(z[1], z[2], z[3], 0.0, 0.0, 0.0, 0.0, z[1], z[2], z[3], F_g)

    def force_reading(self, F_g, t):
        return F_g
