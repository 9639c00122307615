"""Tier 1: the robot's communication-step integrator against the event-driven reference."""
import math

import numpy as np
import pytest

from controller.params import MODE_FIXED, ControllerParams
from controller.xmp import GaitController, Sensors
from orchestrator.reference.engine import ReferenceEngine, stop_after_hops
from orchestrator.reference.plants import RobotPlant
from robot_fmu import dynamics as rd
from robot_fmu.params import RobotParams
from robot_fmu.stepper import GroundInput, RobotState, advance, ground_force
from terrain_fmu.contact import Terrain
from terrain_fmu.params import TerrainParams


def test_flight_step_matches_the_reference_flight():
    """No ground: RK4 substeps reproduce the DOP853 flight to 1e-9 m, and energy closes."""
    from scipy.integrate import solve_ivp
    p = RobotParams()
    z0 = rd.apex_state(0.0, 0.5, 1.0, 0.1, p)
    z0[7] += 0.3
    s = RobotState(z0.copy())
    for _ in range(100):
        s = advance(s, 1.0, GroundInput(0.0), 1e-3, p)
    sol = solve_ivp(lambda t, z: rd.derivatives(z, 1.0, 0.0, False, p), (0, 0.1), z0, method="DOP853",
                    rtol=1e-12, atol=1e-13)
    assert np.allclose(s.z, sol.y[:, -1], atol=1e-9)
    dE = rd.mechanical_energy(s.z, p) - rd.mechanical_energy(z0, p)
    assert dE == pytest.approx(s.E_act - s.E_damp, abs=1e-9)


def test_linearised_ground_force_is_clamped():
    z0 = np.zeros(8)
    z = z0.copy()
    z[5] = 0.01  # foot moved up by 1 cm
    g = GroundInput(F_g=100.0, dF_dy=-2e4, dF_dvy=0.0)
    assert ground_force(z, z0, g) == 0.0
    z[5] = -0.001
    assert ground_force(z, z0, g) == pytest.approx(120.0)


def ground_input(res, coupling) -> GroundInput:
    """The robot's ground input from a terrain sample: F_g held (False), with its partials
    (True), or with the terrain's force law too ("law")."""
    if coupling == "law":
        w = res.law
        return GroundInput(res.F, res.dF_dy, res.dF_dvy, w.form, w.y_ref, w.stiffness, w.b_g, w.n, w.stiffness_r,
                           w.ratio)
    return GroundInput(res.F, res.dF_dy, res.dF_dvy) if coupling else GroundInput(res.F)


def cosimulate(p, tp, cp, z0, h, jacobian, hops):
    """A minimal fixed-step loop: terrain sampled at communication points, robot stepped;
    `jacobian`: the coupling of ground_input."""
    st, terrain, ctl = RobotState(z0.copy()), Terrain(tp), GaitController(cp)
    res = terrain.sample(0.0, st.z[4], st.z[5], st.z[7])
    apexes, n = [], 0
    while len(apexes) < hops and n < 100_000:
        lg = rd.leg(st.z)
        sensors = Sensors(st.z[1], st.z[2], st.z[3], lg.gamma, lg.gamma_dot, lg.l, lg.l_dot,
                          st.z[5], st.z[6], st.z[7], res.F)
        seen = ctl.n_apex
        tau = ctl.sample(n * h, sensors)
        if ctl.n_apex > seen:
            apexes.append((ctl.apex_height, ctl.apex_vx))
        g = ground_input(res, jacobian)
        st = advance(st, tau, g, h, p)
        n += 1
        res = terrain.sample(n * h, st.z[4], st.z[5], st.z[7])
        assert not st.fallen, st.fallen
    return apexes


@pytest.mark.slow
@pytest.mark.parametrize("h, jacobian, tol", [(1e-4, True, 2e-4), (1e-4, False, 5e-4), (1e-3, True, 5e-4)])
def test_sampled_cosimulation_tracks_the_reference(h, jacobian, tol):
    """Open-loop running over deformable ground (a = 0.5): apex heights within tol metres."""
    p, tp = RobotParams(), TerrainParams(k_g=4e5, a=0.5)
    cp = ControllerParams(mode=MODE_FIXED, gamma_td_fixed=math.radians(6), tau_s_fixed=-0.5)
    z0 = rd.apex_state(0.0, 0.32, 1.0, 0.0, p)
    ref = ReferenceEngine(RobotPlant(p), tp, GaitController(cp)).run(z0, 5.0, stop=stop_after_hops(2))
    co = cosimulate(p, tp, cp, z0, h, jacobian, 2)
    for a, (y, vx) in zip(ref.apexes, co):
        assert y == pytest.approx(a["y"], abs=tol)
        assert vx == pytest.approx(a["vx"], abs=10 * tol)


