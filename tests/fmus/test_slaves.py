"""Tier 2: the slave classes in-process, without building an FMU."""
import json
import math

import pytest

from controller.controller_slave import ControllerSlave
from robot_fmu.robot_slave import RobotSlave
from terrain_fmu.terrain_slave import TerrainSlave


def make(cls, **params):
    s = cls(instance_name="test", resources=".")
    for k, v in params.items():
        setattr(s, k, v)
    s.exit_initialization_mode()
    return s


def test_status_is_value_reference_zero_in_every_slave():
    """The status shim reads Integer value reference 0."""
    for cls in (TerrainSlave, RobotSlave, ControllerSlave):
        s = cls(instance_name="x", resources=".")
        assert s.vars[0].name == "status"


def test_terrain_slave_samples_at_the_end_of_the_step():
    s = make(TerrainSlave, k_g=8e4)
    s.foot_y, s.foot_vy = 0.001, -1.0
    assert s.do_step(0.0, 1e-4) and s.F_g == 0.0
    s.foot_y = -0.002
    assert s.do_step(1e-4, 1e-4)
    assert s.F_g == pytest.approx(8e4 * 0.002 ** 1.5 + 1.5 * 0.2 * 8e4 * 1.0 * 0.002 ** 1.5)
    assert s.in_contact and s.impact_index == 1 and s.depth == 0.002
    assert s.dF_dvy == pytest.approx(-1.5 * 0.2 * 8e4 * 0.002 ** 1.5)


def test_terrain_slave_rejects_bad_parameters_without_raising():
    s = make(TerrainSlave, n=0.0)
    assert s.status == 3 and s.terrain is None
    assert "n = 0.0" in s.log_queue[-1].msg
    assert s.do_step(0.0, 1e-3) is False


def test_terrain_state_round_trips_through_json():
    s = make(TerrainSlave, k_g=8e4, a=1.0)
    for k, y in enumerate((0.001, -0.001, -0.003)):
        s.foot_y, s.foot_vy = y, -1.0
        s.do_step(k * 1e-4, 1e-4)
    state = json.loads(json.dumps(s._get_fmu_state()))
    s.foot_y, s.foot_vy = -0.004, -0.5
    s.do_step(3e-4, 1e-4)
    after = (s.F_g, s.E_damping, s.impact_index)
    fresh = make(TerrainSlave, k_g=8e4, a=1.0)
    fresh._set_fmu_state(state)
    fresh.foot_y, fresh.foot_vy = -0.004, -0.5
    fresh.do_step(3e-4, 1e-4)
    assert (fresh.F_g, fresh.E_damping, fresh.impact_index) == after


def test_robot_slave_falls_with_a_discard_and_reason():
    s = make(RobotSlave, y0=0.32, vx0=0.0)
    s.F_g = 0.0
    ok = True
    for k in range(2000):   # free fall through the floor: no ground force
        ok = s.do_step(k * 1e-3, 1e-3)
        if not ok:
            break
    assert not ok and s.fallen and s.status == 2
    assert "body height" in s.log_queue[-1].msg


def test_robot_slave_rejects_non_finite_input():
    s = make(RobotSlave)
    s.tau = math.inf
    assert s.do_step(0.0, 1e-3) is False and s.status == 3
    assert "tau = inf" in s.log_queue[-1].msg


def test_controller_slave_open_loop_torque():
    s = make(ControllerSlave, mode=2, gamma_td_fixed=0.1, tau_s_fixed=-1.0)
    s.gamma, s.gamma_dot = 0.0, 0.0
    assert s.do_step(0.0, 1e-3)
    assert s.tau == 10.0       # kp * 0.1 rad = 15 N m, saturated at tau_max = 10
    s.gamma = 0.09
    s.do_step(1e-3, 5e-4)
    assert s.tau == pytest.approx(150.0 * 0.01)
    s.F_g = 50.0
    s.do_step(1.5e-3, 1e-3)   # the force sensor reads a contact: stance, constant torque
    assert s.phase == 1 and s.tau == -1.0
    s.F_g, s.vy = 0.0, -0.5           # a dip while the body descends (foot chatter): still stance
    s.do_step(2.5e-3, 1e-3)
    assert s.phase == 1 and s.hop == 0
    s.vy = 0.3                         # contact lost while rising: liftoff
    s.do_step(3.5e-3, 1e-3)
    assert s.phase == 0 and s.hop == 1


def test_controller_plans_its_first_flight_from_real_inputs_not_zeros():
    """SSP engines start every connector at zero: an all-zero first input must not poison the
    first plan; it waits for the first sample with real sensor signals."""
    real = dict(y=0.32, vx=1.0, l=0.3, foot_y=0.02, foot_vx=1.0)
    direct = make(ControllerSlave, mode=1, **real)
    late = make(ControllerSlave, mode=1)                # initialized with all-zero sensors
    assert late.ctl.start_pending
    for k, v in real.items():
        setattr(late, k, v)
    assert late.do_step(0.0, 1e-4)
    assert late.gamma_td == pytest.approx(direct.gamma_td, abs=1e-12)
    assert not late.ctl.start_pending


