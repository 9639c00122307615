"""Tier 1: what the controller measures between its samples (long stance steps)."""
import math

import pytest

from controller.params import ControllerParams
from controller.xmp import Sensors, apex_between, lowest_between, make_controller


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


def ballistic(t, y0=0.3, vy0=0.6, vx0=0.8, ax=-0.4, g=9.81):
    """Sensors of a body in free flight with a constant horizontal pull: y quadratic, vx linear."""
    return Sensors(y=y0 + vy0 * t - 0.5 * g * t * t, vx=vx0 + ax * t, vy=vy0 - g * t, gamma=0.1, gamma_dot=0.0,
                   l=0.3, l_dot=0.0, foot_y=0.01, foot_vx=0.8, foot_vy=0.0, F_g=0.0)


def test_the_apex_between_two_samples_is_exact_in_free_flight():
    """Sampled 20 ms apart around the apex (t = vy0 / g), the cubic Hermite curve through the
    samples is the parabola itself: the apex height and the vx there are exact (vx linear in
    t), where the sample past the apex reads vx 3.7e-3 m/s off. No peak between the samples:
    the ballistic refinement of the later one."""
    t_apex = 0.6 / 9.81
    t0, t1 = t_apex - 0.011, t_apex + 0.009
    y, vx = apex_between(ballistic(t0), ballistic(t1), t1 - t0, 9.81)
    assert y == pytest.approx(0.3 + 0.36 / (2 * 9.81), abs=1e-14)
    assert vx == pytest.approx(0.8 - 0.4 * t_apex, abs=1e-14)
    assert abs(ballistic(t1).vx - vx) > 3e-3
    s1 = ballistic(t0 + 0.001)
    assert apex_between(ballistic(t0), s1, 0.001, 9.81) == (s1.y + s1.vy ** 2 / (2 * 9.81), s1.vx)


def test_the_controller_measures_the_apex_between_its_samples():
    """A sampled controller in flight takes its apex height and vx from the samples around the
    apex (a long flight step), as the reference engine's exact apex: exact in free flight."""
    c = make_controller(ControllerParams(mode=1))
    t_apex = 0.6 / 9.81
    for t in (t_apex - 0.03, t_apex - 0.011, t_apex + 0.009):
        c.sample(t, ballistic(t))
    assert c.n_apex == 1
    assert c.apex_height == pytest.approx(0.3 + 0.36 / (2 * 9.81), abs=1e-14)
    assert c.apex_vx == pytest.approx(0.8 - 0.4 * t_apex, abs=1e-14)


def test_the_touchdown_loss_comes_from_the_robots_meter():
    """With the robot's E_impact meter (set_integrals), the touchdown friction loss of eq. 21
    (td_friction) is the meter's rise since the last liftoff, however long the step before the
    touchdown was (the foot's sampled speed is then that of a sample milliseconds earlier);
    without a rise (meter not connected) it is 1/2 m vx^2 of the sample before the touchdown."""
    p = ControllerParams(mode=1)
    metered = make_controller(p)
    metered.E_impact_lo = 0.25
    metered.set_integrals(0.0, 0.0, 0.0, E_impact=0.25 + 0.031)
    metered.on_touchdown(0.1, ballistic(0.0), foot_vx_before=0.2)
    assert metered.td_loss == pytest.approx(0.031, abs=1e-15)
    plain = make_controller(p)
    plain.set_integrals(0.0, 0.0, 0.0)
    plain.on_touchdown(0.1, ballistic(0.0), foot_vx_before=0.2)
    assert plain.td_loss == pytest.approx(0.5 * p.m * 0.2 ** 2, abs=1e-15)
    plain.on_liftoff(0.2, ballistic(0.0))
    assert plain.E_gdis == pytest.approx(0.5 * p.m * 0.2 ** 2, abs=1e-15)
