"""Tier 1: the two-mass robot's kernel (eqs. 11-15), checked against physical laws.

Independent checks: Newton's law for the whole system (internal leg and hip forces cancel), the
leg geometry by finite differences, the energy balance in flight and stance with b = 0 and
b > 0 integrated by solve_ivp, and the static-friction rule.
"""
import math

import numpy as np
import pytest

from controller.params import MODE_FIXED, ControllerParams
from controller.xmp import GaitController
from orchestrator.reference.engine import ReferenceEngine, stop_after_hops
from orchestrator.reference.plants import RobotPlant
from robot_fmu import dynamics as rd
from robot_fmu.dynamics import I
from robot_fmu.params import RobotParameterError, RobotParams
from terrain_fmu.params import TerrainParams

RNG = np.random.default_rng(7)


def random_state():
    z = rd.apex_state(0.1, 0.3, 0.8, 0.2, RobotParams())
    z[I.XF] += 0.01 * RNG.standard_normal()
    z[I.YF] += 0.02 * RNG.standard_normal()
    z[I.VX:I.VY + 1] += 0.3 * RNG.standard_normal(2)
    z[6:8] += 1.0 * RNG.standard_normal(2)
    return z


@pytest.mark.parametrize("held", [False, True])
def test_internal_forces_cancel(held):
    """Total momentum changes only by gravity, the ground force and (when held) friction."""
    p = RobotParams()
    for _ in range(20):
        z = random_state()
        tau, F_g = RNG.uniform(-5, 5), RNG.uniform(0, 300)
        if held:
            z[I.VXF] = 0.0
        d = rd.derivatives(z, tau, F_g, held, p)
        fx = p.M * d[I.VX] + p.m * d[I.VXF]
        fy = p.M * d[I.VY] + p.m * d[I.VYF]
        friction = rd.friction_force(z, tau, held, p)
        assert fx == pytest.approx(friction, abs=1e-9)
        assert fy == pytest.approx(F_g - (p.M + p.m) * p.g, abs=1e-9)


def test_friction_is_the_force_that_stops_the_free_foot():
    p = RobotParams()
    z = random_state()
    z[I.VXF] = 0.0
    free = rd.derivatives(z, 2.0, 100.0, False, p)
    assert rd.friction_force(z, 2.0, True, p) == pytest.approx(-p.m * free[I.VXF], rel=1e-12)
    assert rd.friction_force(z, 2.0, False, p) == 0.0


def test_leg_geometry_matches_finite_differences():
    z = random_state()
    lg = rd.leg(z)
    assert lg.l == pytest.approx(math.hypot(z[I.XF] - z[I.X], z[I.YF] - z[I.Y]))
    assert z[I.XF] == pytest.approx(z[I.X] + lg.l * math.sin(lg.gamma))
    assert z[I.YF] == pytest.approx(z[I.Y] - lg.l * math.cos(lg.gamma))
    h = 1e-7
    zn = z.copy()
    for pos, vel in ((I.X, I.VX), (I.Y, I.VY), (I.XF, I.VXF), (I.YF, I.VYF)):
        zn[pos] += h * z[vel]
    ln = rd.leg(zn)
    assert (ln.l - lg.l) / h == pytest.approx(lg.l_dot, rel=1e-5, abs=1e-7)
    assert (ln.gamma - lg.gamma) / h == pytest.approx(lg.gamma_dot, rel=1e-5, abs=1e-7)


def test_torque_pushes_foot_forward_and_saturates():
    p = RobotParams(tau_max=3.0)
    z = rd.apex_state(0.0, 0.4, 0.0, 0.0, p)
    d = rd.derivatives(z, 1.0, 0.0, False, p)
    assert d[I.VXF] > 0 > d[I.VX]
    assert rd.saturate(7.0, p) == 3.0 and rd.saturate(-7.0, p) == -3.0 and rd.saturate(1.0, p) == 1.0


@pytest.mark.parametrize("b", [0.0, 3.0])
@pytest.mark.parametrize("tau_s, gamma_td", [(0.0, 0.0), (-1.5, math.radians(8))])
def test_energy_balance_in_flight_and_stance(b, tau_s, gamma_td):
    """E_mech(t) - E_mech(0) = actuator work - leg damping - touchdown loss - work on terrain,
    over several hops through flight and stance."""
    p = RobotParams(b=b)
    ctrl = GaitController(ControllerParams(mode=MODE_FIXED, gamma_td_fixed=gamma_td, tau_s_fixed=tau_s))
    engine = ReferenceEngine(RobotPlant(p), TerrainParams(k_g=2e5, a=0.5), ctrl)
    r = engine.run(rd.apex_state(0.0, 0.32, 0.8 if gamma_td else 0.0, 0.0, p), 5.0, stop=stop_after_hops(3))
    assert r.fall_reason is None and len(r.apexes) >= 3
    E = np.array([rd.mechanical_energy(z, p) for z in r.z])
    flows = r.extra("E_act") - r.extra("E_damp") - r.E_impact - r.extra("W_ground")
    scale = E[0]
    assert np.max(np.abs(E - E[0] - flows)) < 1e-8 * scale
    if b == 0.0:
        assert r.extra("E_damp")[-1] == 0.0
    else:
        assert r.extra("E_damp")[-1] > 0.0
    if tau_s == 0.0 and gamma_td == 0.0:
        assert r.extra("E_act")[-1] == pytest.approx(0.0, abs=1e-12)
    # terrain side: work done on it = its damping + plastic losses + what it still stores
    resid = r.extra("W_ground") - r.extra("D_terrain") - r.E_plastic - r.E_stored
    assert np.max(np.abs(resid)) < 1e-8 * scale


