"""Tier 1: each of the x-MP's switches (controller/params.py) changes the term it names and
nothing else. One controller state after a synthetic gait (ours, every departure on), copied
into controllers that differ in one switch; the second liftoff's terms are compared with values
formed by hand from the synthetic inputs."""
import math

import pytest

from controller.params import DEPARTURES, PAPER_RECIPE, SWITCHES, ControllerParameterError, ControllerParams
from controller.xmp import HoppingController, Sensors

P = ControllerParams(mode=1)
L = P.L


def sens(y, vx, vy, gamma, F, l=L, l_dot=0.0, foot_vx=None, foot_vy=None, gamma_dot=0.0):
    return Sensors(y, vx, vy, gamma, gamma_dot, l, l_dot, y - l * math.cos(gamma), vx if foot_vx is None else foot_vx,
                   vy if foot_vy is None else foot_vy, F)


# the second gait's synthetic measurements (metered integrals, as the reference engine hands them)
W_TD2, W_LO2 = 3.0, 3.4             # work of the foot on the ground at touchdown and liftoff, J
L2_LO1, L2_LO2 = 0.10, 0.135        # integral of l_dot^2 at the two liftoffs, m^2/s
A_LO1, A_TD2 = 0.50, 0.47           # hip torque work at the first liftoff and second touchdown, J
VX_FOOT_TD2 = 0.35                  # foot speed just before the second touchdown, m/s
T_TD2, T_LO2 = 0.62, 0.685          # s
Y_MIN2 = 0.262                      # lowest body height in the second stance, m


def prepared_state():
    """The controller's memory just before the second liftoff (ours)."""
    c = HoppingController(P)
    c.h_des, c.vx_des = 0.32, 0.8
    c.start(0.0, sens(0.32, 1.0, 0.0, 0.0, 0.0))
    c.set_integrals(0.0, 0.0, 0.0)
    c.on_touchdown(0.20, sens(L * math.cos(0.1), 0.95, -0.9, 0.1, 6.0), foot_vx_before=0.4)
    c.set_integrals(1.0, L2_LO1, A_LO1)
    c.on_liftoff(0.265, sens(0.29, 0.82, 0.85, -0.12, 4.0, l=0.295, l_dot=0.3))
    c.on_apex(0.35, sens(0.326, 0.81, -0.001, 0.05, 0.0))     # apex bias and flight loss measured here
    c.set_integrals(W_TD2, L2_LO1 + 0.01, A_TD2)
    c.on_touchdown(T_TD2, sens(L * math.cos(0.09), 0.8, -0.95, 0.09, 6.0), foot_vx_before=VX_FOOT_TD2)
    c.integrate(T_TD2 + 0.03, sens(Y_MIN2, 0.7, 0.0, 0.0, 60.0, l=Y_MIN2))   # stance sample: y_min
    assert c.apex_bias != 0.0 and c.flight_loss != 0.0 and c.E_servo != 0.0
    return c.to_data()


STATE = prepared_state()
LIFTOFF2 = sens(0.288, 0.79, 0.86, -0.11, 4.0, l=0.296, l_dot=0.31)


def terms(**switches):
    c = HoppingController(P.replaced(**switches))
    c.load_data(STATE)
    c.set_integrals(W_LO2, L2_LO2, A_TD2 + 0.02)
    c.on_liftoff(T_LO2, LIFTOFF2)
    return {"E_gdis": c.E_gdis, "E_damp": c.E_dampgait, "losses": c.plan_losses, "offset": c.plan_offset,
            "h_aim": c.h_aim, "k_est": c.k_est, "b_est": c.b_est, "c": c}


OURS = terms()
E_SERVO = A_TD2 - A_LO1                                   # the servo's work over the second flight
E_FRICTION = 0.5 * P.m * VX_FOOT_TD2 ** 2


