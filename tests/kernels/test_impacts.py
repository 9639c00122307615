"""Tier 1 and 4: impacts on the viscoplastic terrain, checked against independent results.

Independent references used here: the figures quoted in docs/physics.md (computed outside this code),
a Hunt-Crossley ODE written out in the test itself, the ball's own kinetic and potential energy,
and a second integrator (Radau against DOP853).
"""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from orchestrator.reference import experiments as ex
from orchestrator.reference.engine import ReferenceEngine, stop_on
from orchestrator.reference.plants import BallPlant
from terrain_fmu import law
from terrain_fmu.contact import Terrain, reach_max_compression, start_instance
from terrain_fmu.params import YE_RULE_EXACT, YE_RULE_PAPER, TerrainParams

G = 9.81


@pytest.fixture(scope="module")
def fig4_impacts():
    return ex.fig4()


def test_ball_figures_quoted_in_physics_md(fig4_impacts):
    hc = fig4_impacts[0]
    assert hc.lambda_r == 1.0
    assert hc.v_in == pytest.approx(3.132, abs=5e-4)
    assert hc.y_max * 1e3 == pytest.approx(25.19, abs=5e-3)
    assert hc.v_out / hc.v_in == pytest.approx(0.583, abs=5e-4)


def test_every_fig4_impact_balances_its_energy(fig4_impacts):
    """Kinetic energy in - out + potential change = damping + plastic losses, to 1e-6."""
    m = 1.0
    for imp in fig4_impacts:
        r = imp.result
        td = r.events_named("touchdown")[0].t
        k = int(np.searchsorted(r.t, td))
        z_in, z_out = r.z[k], r.z[-1]
        ke = 0.5 * m * (z_in[3] ** 2 - z_out[3] ** 2)
        pe = m * G * (z_in[1] - z_out[1])
        assert ke + pe == pytest.approx(imp.E_damping + imp.E_plastic, rel=1e-6), imp.lambda_r


def test_fig4_depths_follow_the_exact_rule(fig4_impacts):
    """Permanent depth y_e = y_max (1 - (1/lambda_r)^(1/n)) for a fresh surface, lambda_c = 1."""
    for imp in fig4_impacts:
        assert imp.y_e == pytest.approx(imp.y_max * (1 - (1 / imp.lambda_r) ** (1 / 1.5)), rel=1e-12)
        assert 0.0 <= imp.y_e <= imp.y_max
    # stiffer restitution leaves a deeper crater and returns less energy
    assert all(a.y_e < b.y_e and a.v_out > b.v_out for a, b in zip(fig4_impacts, fig4_impacts[1:]))
    # plastic loss is F_peak (y_e - 0) / (n + 1) with F_peak = k_g y_max^n (eq. 9 at y_dot = 0)
    for imp in fig4_impacts:
        F_peak = 8e4 * imp.y_max ** 1.5
        assert imp.E_plastic == pytest.approx(F_peak * imp.y_e / 2.5, rel=1e-12)


def _hunt_crossley_drop(k_g, c_a, n, height):
    """A ball on a plain Hunt-Crossley ground (eq. 4-5), written out independently."""
    b_g = 1.5 * c_a * k_g
    v0 = -math.sqrt(2 * G * height)

    def rhs(t, s):
        y, v = s  # y: ball height, v: its velocity (up)
        d, d_dot = -y, -v
        F = max(0.0, (k_g + b_g * d_dot) * d ** n) if d > 0 else 0.0
        return [v, F - G]

    out = lambda t, s: s[0]
    out.terminal, out.direction = True, 1
    bottom = lambda t, s: s[1]
    bottom.direction = 1
    sol = solve_ivp(rhs, (0, 1), [0.0, v0], events=[out, bottom], method="Radau", rtol=1e-11, atol=1e-13,
                    first_step=1e-8)
    # both the leaving time and the end of the run are a root of y: skip the start at y = 0
    y_max = -sol.y_events[1][0][0]
    return y_max, sol.y[1, -1]


@pytest.mark.parametrize("k_g, c_a, n", [(8e4, 0.2, 1.5), (4e5, 0.1, 1.5), (2e5, 0.3, 1.2)])
def test_a_zero_reduces_to_hunt_crossley(k_g, c_a, n):
    """With a = 0 the recursion (8) keeps lambda = 1: the impact is plain Hunt-Crossley."""
    height = 0.3
    y_max_hc, v_out_hc = _hunt_crossley_drop(k_g, c_a, n, height)
    engine = ReferenceEngine(BallPlant(), TerrainParams(k_g=k_g, c_a=c_a, n=n, a=0.0, beta=2.0))
    r = engine.run([0.0, height, 0.0, 0.0], 2.0, stop=stop_on("end_of_restitution"))
    imp = r.impacts[0]
    assert imp.lambda_c == imp.lambda_r == 1.0
    assert imp.y_e == 0.0 and r.E_plastic[-1] == 0.0
    assert imp.y_max == pytest.approx(y_max_hc, rel=1e-7)
    assert r.z[-1, 3] == pytest.approx(v_out_hc, rel=1e-6)


