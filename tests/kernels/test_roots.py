"""The controller's own root search and bounded minimization (controller.roots) against
scipy's brentq and bounded minimize_scalar, on functions with known roots and minima, and on
the touchdown-angle miss function itself."""
import math

import pytest
from scipy.optimize import brentq, minimize_scalar

from controller import roots
from controller.params import ControllerParams
from controller.stance_model import BodyState, NominalModel, predict_apex

CASES = [
    (lambda x: x ** 3 - 2 * x - 5, 2.0, 3.0),                    # Wallis' cubic, root 2.0945514815423265
    (lambda x: math.cos(x) - x, 0.0, 1.0),                       # Dottie number
    (lambda x: math.exp(x) - 10.0, -5.0, 5.0),                   # ln 10
    (lambda x: (x - 0.3) * (1 + 1e4 * (x - 0.3) ** 2), -1.0, 2.0),  # stiff around the root
    (lambda x: math.tanh(50 * (x - 0.01)), -0.26, 0.26),         # nearly a step
    (lambda x: x - 1e-14, 0.0, 1.0),                             # root next to an end
]


@pytest.mark.parametrize("f, a, b", CASES)
def test_brent_root_agrees_with_scipy_brentq(f, a, b):
    ours = roots.brent_root(f, a, b, xtol=1e-12, rtol=1e-12)
    theirs = brentq(f, a, b, xtol=1e-12, rtol=1e-12)
    assert ours == pytest.approx(theirs, abs=4e-12)
    assert abs(f(ours)) <= abs(f(ours + 1e-9)) + abs(f(ours - 1e-9))   # a root, not just a point


def test_known_roots():
    assert roots.brent_root(lambda x: x * x - 2, 0, 2) == pytest.approx(math.sqrt(2), abs=1e-12)
    assert roots.brent_root(lambda x: math.exp(x) - 10, -5, 5) == pytest.approx(math.log(10), abs=1e-12)
    assert roots.brent_root(lambda x: x, 0.0, 1.0) == 0.0


def test_no_sign_change_is_an_error():
    with pytest.raises(roots.RootError, match="same sign"):
        roots.brent_root(lambda x: x * x + 1, -1, 1)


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
        ours = roots.brent_root(miss, a, b, xtol=1e-12, rtol=1e-12)
        assert ours == pytest.approx(brentq(miss, a, b, xtol=1e-12, rtol=1e-12), abs=1e-11)
        assert abs(miss(ours)) < 1e-9
