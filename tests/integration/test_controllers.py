"""MP and x-MP: the kernels against independent results, and the paper's locomotion runs.

Independent references: a second integration (Radau) of the nominal stance, the nominal model
fed to the identification, energy conservation of a lossless gait (eq. 26's passive case), and
the co-simulated Figs. 7 and 8 judged against the set points.
"""
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller.params import ControllerParams
from controller.stance_model import BodyState, NominalModel, ground_reaction, predict_apex, stance_rhs
from controller.xmp import (
    HoppingController,
    Sensors,
    desired_energy,
    identify_consistent,
    identify_paper,
    liftoff_energy,
    stance_torque,
)
from orchestrator.runs.execute import run_scenario
from orchestrator.runs.metrics import region_stats, regions
from orchestrator.runs.spec import load_scenario

ROOT = Path(__file__).resolve().parents[2]
NOMINAL = NominalModel(M=4.0, L=0.30, k=12000.0, b=3.0, g=9.81)


def apex_sensors(y, vx, p, gamma=0.0):
    """Sensor signals at an apex: body at y moving at vx, leg at free length and angle gamma."""
    return Sensors(y, vx, 0.0, gamma, 0.0, p.L, 0.0, y - p.L * math.cos(gamma), vx, 0.0, 0.0)


def radau_apex(lo: BodyState, gamma_td, tau, m: NominalModel):
    """The same nominal gait integrated independently: closed-form flight, Radau stance."""
    y_td = m.L * math.cos(gamma_td)
    vy_td = -math.sqrt(lo.vy ** 2 + 2 * m.g * (lo.y - y_td))
    lift = lambda t, s: ground_reaction(s, tau, m)
    lift.terminal, lift.direction = True, -1
    sol = solve_ivp(lambda t, s: stance_rhs(t, s, tau, m), (0, 1), [-m.L * math.sin(gamma_td), y_td, lo.vx, vy_td, 0],
                    method="Radau", events=[lift], rtol=1e-11, atol=1e-13)
    px, py, vx, vy, _ = sol.y_events[0][0]
    return py + vy * vy / (2 * m.g), vx, sol.t_events[0][0]


def brute_force_root(miss, gmax, ref, cells=8, fine=20001):
    """The root of miss nearest to ref (ties: larger), by scanning a fine grid (independent of
    the solver's cell search and Brent)."""
    g = np.linspace(-gmax, gmax, fine)
    v = np.array([miss(x) for x in g])
    idx = np.nonzero(np.sign(v[:-1]) * np.sign(v[1:]) <= 0)[0]
    roots = [g[i] - v[i] * (g[i + 1] - g[i]) / (v[i + 1] - v[i]) if v[i + 1] != v[i] else g[i] for i in idx]
    return min(roots, key=lambda r: (abs(r - ref), -r)) if roots else None


@pytest.mark.parametrize("ref", [0.0, 0.2, -0.15, 0.25])
@pytest.mark.parametrize("shape", ["monotonic", "three roots", "double"])
def test_touchdown_angle_search_finds_the_root_nearest_the_last_angle(ref, shape):
    from controller.xmp import solve_touchdown_angle
    gmax = 0.26
    miss = {"monotonic": lambda g: 0.5 * (g - 0.05),
            "three roots": lambda g: (g + 0.2) * (g - 0.02) * (g - 0.21),
            "double": lambda g: (g - 0.1) * (g + 0.12)}[shape]
    got = solve_touchdown_angle(miss, gmax, ref, fallback=0.0)
    assert got == pytest.approx(brute_force_root(miss, gmax, ref), abs=1e-6)


def test_touchdown_angle_search_without_a_root_minimises_the_miss():
    from controller.xmp import solve_touchdown_angle
    got = solve_touchdown_angle(lambda g: (g - 0.1) ** 2 + 0.01, 0.26, 0.0, fallback=0.0)
    assert got == pytest.approx(0.1, abs=1e-6)
    assert solve_touchdown_angle(lambda g: math.inf, 0.26, 0.0, fallback=0.07) == 0.07


def test_torque_jacobian_is_the_derivative_of_the_torque_law():
    """Central differences of torque_law against torque_jacobian, in flight and in stance; the
    command torque() is the law limited to tau_max."""
    p = ControllerParams(mode=1)
    c = HoppingController(p)
    c.gamma_td = 0.12
    s = Sensors(0.3, 0.8, 0.1, -0.05, 3.0, 0.29, 0.1, 0.01, 0.8, 0.1, 0.0)
    d = 1e-6
    plus = lambda **kw: c.torque_law(Sensors(**{**vars(s), **kw}))
    for phase in (0, 1):
        c.phase = phase
        dg = (plus(gamma=s.gamma + d) - plus(gamma=s.gamma - d)) / (2 * d)
        dgd = (plus(gamma_dot=s.gamma_dot + d) - plus(gamma_dot=s.gamma_dot - d)) / (2 * d)
        assert c.torque_jacobian(s) == pytest.approx((dg, dgd), abs=1e-6)
        assert c.torque(s) == max(-p.tau_max, min(p.tau_max, c.torque_law(s)))


