"""Tier 1: the terrain's force law handed to the robot (coupling "law").

The robot integrates the spring of the open impact instance itself, handing over to the
restitution spring at the foot's lowest point. Checked against the terrain's own law (two
implementations of eq. 6 and eq. 9), against an independent DOP853 solution with the hand-over
located as an event, and against the written-out substeps' generic definition.
"""
import math
import random

import pytest
from scipy.integrate import solve_ivp

from robot_fmu import dynamics as rd
from robot_fmu.params import RobotParams
from robot_fmu.stepper import (
    LAW_HUNT_CROSSLEY,
    LAW_KELVIN_VOIGT,
    GroundInput,
    RobotState,
    TorqueInput,
    advance,
    advance_generic,
    ground_after,
    handed_over,
    law_dissipation,
    law_force,
    time_to_force,
    time_to_release,
    turn_height,
)
from terrain_fmu import law
from terrain_fmu.contact import (
    COMPRESSION,
    LAW_NONE,
    RESTITUTION,
    instance_law,
    reach_max_compression,
    recompress,
    start_instance,
)
from terrain_fmu.params import YE_RULE_EXACT, YE_RULE_PAPER, TerrainParams


def ground_of(w, F=0.0) -> GroundInput:
    """The robot's ground input carrying the terrain's Law w."""
    return GroundInput(F, 0.0, 0.0, w.form, w.y_ref, w.stiffness, w.b_g, w.n, w.stiffness_r, w.ratio)


@pytest.mark.parametrize("model", [0, 1, 2])
def test_the_robots_law_force_is_the_terrains_force_law(model):
    """law_force (the robot, foot frame) equals law.force (the terrain, depth frame) for the
    spring the terrain hands over, at random depths and rates, zero where the law would pull."""
    rng = random.Random(model)
    n = 1.0 if model == 2 else 1.5
    p = TerrainParams(k_g=rng.uniform(5e4, 1e6), c_a=0.2, n=n, a=0.0 if model else 1.5, model=model)
    inst = start_instance(1, rng.uniform(0, 0.01), 1.0, p)
    clamped = 0
    for _ in range(400):
        w = instance_law(inst, 0.0)
        assert w.form == (LAW_KELVIN_VOIGT if model == 2 else LAW_HUNT_CROSSLEY)
        y, y_dot = rng.uniform(-0.005, 0.03), rng.uniform(-3, 3)
        expected = law.force(y, y_dot, inst.spring)
        assert law_force(-y, -y_dot, w.y_ref, w.stiffness, ground_of(w)) == pytest.approx(expected, rel=1e-12, abs=1e-12)
        clamped += expected == 0.0
    assert clamped > 20


@pytest.mark.parametrize("model", [0, 1, 2])
def test_the_robots_law_dissipation_is_the_terrains_dissipation_rate(model):
    """law_dissipation (the robot, foot frame) equals law.dissipation_rate (the terrain, depth
    frame) for the spring the terrain hands over, at random depths and rates: where the force
    is positive, where the law is clamped (the spring's elastic power) and off the ground."""
    rng = random.Random(10 + model)
    n = 1.0 if model == 2 else 1.5
    p = TerrainParams(k_g=rng.uniform(5e4, 1e6), c_a=0.2, n=n, a=0.0 if model else 1.5, model=model)
    inst = start_instance(1, rng.uniform(0, 0.01), 1.0, p)
    w = instance_law(inst, 0.0)
    kinds = set()
    for _ in range(400):
        y, y_dot = rng.uniform(-0.005, 0.03), rng.uniform(-8, 3)
        expected = law.dissipation_rate(y, y_dot, inst.spring)
        got = law_dissipation(-y, -y_dot, w.y_ref, w.stiffness, ground_of(w))
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-12)
        kinds.add("off" if y <= inst.spring.y_ref else "clamped" if law.force(y, y_dot, inst.spring) == 0.0 else "on")
    assert kinds == {"off", "clamped", "on"}


@pytest.mark.parametrize("rule", [YE_RULE_EXACT, YE_RULE_PAPER])
def test_the_hand_over_is_the_terrains_maximum_compression(rule):
    """handed_over (the robot) gives the permanent level reach_max_compression (the terrain,
    eq. 9) gives, for the instance compressing and, in restitution, for the one a
    recompression starts; the restitution stiffness is lambda_r k_g."""
    p = TerrainParams(k_g=2e5, a=2.0, beta=1.0, ye_rule=rule)
    inst = start_instance(1, 0.0, 1.0, p)
    for i in range(4):
        w = instance_law(inst, 0.0)
        y_max = inst.y_start + 0.004 / (i + 1)
        after, _ = reach_max_compression(inst, y_max)
        assert handed_over(-y_max, w.y_ref, ground_of(w)) == pytest.approx(-after.y_end, abs=1e-15)
        assert w.stiffness_r == pytest.approx(after.lambda_r * p.k_g, rel=1e-15)
        assert w.ratio < 1.0
        w_r = instance_law(after, 0.0)                    # restitution: the next instance's hand-over
        nxt = recompress(after)
        assert (w_r.y_ref, w_r.stiffness) == (-after.y_end, after.lambda_r * p.k_g)
        assert w_r.stiffness == nxt.lambda_c * p.k_g     # a recompression starts with the same spring
        y2 = after.y_end + 0.001
        after2, _ = reach_max_compression(nxt, y2)
        assert handed_over(-y2, w_r.y_ref, ground_of(w_r)) == pytest.approx(-after2.y_end, abs=1e-15)
        inst = nxt
    assert instance_law(None, 0.003) .form == LAW_NONE


def test_viscoelastic_ground_hands_nothing_over():
    p = TerrainParams(k_g=2e5, a=0.0)
    inst = start_instance(3, 0.0, 1.0, p)
    for phase_inst in (inst, reach_max_compression(inst, 0.003)[0]):
        w = instance_law(phase_inst, 0.0)
        assert (w.ratio, w.stiffness_r) == (1.0, w.stiffness)
        assert not ground_of(w).hands_over


