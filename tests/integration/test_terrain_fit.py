"""Terrain fits on synthetic data made with the terrain kernel: recovered values and their stated
uncertainties cover the truth; what the data cannot determine is refused.

The truth is known because the data are made from it (orchestrator.studies.terrain_fit's
synthetic_* functions: the reference engine's motion, the kernel's force, Gaussian noise). A
coverage check is |estimate - truth| <= 3.5 standard errors, and the standard errors must be
small enough to mean something (a fit with huge error bars would cover anything)."""
import math

import numpy as np
import pytest
import tomllib

from orchestrator.runs.spec import parse_scenario
from orchestrator.studies import terrain_fit as tf
from terrain_fmu.params import MODEL_HUNT_CROSSLEY, MODEL_KELVIN_VOIGT, MODEL_VISCOPLASTIC, TerrainParams

NOISE = dict(force_noise=2.0, position_noise=1e-5, velocity_noise=3e-3)
REL_MAX = {"k_g": 0.1, "c_a": 0.2, "n": 0.02, "a": 0.05, "beta": 0.1}
"""Largest standard error, relative to the value, that still counts as a determination."""


def assert_covers(res, truth: TerrainParams, k=3.5):
    for name in res.fitted:
        true, est, se = getattr(truth, name), res.values[name], res.stderr[name]
        assert abs(est - true) <= k * se, "%s: %.6g +- %.3g, truth %.6g" % (name, est, se, true)
        assert se <= REL_MAX[name] * abs(true), "%s: stderr %.3g too large to mean anything" % (name, se)


@pytest.mark.parametrize("truth,drops", [
    (TerrainParams(k_g=2e5, c_a=0.25, n=1.5, a=1.0, beta=0.7), ((0.0, 0.05),) * 4),
    (TerrainParams(k_g=8e4, c_a=0.1, n=1.3, a=2.0, beta=0.4), ((0.0, 0.04),) * 4),
    (TerrainParams(k_g=1e6, c_a=0.4, n=1.7, a=0.5, beta=1.5), ((0.0, 0.08),) * 3 + ((0.05, 0.08),) * 2),
], ids=["moderate", "soft-low-n", "stiff-two-spots"])
def test_viscoplastic_fit_covers_the_truth_with_noise(truth, drops):
    data = tf.synthetic_contact_data(truth, drops=drops, **NOISE, seed=3)
    res = tf.fit_contact(data, MODEL_VISCOPLASTIC)
    assert set(res.fitted) == {"k_g", "c_a", "n", "a", "beta"}
    assert_covers(res, truth)
    assert res.rms == pytest.approx(NOISE["force_noise"], rel=0.15)   # the model explains all but the noise


def test_hunt_crossley_and_kelvin_voigt_fits_cover_their_truth():
    hc = TerrainParams(k_g=1.5e5, c_a=0.15, n=1.4, model=MODEL_HUNT_CROSSLEY)
    assert_covers(tf.fit_contact(tf.synthetic_contact_data(hc, drops=((0.0, 0.04),) * 2, **NOISE, seed=1),
                                 MODEL_HUNT_CROSSLEY), hc)
    kv = TerrainParams(k_g=3e4, c_a=0.004, n=1.0, model=MODEL_KELVIN_VOIGT)
    res = tf.fit_contact(tf.synthetic_contact_data(kv, drops=((0.0, 0.04),) * 2, **NOISE, seed=2),
                         MODEL_KELVIN_VOIGT)
    assert res.fitted == ("k_g", "c_a")
    assert_covers(res, kv)


def test_stated_uncertainties_match_the_scatter_over_noise_draws():
    """The standard error is a claim about repeated experiments: over 10 noise draws the spread
    of the estimates agrees with the mean stated error (a wrong s^2 or Jacobian would be off by
    a large factor; with 10 draws the ratio of a right one lies in [0.55, 1.6] at ~95 %)."""
    truth = TerrainParams(k_g=1.5e5, c_a=0.15, n=1.4, model=MODEL_HUNT_CROSSLEY)
    est, se = [], []
    for seed in range(10):
        data = tf.synthetic_contact_data(truth, drops=((0.0, 0.04),) * 2, **NOISE, seed=100 + seed)
        res = tf.fit_contact(data, MODEL_HUNT_CROSSLEY)
        est.append([res.values[n] for n in ("k_g", "c_a", "n")])
        se.append([res.stderr[n] for n in ("k_g", "c_a", "n")])
    est, se = np.array(est), np.array(se)
    ratio = est.std(axis=0, ddof=1) / se.mean(axis=0)
    assert np.all((ratio > 0.55) & (ratio < 1.6)), ratio
    z = (est.mean(axis=0) - [1.5e5, 0.15, 1.4]) / (se.mean(axis=0) / math.sqrt(10))
    assert np.all(np.abs(z) < 3.5), z                                  # no bias beyond the noise