def test_metered_integrals_replace_the_sums_of_samples():
    """With the host's meters (set_integrals) the gait integrals are the meters' readings, not
    trapezoidal sums: a sample stream whose sums would differ leaves them untouched."""
    p = ControllerParams(mode=1)
    c = HoppingController(p)
    sens = Sensors(0.32, 1.0, 0.0, 0.0, 0.0, p.L, 0.0, 0.32 - p.L, 1.0, 0.0, 0.0)
    c.start(0.0, sens)
    c.set_integrals(1.5, 0.25, -0.5)
    c.sample(0.01, Sensors(0.32, 1.0, -0.1, 0.0, 2.0, p.L, 1.0, 0.02, 1.0, -0.1, 0.0))
    assert (c.W, c.L2, c.A) == (1.5, 0.25, -0.5)


@pytest.mark.parametrize("gamma_td", [-0.2, -0.05, 0.0, 0.1, 0.2])
@pytest.mark.parametrize("tau", [-3.0, 0.0, 2.0])
def test_stance_prediction_matches_an_independent_radau_stance(gamma_td, tau):
    """The controller's fixed-step RK4 stance (STANCE_DT) with its liftoff located inside a
    step agrees with Radau at rtol 1e-11: liftoff time 1e-7 s, apex 1e-7 m and 1e-6 m/s."""
    lo = BodyState(0.29, 0.8, 0.9)
    pred = predict_apex(lo, gamma_td, tau, NOMINAL)
    h, vx, T = radau_apex(lo, gamma_td, tau, NOMINAL)
    assert pred.ok
    assert pred.stance_time == pytest.approx(T, abs=1e-7)
    assert pred.apex_height == pytest.approx(h, abs=1e-7)
    assert pred.apex_vx == pytest.approx(vx, abs=1e-6)


@pytest.mark.parametrize("h_des, vx_des, mode", [(0.32, 0.8, 0), (0.34, 0.8, 1), (0.30, 1.2, 0)])
def test_touchdown_angle_solver_hits_the_nominal_prediction(h_des, vx_des, mode):
    p = ControllerParams(mode=mode)
    c = HoppingController(p)
    c.h_des, c.vx_des = h_des, vx_des
    c.start(0.0, apex_sensors(0.32, 1.0, p))
    assert abs(c.gamma_td) <= p.gamma_max
    lo = BodyState(0.32, 1.0, 0.0)
    pred = predict_apex(lo, c.gamma_td, c.planned_tau_s, c.model())
    assert pred.apex_height == pytest.approx(h_des, abs=1e-4)
    # an independent integration of the same nominal gait agrees with the prediction
    h, vx, T = radau_apex(lo, c.gamma_td, c.planned_tau_s, c.model())
    assert h == pytest.approx(pred.apex_height, abs=1e-6)
    assert vx == pytest.approx(pred.apex_vx, abs=1e-6)
    assert T == pytest.approx(pred.stance_time, abs=2e-7)   # RK4 at STANCE_DT: 1e-7 s


def test_identification_returns_k_and_b_for_a_stance_of_the_nominal_model():
    lo = BodyState(0.32, 0.8, 0.0)
    gait = predict_apex(lo, 0.12, -0.5, NOMINAL)            # "measured": the nominal plant itself
    E_loss = NOMINAL.b * gait.l_dot_sq                       # its damping loss (no ground loss)
    k, b = identify_consistent(NOMINAL.k, gait.stance_time, gait.l_dot_sq, gait.stance_time, E_loss)
    assert (k, b) == (pytest.approx(NOMINAL.k, rel=1e-12), pytest.approx(NOMINAL.b, rel=1e-12))
    # from a wrong start the fixed point k' <- k' (T_pred / T)^2 is the true k
    k_est = 0.6 * NOMINAL.k
    for _ in range(8):
        model = NominalModel(NOMINAL.M, NOMINAL.L, k_est, NOMINAL.b, NOMINAL.g)
        pred = predict_apex(lo, 0.12, -0.5, model)
        k_est, b_est = identify_consistent(k_est, pred.stance_time, pred.l_dot_sq, gait.stance_time, E_loss)
    assert k_est == pytest.approx(NOMINAL.k, rel=1e-4)
    # the paper's closed forms (harmonic stance, eqs. 16 and 18-20) do not return k and b
    y_min = _lowest_body_height(lo, 0.12, -0.5, NOMINAL)
    k_paper, b_paper = identify_paper(NOMINAL.M, NOMINAL.L, gait.stance_time, y_min, E_loss)
    # measured on this gait: k' = 0.80 k, b' = 0.945 b (0.72 k and 0.965 b hopping in place):
    # the stance (64 ms) is longer than the harmonic half period pi sqrt(M/k) = 57 ms, since
    # gravity and damping act too, and L - y_min is not the leg compression of a SLIP stance
    half_period = math.pi * math.sqrt(NOMINAL.M / NOMINAL.k)
    assert gait.stance_time > 1.1 * half_period
    assert k_paper / NOMINAL.k == pytest.approx(0.80, abs=0.02)
    assert b_paper / NOMINAL.b == pytest.approx(0.945, abs=0.02)
    assert abs(k_paper / NOMINAL.k - 1) > 0.15