def test_force_is_continuous_at_max_compression_under_exact_rule_and_jumps_under_paper_rule():
    for lr in (1.5, 2.0, 4.0):
        p = TerrainParams(k_g=8e4, lambda_c_fixed=1.0, lambda_r_fixed=lr, ye_rule=YE_RULE_EXACT)
        inst = start_instance(1, 0.0, 1.0, p)
        y_max = 0.02
        F_c = law.force(y_max, 0.0, inst.spring)
        rest, _ = reach_max_compression(inst, y_max)
        assert law.force(y_max, 0.0, rest.spring) == pytest.approx(F_c, rel=1e-12)
        paper, _ = reach_max_compression(
            start_instance(1, 0.0, 1.0, p.replaced(ye_rule=YE_RULE_PAPER)), y_max)
        jump = law.force(y_max, 0.0, paper.spring) / F_c
        # (lambda_r / lambda_c)^(1 - n/2): +19 % for a ratio of 2 with n = 1.5 (docs/physics.md)
        assert jump == pytest.approx(lr ** 0.25, rel=1e-12)
    assert 2.0 ** 0.25 == pytest.approx(1.19, abs=5e-3)


def test_paper_rule_is_exact_for_n_equal_two():
    p = TerrainParams(n=2.0, lambda_c_fixed=1.2, lambda_r_fixed=2.5)
    a = law.y_e_exact(0.03, 0.004, 1.2, 2.5, 2.0)
    b = law.y_e_paper(0.03, 0.004, 1.2, 2.5)
    assert a == pytest.approx(b, rel=1e-14)
    assert p.n == 2.0


def test_paper_rule_ball_drop_still_balances_energy():
    """The paper's rule makes the force jump, but the bookkeeping still closes (the plastic
    loss is the difference of the two springs' stored energies)."""
    imp = ex.ball_drop(2.0, ye_rule=YE_RULE_PAPER)
    r = imp.result
    k = int(np.searchsorted(r.t, r.events_named("touchdown")[0].t))
    ke = 0.5 * (r.z[k, 3] ** 2 - r.z[-1, 3] ** 2)
    pe = G * (r.z[k, 1] - r.z[-1, 1])
    assert ke + pe == pytest.approx(imp.E_damping + imp.E_plastic, rel=1e-6)
    assert imp.y_e == pytest.approx(imp.y_max * (1 - math.sqrt(0.5)), rel=1e-12)


def test_sampled_terrain_agrees_with_event_driven_engine():
    """A scripted ball against the sampled Terrain (fixed step, semi-implicit Euler) matches
    the event-driven reference: a second, independent integration of the same impact."""
    imp = ex.ball_drop(2.0)
    terrain = Terrain(TerrainParams(k_g=8e4, lambda_c_fixed=1.0, lambda_r_fixed=2.0))
    h, t, y, v = 2e-6, 0.0, 0.0, -imp.v_in
    res = terrain.sample(t, 0.0, y, v)
    while True:
        v += (res.F - G) * h
        y += v * h
        t += h
        res = terrain.sample(t, 0.0, y, v)
        if res.phase == -1 and t > 1e-3:
            break
    point = terrain.memory.points()[0]
    assert point.y_e == pytest.approx(imp.y_e, rel=2e-4)
    assert v == pytest.approx(imp.v_out, rel=2e-4)
    assert res.E_plastic == pytest.approx(imp.E_plastic, rel=5e-4)
    assert res.E_damping == pytest.approx(imp.E_damping, rel=5e-4)


@pytest.mark.slow
def test_fig5_drop_recompresses_and_agrees_with_a_second_integrator():
    dop = ex.robot_drop()
    rad = ex.robot_drop(method="Radau", rtol=1e-9, atol=1e-12)
    rows_d, rows_r = ex.fig5_rows(dop), ex.fig5_rows(rad)
    assert len(rows_d) >= 4, "Fig. 5 shows many recompressions"
    assert len(rows_d) == len(rows_r)
    for a, b in zip(rows_d, rows_r):
        assert a[0] == b[0]
        assert np.allclose(a[1:], b[1:], rtol=1e-5, atol=1e-9)
    # eq. (7)-(8): lambda_c^i = lambda_r^{i-1}, lambda_r^i = 1 + a (1 - exp(-i beta))
    for k, (i, y_start, y_max, y_e, lc, lr) in enumerate(rows_d):
        assert i == k + 1
        assert lr == pytest.approx(1 + 0.5 * (1 - math.exp(-i)), rel=1e-12)
        assert lc == (1.0 if i == 1 else rows_d[k - 1][5])
        assert y_start == (0.0 if i == 1 else rows_d[k - 1][3])
        assert y_start <= y_e <= y_max
    # y_e never decreases from instance to instance
    assert all(b[3] >= a[3] for a, b in zip(rows_d, rows_d[1:]))