def test_turn_height_is_exact_for_a_linear_velocity():
    """The lowest point of a foot whose velocity is linear over the substep (constant
    acceleration) is found exactly: y(t) = y0 + v0 t + a t^2 / 2."""
    y0, v0, a, dt = -0.002, -0.3, 400.0, 1e-3
    y1, v1 = y0 + v0 * dt + 0.5 * a * dt * dt, v0 + a * dt
    assert turn_height(y0, v0, y1, v1, dt) == pytest.approx(y0 - v0 * v0 / (2 * a), abs=1e-18)


def vertical_drop(p, depth=0.0005, v=-1.2):
    """The robot upright with its foot `depth` m into the ground, moving down at v m/s."""
    z = rd.apex_state(0.0, p.L - depth, 0.0, 0.0, p)
    z[3] = z[7] = v
    return z


@pytest.mark.parametrize("a", [0.0, 1.5])
def test_a_whole_contact_in_one_step_follows_dop853(a):
    """One 90 ms robot step through a whole contact (compression, the hand-over at the foot's
    first lowest point, the foot bouncing on the restitution spring, liftoff) with the
    terrain's law against scipy's DOP853 on the same equations with the hand-over as a located
    event: within 2e-7 m and 5e-5 m/s at 4e-4 s substeps; and
    finer substeps converge (RK4: the error falls at least eightfold for substeps a quarter as
    long). The Jacobian-linearised force over the same step is far off (it is meant for short
    steps)."""
    p = RobotParams()
    tp = TerrainParams(k_g=4e5, c_a=0.2, a=a)
    inst = start_instance(1, 0.0, 1.0, tp)
    z0 = vertical_drop(p)
    res_F = law.force(-z0[5], -z0[7], inst.spring)
    w = instance_law(inst, 0.0)
    g = ground_of(w, res_F)
    T = 0.09

    def rhs(spring_level, stiffness):
        def f(t, z):
            F = law_force(z[5], z[7], spring_level, stiffness, g)
            return rd.derivatives(z, 0.0, F, F >= p.F_stick, p)
        return f

    turn = lambda t, z: z[7]    # the foot turns from moving down to moving up
    turn.terminal, turn.direction = True, 1
    opts = dict(method="DOP853", rtol=1e-12, atol=1e-14)
    first = solve_ivp(rhs(w.y_ref, w.stiffness), (0, T), z0, events=turn, **opts)
    t_turn, z_turn = first.t_events[0][0], first.y_events[0][0]
    level = handed_over(z_turn[5], w.y_ref, g)
    second = solve_ivp(rhs(level, w.stiffness_r), (t_turn, T), z_turn, **opts)
    ref = second.y[:, -1]
    assert ref[5] > level + 1e-3          # the foot has left the ground: the whole contact is inside the step

    def error(sub):
        s = advance(RobotState(list(z0), held=True), TorqueInput(0.0), g, T, p, sub, sub)
        return max(abs(s.z[i] - ref[i]) for i in (1, 5)), max(abs(s.z[i] - ref[i]) for i in (3, 7))

    (dy, dv), (dy_fine, _) = error(4e-4), error(1e-4)
    assert dy < 2e-7 and dv < 5e-5
    assert dy_fine < dy / 8
    linear = advance(RobotState(list(z0), held=True), TorqueInput(0.0),
                     GroundInput(res_F, *(-d for d in law.partials(-z0[5], -z0[7], inst.spring))), T, p, 4e-4)
    assert abs(linear.z[1] - ref[1]) > 100 * dy


def test_the_written_out_law_substeps_give_the_numbers_of_the_generic_rk4():
    """advance against advance_generic with the terrain's law, bit for bit: both forms, hand-
    overs pending or not, steps that turn and that do not, holds starting and ending."""
    p = RobotParams()
    rng = random.Random(11)
    turned = 0
    for _ in range(600):
        z = vertical_drop(p, rng.uniform(-0.002, 0.006), rng.uniform(-1.0, 0.4))
        z[2], z[6] = rng.uniform(-1, 1), rng.uniform(-1, 1)
        form = rng.choice([LAW_HUNT_CROSSLEY, LAW_KELVIN_VOIGT])
        K = rng.uniform(5e4, 1e6) if form == LAW_HUNT_CROSSLEY else rng.uniform(1e4, 1e5)
        g = GroundInput(rng.uniform(0, 200), 0.0, 0.0, form, rng.uniform(-0.002, 0.002), K,
                        rng.uniform(0, 0.3) * K if form == LAW_HUNT_CROSSLEY else rng.uniform(0, 300),
                        1.5 if form == LAW_HUNT_CROSSLEY else 1.0, K * rng.choice([1.0, 1.5]), rng.choice([1.0, 0.7]))
        s = RobotState(z, rng.random() < 0.5)
        tau = TorqueInput(rng.uniform(-5, 5))
        h = rng.choice([2e-4, 2e-3, 1e-2, 3.7e-3])
        a, b = advance(s, tau, g, h, p, 4e-4, 1e-3), advance_generic(s, tau, g, h, p, 4e-4, 1e-3)
        assert list(a.z) == list(b.z)
        assert (a.held, a.E_damp, a.E_act, a.E_impact, a.W_ground, a.L2, a.F_end, a.E_law_damping) == \
            (b.held, b.E_damp, b.E_act, b.E_impact, b.W_ground, b.L2, b.F_end, b.E_law_damping)
        turned += g.hands_over and z[7] <= 0.0 < a.z[7]
    assert turned > 30


