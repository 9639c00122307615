"""Tier 1: what the controller measures between its samples (long stance steps)."""
import math

import pytest

from controller.xmp import lowest_between


def test_lowest_between_is_exact_for_a_cubic():
    """The cubic Hermite curve through two samples' heights and rates is the curve itself
    when that is a cubic: its lowest point is found exactly."""
    y = lambda t: 0.25 + 2.0 * (t - 0.03) ** 2 * (1.0 + 5.0 * t) - 0.01 * t
    dy = lambda t: 4.0 * (t - 0.03) * (1.0 + 5.0 * t) + 10.0 * (t - 0.03) ** 2 - 0.01
    t0, t1 = 0.005, 0.06
    t_min = min((t0 + i * (t1 - t0) / 200000 for i in range(200001)), key=y)
    assert lowest_between(y(t0), dy(t0), y(t1), dy(t1), t1 - t0) == pytest.approx(y(t_min), abs=1e-12)


def test_lowest_between_a_body_on_its_leg_spring():
    """The body's bottom in stance, y = y_c - A cos(w t) (a 0.16 s bounce), sampled 20 ms
    apart around it: within the fourth-order bound (w h)^4 A / 384 = 4.0e-5 m of the true
    bottom (3.6e-5 m measured), where the lower sample alone misses it by 2e-3 m."""
    A, w, yc = 0.04, 2 * math.pi / 0.16, 0.27
    y, dy = (lambda t: yc - A * math.cos(w * t)), (lambda t: A * w * math.sin(w * t))
    t0, t1 = -0.012, 0.008
    low = lowest_between(y(t0), dy(t0), y(t1), dy(t1), t1 - t0)
    assert abs(low - (yc - A)) < (w * (t1 - t0)) ** 4 * A / 384
    assert min(y(t0), y(t1)) - (yc - A) > 1e-3
    assert low <= min(y(t0), y(t1))


def test_lowest_between_without_a_bottom_inside_is_the_lower_sample():
    assert lowest_between(0.3, -0.5, 0.29, -0.2, 0.01) == 0.29      # still descending
    assert lowest_between(0.28, 0.1, 0.29, 0.4, 0.01) == 0.28       # already rising
    assert lowest_between(0.3, -0.5, 0.29, 0.4, 0.0) == 0.29        # no interval
