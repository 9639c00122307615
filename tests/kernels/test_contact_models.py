"""Tier 1: the three contact models of TerrainParams.model (viscoplastic, Hunt-Crossley,
Kelvin-Voigt): limit cases against closed forms, equalities between the models, energy balance.

Independent references: the undamped and the damped linear oscillator under gravity in closed
form (Kelvin-Voigt ball), the exact HC/VP identity derived from eqs. (7), (8) and (10) with
lambda = 1, and the energy balance m g h0 = E_mech + terrain losses + stored energy.
"""
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from orchestrator.reference.engine import ReferenceEngine, stop_on
from orchestrator.reference.plants import BallParams, BallPlant
from terrain_fmu import law
from terrain_fmu.contact import Terrain
from terrain_fmu.params import (
    MODEL_HUNT_CROSSLEY,
    MODEL_KELVIN_VOIGT,
    MODEL_VISCOPLASTIC,
    YE_RULE_EXACT,
    YE_RULE_PAPER,
    TerrainParameterError,
    TerrainParams,
)
from terrain_fmu.terrain_slave import TerrainSlave

G = 9.81


def drop(params, height=0.3, mass=1.0, stop="end_of_restitution", t_end=5.0):
    """A ball of `mass` kg dropped from `height` m on the reference engine (exact events)."""
    engine = ReferenceEngine(BallPlant(BallParams(m=mass, g=G)), params, max_step=1e-4)
    return engine.run([0.0, height, 0.0, 0.0], t_end, stop=None if stop is None else stop_on(stop))


def test_undamped_kelvin_voigt_returns_the_impact_speed_after_the_oscillator_time():
    """c_a = 0: F = k y; the ball leaves at the speed it came with, after
    (pi + 2 atan(y_s w / v)) / w, y_s = m g / k, w = sqrt(k / m) (a linear spring under gravity)."""
    k, m, h = 2e4, 0.5, 0.3
    r = drop(TerrainParams(model=MODEL_KELVIN_VOIGT, n=1.0, k_g=k, c_a=0.0), height=h, mass=m)
    t_td = r.events_named("touchdown")[0].t
    t_lo = r.events_named("end_of_restitution")[0].t
    v = math.sqrt(2 * G * h)
    w, y_s = math.sqrt(k / m), m * G / k
    assert t_lo - t_td == pytest.approx((math.pi + 2 * math.atan(y_s * w / v)) / w, rel=1e-7)
    assert r.z[-1, 3] == pytest.approx(v, rel=1e-8)
    assert r.extra("D_terrain")[-1] == pytest.approx(0.0, abs=1e-12)
    assert r.E_plastic[-1] == 0.0


def damped_oscillator_exit(k, c, m, v):
    """Closed form: a mass m enters y = 0 at speed v (depth rate) onto F = k y + c y_dot under
    gravity; returns (F just after touchdown, separation time, exit speed at y = 0).

    Underdamped y'' + 2 z w y' + w^2 y = g: y = y_s + e^(-z w t)(A cos(wd t) + B sin(wd t)). The
    ball separates where k y + c y_dot falls to 0 (y > 0), then flies ballistically to y = 0."""
    w = math.sqrt(k / m)
    z = c / (2 * math.sqrt(k * m))
    wd = w * math.sqrt(1 - z * z)
    y_s = m * G / k
    A = -y_s
    B = (v + z * w * A) / wd

    def y(t):
        return y_s + math.exp(-z * w * t) * (A * math.cos(wd * t) + B * math.sin(wd * t))

    def yd(t):
        e = math.exp(-z * w * t)
        return e * (-z * w * (A * math.cos(wd * t) + B * math.sin(wd * t))
                    + wd * (-A * math.sin(wd * t) + B * math.cos(wd * t)))

    f = lambda t: k * y(t) + c * yd(t)   # noqa: E731
    # the force is positive from touchdown until after maximum compression: bracket its zero
    ts = np.linspace(1e-9, 2 * math.pi / wd, 20001)
    k0 = next(j for j in range(1, len(ts)) if f(ts[j]) <= 0.0 and yd(ts[j]) < 0)
    t_sep = brentq(f, ts[k0 - 1], ts[k0], xtol=1e-15)
    v_sep, y_sep = yd(t_sep), y(t_sep)
    return c * v, t_sep, math.sqrt(v_sep ** 2 - 2 * G * y_sep)


def test_damped_kelvin_voigt_matches_the_closed_form_oscillator():
    k, c_a, m, h = 2e4, 0.002, 0.5, 0.3
    c = 1.5 * c_a * k                                    # eq. (5) kept: b_g = 1.5 c_a k_g, N s/m
    r = drop(TerrainParams(model=MODEL_KELVIN_VOIGT, n=1.0, k_g=k, c_a=c_a), height=h, mass=m)
    v = math.sqrt(2 * G * h)
    F0, t_sep, v_exit = damped_oscillator_exit(k, c, m, v)
    t_td = r.events_named("touchdown")[0].t
    at_td = r.F[r.t == t_td]                                 # the rows before and after the event
    assert min(at_td) == 0.0 and max(at_td) == pytest.approx(F0, rel=1e-9)   # KV jumps to c v
    clamp = [e.t for e in r.events_named("clamp")]
    assert clamp and clamp[0] - t_td == pytest.approx(t_sep, rel=1e-6)
    assert r.z[-1, 3] == pytest.approx(v_exit, rel=1e-7)
    assert v_exit < 0.9 * v                                  # the damping did take energy out


