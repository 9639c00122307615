"""The controller's own root search and bounded minimization (controller.roots) against scipy:
brentq gives scipy's root after the same calls, on random brackets and on functions with known
roots; brent_minimize agrees with bounded minimize_scalar; and both on the touchdown-angle miss
function itself."""
import math
import random
import warnings

import pytest
from scipy.optimize import brentq as scipy_brentq
from scipy.optimize import minimize_scalar

from controller import roots
from controller.params import ControllerParams
from controller.roots import brentq
from controller.stance_model import BodyState, NominalModel, predict_apex


def _functions(rng):
    a0, a1, a2 = (rng.uniform(-1, 1) for _ in range(3))
    return [lambda x: a0 + a1 * x + a2 * x ** 3, lambda x: math.tanh(5 * a1 * (x - a0)) + 0.1 * a2,
            lambda x: (x - a0) * (x - a1) * (x - a2), lambda x: math.exp(a1 * x) - 1.5 + a0]


def test_brentq_gives_scipys_root_after_the_same_calls():
    rng = random.Random(5)
    cases = 0
    for _ in range(2500):
        for f in _functions(rng):
            lo, hi = sorted((rng.uniform(-2, 2), rng.uniform(-2, 2)))
            if not f(lo) * f(hi) < 0:
                continue
            calls = []
            ours = brentq(lambda x: calls.append(x) or f(x), lo, hi, xtol=1e-12, rtol=1e-12)
            theirs, info = scipy_brentq(f, lo, hi, xtol=1e-12, rtol=1e-12, full_output=True)
            assert ours == theirs and len(calls) == info.function_calls
            # the ends handed in are not evaluated again, and nothing else changes
            calls2 = []
            again = brentq(lambda x: calls2.append(x) or f(x), lo, hi, xtol=1e-12, rtol=1e-12, fa=f(lo), fb=f(hi))
            assert again == ours and calls2 == calls[2:]
            cases += 1
    assert cases > 3000


def test_brentq_refuses_a_bracket_without_a_sign_change_and_nan():
    with pytest.raises(ValueError, match="different signs"):
        brentq(lambda x: x * x + 1.0, -1.0, 1.0)
    with pytest.raises(ValueError, match="NaN"):
        brentq(lambda x: math.nan if x > 0.2 else x, -1.0, 1.0)
    assert brentq(lambda x: x, 0.0, 1.0) == 0.0


CASES = [
    (lambda x: x ** 3 - 2 * x - 5, 2.0, 3.0),                    # Wallis' cubic, root 2.0945514815423265
    (lambda x: math.cos(x) - x, 0.0, 1.0),                       # Dottie number
    (lambda x: math.exp(x) - 10.0, -5.0, 5.0),                   # ln 10
    (lambda x: (x - 0.3) * (1 + 1e4 * (x - 0.3) ** 2), -1.0, 2.0),  # stiff around the root
    (lambda x: math.tanh(50 * (x - 0.01)), -0.26, 0.26),         # nearly a step
    (lambda x: x - 1e-14, 0.0, 1.0),                             # root next to an end
]


@pytest.mark.parametrize("f, a, b", CASES)
def test_brentq_agrees_with_scipy_brentq_on_known_functions(f, a, b):
    ours = roots.brentq(f, a, b, xtol=1e-12, rtol=1e-12)
    theirs = scipy_brentq(f, a, b, xtol=1e-12, rtol=1e-12)
    assert ours == pytest.approx(theirs, abs=4e-12)
    assert abs(f(ours)) <= abs(f(ours + 1e-9)) + abs(f(ours - 1e-9))   # a root, not just a point


def test_known_roots():
    assert roots.brentq(lambda x: x * x - 2, 0, 2) == pytest.approx(math.sqrt(2), abs=1e-12)
    assert roots.brentq(lambda x: math.exp(x) - 10, -5, 5) == pytest.approx(math.log(10), abs=1e-12)
    assert roots.brentq(lambda x: x, 0.0, 1.0) == 0.0


def test_no_sign_change_is_an_error():
    with pytest.raises(ValueError, match="different signs"):
        roots.brentq(lambda x: x * x + 1, -1, 1)


@pytest.mark.parametrize("f, lo, hi, x_min", [
    (lambda x: (x - 0.7) ** 2, 0.0, 2.0, 0.7),
    (lambda x: abs(x - 0.123), -1.0, 1.0, 0.123),                # a kink, as |miss| has
    (lambda x: math.cosh(x - 0.25) + 0.1 * x, -1.0, 1.0, 0.25 - math.asinh(0.1)),
    (lambda x: x, 0.0, 1.0, 0.0),                                # minimum at the bound
])
def test_brent_minimize_agrees_with_scipy_bounded(f, lo, hi, x_min):
    ours = roots.brent_minimize(f, lo, hi, xatol=1e-10)
    theirs = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-10}).x
    assert ours == pytest.approx(x_min, abs=1e-7)
    assert ours == pytest.approx(theirs, abs=1e-7)


def test_brent_minimize_with_infinite_values_warns_nothing_and_finds_the_minimum():
    """The controller's |miss| is numpy's inf where a predicted stance fails (a fall on soft
    ground): a parabola through an infinite value is NaN, which the search refuses anyway (it
    takes a golden-section step), but numpy warned "invalid value encountered in scalar
    subtract" on the user's terminal first. Skipping that parabola changes nothing else."""
    import numpy as np

    def f(x):
        return np.float64(np.inf) if x > 0.5 else np.float64(abs(x - 0.45))

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ours = roots.brent_minimize(f, 0.0, 1.0, xatol=1e-10)
    assert ours == pytest.approx(0.45, abs=1e-7)
    with warnings.catch_warnings():   # scipy's own search warns as ours did
        warnings.simplefilter("ignore", RuntimeWarning)
        theirs = minimize_scalar(f, bounds=(0.0, 1.0), method="bounded", options={"xatol": 1e-10}).x
    assert ours == pytest.approx(theirs, abs=1e-7)


def test_touchdown_angle_miss_function_same_root_as_scipy():
    """The function the controller solves: predicted apex height minus the aim, over gamma_td,
    from a liftoff at 0.8 m/s forward."""
    p = ControllerParams()
    model = NominalModel(M=p.M, L=p.L, k=p.k, b=p.b, g=p.g)
    lo = BodyState(y=0.30, vx=0.8, vy=1.0)

    def miss(gamma):
        pred = predict_apex(lo, gamma, -1.0, model)
        return pred.apex_height - 0.32 if pred.ok else math.nan

    grid = [-0.26 + 0.52 * k / 16 for k in range(17)]
    brackets = [(a, b) for a, b in zip(grid, grid[1:]) if miss(a) * miss(b) < 0]
    assert brackets, "the aim is reachable on this gait"
    for a, b in brackets:
        ours = roots.brentq(miss, a, b, xtol=1e-12, rtol=1e-12)
        assert ours == pytest.approx(scipy_brentq(miss, a, b, xtol=1e-12, rtol=1e-12), abs=1e-11)
        assert abs(miss(ours)) < 1e-9