def _lowest_body_height(lo, gamma_td, tau, m):
    y_td = m.L * math.cos(gamma_td)
    vy_td = -math.sqrt(lo.vy ** 2 + 2 * m.g * (lo.y - y_td))
    lift = lambda t, s: ground_reaction(s, tau, m)
    lift.terminal, lift.direction = True, -1
    sol = solve_ivp(lambda t, s: stance_rhs(t, s, tau, m), (0, 1), [-m.L * math.sin(gamma_td), y_td, lo.vx, vy_td, 0],
                    events=[lift], rtol=1e-11, atol=1e-13, dense_output=True)
    t = np.linspace(0, sol.t_events[0][0], 2001)
    return float(np.min(sol.sol(t)[1]))


def test_stance_torque_is_zero_for_a_lossless_gait_at_the_set_point():
    """Eq. (26)'s passive case: no losses and E_lo = E_des give tau_s = 0 (foot mass -> 0)."""
    p = ControllerParams(mode=0, b=0.0, m=1e-9)
    c = HoppingController(p)
    c.h_des, c.vx_des = 0.32, 0.8
    c.start(0.0, apex_sensors(0.32, 0.8, p))
    assert abs(c.planned_tau_s) < 1e-6
    # and directly from the formulas
    E_des = desired_energy(0.32, 0.8, 0.1, p.M, p.m, p.L, p.g)
    E_lo = liftoff_energy(apex_sensors(0.32, 0.8, p), p.M, p.m, p.L, p.k, p.g)
    assert stance_torque(E_des - E_lo, -0.2, p.tau_max) == pytest.approx(0.0, abs=1e-6)
    # losses to make up need a negative torque over a negative sweep
    assert stance_torque(0.1, -0.2, p.tau_max) == pytest.approx(-0.5)
    assert stance_torque(100.0, -0.2, p.tau_max) == -p.tau_max


@pytest.fixture(scope="module")
def fig7(tmp_path_factory):
    scenario = load_scenario(str(ROOT / "scenarios" / "fig7.toml"))
    results = run_scenario(scenario, str(tmp_path_factory.mktemp("fig7")), progress=False)
    return {r.name: r for r in results}


def final_errors(result):
    out = []
    for _run, _k, key, group in regions(result.hops):
        st = region_stats(group)
        out.append((key, st))
    return out


@pytest.mark.slow
def test_fig7_xmp_settles_on_every_ground(fig7):
    res = fig7["xmp"]
    assert res.outcome.ok, res.outcome.describe()
    errs = final_errors(res)
    assert [key[0] for key, _ in errs] == [4e5, 2e5, 8e4]
    for key, st in errs:
        assert abs(st["dh"]) < 1e-3, (key, st)
        assert abs(st["dv"]) < 0.03, (key, st)


@pytest.mark.slow
def test_fig7_mp_ends_further_from_the_set_point_than_xmp(fig7):
    mp, xmp = final_errors(fig7["mp"]), final_errors(fig7["xmp"])
    for (key, a), (_, b) in zip(mp, xmp):
        dist_mp = math.hypot(a["dh"] / 5e-3, a["dv"] / 0.02)     # in units of the settling band
        dist_xmp = math.hypot(b["dh"] / 5e-3, b["dv"] / 0.02)
        assert dist_mp > dist_xmp, (key, a, b)
        assert abs(a["dh"]) > abs(b["dh"])


@pytest.mark.slow
def test_fig8_xmp_holds_every_region_within_3_mm_inside_the_torque_limit(tmp_path):
    scenario = load_scenario(str(ROOT / "scenarios" / "fig8.toml"))
    res = run_scenario(scenario, str(tmp_path), progress=False)[0]
    assert res.outcome.ok, res.outcome.describe()
    errs = final_errors(res)
    assert len(errs) == 6
    for key, st in errs:
        assert abs(st["dh"]) < 3e-3, (key, st)
    tau_max = ControllerParams().tau_max
    taus = [r["tau_s"] for r in res.hops[1:]]
    assert max(abs(t) for t in taus) < tau_max