def test_bootstrap_errors_agree_with_the_jacobian_errors():
    truth = TerrainParams(k_g=1.5e5, c_a=0.15, n=1.4, model=MODEL_HUNT_CROSSLEY)
    data = tf.synthetic_contact_data(truth, drops=((0.0, 0.04),) * 2, **NOISE, seed=7)
    res = tf.fit_contact(data, MODEL_HUNT_CROSSLEY, bootstrap=30, seed=1)
    for name in res.fitted:
        assert res.bootstrap_stderr[name] == pytest.approx(res.stderr[name], rel=0.4), name


def test_robust_loss_resists_outliers_that_bias_the_plain_fit():
    truth = TerrainParams(k_g=1.5e5, c_a=0.15, n=1.4, model=MODEL_HUNT_CROSSLEY)
    data = tf.synthetic_contact_data(truth, drops=((0.0, 0.04),) * 2, **NOISE, seed=9)
    rng = np.random.default_rng(0)
    F = data.F_g.copy()
    hit = rng.choice(np.nonzero(F > 20)[0], size=25, replace=False)
    F[hit] += 80.0                                                    # a glitching load cell
    bad = tf.ContactData(data.path, data.t, data.foot_x, data.foot_y, data.foot_vy, F)
    plain = tf.fit_contact(bad, MODEL_HUNT_CROSSLEY)
    robust = tf.fit_contact(bad, MODEL_HUNT_CROSSLEY, loss="soft_l1")
    assert abs(plain.values["k_g"] - truth.k_g) > 3 * robust.stderr["k_g"]
    assert_covers(robust, truth)


def test_single_impact_cannot_separate_a_from_beta():
    truth = TerrainParams(k_g=4e5, c_a=0.2, n=1.5, a=2.0, beta=1.0)
    data = tf.synthetic_contact_data(truth, drops=((0.0, 0.05),), **NOISE, seed=4)
    with pytest.raises(tf.IdentifiabilityError, match="single impact cannot separate a from beta"):
        tf.fit_contact(data, MODEL_VISCOPLASTIC)
    # one of them fixed, the other is determined: here lambda_r^1 = 1 + a (1 - exp(-beta))
    res = tf.fit_contact(data, MODEL_VISCOPLASTIC, fix={"beta": 1.0})
    assert_covers(res, truth)
    res2 = tf.fit_contact(data, MODEL_VISCOPLASTIC, fix={"beta": 2.0})
    lam = lambda a, b: 1 + a * (1 - math.exp(-b))  # noqa: E731
    assert lam(res2.values["a"], 2.0) == pytest.approx(lam(2.0, 1.0), abs=4 * res2.stderr["a"])


def test_one_impact_on_each_of_several_spots_is_still_a_single_impact():
    truth = TerrainParams(k_g=4e5, c_a=0.2, n=1.5, a=2.0, beta=1.0)
    data = tf.synthetic_contact_data(truth, drops=((0.0, 0.05), (0.05, 0.05), (0.1, 0.05)), **NOISE, seed=5)
    assert tf.count_instances(data) == {0.0: 1, 0.05: 1, 0.1: 1}
    with pytest.raises(tf.IdentifiabilityError, match="3 spots"):
        tf.fit_contact(data, MODEL_VISCOPLASTIC)


def test_shallow_impacts_cannot_separate_n_from_k_g():
    """A light mass barely entering the ground: the force is 20 N at 1 mm against 3 N of noise,
    only k_g y^n near the peak is seen. Refused; with n fixed, k_g is determined."""
    truth = TerrainParams(k_g=4e5, c_a=0.2, n=1.5, model=MODEL_HUNT_CROSSLEY)
    data = tf.synthetic_contact_data(truth, drops=((0.0, 0.002),), mass=0.2, force_noise=3.0, seed=6)
    with pytest.raises(tf.IdentifiabilityError, match="n and k_g trade off"):
        tf.fit_contact(data, MODEL_HUNT_CROSSLEY)
    res = tf.fit_contact(data, MODEL_HUNT_CROSSLEY, fix={"n": 1.5})
    assert abs(res.values["k_g"] - truth.k_g) <= 3.5 * res.stderr["k_g"]
    assert res.stderr["k_g"] < 0.05 * truth.k_g