@pytest.mark.parametrize("params", [
    TerrainParams(model=MODEL_VISCOPLASTIC, k_g=8e4, a=1.0, beta=1.0),
    TerrainParams(model=MODEL_VISCOPLASTIC, k_g=8e4, a=1.0, beta=1.0, ye_rule=YE_RULE_PAPER),
    TerrainParams(model=MODEL_HUNT_CROSSLEY, k_g=8e4, c_a=0.3),
    TerrainParams(model=MODEL_KELVIN_VOIGT, n=1.0, k_g=2e4, c_a=0.002),
], ids=["viscoplastic", "viscoplastic-paper-rule", "hunt-crossley", "kelvin-voigt"])
def test_every_model_balances_energy_over_several_bounces(params):
    """m g h0 = E_mech + terrain damping + plastic loss + stored energy, at every sample of a
    ball bouncing on one spot (several impact instances)."""
    m, h = 1.0, 0.3
    r = drop(params, height=h, mass=m, stop=None, t_end=1.2)
    assert len(r.impacts) >= 3
    E_mech = 0.5 * m * (r.z[:, 2] ** 2 + r.z[:, 3] ** 2) + m * G * r.z[:, 1]
    total = E_mech + r.extra("D_terrain") + r.E_plastic + r.E_stored
    assert np.max(np.abs(total - m * G * h)) < 1e-7 * m * G * h
    lost = r.extra("D_terrain")[-1] + r.E_plastic[-1]
    assert lost > 0.05 * m * G * h
    if params.model != MODEL_VISCOPLASTIC:
        assert r.E_plastic[-1] == 0.0 and all(imp.y_e == 0.0 for imp in r.impacts if imp.y_e == imp.y_e)
    else:
        assert r.E_plastic[-1] > 0.0 and r.impacts[-1].y_e > 0.0


def sampled(params, path, x=0.0):
    """The sampled Terrain along a foot path [(t, foot_y, foot_vy)]: the list of results."""
    terrain = Terrain(params)
    return [terrain.sample(t, x, y, vy) for t, y, vy in path]


def bouncing_path(h=1e-5, t_end=0.08):
    """A foot path with two contacts on one spot and a recompression in each (y = -depth)."""
    t = np.arange(0.0, t_end, h)
    depth = 0.004 * np.sin(2 * math.pi * t / 0.04) + 0.0012 * np.sin(2 * math.pi * t / 0.007) - 0.0005
    rate = 0.004 * 2 * math.pi / 0.04 * np.cos(2 * math.pi * t / 0.04) \
        + 0.0012 * 2 * math.pi / 0.007 * np.cos(2 * math.pi * t / 0.007)
    return list(zip(t, -depth, -rate))


@pytest.mark.parametrize("rule", [YE_RULE_EXACT, YE_RULE_PAPER])
@pytest.mark.parametrize("same", [dict(a=0.0, beta=1.0), dict(a=2.0, beta=0.0),
                                  dict(a=0.0, lambda_c_fixed=1.0, lambda_r_fixed=1.0)],
                         ids=["a=0", "beta=0", "lambda=1"])
def test_hunt_crossley_is_the_viscoplastic_law_without_hardening(rule, same):
    """With lambda_r = 1 (a = 0, or beta = 0, eq. 8; or fixed lambdas of 1) eq. (10) and its
    exact form both give y_e^i = y_e^{i-1} = 0: the viscoplastic law IS Hunt-Crossley, bit for
    bit, recompressions included, under either y_e rule."""
    path = bouncing_path()
    vp = sampled(TerrainParams(k_g=8e4, ye_rule=rule, **same), path)
    hc = sampled(TerrainParams(k_g=8e4, model=MODEL_HUNT_CROSSLEY), path)
    assert max(r.impact_index for r in hc) >= 3                       # recompressions happened
    assert [(r.F, r.E_damping, r.E_stored, r.impact_index, r.phase) for r in vp] \
        == [(r.F, r.E_damping, r.E_stored, r.impact_index, r.phase) for r in hc]
    assert all(r.E_plastic == 0.0 and r.surface_y == 0.0 for r in hc)