@pytest.mark.parametrize("a", [0.0, 1.5])
def test_the_laws_damping_over_a_whole_contact_follows_dop853(a):
    """The terrain's damping loss the robot integrates along its substeps (E_law_damping) over
    a 90 ms step through a whole contact (the hand-over at the lowest point, the bounce on the
    restitution spring, liftoff) against scipy's DOP853 with the loss as a quadrature state and
    the hand-over as a located event: within 5e-4 relative at 4e-4 s substeps, converging with
    finer ones. On elastic ground (a = 0, no hand-over, the spring unloaded at the end) it is
    also the energy balance: the work the ground took from the foot (-W_ground) plus what the
    spring held at the start, to RK4 accuracy."""
    p = RobotParams()
    inst = start_instance(1, 0.0, 1.0, TerrainParams(k_g=4e5, c_a=0.2, a=a))
    z0 = vertical_drop(p)
    w = instance_law(inst, 0.0)
    g = ground_of(w, law.force(-z0[5], -z0[7], inst.spring))
    T = 0.09

    def rhs(level, stiffness):
        def f(t, z):
            F = law_force(z[5], z[7], level, stiffness, g)
            return list(rd.derivatives(z[:8], 0.0, F, F >= p.F_stick, p)) + [
                law_dissipation(z[5], z[7], level, stiffness, g)]
        return f

    turn = lambda t, z: z[7]
    turn.terminal, turn.direction = True, 1
    opts = dict(method="DOP853", rtol=1e-12, atol=1e-14)
    first = solve_ivp(rhs(w.y_ref, w.stiffness), (0, T), list(z0) + [0.0], events=turn, **opts)
    t_turn, z_turn = first.t_events[0][0], first.y_events[0][0]
    second = solve_ivp(rhs(handed_over(z_turn[5], w.y_ref, g), w.stiffness_r), (t_turn, T), z_turn, **opts)
    exact = second.y[8, -1]
    assert exact > 0.05     # J (of about 0.4 J the foot brings in)

    def run(sub):
        return advance(RobotState(list(z0), held=True), TorqueInput(0.0), g, T, p, sub, sub)

    coarse, fine = run(4e-4), run(5e-5)
    # 1.6e-5 and 3.8e-4 measured (the hand-over is taken at the end of the substep it falls in)
    assert coarse.E_law_damping == pytest.approx(exact, rel=5e-4)
    assert abs(fine.E_law_damping - exact) < abs(coarse.E_law_damping - exact) / 8
    held_at_start = law.stored_energy(-z0[5], inst.spring)     # the foot starts 0.5 mm in
    if a == 0.0:
        assert held_at_start - coarse.W_ground == pytest.approx(coarse.E_law_damping, rel=1e-4)
    else:   # the permanent deformation took the rest
        assert held_at_start - coarse.W_ground > 1.2 * coarse.E_law_damping


def test_energy_closes_over_a_contact_integrated_with_the_law():
    """The robot's meters balance its mechanical energy over a step with the law: the change
    equals the ground's work plus the actuator's minus the leg damping, to RK4 accuracy (1e-4 s
    substeps)."""
    p = RobotParams()
    inst = start_instance(1, 0.0, 1.0, TerrainParams(k_g=4e5, c_a=0.2, a=1.0))
    z0 = vertical_drop(p)
    w = instance_law(inst, 0.0)
    s = advance(RobotState(list(z0), held=True), TorqueInput(0.0), ground_of(w), 0.06, p, 1e-4, 1e-4)
    dE = rd.mechanical_energy(s.z, p) - rd.mechanical_energy(z0, p)
    assert dE == pytest.approx(s.W_ground + s.E_act - s.E_damp, abs=1e-7)   # 1.5e-8 measured, 2.6e-6 at 4e-4 s
    assert s.W_ground < -0.01     # the ground took energy (damping and the permanent depth)


def test_phase_constants_agree():
    assert (COMPRESSION, RESTITUTION) == (0, 1)
    assert math.isfinite(law.handover_ratio(YE_RULE_EXACT, 1.0, 2.0, 1.5))
    assert law.handover_ratio(YE_RULE_EXACT, 2.0, 1.0, 1.5) == 1.0     # lambda_c >= lambda_r: no permanent depth


def test_the_terrains_damping_between_samples_follows_the_foot_path():
    """damping_between integrates the dissipation rate along the cubic through two samples:
    for a foot path that is a cubic (so that the curve is the path) it equals scipy's quad of
    the rate along the path to 1e-3 relative (2.9e-4 over 14 ms, 5.0e-4 over 8 ms), with the
    spring switched at the maximum compression inside the interval; the trapezoidal rule on the
    two samples is 20 % off."""
    from scipy.integrate import quad

    from terrain_fmu.contact import damping_between
    p = TerrainParams(k_g=4e5, c_a=0.2, a=1.0)
    inst = start_instance(1, 0.0, 1.0, p)
    y = lambda t: 0.002 + 0.4 * t - 30.0 * t * t + 100.0 * t ** 3      # depth, m; turns at 6.9 ms
    v = lambda t: 0.4 - 60.0 * t + 300.0 * t * t
    t0, t1 = 0.0, 0.014     # still in the ground at t1 (a step inside a contact)
    t_turn = min(r for r in (((60 - (3600 - 480) ** 0.5) / 600), ((60 + (3600 - 480) ** 0.5) / 600)) if r > 0)
    y_max = y(t_turn)
    after, _ = reach_max_compression(inst, y_max)
    rate = lambda t, s: law.dissipation_rate(y(t), v(t), s)
    exact = quad(rate, t0, t_turn, args=(inst.spring,), epsabs=1e-14)[0] + \
        quad(rate, t_turn, t1, args=(after.spring,), epsabs=1e-14)[0]
    assert y(t1) > after.y_end
    got = damping_between(t0, y(t0), v(t0), t1, y(t1), v(t1), inst.spring, after.spring)
    assert got == pytest.approx(exact, rel=1e-3)     # 2.9e-4 measured over these 14 ms (three Gauss points)
    trapezoid = 0.5 * (rate(t0, inst.spring) + rate(t1, after.spring)) * (t1 - t0)
    assert abs(trapezoid - exact) > 0.2 * exact
    same = damping_between(t0, y(t0), v(t0), 0.008, y(0.008), v(0.008), inst.spring, inst.spring)
    assert same == pytest.approx(quad(rate, t0, 0.008, args=(inst.spring,), epsabs=1e-14)[0], rel=1e-3)   # 5.0e-4 measured