def test_torque_jacobian_applies_the_flight_servo_continuously():
    """A PD law tau = kp (g_td - gamma) - kd gamma_dot (saturated) handed as its value and
    partials at the step start: long communication steps (10 ms, substeps 0.5 ms airborne)
    follow the continuous closed loop of an independent DOP853 solution (to 2e-6, the limit
    the saturation's kink sets), while holding the command over each step does not."""
    from scipy.integrate import solve_ivp

    from robot_fmu.stepper import TorqueInput
    p = RobotParams()
    kp, kd, g_td = 150.0, 2.4, 0.2
    z0 = rd.apex_state(0.0, 0.45, 1.0, -0.1, p)

    def law(z):
        lg = rd.leg(z)
        return kp * (g_td - lg.gamma) - kd * lg.gamma_dot

    def closed_loop(t, z):
        return rd.derivatives(z, rd.saturate(law(z), p), 0.0, False, p)

    sol = solve_ivp(closed_loop, (0, 0.1), z0, method="DOP853", rtol=1e-11, atol=1e-13)
    held, linear = RobotState(z0.copy()), RobotState(z0.copy())
    for _ in range(10):
        held = advance(held, law(held.z), GroundInput(0.0), 1e-2, p, 2e-5, 5e-4)
        linear = advance(linear, TorqueInput(law(linear.z), -kp, -kd), GroundInput(0.0), 1e-2, p, 2e-5, 5e-4)
    err_linear = np.max(np.abs(linear.z - sol.y[:, -1]))
    err_held = np.max(np.abs(held.z - sol.y[:, -1]))
    assert err_linear < 2e-6
    assert err_held > 100 * err_linear
    # the actuator's work is booked with the torque actually applied along the step: the
    # balance closes to 0.5 % of it at these substeps, and converges at fourth order
    def imbalance(sub):
        s = RobotState(z0.copy())
        for _ in range(10):
            s = advance(s, TorqueInput(law(s.z), -kp, -kd), GroundInput(0.0), 1e-2, p, 2e-5, sub)
        return rd.mechanical_energy(s.z, p) - rd.mechanical_energy(z0, p) - (s.E_act - s.E_damp), s.E_act
    coarse, work = imbalance(5e-4)
    fine, _ = imbalance(2.5e-4)
    assert abs(coarse) < 5e-3 * work
    assert abs(fine) < abs(coarse) / 8


def test_leg_meter_integrates_l_dot_squared():
    """L2 = integral of l_dot^2: E_damp = b L2 by construction, and L2 matches an independent
    quadrature of l_dot^2 along a DOP853 flight with an oscillating foot."""
    from scipy.integrate import solve_ivp
    p = RobotParams()
    z0 = rd.apex_state(0.0, 0.5, 1.0, 0.1, p)
    z0[7] += 0.3
    s = RobotState(z0.copy())
    for _ in range(50):
        s = advance(s, 0.5, GroundInput(0.0), 2e-3, p, 2e-5, 2e-4)

    def aug(t, y):
        z = y[:8]
        return np.append(rd.derivatives(z, 0.5, 0.0, False, p), rd.leg(z).l_dot ** 2)

    sol = solve_ivp(aug, (0, 0.1), np.append(z0, 0.0), method="DOP853", rtol=1e-11, atol=1e-14)
    assert s.L2 == pytest.approx(sol.y[8, -1], rel=1e-6)
    assert s.E_damp == pytest.approx(p.b * s.L2, rel=1e-12)


def test_the_written_out_substeps_give_the_numbers_of_the_generic_rk4():
    """advance (RK4 written out on locals, the hot path) against advance_generic (the RK4 of
    _rates as first written): bit for bit, over random states, holds starting and ending,
    saturated and linearised torques, contact and flight steps, fixed and flight substeps."""
    import random

    from robot_fmu.stepper import TorqueInput, advance_generic
    p = RobotParams()
    rng = random.Random(7)
    seen = {"hold starts": 0, "hold ends": 0, "saturated": 0}
    for _ in range(1500):
        z = list(rd.apex_state(0.0, rng.uniform(0.25, 0.35), rng.uniform(-1, 1), rng.uniform(-0.3, 0.3), p))
        z[5], z[7], z[3], z[6] = rng.uniform(-0.01, 0.01), rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-1, 1)
        held = rng.random() < 0.5
        s = RobotState(z, held, 1.0, 2.0, 0.5, -1.0, None, 0.3)
        ground = GroundInput(rng.choice([0.0, rng.uniform(0, 300)]), rng.uniform(-1e5, 0), rng.uniform(-500, 0)) \
            if rng.random() < 0.7 else GroundInput(0.0)
        tau = TorqueInput(rng.uniform(-15, 15), rng.choice([0.0, -30.0]), rng.choice([0.0, -1.0])) \
            if rng.random() < 0.7 else rng.uniform(-15, 15)
        h = rng.choice([2e-4, 2e-3, 1e-2, 3.7e-3])
        a, b = advance(s, tau, ground, h, p, 4e-4, 5e-4), advance_generic(s, tau, ground, h, p, 4e-4, 5e-4)
        assert list(a.z) == list(b.z)
        assert (a.held, a.E_damp, a.E_act, a.E_impact, a.W_ground, a.L2, a.fallen, a.E_law_damping) == \
            (b.held, b.E_damp, b.E_act, b.E_impact, b.W_ground, b.L2, b.fallen, b.E_law_damping)
        seen["hold starts"] += b.held and not held
        seen["hold ends"] += held and not b.held
        seen["saturated"] += abs(getattr(tau, "tau", tau)) > p.tau_max
    assert min(seen.values()) > 20, seen