def test_hunt_crossley_and_viscoplastic_differ_only_from_the_first_maximum_compression():
    path = bouncing_path()
    vp = sampled(TerrainParams(k_g=8e4, a=1.0, beta=1.0), path)
    hc = sampled(TerrainParams(k_g=8e4, model=MODEL_HUNT_CROSSLEY), path)
    first_max = next(k for k, r in enumerate(vp) if r.phase == 1)
    assert [r.F for r in vp[:first_max]] == [r.F for r in hc[:first_max]]
    assert vp[first_max].F != hc[first_max].F


def test_kelvin_voigt_is_not_hunt_crossley_with_n_equal_one():
    """HC with n = 1 damps with b y_dot y, KV with b y_dot: equal springs, different forces."""
    s_kv = law.Spring(0.0, 2e4, 100.0, 1.0, linear_damping=True)
    s_hc = law.Spring(0.0, 2e4, 100.0, 1.0)
    assert law.force(0.002, 0.5, s_kv) == pytest.approx(2e4 * 0.002 + 100.0 * 0.5)
    assert law.force(0.002, 0.5, s_hc) == pytest.approx((2e4 + 100.0 * 0.5) * 0.002)
    assert law.force(0.002, 0.0, s_kv) == law.force(0.002, 0.0, s_hc)


@pytest.mark.parametrize("model,n", [(MODEL_HUNT_CROSSLEY, 1.5), (MODEL_KELVIN_VOIGT, 1.0),
                                     (MODEL_VISCOPLASTIC, 1.5)])
def test_sampled_energy_bookkeeping_closes_for_every_model(model, n):
    """integral F dy (trapezoid over the samples) == E_damping + E_plastic + E_stored, to the
    trapezoid error, which falls about 4x when the step halves."""
    errors = []
    for h in (2e-5, 1e-5):
        path = bouncing_path(h)
        kw = dict(a=1.0) if model == MODEL_VISCOPLASTIC else {}
        res = sampled(TerrainParams(k_g=8e4 if n != 1.0 else 3e3, c_a=0.2 if n != 1.0 else 0.004, n=n,
                                    model=model, **kw), path)
        ys = -np.array([p[1] for p in path])
        F = np.array([r.F for r in res])
        work = float(np.sum(0.5 * (F[1:] + F[:-1]) * np.diff(ys)))
        last = res[-1]
        errors.append(work - (last.E_damping + last.E_plastic + last.E_stored))
        assert last.E_damping > 0.05 * work
    assert abs(errors[1]) < 2e-3 * work
    assert abs(errors[1]) < 0.5 * abs(errors[0]) or abs(errors[1]) < 1e-6 * work


def test_kelvin_voigt_partials_match_finite_differences():
    s = law.Spring(0.001, 2e4, 60.0, 1.0, linear_damping=True)
    y, yd = 0.003, -0.2
    dFdy, dFdv = law.partials(y, yd, s)
    h = 1e-7
    assert dFdy == pytest.approx((law.force(y + h, yd, s) - law.force(y - h, yd, s)) / (2 * h), rel=1e-6)
    assert dFdv == pytest.approx((law.force(y, yd + h, s) - law.force(y, yd - h, s)) / (2 * h), rel=1e-6)
    assert law.partials(y, -2.0, s) == (0.0, 0.0) and law.force(y, -2.0, s) == 0.0   # clamped
    assert law.dissipation_rate(y, -2.0, s) == pytest.approx(2e4 * 0.002 * 2.0)      # spring relaxes


@pytest.mark.parametrize("kw,needle", [
    (dict(model=3), "model = 3"),
    (dict(model=True), "model = True"),
    (dict(model=1.0), "model = 1.0"),
    (dict(model=MODEL_KELVIN_VOIGT), "n = 1.5 with model = 2"),
    (dict(model=MODEL_HUNT_CROSSLEY, a=0.5), "a = 0.5 with model = 1"),
    (dict(model=MODEL_KELVIN_VOIGT, n=1.0, lambda_c_fixed=1.0, lambda_r_fixed=2.0), "lambda_c_fixed = 1.0"),
])
def test_bad_model_choices_are_refused_by_name(kw, needle):
    with pytest.raises(TerrainParameterError, match=needle.replace("(", r"\(")):
        TerrainParams(**kw)


def test_the_terrain_slave_passes_its_model_parameter_to_the_kernel():
    s = TerrainSlave(instance_name="t", resources=".")
    s.model, s.n, s.k_g, s.c_a = 2, 1.0, 2e4, 0.002
    s.exit_initialization_mode()
    s.foot_y, s.foot_vy = 0.001, -1.0
    assert s.do_step(0.0, 1e-4)
    s.foot_y = -0.002
    assert s.do_step(1e-4, 1e-4)
    assert s.F_g == pytest.approx(2e4 * 0.002 + 1.5 * 0.002 * 2e4 * 1.0)
    assert s.dF_dvy == pytest.approx(-1.5 * 0.002 * 2e4)
    bad = TerrainSlave(instance_name="t", resources=".")
    bad.model = 2
    bad.exit_initialization_mode()
    assert bad.status == 3 and "n = 1.5 with model = 2" in bad.log_queue[-1].msg