def flight_state(p, clearance=0.005, v=-0.8):
    """The robot upright with its foot `clearance` m above the ground, falling at v m/s."""
    z = rd.apex_state(0.0, p.L + clearance, 0.0, 0.0, p)
    z[3] = z[7] = v
    return z


def reference_landing(p, z0, w, g, T):
    """DOP853 on the same equations from z0 (foot in the air): the touchdown at the law's
    unloaded level and the hand-over at the foot's first lowest point as located events."""
    def rhs(level, stiffness):
        def f(t, z):
            F = law_force(z[5], z[7], level, stiffness, g)
            return rd.derivatives(z, 0.0, F, F >= p.F_stick, p)
        return f

    touch = lambda t, z: z[5] - w.y_ref
    touch.terminal, touch.direction = True, -1
    turn = lambda t, z: z[7]
    turn.terminal, turn.direction = True, 1
    opts = dict(method="DOP853", rtol=1e-12, atol=1e-14)
    air = solve_ivp(rhs(w.y_ref, w.stiffness), (0, T), z0, events=touch, **opts)
    t_td, z_td = air.t_events[0][0], air.y_events[0][0]
    down = solve_ivp(rhs(w.y_ref, w.stiffness), (t_td, T), z_td, events=turn, **opts)
    t_turn, z_turn = down.t_events[0][0], down.y_events[0][0]
    level = handed_over(z_turn[5], w.y_ref, g)
    up = solve_ivp(rhs(level, w.stiffness_r), (t_turn, T), z_turn, **opts)
    return t_td, up.y[:, -1]


@pytest.mark.parametrize("a", [0.0, 1.5])
def test_a_touchdown_inside_a_step_follows_dop853(a):
    """With the law the terrain arms for a touchdown to come (the foot 5 mm above fresh ground),
    one 80 ms robot step through the touchdown, the compression and the hand-over agrees with
    DOP853 (touchdown and hand-over as located events) within 5e-7 m and 2e-5 m/s: airborne
    substeps of 1 ms up to the one that would end below the surface (undone), then 0.4 ms ones.
    Without the law (the terrain's F_g = 0 held) the foot would fall 15 mm into the ground."""
    p = RobotParams()
    inst = start_instance(1, 0.0, 1.0, TerrainParams(k_g=4e5, c_a=0.2, a=a))
    w = instance_law(inst, 0.0)
    g = ground_of(w, 0.0)
    z0, T = flight_state(p), 0.08
    t_td, ref = reference_landing(p, z0, w, g, T)
    assert 0.004 < t_td < 0.007 and ref[7] > 0.0      # touched down inside the step, and turned
    s = advance(RobotState(list(z0)), TorqueInput(0.0), g, T, p, 4e-4, 1e-3)
    dy = max(abs(s.z[i] - ref[i]) for i in (1, 5))
    dv = max(abs(s.z[i] - ref[i]) for i in (3, 7))
    assert dy < 5e-7 and dv < 2e-5, (dy, dv)   # measured 2.3e-7 m and 4.3e-6 m/s on plastic ground
    blind = advance(RobotState(list(z0)), TorqueInput(0.0), GroundInput(0.0), T, p, 4e-4, 1e-3)
    assert blind.z[5] < -0.015


def test_a_foot_turning_in_the_air_hands_nothing_over():
    """An armed law with a hand-over pending: a foot that turns from moving down to moving up
    above the surface (oscillating on the leg spring in flight) is not at a maximum compression;
    the law is unchanged and the step is that of a foot in the air."""
    p = RobotParams()
    inst = start_instance(1, 0.0, 1.0, TerrainParams(k_g=4e5, c_a=0.2, a=1.5))
    g = ground_of(instance_law(inst, 0.0), 0.0)
    z0 = rd.apex_state(0.0, p.L + 0.03, 0.0, 0.0, p)
    z0[7] = -0.3      # the foot moving down relative to the body: the leg spring turns it
    s = advance(RobotState(list(z0)), TorqueInput(0.0), g, 0.01, p, 4e-4, 1e-3)
    air = advance(RobotState(list(z0)), TorqueInput(0.0), GroundInput(0.0), 0.01, p, 4e-4, 1e-3)
    assert z0[7] < 0.0 < s.z[7] and min(s.z[5], air.z[5]) > 0.0
    assert list(s.z) == list(air.z) and s.F_end == 0.0


def test_the_written_out_armed_substeps_give_the_numbers_of_the_generic_rk4():
    """advance against advance_generic, bit for bit, with laws armed for a touchdown to come:
    steps that stay in the air, that touch down in their first substep or later, both forms,
    hand-overs pending or not."""
    p = RobotParams()
    rng = random.Random(5)
    touched = 0
    for _ in range(400):
        z = flight_state(p, rng.uniform(0.0, 0.01), rng.uniform(-1.5, 0.3))
        z[2], z[6] = rng.uniform(-1, 1), rng.uniform(-1, 1)
        form = rng.choice([LAW_HUNT_CROSSLEY, LAW_KELVIN_VOIGT])
        K = rng.uniform(5e4, 1e6) if form == LAW_HUNT_CROSSLEY else rng.uniform(1e4, 1e5)
        g = GroundInput(0.0, 0.0, 0.0, form, rng.uniform(-0.002, 0.0), K,
                        rng.uniform(0, 0.3) * K if form == LAW_HUNT_CROSSLEY else rng.uniform(0, 300),
                        1.5 if form == LAW_HUNT_CROSSLEY else 1.0, K * rng.choice([1.0, 1.5]), rng.choice([1.0, 0.7]))
        s = RobotState(z, False)
        tau = TorqueInput(rng.uniform(-5, 5), -30.0, -1.0)
        h = rng.choice([2e-4, 2e-3, 1e-2, 2e-2, 3.7e-3])
        a, b = advance(s, tau, g, h, p, 4e-4, 1e-3), advance_generic(s, tau, g, h, p, 4e-4, 1e-3)
        assert list(a.z) == list(b.z)
        assert (a.held, a.E_damp, a.E_act, a.E_impact, a.W_ground, a.L2, a.F_end, a.E_law_damping) == \
            (b.held, b.E_damp, b.E_act, b.E_impact, b.W_ground, b.L2, b.F_end, b.E_law_damping)
        touched += a.z[5] < g.law_y_ref
    assert touched > 50