@pytest.mark.parametrize("name, value, says", [("law", 3, "law = 3 at t = 0.0: must be 0, 1 or 2"),
                                               ("law_ratio", 1.5, "law_ratio = 1.5 at t = 0.0: must be in [0, 1]"),
                                               ("law_n", math.nan, "law_n = nan at t = 0.0: must be finite"),
                                               ("law_stiffness", -1.0, "law_stiffness = -1.0 at t = 0.0: must be >= 0"),
                                               ("law_y_ref", math.inf, "law_y_ref = inf at t = 0.0: must be finite")])
def test_robot_slave_names_a_bad_force_law_input(name, value, says):
    s = make(RobotSlave)
    s.law, s.law_stiffness, s.law_b_g, s.law_stiffness_r = 1, 4e5, 1e5, 4e5
    setattr(s, name, value)
    assert s.do_step(0.0, 1e-3) is False and s.status == 3
    assert "robot input " + says in s.log_queue[-1].msg


def test_terrain_and_robot_slaves_hand_the_law_over():
    """The terrain slave's law outputs, set on the robot slave's law inputs, make its force at
    the end of a step the terrain's force law there (the foot force sensor reads it)."""
    from terrain_fmu import law
    t = make(TerrainSlave, k_g=4e5, a=1.0)
    r = make(RobotSlave, y0=0.30, vx0=0.0, sensor_noise_F=0.0)
    for k in range(200):
        t.foot_x, t.foot_y, t.foot_vy = r.foot_x, r.foot_y, r.foot_vy
        assert t.do_step(k * 1e-3, 1e-3)
        if t.phase == 0:
            break
        # in the air: the law a touchdown would open (fresh ground, instance 1: lambda_c = 1)
        assert t.law == 1 and t.law_y_ref == 0.0 and t.law_stiffness == pytest.approx(4e5) and t.F_g == 0.0
        r.F_g = t.F_g
        assert r.do_step(k * 1e-3, 1e-3)
    assert t.law == 1 and t.phase == 0 and t.law_ratio < 1.0 and t.law_stiffness_r > t.law_stiffness
    for name in ("F_g", "dF_dy", "dF_dvy", "law", "law_y_ref", "law_stiffness", "law_b_g", "law_n",
                 "law_stiffness_r", "law_ratio"):
        setattr(r, name, getattr(t, name))
    assert r.do_step((k + 1) * 1e-3, 1e-3)
    depth, rate = -r.foot_y - -t.law_y_ref, -r.foot_vy
    assert depth > 0.0
    assert r.F_g_sensor == pytest.approx((t.law_stiffness + t.law_b_g * rate) * depth ** t.law_n, rel=1e-12)
    assert law.force(-r.foot_y, rate, law.Spring(-t.law_y_ref, t.law_stiffness, t.law_b_g, t.law_n)) == \
        pytest.approx(r.F_g_sensor, rel=1e-12)


def test_robot_slave_looks_ahead_to_the_force_the_armed_law_reaches():
    """With lookahead_F, after each step in the air with the terrain's armed law the robot
    outputs lookahead_t: stepper.time_to_force from its state, the step's inputs held; the
    step that long ends before the force reaches lookahead_F, and a tick more passes it. After
    a step into the contact: stepper.time_to_release, with the law the step leaves.
    Without it (0, the default) or on the ground: -1. A negative lookahead_F is refused by name."""
    from robot_fmu import stepper
    r = make(RobotSlave, y0=0.33, vx0=0.5, lookahead_F=5.0, lookahead_horizon=0.2)
    off = make(RobotSlave, y0=0.33, vx0=0.5)
    law = {"law": 1, "law_y_ref": 0.0, "law_stiffness": 4e5, "law_b_g": 8e4, "law_n": 1.5,
           "law_stiffness_r": 4e5, "law_ratio": 1.0}
    for slave in (r, off):
        for name, value in law.items():
            setattr(slave, name, value)
        assert slave.do_step(0.0, 0.01)
    ground = stepper.GroundInput(0.0, 0.0, 0.0, 1, 0.0, 4e5, 8e4, 1.5, 4e5, 1.0)
    ahead = stepper.time_to_force(r.state, stepper.TorqueInput(0.0), ground, 5.0, 0.2, r.params, r.max_substep,
                                  r.max_substep_flight)
    assert r.lookahead_t == ahead and 0.05 < ahead < 0.2 and off.lookahead_t == -1.0
    before = stepper.advance(r.state, stepper.TorqueInput(0.0), ground, ahead, r.params, r.max_substep,
                             r.max_substep_flight)
    past = stepper.advance(r.state, stepper.TorqueInput(0.0), ground, ahead + 2e-4, r.params, r.max_substep,
                           r.max_substep_flight)
    assert before.F_end < 5.0 <= past.F_end
    # a step through the touchdown: in the contact, the time until the force falls below 5 N
    assert r.do_step(0.01, ahead + 0.004)
    assert r.state.F_end > 5.0
    release = stepper.time_to_release(r.state, stepper.TorqueInput(0.0), stepper.ground_after(r.state, ground), 5.0,
                                      0.2, r.params, r.max_substep)
    assert r.lookahead_t == release and 0.02 < release < 0.2
    bad = RobotSlave(instance_name="test", resources=".")
    bad.lookahead_F = -1.0
    assert bad.exit_initialization_mode() is False
    assert "robot parameter lookahead_F = -1.0: must be >= 0 and finite" in bad.message


