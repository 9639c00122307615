"""Tier 1: the controller's plain-Python Brent (controller/roots.py) against scipy's brentq:
the same root, bit for bit, after the same number of function calls."""
import math
import random

import pytest
from scipy.optimize import brentq as scipy_brentq

from controller.roots import brentq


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