@pytest.mark.parametrize("a", [0.0, 1.5])
def test_the_law_armed_in_the_air_is_the_law_the_touchdown_opens(a):
    """Terrain.sample with the foot clear of the ground hands the law of the instance a
    touchdown there would open: on fresh ground, in the crater of an earlier hop (its floor, its
    next instance's lambdas) and on the other side of a segment border; the instance the terrain
    opens when the foot arrives has that law. Below the surface with no instance open (a foot
    that slid out of its crater), no law."""
    from terrain_fmu.contact import Terrain
    from terrain_fmu.profile import Profile, Segment

    soft = TerrainParams(k_g=8e4, c_a=0.2, a=a)
    terrain = Terrain(Profile((Segment("stiff", 1.0, TerrainParams(k_g=4e5, c_a=0.2, a=a)), Segment("soft", math.inf, soft))))
    t = 0.0
    for x in (0.5, 0.5, 1.5):        # a hop, a second onto its crater, one on the other segment
        for y, vy in ((0.01, -0.5), (0.001, -0.5)):
            t += 1e-3
            armed = terrain.sample(t, x, y, vy).law
            assert armed.form == LAW_HUNT_CROSSLEY
        y = armed.y_ref - 0.001
        t += 1e-3
        opened = terrain.sample(t, x, y, -0.5)
        assert opened.phase == COMPRESSION and opened.law == armed
        assert opened.F == pytest.approx(law_force(y, -0.5, armed.y_ref, armed.stiffness, ground_of(armed)), rel=1e-12)
        for y, vy in ((armed.y_ref - 0.004, -0.1), (armed.y_ref - 0.004, 0.3), (0.02, 0.5)):   # down, turn, out
            t += 1e-3
            terrain.sample(t, x, y, vy)
        assert terrain.instance is None
    assert armed.stiffness == pytest.approx(8e4)
    if a:
        assert terrain.memory.nearest(0.5).y_e > 0.0     # the second hop landed in a crater
    slid = terrain.sample(t + 1e-3, 0.52 + terrain.memory.footprint, -0.003, 0.2)
    assert slid.law.form == LAW_NONE and slid.F == 0.0


# --- several maximum compressions in one step (a foot oscillating on stiff plastic ground) -----

def oscillating_drop(p):
    """The robot upright, its foot 1 mm into stiff plastic ground moving down at 1.2 m/s: the
    0.1 kg foot bounces between the ground's spring and the leg's, turning every few ms."""
    return vertical_drop(p, 0.001, -1.2)


def test_the_law_describes_the_maximum_compressions_that_follow():
    """Law.later lists the hand-overs of the 2nd, 3rd, ... maximum compressions: those the
    terrain's own instances go through, max compression then recompression (eqs. 7-10), in
    compression and in restitution."""
    from terrain_fmu.contact import HANDOVERS
    p = TerrainParams(k_g=1e6, c_a=0.2, a=3.0)
    inst = start_instance(1, 0.0, 1.0, p)
    for phase in (COMPRESSION, RESTITUTION):
        if phase == RESTITUTION:
            inst, _ = reach_max_compression(inst, 0.004)
        w = instance_law(inst, 0.0)
        assert len(w.later) == HANDOVERS - 1
        cur = inst if phase == COMPRESSION else recompress(inst)
        y_max = 0.004
        for stiffness_r, ratio in ((w.stiffness_r, w.ratio),) + w.later:
            assert stiffness_r == pytest.approx(cur.lambda_r * p.k_g, rel=1e-15)
            after, _ = reach_max_compression(cur, y_max)
            assert cur.y_start + (y_max - cur.y_start) * (1 - ratio) == pytest.approx(after.y_end, abs=1e-15)
            cur, y_max = recompress(after), y_max + 0.001


def reference_bounces(p, z0, w, g, T):
    """DOP853 from z0 (foot in the ground) over T with every maximum compression a located
    event handing over to the law's next spring; returns (state at T, turn heights)."""
    table = ((w.stiffness_r, w.ratio),) + tuple(w.later)
    level, stiffness, t, z, turns = w.y_ref, w.stiffness, 0.0, z0, []

    def rhs(level, stiffness):
        def f(t, z):
            F = law_force(z[5], z[7], level, stiffness, g)
            return rd.derivatives(z, 0.0, F, F >= p.F_stick, p)
        return f

    def turn(t, z):
        return z[7] if z[5] < level else -1.0
    turn.terminal, turn.direction = True, 1
    while True:
        sol = solve_ivp(rhs(level, stiffness), (t, T), z, events=turn, method="DOP853", rtol=1e-12, atol=1e-14)
        if not sol.t_events[0].size:
            return sol.y[:, -1], turns
        t, z = sol.t_events[0][0], sol.y_events[0][0].copy()
        z[7] = max(z[7], 1e-15)   # just past the turn, so that the event is not found again
        turns.append(z[5])
        if len(turns) <= len(table):
            stiffness_r, ratio = table[len(turns) - 1]
            level, stiffness = z[5] + (level - z[5]) * ratio, stiffness_r