def test_ground_without_permanent_deformation_is_refitted_as_hunt_crossley():
    truth = TerrainParams(k_g=8e4, c_a=0.3, n=1.5)
    data = tf.synthetic_contact_data(truth, drops=((0.0, 0.05),) * 3, **NOISE, seed=8)
    res = tf.fit_contact(data, MODEL_VISCOPLASTIC)
    assert res.values["a"] == 0.0 and "beta" not in res.values and "a" not in res.stderr
    assert "consistent with 0" in res.notes[0]
    assert_covers(res, truth)


def test_too_little_contact_is_refused():
    truth = TerrainParams(k_g=4e5)
    data = tf.synthetic_contact_data(truth, drops=((0.0, 0.05),), seed=0)
    few = np.nonzero(data.F_g > 0)[0][:6]
    keep = np.r_[0:few[0], few, few[-1] + 200:len(data.t)]
    cut = tf.ContactData(data.path, data.t[keep], data.foot_x[keep], data.foot_y[keep], data.foot_vy[keep],
                         np.where(np.isin(keep, few), data.F_g[keep], 0.0))
    with pytest.raises(tf.IdentifiabilityError, match=r"only \d samples with F_g above the noise"):
        tf.fit_contact(cut, MODEL_HUNT_CROSSLEY)


def test_drop_test_fit_through_the_dynamics_covers_the_truth():
    truth = TerrainParams(k_g=1.5e5, c_a=0.15, n=1.4, model=MODEL_HUNT_CROSSLEY)
    data = tf.synthetic_drop_data(truth, height=0.1, mass=1.0, t_end=0.45, dt=5e-4, position_noise=1e-5, seed=2)
    with pytest.raises(tf.IdentifiabilityError, match="give the falling mass"):
        tf.fit_drop(data, None, MODEL_HUNT_CROSSLEY)
    res = tf.fit_drop(data, 1.0, MODEL_HUNT_CROSSLEY)
    assert_covers(res, truth)
    assert res.values["y0"] == pytest.approx(0.1, abs=4 * res.stderr["y0"])
    assert res.rms == pytest.approx(1e-5, rel=0.15)
    # heights fix the force per unit mass: twice the mass, twice k_g, the same c_a and n (to
    # within the optimizer's convergence on a simulated model: one or two standard errors, 1e-4 relative)
    res2 = tf.fit_drop(data, 2.0, MODEL_HUNT_CROSSLEY)
    assert res2.values["k_g"] == pytest.approx(2 * res.values["k_g"], abs=res2.stderr["k_g"])
    for name in ("c_a", "n"):
        assert res2.values[name] == pytest.approx(res.values[name], abs=2 * res.stderr[name])


def test_fitted_block_is_a_valid_scenario_terrain_table():
    truth = TerrainParams(k_g=2e5, c_a=0.25, n=1.5, a=1.0, beta=0.7)
    res = tf.fit_contact(tf.synthetic_contact_data(truth, drops=((0.0, 0.05),) * 3, **NOISE, seed=3))
    block = tomllib.loads(tf.toml_block(res))
    assert block["terrain"]["model"] == 0
    assert block["terrain"]["k_g"] == pytest.approx(res.values["k_g"], rel=1e-5)
    scenario = parse_scenario({**block, "runs": [{"name": "fitted"}]})
    assert scenario.runs[0].terrain["a"] == pytest.approx(res.values["a"], rel=1e-5)
    kv = tf.fit_contact(tf.synthetic_contact_data(TerrainParams(k_g=3e4, c_a=0.004, n=1.0, model=2),
                                                  drops=((0.0, 0.04),), seed=1), MODEL_KELVIN_VOIGT)
    kv_block = tomllib.loads(tf.toml_block(kv))["terrain"]
    assert kv_block["model"] == 2 and kv_block["n"] == 1.0
    parse_scenario({"terrain": kv_block, "runs": [{"name": "kv"}]})


def test_fix_arguments_are_checked_by_name():
    assert tf.parse_fixes(["n=1.5", "beta = 2"]) == {"n": 1.5, "beta": 2.0}
    for bad, needle in (("n", "NAME=VALUE"), ("q=1", "NAME one of"), ("n=abc", "not a number"),
                        ("n=nan", "not finite")):
        with pytest.raises(ValueError, match=needle):
            tf.parse_fixes([bad])
    data = tf.synthetic_contact_data(TerrainParams(k_g=4e5), drops=((0.0, 0.05),), seed=0)
    with pytest.raises(ValueError, match="model 1 .Hunt-Crossley. has no parameter a"):
        tf.fit_contact(data, MODEL_HUNT_CROSSLEY, fix={"a": 1.0})
    with pytest.raises(ValueError, match="Kelvin-Voigt model .2. is linear"):
        tf.fit_contact(data, MODEL_KELVIN_VOIGT, fix={"n": 1.5})