def test_ours_forms_each_term_as_documented():
    c = OURS["c"]
    assert OURS["E_gdis"] == pytest.approx(abs(W_LO2 - W_TD2) + E_FRICTION, rel=1e-12)
    assert OURS["E_damp"] == pytest.approx(P.b * (L2_LO2 - L2_LO1), rel=1e-12)
    assert OURS["losses"] == pytest.approx(OURS["E_gdis"] + OURS["E_damp"] - E_SERVO, rel=1e-12)
    assert OURS["offset"] == c.flight_loss != 0.0
    assert OURS["h_aim"] == pytest.approx(0.32 - c.apex_bias, rel=1e-12)
    assert c.apex_bias != 0.0


UNCHANGED = {"servo_loss": ("losses",), "apex_target": ("offset",), "apex_correction": ("h_aim",),
             "td_friction": ("E_gdis", "losses", "b_est"), "ident": ("k_est", "b_est")}
"""What each switch may change: its own term, and what is formed from it in the same equation
(b' of eq. 20 is identified from E_gdis + E_damp, so td_friction reaches it)."""


@pytest.mark.parametrize("switch", sorted(UNCHANGED))
def test_a_switch_changes_only_its_own_terms(switch):
    off = terms(**{switch: PAPER_RECIPE[switch]})
    for key in ("E_gdis", "E_damp", "losses", "offset", "h_aim", "k_est", "b_est"):
        if key in UNCHANGED[switch]:
            assert off[key] != OURS[key], (switch, key)
        else:
            assert off[key] == OURS[key], (switch, key)


def test_each_switch_off_gives_the_papers_term():
    assert terms(servo_loss=0)["losses"] == pytest.approx(OURS["E_gdis"] + OURS["E_damp"], rel=1e-12)   # eq. 25
    assert terms(apex_target=0)["offset"] == 0.0                                                       # eq. 25
    assert terms(apex_correction=0)["h_aim"] == 0.32                                                    # eq. 1
    assert terms(td_friction=0)["E_gdis"] == pytest.approx(abs(W_LO2 - W_TD2), rel=1e-12)              # eq. 21
    # eqs. 16, 18-20 in closed form, from the stance duration and the lowest body height
    dt_s = T_LO2 - T_TD2
    omega = math.pi / dt_s
    paper = terms(ident=1)
    assert paper["k_est"] == pytest.approx(P.M * omega ** 2, rel=1e-12)
    loss = paper["E_gdis"] + paper["E_damp"]
    assert paper["b_est"] == pytest.approx(loss / (math.pi * omega * (L - Y_MIN2) ** 2 / 2), rel=1e-12)


def test_the_paper_recipe_turns_every_departure_off():
    assert set(DEPARTURES) | {"ident"} == set(PAPER_RECIPE)
    t = terms(**PAPER_RECIPE)
    assert t["losses"] == pytest.approx(abs(W_LO2 - W_TD2) + P.b * (L2_LO2 - L2_LO1), rel=1e-12)
    assert t["offset"] == 0.0 and t["h_aim"] == 0.32


def test_the_mp_ignores_the_x_mp_switches():
    """Mode 0 plans with the nominal model's losses whatever the x-MP's switches say."""
    def mp(**sw):
        c = HoppingController(ControllerParams(mode=0, **sw))
        c.load_data(STATE)
        c.set_integrals(W_LO2, L2_LO2, A_TD2 + 0.02)
        c.on_liftoff(T_LO2, LIFTOFF2)
        return c.plan_losses, c.plan_offset, c.h_aim, c.gamma_td, c.planned_tau_s
    assert mp() == mp(servo_loss=0, apex_target=0, apex_correction=0, ident=1)


@pytest.mark.parametrize("name", sorted(SWITCHES))
@pytest.mark.parametrize("value", [2, -1, True, 1.0, "1"])
def test_a_bad_switch_value_names_the_parameter(name, value):
    with pytest.raises(ControllerParameterError, match=r"controller parameter %s = " % name):
        ControllerParams(**{name: value})