def test_several_hand_overs_in_one_step_follow_dop853():
    """One 20 ms robot step on stiff plastic ground (k_g = 1e6, max lambda 4) through four
    maximum compressions of the bouncing foot, each handed over to the next spring of the
    terrain's table, against DOP853 with every turn a located event: at 4e-4 s substeps the
    turns within 3e-6 m (1.4e-6 measured), the state within 1e-6 m and 1e-2 m/s (3.5e-7 m, 4.1e-3
    m/s: the foot rings at 2,000 rad/s there); at 1e-4 s within 1e-7 m, 5e-8 m and 1e-4 m/s
    (RK4 converging). With only the first hand-over (no table) the foot ends 7e-5 m off."""
    p = RobotParams()
    inst = start_instance(1, 0.0, 1.0, TerrainParams(k_g=1e6, c_a=0.2, a=3.0))
    w = instance_law(inst, 0.0)
    z0, T = oscillating_drop(p), 0.02
    res_F = law.force(-z0[5], -z0[7], inst.spring)
    g = GroundInput(res_F, 0.0, 0.0, w.form, w.y_ref, w.stiffness, w.b_g, w.n, w.stiffness_r, w.ratio, w.later)
    ref, ref_turns = reference_bounces(p, z0, w, g, T)
    assert len(ref_turns) >= 3
    for sub, bound_turn, bound_y, bound_v in ((4e-4, 3e-6, 1e-6, 1e-2), (1e-4, 1e-7, 5e-8, 1e-4)):
        s = advance(RobotState(list(z0), held=True), TorqueInput(0.0), g, T, p, sub, 1e-3)
        assert len(s.turns) == len(ref_turns)
        assert max(abs(a - b) for a, b in zip(s.turns, ref_turns)) < bound_turn
        dy, dv = max(abs(s.z[i] - ref[i]) for i in (1, 5)), max(abs(s.z[i] - ref[i]) for i in (3, 7))
        assert dy < bound_y and dv < bound_v, (sub, dy, dv)
    dy = 1e-6
    one = advance(RobotState(list(z0), held=True), TorqueInput(0.0), ground_of(w, res_F), T, p, 4e-4, 1e-3)
    assert abs(one.z[5] - ref[5]) > 20 * dy


def test_the_terrain_takes_the_robots_turns():
    """The terrain, handed the robot's turn heights for a step with several maximum
    compressions, ends in the instance the robot integrated: its law for the next step has
    the unloaded level and stiffness the robot ended the step with, and the force is the same."""
    from terrain_fmu.contact import Terrain
    p = RobotParams()
    terrain = Terrain(TerrainParams(k_g=1e6, c_a=0.2, a=3.0))
    z0 = oscillating_drop(p)
    z0[5], z0[1] = 0.002, p.L + 0.002       # from 2 mm above the ground: the armed law
    terrain.sample(0.0, 0.0, z0[5], z0[7])
    w = terrain.sample(1e-3, 0.0, 0.0015, z0[7]).law
    z0[5], z0[1] = 0.0015, p.L + 0.0015
    g = GroundInput(0.0, 0.0, 0.0, w.form, w.y_ref, w.stiffness, w.b_g, w.n, w.stiffness_r, w.ratio, w.later)
    s = advance(RobotState(list(z0)), TorqueInput(0.0), g, 0.02, p, 4e-4, 1e-3)
    assert len(s.turns) >= 3
    r = terrain.sample(0.021, s.z[4], s.z[5], s.z[7], turns=s.turns)
    spring = (r.law.y_ref, r.law.stiffness)
    robot_spring = _spring_after(w, s.turns)
    assert spring[0] == pytest.approx(robot_spring[0], abs=1e-15) and spring[1] == pytest.approx(robot_spring[1], rel=1e-15)
    assert r.F == pytest.approx(s.F_end, rel=1e-12)
    assert terrain.n_instances == len(s.turns) + (terrain.instance.phase == COMPRESSION)


def _spring_after(w, turns):
    """The (unloaded level, stiffness) after the hand-overs of the turns at `turns`."""
    level, stiffness = w.y_ref, w.stiffness
    for (stiffness_r, ratio), y_turn in zip(((w.stiffness_r, w.ratio),) + w.later, turns):
        level, stiffness = y_turn + (level - y_turn) * ratio, stiffness_r
    return level, stiffness


def test_the_written_out_hand_over_tables_give_the_numbers_of_the_generic_rk4():
    """advance against advance_generic, bit for bit, with hand-over tables of random lengths on
    stiff plastic ground, long steps with several maximum compressions, and the turns the same."""
    p = RobotParams()
    rng = random.Random(8)
    several = 0
    for _ in range(150):
        tp = TerrainParams(k_g=rng.uniform(3e5, 1e6), c_a=0.2, a=rng.uniform(0.5, 3.0))
        inst = start_instance(1, 0.0, 1.0, tp)
        w = instance_law(inst, 0.0)
        z = vertical_drop(p, rng.uniform(0.0, 0.003), rng.uniform(-1.5, -0.2))
        later = w.later[:rng.randrange(len(w.later) + 1)]
        g = GroundInput(law.force(-z[5], -z[7], inst.spring), 0.0, 0.0, w.form, w.y_ref, w.stiffness, w.b_g, w.n,
                        w.stiffness_r, w.ratio, later)
        s, tau, h = RobotState(z, True), TorqueInput(rng.uniform(-3, 3)), rng.choice([4e-3, 1.2e-2, 2e-2])
        a, b = advance(s, tau, g, h, p, 4e-4, 1e-3), advance_generic(s, tau, g, h, p, 4e-4, 1e-3)
        assert list(a.z) == list(b.z) and a.turns == b.turns
        assert (a.held, a.E_damp, a.E_act, a.E_impact, a.W_ground, a.L2, a.F_end, a.E_law_damping) == \
            (b.held, b.E_damp, b.E_act, b.E_impact, b.W_ground, b.L2, b.F_end, b.E_law_damping)
        several += len(a.turns) > 1 + len(later)
    assert several > 10