def test_slaves_wired_as_the_master_wires_them_agree_through_long_steps_on_plastic_ground():
    """Terrain and robot slaves exchanging what coupling "law" connects (the law with its
    hand-over table one way, the robot's maximum compressions the other) through 20 ms steps on
    stiff plastic ground, the foot bouncing several times a step: after every step the terrain's
    force is the force the robot ended the step with (the terrain's instances are the robot's),
    and the hand-overs never ran out; the terrain's damping loss is the sum of the robot's
    law_damping over the steps (-1 before the terrain hands a law)."""
    from orchestrator.runs.wiring import HANDOVERS, LAW, TURNS
    from robot_fmu.stepper import HANDOVERS as ROBOT_HANDOVERS
    from terrain_fmu.contact import HANDOVERS as TERRAIN_HANDOVERS
    assert HANDOVERS == ROBOT_HANDOVERS == TERRAIN_HANDOVERS
    t = make(TerrainSlave, k_g=1e6, a=3.0)
    r = make(RobotSlave, y0=0.305, vx0=0.0, sensor_noise_F=0.0)
    r.tau = 0.0
    time, h, most, damped = 0.0, 1e-3, 0, 0.0
    for _ in range(60):
        for name in LAW + ("F_g",):
            setattr(r, name, getattr(t, name))
        assert r.do_step(time, h)
        assert (r.law_damping >= 0.0) == (r.law != 0)
        damped += max(r.law_damping, 0.0)
        for name in ("foot_x", "foot_y", "foot_vy") + TURNS:
            setattr(t, name, getattr(r, name))
        assert t.do_step(time, h)
        time += h
        most = max(most, r.turns)
        assert r.turns <= t.law_handovers or t.law_handovers == 0
        if r.foot_y < 0.0:
            assert t.F_g == pytest.approx(r.F_g_sensor, rel=1e-9, abs=1e-9)
        if t.phase >= 0:
            h = 2e-2
    assert most >= 2 and t.impact_index > 2
    assert damped > 5e-3 and t.E_damping == pytest.approx(damped, rel=1e-12)   # 8.1e-3 J


@pytest.mark.parametrize("values, says", [
    ({"law_handovers": 9}, "law_handovers = 9 at t = 0.0: must be an integer in [0, 6]"),
    ({"law_handovers": 6, "law_ratio3": 1.5}, "law_stiffness_r3 = 0.0, law_ratio3 = 1.5 at t = 0.0: must be finite"),
    ({"law_handovers": 3, "law_stiffness_r2": math.nan}, "law_stiffness_r2 = nan, law_ratio2 = 1.0 at t = 0.0"),
])
def test_robot_slave_names_a_bad_hand_over_table_input(values, says):
    s = make(RobotSlave)
    s.law, s.law_stiffness, s.law_b_g, s.law_stiffness_r = 1, 4e5, 1e5, 4e5
    for name, value in values.items():
        setattr(s, name, value)
    assert s.do_step(0.0, 1e-3) is False and s.status == 3
    assert "robot input " + says in s.log_queue[-1].msg
    ok = make(RobotSlave)        # entries beyond law_handovers are not looked at
    ok.law, ok.law_stiffness, ok.law_b_g, ok.law_stiffness_r = 1, 4e5, 1e5, 4e5
    ok.law_handovers, ok.law_ratio6 = 2, math.nan
    assert ok.do_step(0.0, 1e-3)


@pytest.mark.parametrize("values, says", [({"turns": -2}, "turns = -2 at t = 0.0: must be an integer >= -1"),
                                          ({"turns": 2, "turn_y2": math.inf}, "turn_y2 = inf at t = 0.0: must be finite"),
                                          ({"law_damping": math.nan}, "law_damping = nan at t = 0.0: must be finite")])
def test_terrain_slave_names_a_bad_turns_or_damping_input(values, says):
    t = make(TerrainSlave)
    t.foot_y = 0.01
    for name, value in values.items():
        setattr(t, name, value)
    assert t.do_step(0.0, 1e-3) is False and t.status == 3
    assert "terrain input " + says in t.log_queue[-1].msg