def test_flight_conserves_energy_without_damping_and_loses_it_with():
    """Free flight (no ground) of a foot oscillating on the leg spring."""
    from scipy.integrate import solve_ivp
    for b in (0.0, 3.0):
        p = RobotParams(b=b)
        z0 = rd.apex_state(0.0, 1.0, 1.0, 0.1, p)
        z0[I.VYF] += 0.5  # excite the leg
        aug = lambda t, s: np.append(rd.derivatives(s[:8], 0.0, 0.0, False, p), rd.damping_power(s[:8], p))
        sol = solve_ivp(aug, (0, 0.2), np.append(z0, 0.0), method="DOP853", rtol=1e-11, atol=1e-12)
        E = [rd.mechanical_energy(s[:8], p) for s in sol.y.T]
        loss = sol.y[8]
        assert np.max(np.abs(np.array(E) - E[0] + loss)) < 1e-9
        assert (loss[-1] > 1e-3) == (b > 0)


def test_hold_rule():
    p = RobotParams(F_stick=5.0)
    z = rd.apex_state(0.0, 0.3, 1.0, 0.0, p)
    z[I.VXF] = 2.0
    # a brush below F_stick does not hold the foot
    same, held, lost = rd.update_hold(z, False, 4.9, p)
    assert not held and lost == 0.0 and same[I.VXF] == 2.0
    # reaching F_stick holds it and its horizontal kinetic energy is lost
    stopped, held, lost = rd.update_hold(z, False, 5.0, p)
    assert held and stopped[I.VXF] == 0.0 and lost == pytest.approx(0.5 * p.m * 4.0)
    assert stopped[I.VYF] == z[I.VYF]
    # held: the foot does not move horizontally
    d = rd.derivatives(stopped, 1.0, 50.0, True, p)
    assert d[I.XF] == 0.0 and d[I.VXF] == 0.0
    # below F_stick again it is released
    _, held, lost = rd.update_hold(stopped, True, 4.0, p)
    assert not held and lost == 0.0


def test_fall_detection_names_the_reason():
    p = RobotParams()
    z = rd.apex_state(0.0, 0.32, 0.0, 0.0, p)
    assert rd.fall_reason(z, p) is None
    low = rd.apex_state(0.0, 0.05, 0.0, 0.0, p)
    assert "body height" in rd.fall_reason(low, p)
    tilted = rd.apex_state(0.0, 0.32, 0.0, 1.2, p)
    assert "leg angle" in rd.fall_reason(tilted, p)
    z_nan = z.copy()
    z_nan[I.VX] = math.nan
    assert "non-finite" in rd.fall_reason(z_nan, p)
    short = z.copy()
    short[I.YF] = z[I.Y] - 0.05
    assert "leg length" in rd.fall_reason(short, p)


def test_open_loop_run_that_falls_stops_with_reason_time_and_hop():
    """Soft ground and a braking torque: the open-loop gait collapses; the run says why."""
    p = RobotParams()
    ctrl = GaitController(ControllerParams(mode=MODE_FIXED, gamma_td_fixed=math.radians(8), tau_s_fixed=-1.0))
    engine = ReferenceEngine(RobotPlant(p), TerrainParams(k_g=8e4, a=1.0), ctrl)
    r = engine.run(rd.apex_state(0, 0.32, 1.0, 0, p), 10.0, stop=stop_after_hops(20))
    assert r.stopped_by == "fall"
    fall = r.events_named("fall")[0]
    assert "body height" in r.fall_reason
    assert 0 < fall.t < 10.0
    assert np.all(np.isfinite(r.z))


@pytest.mark.parametrize("name, value", [
    ("M", 0.0), ("M", -1.0), ("m", math.nan), ("L", math.inf), ("k", -5.0), ("b", -0.1),
    ("g", math.nan), ("tau_max", 0.0), ("F_stick", -1.0), ("gamma_fall", 2.0), ("k", "stiff"),
])
def test_invalid_robot_parameters_name_themselves(name, value):
    with pytest.raises(RobotParameterError) as err:
        RobotParams(**{name: value})
    assert name in str(err.value) and repr(value) in str(err.value)