def reference_time_to_force(p, z0, torque, g, F, T):
    """DOP853 from z0 (foot in the air) with the torque law applied continuously and the armed
    law's force on the foot: the time it first reaches F newtons (a located event), or None."""
    lg0 = rd.leg(z0)

    def f(t, z):
        lg = rd.leg(z)
        tau = torque.tau + torque.dtau_dgamma * (lg.gamma - lg0.gamma) + \
            torque.dtau_dgamma_dot * (lg.gamma_dot - lg0.gamma_dot)
        return rd.derivatives(z, rd.saturate(tau, p), law_force(z[5], z[7], g.law_y_ref, g.law_stiffness, g),
                              False, p)

    reach = lambda t, z: law_force(z[5], z[7], g.law_y_ref, g.law_stiffness, g) - F
    reach.terminal, reach.direction = True, 1
    sol = solve_ivp(f, (0, T), z0, events=reach, method="DOP853", rtol=1e-12, atol=1e-14)
    return sol.t_events[0][0] if len(sol.t_events[0]) else None


@pytest.mark.parametrize("form", [LAW_HUNT_CROSSLEY, LAW_KELVIN_VOIGT])
def test_the_flight_look_ahead_finds_the_force_crossing_of_dop853(form):
    """The robot's look-ahead (lookahead_t: how long until the armed law's force reaches the
    controller's 5 N) against DOP853 with the crossing as a located event, from feet 1 to 30 mm
    above soft to stiff ground, descending at 0.2 to 1.2 m/s, with the flight PD swinging the
    leg: never later than the crossing (a step that long cannot pass it by more than 1e-6 s)
    and earlier by less than a contact substep (0.4 ms: the force placed linearly between two);
    the horizon when the crossing lies beyond it; None with no law armed."""
    p = RobotParams()
    rng = random.Random(7)
    for _ in range(12):
        clearance, v = rng.uniform(0.001, 0.03), -rng.uniform(0.2, 1.2)
        z0 = rd.apex_state(0.0, p.L + clearance, rng.uniform(0.3, 1.0), rng.uniform(-0.2, 0.2), p)
        z0[3] = z0[7] = v
        k_g = 10 ** rng.uniform(4.3, 5.7)
        g = GroundInput(0.0, 0.0, 0.0, form, rng.uniform(-0.01, 0.0), k_g, 0.2 * k_g ** 0.5 if form == 1 else 50.0,
                        1.5, k_g, 1.0)
        torque = TorqueInput(rng.uniform(-2.0, 2.0), -rng.uniform(10.0, 40.0), -rng.uniform(0.5, 2.0))
        ref = reference_time_to_force(p, list(z0), torque, g, 5.0, 0.2)
        assert ref is not None
        got = time_to_force(RobotState(list(z0)), torque, g, 5.0, 0.2, p, 4e-4, 1e-3)
        assert ref - 4e-4 < got <= ref + 1e-6, (got, ref)
        assert time_to_force(RobotState(list(z0)), torque, g, 5.0, 0.5 * ref, p, 4e-4, 1e-3) == 0.5 * ref
    z0 = rd.apex_state(0.0, p.L + 0.01, 0.5, 0.0, p)
    assert time_to_force(RobotState(list(z0)), TorqueInput(0.0), GroundInput(0.0), 5.0, 0.02, p, 4e-4, 1e-3) is None
    touching = GroundInput(3.0, 0.0, 0.0, LAW_HUNT_CROSSLEY, 0.02, 1e5, 100.0, 1.5, 1e5, 1.0)
    assert time_to_force(RobotState(list(z0)), TorqueInput(0.0), touching, 5.0, 0.02, p, 4e-4, 1e-3) is None


def reference_time_to_apex(p, z0, torque, T):
    """DOP853 from z0 (foot in the air, no ground force) with the torque law applied
    continuously: the time the body's vertical velocity first falls to zero (a located
    event), or None."""
    lg0 = rd.leg(z0)

    def f(t, z):
        lg = rd.leg(z)
        tau = torque.tau + torque.dtau_dgamma * (lg.gamma - lg0.gamma) + \
            torque.dtau_dgamma_dot * (lg.gamma_dot - lg0.gamma_dot)
        return rd.derivatives(z, rd.saturate(tau, p), 0.0, False, p)

    apex = lambda t, z: z[3]
    apex.terminal, apex.direction = True, -1
    sol = solve_ivp(f, (0, T), z0, events=apex, method="DOP853", rtol=1e-12, atol=1e-14)
    return sol.t_events[0][0] if len(sol.t_events[0]) else None


def test_the_flight_look_ahead_finds_the_apex_of_dop853():
    """The robot's look-ahead of the body's apex (lookahead_apex: in the touchdown look-ahead's
    airborne substeps, how long until the body's vy falls to zero), from bodies rising at 0.05
    to 1.2 m/s with the flight servo swinging the leg hard (saturating at tau_max), against
    DOP853 with the apex as a located event: within 1e-5 s, a twentieth of a 0.2 ms tick (the
    zero placed linearly inside a 1 ms substep; without that, up to 1 ms); the horizon when the
    apex lies beyond it; nothing
    for a body not rising, with no law armed, or with the touchdown first."""
    p = RobotParams()
    rng = random.Random(11)
    far = GroundInput(0.0, 0.0, 0.0, LAW_HUNT_CROSSLEY, -1.0, 1e5, 100.0, 1.5, 1e5, 1.0)   # armed, never reached

    def apex_of(z, torque, ground, horizon):
        found = []
        time_to_force(RobotState(list(z)), torque, ground, 5.0, horizon, p, 4e-4, 1e-3, apex=found)
        return found

    for _ in range(12):
        z0 = rd.apex_state(0.0, p.L + rng.uniform(0.005, 0.05), rng.uniform(0.3, 1.2), rng.uniform(-0.25, 0.25), p)
        z0[3] = z0[7] = rng.uniform(0.05, 1.2)
        z0[6] += rng.uniform(-1.0, 1.0)          # the foot swinging relative to the body
        torque = TorqueInput(rng.uniform(-12.0, 12.0), -rng.uniform(10.0, 80.0), -rng.uniform(0.5, 2.0))
        ref = reference_time_to_apex(p, list(z0), torque, 0.2)
        assert ref is not None and ref > 0.0
        got, = apex_of(z0, torque, far, 0.2)
        assert abs(got - ref) < 1e-5, (got, ref)
        assert apex_of(z0, torque, far, 0.5 * ref) == [0.5 * ref]
    z0 = rd.apex_state(0.0, p.L + 0.01, 0.5, 0.0, p)
    z0[3] = z0[7] = -0.1
    assert apex_of(z0, TorqueInput(0.0), far, 0.2) == []                       # falling
    z0[3] = z0[7] = 0.5
    assert apex_of(z0, TorqueInput(0.0), GroundInput(0.0), 0.2) == []          # no law armed
    near = GroundInput(0.0, 0.0, 0.0, LAW_HUNT_CROSSLEY, z0[5] - 0.001, 1e5, 100.0, 1.5, 1e5, 1.0)
    z0[7] = -1.0                                                                # the foot 1 mm above, falling fast
    assert apex_of(z0, TorqueInput(0.0), near, 0.2) == []


def pressed_foot(p, rng, k_g):
    """A foot held in the ground under 20 N, still moving down at 0.3 to 1 m/s, the body moving on."""
    z = rd.apex_state(0.0, p.L, 0.0, rng.uniform(-0.2, 0.2), p)
    dy = -(20.0 / k_g) ** (2 / 3) - z[5]
    z[1] += dy
    z[5] += dy
    z[3] = z[7] = -rng.uniform(0.3, 1.0)
    z[2], z[6] = rng.uniform(0.3, 1.0), 0.0
    return z


def reference_release(p, z0, tau, g, F, T):
    """DOP853 from z0 (foot held, pressed in): the hand-over at the foot's lowest point, then the
    force falling below F newtons, both located events; the time of the second."""
    def rhs(level, stiffness):
        def f(t, z):
            return rd.derivatives(z, rd.saturate(tau, p), law_force(z[5], z[7], level, stiffness, g), True, p)
        return f

    opts = dict(method="DOP853", rtol=1e-12, atol=1e-14)
    turn = lambda t, z: z[7]
    turn.terminal, turn.direction = True, 1
    down = solve_ivp(rhs(g.law_y_ref, g.law_stiffness), (0, T), z0, events=turn, **opts)
    t_turn, z_turn = down.t_events[0][0], down.y_events[0][0]
    level = handed_over(z_turn[5], g.law_y_ref, g)
    if law_force(z_turn[5], z_turn[7], level, g.law_stiffness_r, g) < F:
        return t_turn   # the hand-over itself drops the force below F (plastic ground)
    release = lambda t, z: law_force(z[5], z[7], level, g.law_stiffness_r, g) - F
    release.terminal, release.direction = True, -1
    up = solve_ivp(rhs(level, g.law_stiffness_r), (t_turn, T), z_turn, events=release, **opts)
    return up.t_events[0][0]


@pytest.mark.parametrize("form", [LAW_HUNT_CROSSLEY, LAW_KELVIN_VOIGT])
def test_the_stance_look_ahead_finds_the_liftoff_of_dop853_and_of_the_step(form):
    """The robot's look-ahead in a contact (lookahead_t: how long until the law's force falls
    below the controller's 5 N with the foot rising), from a foot pressed in soft to stiff,
    elastic and plastic ground (the hand-over at its lowest point): within 3e-4 s of DOP853
    with the hand-over and the release as located events (the 0.4 ms substeps place a
    hand-over at the end of the one it falls in; 1e-5 s where there is none), and a step of
    ceil(t / tick) ticks, integrated as the robot integrates a step, ends with the force below
    5 N and the foot rising, one 3 ticks shorter before it. ground_after is the law a step
    leaves: the spring after its hand-overs and those left. None without a contact pushing
    harder than 5 N."""
    p, h = RobotParams(), 2e-4
    rng = random.Random(11 + form)
    for _ in range(10):
        k_g = 10 ** rng.uniform(4.3, 5.7)
        ratio = rng.choice([1.0, rng.uniform(0.2, 0.9)])
        g = GroundInput(10.0, 0.0, 0.0, form, 0.0, k_g, 0.2 * k_g ** 0.5 if form == 1 else 50.0, 1.5,
                        k_g * rng.uniform(1.0, 3.0) if ratio < 1.0 else k_g, ratio)
        z0, tau = pressed_foot(p, rng, k_g), rng.uniform(-3.0, 3.0)
        s0 = RobotState(list(z0), held=True)
        got = time_to_release(s0, TorqueInput(tau), g, 5.0, 1.0, p, 4e-4)
        ref = reference_release(p, list(z0), tau, g, 5.0, 1.0)
        assert abs(got - ref) < (1e-5 if ratio == 1.0 else 3e-4), (got, ref, ratio)
        k = math.ceil(got / h * (1 - 1e-12))
        end = advance(s0, TorqueInput(tau), g, k * h, p, 4e-4, 1e-3)
        assert end.F_end < 5.0 and end.z[7] > 0.0
        assert advance(s0, TorqueInput(tau), g, (k - 3) * h, p, 4e-4, 1e-3).F_end >= 5.0
        # the law after a step through the lowest point: the handed-over spring, nothing left to hand over
        mid = advance(s0, TorqueInput(tau), g, 0.5 * got, p, 4e-4, 1e-3)
        after = ground_after(mid, g)
        assert (after.law_y_ref, after.law_stiffness) == mid.spring
        assert after.handovers() == (((mid.spring[1], 1.0),) if mid.turns else g.handovers())
        assert time_to_release(mid, TorqueInput(tau), after, 5.0, 1.0, p, 4e-4) == pytest.approx(0.5 * got, abs=3e-4)
    assert time_to_release(RobotState(list(z0), held=True), TorqueInput(0.0), g, 1000.0, 0.3, p, 4e-4) is None
    assert time_to_release(s0, TorqueInput(0.0), GroundInput(10.0), 5.0, 0.3, p, 4e-4) is None
