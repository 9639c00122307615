"""Tier 4 (without FMUs): variable communication steps, the contact-adaptive step policy, input
extrapolation and on-demand reads of the master, against mock slaves and closed forms."""

import math

import pytest
from test_master import MockSlave, clock_law

from orchestrator.engine.master import Connection, Master
from orchestrator.engine.observers import Recorder
from orchestrator.engine.stepping import ContactAdaptiveStep, clear_ticks, rising_ticks, time_to_level


class EveryOther:
    """A policy alternating steps of 3 and 1 ticks."""

    def __init__(self):
        self.n = 0

    def ticks(self, master):
        self.n += 1
        return 3 if self.n % 2 else 1


def test_variable_steps_are_whole_ticks_and_time_never_accumulates():
    clock = MockSlave("clock", {"time_out": 0.0}, clock_law)
    h = 0.1
    out = Master({"clock": clock}, [], ["clock"], outputs={"clock": {"time_out": "Real"}}).run(
        {}, 0.0, h, 10, policy=EveryOther())
    steps = [c for c in clock.calls if c[0] == "step"]
    # 3 + 1 + 3 + 1 + (2: the last step is cut to the remaining ticks) = 10 ticks
    assert [round(c[2] / h) for c in steps] == [3, 1, 3, 1, 2]
    assert [c[1] for c in steps] == [0.0, 3 * h, 4 * h, 7 * h, 8 * h]   # t0 + tick h, exactly
    assert out.t == 10 * h and out.steps == 5 and out.reason == "t_end"


def test_recorder_decimates_by_ticks_under_variable_steps():
    clock = MockSlave("clock", {"time_out": 0.0}, clock_law)
    rec = Recorder([("clock", "time_out")], decimation=4)
    Master({"clock": clock}, [], ["clock"], outputs={"clock": {"time_out": "Real"}}).run(
        {}, 0.0, 1.0, 20, observers=[rec], policy=EveryOther())
    # ends of steps at ticks 3, 4, 7, 8, 11, 12, 15, 16, 19, 20: a sample whenever a multiple of
    # 4 ticks has been passed, plus the first
    assert rec.times == [0.0, 4.0, 8.0, 12.0, 16.0, 20.0]
    assert [r[0] for r in rec.rows] == rec.times


def test_unwatched_outputs_are_read_only_on_refresh():
    reads = []

    class Counting(MockSlave):
        def get_real(self, vrs):
            reads.append(tuple(vrs))
            return super().get_real(vrs)

    def law(s, t, h):
        s.values["fast"] = t + h
        s.values["slow"] = 2 * (t + h)

    s = Counting("s", {"fast": 0.0, "slow": 0.0}, law)
    seen = []

    class Probe:
        def start(self, m):
            pass

        def after_step(self, m):
            seen.append(dict(m.values["s"]))
            if m.step_index == 3:
                m.refresh()
                seen[-1] = dict(m.values["s"])

        def finish(self, m, outcome):
            pass

    m = Master({"s": s}, [], ["s"], outputs={"s": {"fast": "Real", "slow": "Real"}}, watch={"s": {"fast": "Real"}})
    m.run({}, 0.0, 1.0, 4, observers=[Probe()])
    assert [v["fast"] for v in seen] == [1.0, 2.0, 3.0, 4.0]
    assert seen[0]["slow"] == 0.0 and seen[1]["slow"] == 0.0   # not read while nobody asked
    assert seen[2]["slow"] == 6.0                                # refreshed at t = 3
    assert m.values["s"]["slow"] == 8.0                          # and once more before free


def test_extrapolation_hands_a_ramp_its_mid_step_value():
    """A source whose output is a ramp u(t) = 2 t + 1: a Gauss-Seidel sink stepped before it gets
    the ramp's value at mid-step once two samples exist (exact for a linear signal); without
    extrapolation it holds the value of the step's start."""
    ramp = lambda s, t, h: s.values.__setitem__("y", 2.0 * (t + h) + 1.0)
    for extrapolate, expected in ((True, lambda t, h: 2.0 * (t + h / 2) + 1.0), (False, lambda t, h: 2.0 * t + 1.0)):
        sink = MockSlave("sink", {"u": 0.0})
        src = MockSlave("src", {"y": 1.0}, ramp)
        m = Master({"sink": sink, "src": src}, [Connection("src", "y", "sink", "u")], ["sink", "src"],
                   extrapolate=extrapolate)
        m.run({}, 0.0, 0.5, 6, policy=EveryOther())
        sets = [c[1][0] for c in sink.calls if c[0] == "set"]
        starts = [c[1] for c in sink.calls if c[0] == "step"]
        lengths = [c[2] for c in sink.calls if c[0] == "step"]
        # set 0 seeds at init; set k precedes step k-1; from the second step on two samples exist
        for value, t, h in list(zip(sets[1:], starts, lengths))[1:]:
            assert value == pytest.approx(expected(t, h), abs=1e-12)


def test_clear_ticks_keeps_the_foot_above_the_surface():
    """Closed form: a foot c above ground, descending at v with acceleration a, stays above it
    while v T + a T^2 / 2 < c; clear_ticks gives the largest whole number of ticks within."""
    h = 2e-4
    for c, v, a in [(0.01, 1.0, 200.0), (0.002, 0.5, 200.0), (0.02, -0.3, 200.0), (0.05, 0.0, 9.81)]:
        k = clear_ticks(c, v, h, 1000, a)
        drop = lambda T: max(v, 0.0) * T + 0.5 * a * T * T
        assert drop(k * h) < c <= drop((k + 1) * h) + 1e-15
    assert clear_ticks(0.0, 1.0, h, 50, 200.0) == 1
    assert clear_ticks(1.0, 0.0, h, 50, 200.0) == 50


class Values:
    def __init__(self, robot, terrain, controller, h=2e-4, t=0.0):
        self.values = {"robot": robot, "terrain": terrain, "controller": controller}
        self.h, self.t = h, t


def test_contact_adaptive_policy_by_phase():
    p = ContactAdaptiveStep(k_max=50, k_stance=10)
    air = {"foot_y": 0.03, "foot_vy": 0.0, "vy": -0.5}
    assert p.ticks(Values(air, {"F_g": 0.0, "surface_y": 0.0}, {"phase": 0})) > 1    # high in flight
    assert p.ticks(Values(air, {"F_g": 5.0, "surface_y": 0.0}, {"phase": 1})) == 1   # edge of a contact
    assert p.late_contacts == 1                                                       # a long flight step ended in it
    assert p.ticks(Values(air, {"F_g": 80.0, "surface_y": 0.0}, {"phase": 1})) == 10  # inside it
    low = {"foot_y": 0.0005, "foot_vy": -1.0, "vy": -0.5}
    assert p.ticks(Values(low, {"F_g": 0.0, "surface_y": 0.0}, {"phase": 0})) == 1    # about to land
    # a rising body: the step does not stop at its apex (the apex is located between samples)
    rising = {"foot_y": 0.05, "foot_vy": 0.5, "vy": 0.05}
    assert p.ticks(Values(rising, {"F_g": 0.0, "surface_y": 0.0}, {"phase": 0})) == 50
    with pytest.raises(ValueError, match="k_max"):
        ContactAdaptiveStep(k_max=0)


def test_rising_ticks_keep_the_foot_rising_over_the_step():
    """v - a k h >= 0 at the largest k: the foot's upward speed cannot be used up within the
    step by any downward acceleration up to the bound; one tick more could."""
    h, a = 2e-4, 200.0
    for v in (1e-4, 0.01, 0.039, 0.04, 0.3, 1.3, 50.0):
        k = rising_ticks(v, h, 1000, a)
        assert k == 1 or v - a * k * h >= 0.0
        assert k == 1000 or v - a * (k + 1) * h < 0.0
    assert rising_ticks(0.0, h, 50, a) == rising_ticks(-1.0, h, 50, a) == 1


def test_a_foot_rising_out_of_its_crater_takes_long_steps_only_above_the_surface():
    p = ContactAdaptiveStep(k_max=50, k_stance=10)
    g = {"F_g": 0.0, "surface_y": -0.006}          # the crater's floor under the foot, 6 mm deep
    rising = {"foot_y": -0.004, "foot_vy": 0.5, "vy": -0.1}
    assert p.ticks(Values(rising, g, {"phase": 0})) == int(0.5 / 200.0 / 2e-4)   # 12: rising for 2.5 ms
    below = {"foot_y": -0.007, "foot_vy": 0.5, "vy": -0.1}    # below the floor: restitution still open
    assert p.ticks(Values(below, g, {"phase": 0})) == 1
    falling = {"foot_y": -0.004, "foot_vy": -0.5, "vy": -0.1}
    assert p.ticks(Values(falling, g, {"phase": 0})) == 1
    assert p.ticks(Values(rising, g, {"phase": 1})) == 1      # the controller still in stance


class Probed(Values):
    """Values with the master's read_now: the terrain's phase as the FMU would report it now."""

    def __init__(self, *args, terrain_phase=-1, **kwargs):
        super().__init__(*args, **kwargs)
        self.terrain_phase, self.reads = terrain_phase, []

    def read_now(self, name, var):
        self.reads.append((name, var))
        return self.terrain_phase


def test_a_foot_that_slid_out_of_its_crater_rises_in_long_steps_when_no_contact_is_open():
    """At the end of a stance on soft plastic ground the foot slides (F_g below F_stick) and
    leaves its crater's footprint: below the undeformed level, with no force and no impact
    instance, surface_y reads 0 (no crater there). Rising, it cannot touch down (a touchdown
    needs it moving down), so it may take steps as long as it keeps rising, as above the
    surface; measured: 15 one-tick steps a hop before, 14.6 % of a stability run's steps.
    The terrain's phase is read only in that case; an open instance keeps the base tick."""
    p = ContactAdaptiveStep(k_max=50, k_stance=10)
    g = {"F_g": 0.0, "surface_y": 0.0}
    slid = {"foot_y": -0.004, "foot_vy": 0.9, "vy": -0.1}
    free = Probed(slid, g, {"phase": 0}, terrain_phase=-1)
    assert p.ticks(free) == int(0.9 / 200.0 / 2e-4) and free.reads == [("terrain", "phase")]   # 22
    assert p.ticks(Probed(slid, g, {"phase": 0}, terrain_phase=1)) == 1     # restitution still open
    assert p.ticks(Values(slid, g, {"phase": 0})) == 1                       # no read_now: as before
    above = Probed({"foot_y": 0.004, "foot_vy": 0.9, "vy": -0.1}, g, {"phase": 0})
    p.ticks(above)
    assert above.reads == []                                                 # above the surface: no read
    falling = Probed({"foot_y": -0.004, "foot_vy": -0.9, "vy": -0.1}, g, {"phase": 0})
    assert p.ticks(falling) == 1 and falling.reads == []


# --- coupling "law": the robot integrates the contact's force itself ------------------------

def test_time_to_level_is_exact_for_lines_and_parabolas():
    """Two samples of a line, three of a parabola: the time the force reaches the level is
    that of the curve itself; a curve that never falls to it gives inf."""
    line = lambda t: 120.0 - 4000.0 * t
    assert time_to_level([(0.01, line(0.01)), (0.02, line(0.02))], 10.0) == pytest.approx((110.0 / 4000.0) - 0.02)
    para = lambda t: 150.0 - 6e4 * (t - 0.04) ** 2           # peaks at 40 ms, 10 N at 40 ms + sqrt(140 / 6e4)
    samples = [(t, para(t)) for t in (0.02, 0.035, 0.05)]
    assert time_to_level(samples, 10.0) == pytest.approx(0.04 + (140.0 / 6e4) ** 0.5 - 0.05, rel=1e-9)
    assert time_to_level([(0.0, 20.0), (0.01, 30.0)], 10.0) == float("inf")
    assert time_to_level([(0.0, 20.0), (0.01, 30.0), (0.02, 45.0)], 10.0) == float("inf")


class Contact(Values):
    """A contact whose force follows F(t) = F_peak sin(pi t / D) from t = 0 (a foot on a
    spring), stepped by the policy in ticks; the controller's phase is stance while F > 5 N
    once it has seen 5 N, as the x-MP's."""

    def __init__(self, F_peak, D, law_ratio=1.0, h=2e-4):
        super().__init__({"foot_y": -0.001, "foot_vy": 0.0, "vy": -0.1},
                         {"F_g": 0.0, "surface_y": 0.0, "law_ratio": law_ratio, "law_stiffness": 1.0,
                          "law_stiffness_r": 1.0}, {"phase": 0}, h=h)
        self.F_peak, self.D, self.tick = F_peak, D, 1
        self._seen = False
        self.update()

    def force(self, t):
        return self.F_peak * math.sin(math.pi * t / self.D) if 0 < t < self.D else 0.0

    def update(self):
        self.t = self.tick * self.h
        F = self.force(self.t)
        self.values["terrain"]["F_g"] = F
        self.values["robot"]["foot_vy"] = -1.0 if self.t < self.D / 2 else 1.0
        if F > 5.0:
            self._seen = True
        self.values["controller"]["phase"] = 1 if self._seen and F > 5.0 else 0


def steps_while(contact, policy, phase):
    """Step `contact` with `policy` while the controller's phase is `phase` (0 flight, 1
    stance); the number of steps taken."""
    steps = 0
    while contact.values["controller"]["phase"] == phase:
        contact.tick += policy.ticks(contact)
        contact.update()
        steps += 1
    return steps


def stance_steps(contact, policy):
    """Step `contact` through with `policy`: the lengths (ticks) of the steps taken with the
    force above 10 N."""
    seen = []
    while contact.t < contact.D:
        k = policy.ticks(contact)
        if contact.values["terrain"]["F_g"] > 10.0:
            seen.append(k)
        contact.tick += k
        contact.update()
    return seen


@pytest.mark.parametrize("F_peak, D", [(180.0, 0.08), (200.0, 0.2), (60.0, 0.03), (1000.0, 0.015)])
@pytest.mark.parametrize("k_stance", [100, 500])
def test_stance_steps_never_step_over_the_contact_edge(F_peak, D, k_stance):
    """With anticipate_edge, the controller sees the liftoff within a tick of the force falling
    through its 5 N threshold: the first sample at or below 5 N on the way out comes less than
    a tick after the crossing, on stiff and soft contacts, with stance steps allowed up to
    0.1 s; and the contact takes far fewer steps than ticks."""
    c = Contact(F_peak, D)
    p = ContactAdaptiveStep(k_max=50, k_stance=k_stance, anticipate_edge=True)
    t_cross = D - D / math.pi * math.asin(5.0 / F_peak)     # F falls through 5 N here
    steps, seen = 0, None
    while c.t < D and steps < 10_000:
        c.tick += p.ticks(c)
        c.update()
        steps += 1
        if seen is None and c.t > D / 2 and c.values["terrain"]["F_g"] <= 5.0:
            seen = c.t
    assert t_cross <= seen < t_cross + 2e-4, (seen - t_cross) / 2e-4
    assert steps < (D / 2e-4) / 5


def test_long_stance_steps_grow_with_the_contact_and_stop_for_a_hand_over():
    """A stance step is no longer than the contact has lasted (1, 1, 2, 4, ... ticks from the
    touchdown), and no longer than k_handover while the terrain's law changes at the next
    maximum compression (law_ratio < 1: plastic ground)."""
    c = Contact(180.0, 0.08)
    p = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True)
    ticks, start = [], c.tick
    for _ in range(8):
        k = p.ticks(c)
        assert k <= max(1, c.tick - start)
        ticks.append(k)
        c.tick += k
        c.update()
    assert ticks == [1, 1, 1, 3, 6, 12, 24, 48]     # 1-tick edge until the controller's 5 N, then doubling
    plastic = Contact(180.0, 0.08, law_ratio=0.9)     # the hand-over cap: below
    assert max(stance_steps(plastic, ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True,
                                                         k_handover=10))) == 10
    with pytest.raises(ValueError, match="k_handover"):
        ContactAdaptiveStep(k_max=50, k_handover=0)


class ContactAhead(Contact):
    """Contact, with the robot's look-ahead of the liftoff (lookahead_t): the time until the
    force falls below 5 N, from the closed form, capped at the horizon; -1 at or below 5 N."""

    def __init__(self, F_peak, D, horizon, law_ratio=1.0, h=2e-4):
        self.horizon = horizon
        super().__init__(F_peak, D, law_ratio=law_ratio, h=h)

    def release(self):
        """When the force falls below 5 N (s)."""
        return self.D - self.D / math.pi * math.asin(5.0 / self.F_peak)

    def update(self):
        super().update()
        F = self.values["terrain"]["F_g"]
        self.values["robot"]["lookahead_t"] = min(self.release() - self.t, self.horizon) if F > 5.0 else -1.0


@pytest.mark.parametrize("F_peak, D", [(180.0, 0.08), (200.0, 0.2), (60.0, 0.03), (1000.0, 0.015)])
def test_stance_steps_from_the_robots_look_ahead_end_a_tick_past_the_liftoff(F_peak, D):
    """With the robot's lookahead_t in a contact, stance steps are k_stance long from the second
    step the controller is in stance (the first after its switch, its torque not yet the
    robot's: as long as the contact is old), however young the contact, the last ending at the
    first tick past the force falling to 5 N, where the controller sees the liftoff: fewer
    steps than without it, and the same liftoff tick or an earlier one (a 15 ms stiff contact
    too, whose liftoff twice the age without the look-ahead saw 7 ticks late). The k_handover
    cap on plastic ground stays."""
    p = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True)
    c = ContactAhead(F_peak, D, horizon=100 * 2e-4)
    steps, lengths, start = 0, [], c.tick if c.values["terrain"]["F_g"] > 0.0 else None
    while c.values["controller"]["phase"] == 0:    # the touchdown
        if start is None and c.values["terrain"]["F_g"] > 0.0:
            start = c.tick
        c.tick += p.ticks(c)
        c.update()
    age = c.tick - (start if start is not None else c.tick)
    ages = []
    while c.values["controller"]["phase"] == 1:
        k = p.ticks(c)
        lengths.append(k)
        ages.append(c.tick - start)
        c.tick += k
        c.update()
        steps += 1
    assert c.release() <= c.t < c.release() + 2e-4 + 1e-12
    assert lengths[0] <= max(1, age) < 100     # the first stance step: no longer than the contact is old
    assert all(k == 100 for k in lengths[1:-1]) and lengths[-1] <= 100   # then k_stance, the last to the liftoff
    assert any(k > 2 * a for k, a in zip(lengths[1:], ages[1:])) or len(lengths) <= 2
    q, d = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True), Contact(F_peak, D)
    steps_while(d, q, 0)
    assert steps < steps_while(d, q, 1) and c.t <= d.t
    plastic = ContactAhead(180.0, 0.08, horizon=100 * 2e-4, law_ratio=0.9)
    capped = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True, k_handover=10)
    assert max(stance_steps(plastic, capped)) == 10


def test_edges_once_the_controller_has_seen_them():
    """With anticipate_edge, one-tick steps at a contact's edges only until the controller
    has switched: below F_edge with the controller already in stance and the force rising,
    stance steps; with the controller back in flight, the force falling and the foot rising
    out, steps as long as the foot keeps rising."""
    p = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True)
    foot = {"foot_y": -0.001, "foot_vy": -0.5, "vy": -0.3}
    terrain = lambda F: {"F_g": F, "surface_y": 0.0}
    v = Values(foot, terrain(3.0), {"phase": 0})
    v.tick = 10
    assert p.ticks(v) == 1                                   # touching, controller not yet in stance
    v.values["terrain"], v.values["controller"], v.tick, v.t = terrain(7.0), {"phase": 1}, 11, 11 * 2e-4
    assert p.ticks(v) == 1                                   # the contact is one tick old
    v.values["terrain"], v.tick, v.t = terrain(9.0), 14, 14 * 2e-4
    assert p.ticks(v) == 4                                   # rising, seen: as long as the contact is old
    out = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True)
    rising = {"foot_y": -0.0003, "foot_vy": 0.3, "vy": 0.5}
    for F, phase in ((8.0, 1), (4.0, 1)):                    # falling, the controller still in stance
        w = Values(rising, terrain(F), {"phase": phase})
        w.tick = 100
        assert out.ticks(w) == 1
    w = Values(rising, terrain(2.0), {"phase": 0})
    w.tick = 101
    assert out.ticks(w) == int(0.3 / 200.0 / 2e-4)         # liftoff seen: rising_ticks
    data = out.to_data()
    again = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True)
    again.load_data(data)
    assert again.to_data() == data


class Landing(Values):
    """A foot falling onto Hunt-Crossley ground, y(t) = y0 + v0 t - a t^2 / 2, the terrain's law
    (for a touchdown to come, then for the open instance) handed as with coupling "law"; the
    controller in stance from the first sample whose force exceeds 5 N."""

    K, B, n = 4e5, 0.2 * 4e5, 1.5

    def __init__(self, y0, v0, a, h=2e-4, law=True):
        super().__init__({}, {}, {"phase": 0}, h=h)
        self.y0, self.v0, self.a, self.tick, self.law = y0, v0, a, 0, law
        self.update()

    def foot(self, t):
        return self.y0 + self.v0 * t - 0.5 * self.a * t * t, self.v0 - self.a * t

    def force(self, t):
        y, v = self.foot(t)
        return (self.K - self.B * v) * (-y) ** self.n if y < 0.0 else 0.0

    def update(self):
        self.t = self.tick * self.h
        y, v = self.foot(self.t)
        self.values["robot"] = {"foot_y": y, "foot_vy": v, "vy": v}
        self.values["terrain"] = {"F_g": self.force(self.t), "surface_y": 0.0, "law": 1, "law_y_ref": 0.0,
                                  "law_stiffness": self.K, "law_b_g": self.B, "law_n": self.n,
                                  "law_ratio": 1.0, "law_stiffness_r": self.K}
        if not self.law:
            self.values["terrain"] = {"F_g": self.force(self.t), "surface_y": 0.0}
        if self.force(self.t) > 5.0:
            self.values["controller"]["phase"] = 1


@pytest.mark.parametrize("y0, v0, a", [(0.02, -0.6, 9.81), (0.05, 0.0, 150.0), (0.01, -1.5, -40.0), (0.004, -0.3, 9.81)])
def test_an_armed_touchdown_is_seen_within_a_tick_of_the_threshold(y0, v0, a):
    """With the terrain's law for a touchdown to come (coupling "law"), flight steps run up to
    the foot height at which the force reaches the controller's 5 N (switch_height), with no
    margin: the controller's touchdown sample comes less than a tick after the force crossed
    5 N, for falls faster and slower than g's (within accel_bound); the approach takes a few
    steps instead of a tick per 0.1 mm; and none counts as a late contact."""
    c = Landing(y0, v0, a)
    p = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True)
    t_cross = next(i * 1e-7 for i in range(10 ** 6) if c.force(i * 1e-7) > 5.0)
    steps = steps_while(c, p, 0)
    assert t_cross <= c.t < t_cross + 2e-4 + 1e-7, (c.t - t_cross) / 2e-4
    assert steps <= 16 and p.late_contacts == 0
    # the same fall without the law: one tick within the 1 mm margin, and until 5 N
    q, d = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True), Landing(y0, v0, a, law=False)
    assert steps_while(d, q, 0) > steps


class LookingAhead(Landing):
    """Landing, with the robot's look-ahead (its output lookahead_t): the time until the force
    reaches 5 N, from the closed form, capped at the horizon (k_max ticks)."""

    def __init__(self, y0, v0, a, horizon, h=2e-4):
        self.horizon = horizon
        super().__init__(y0, v0, a, h=h)

    def update(self):
        super().update()
        if self.values["terrain"]["F_g"] > 0.0:
            self.values["robot"]["lookahead_t"] = -1.0    # on the ground: nothing to predict
            return
        ahead = next((i * 1e-6 for i in range(int(self.horizon / 1e-6) + 1)
                      if self.force(self.t + i * 1e-6) >= 5.0), self.horizon)
        self.values["robot"]["lookahead_t"] = ahead


def test_in_a_crater_the_look_ahead_is_not_taken():
    """A foot below the undeformed surface (in its crater after a liftoff on plastic ground) has
    the crater's law armed, which holds only while the foot stays over it: the look-ahead is
    not taken there (the bound's rule), and is again once the foot is above the surface."""
    tr = {"F_g": 0.0, "surface_y": -0.004, "law": 1, "law_y_ref": -0.007, "law_stiffness": 1.7e5, "law_b_g": 8e4,
          "law_n": 1.5, "law_ratio": 1.0, "law_stiffness_r": 1.7e5, "phase": -1}
    in_crater = {"foot_y": -0.0057, "foot_vy": 0.29, "vy": 0.45, "lookahead_t": 0.02}
    p = ContactAdaptiveStep(k_max=100, k_stance=100, anticipate_edge=True)
    bound = ContactAdaptiveStep(k_max=100, k_stance=100, anticipate_edge=True)
    without = dict(in_crater, lookahead_t=-1.0)
    assert p.ticks(Values(in_crater, dict(tr), {"phase": 0})) == bound.ticks(Values(without, dict(tr), {"phase": 0})) < 100
    above = {"foot_y": 0.001, "foot_vy": 0.29, "vy": -0.05, "lookahead_t": 0.02}
    assert p.ticks(Values(above, dict(tr, surface_y=0.0), {"phase": 0})) == 100


def test_while_the_body_rises_a_flight_step_ends_at_the_first_tick_past_its_apex():
    """While the body rises, a look-ahead flight step ends at the first tick past the apex the
    robot predicts (lookahead_apex), where the later of the two samples the apex is located
    between then lies; at the touchdown look-ahead's tick if that comes first. Without that
    prediction, or with the foot less than the margin above the undeformed surface (just out of
    its crater: swinging forward, it may graze the ground beside it within a long step), the
    bound's steps; the look-ahead alone once the body descends."""
    tr = {"F_g": 0.0, "surface_y": 0.0, "law": 1, "law_y_ref": 0.0, "law_stiffness": 1.7e5, "law_b_g": 8e4,
          "law_n": 1.5, "law_ratio": 1.0, "law_stiffness_r": 1.7e5, "phase": -1}
    rising = {"foot_y": 0.03, "foot_vy": 0.2, "vy": 0.2, "lookahead_t": 0.02, "lookahead_apex": 0.00509}

    def ticks(robot):
        return ContactAdaptiveStep(k_max=100, k_stance=100, anticipate_edge=True).ticks(
            Values(robot, dict(tr), {"phase": 0}))

    k_bound = ticks(dict(rising, lookahead_t=-1.0, lookahead_apex=-1.0))
    assert k_bound > 26   # a foot 30 mm up: the bound alone would step over the apex
    assert ticks(rising) == 26                                   # 25.45 ticks to the apex: the tick past it
    assert ticks(dict(rising, lookahead_apex=0.004)) == 20       # on a tick: that one
    assert ticks(dict(rising, lookahead_apex=1e-5)) == 1
    assert ticks(dict(rising, lookahead_apex=0.03)) == 100       # beyond the longest step (k_max)
    assert ticks(dict(rising, lookahead_t=0.0031)) == 15       # the touchdown look-ahead first
    assert ticks(dict(rising, lookahead_apex=-1.0)) == k_bound   # nothing predicted
    low = dict(rising, foot_y=0.0009)                            # within the 1 mm margin of the surface
    assert ticks(low) == ticks(dict(low, lookahead_t=-1.0, lookahead_apex=-1.0)) != 26
    falling = dict(rising, foot_vy=-0.2, vy=-0.2, lookahead_apex=-1.0)
    assert ticks(dict(falling, lookahead_t=-1.0)) < 100
    assert ticks(falling) == 100


@pytest.mark.parametrize("y0, v0, a", [(0.02, -0.6, 9.81), (0.05, 0.0, 150.0), (0.004, -0.3, 9.81)])
def test_flight_steps_from_the_robots_look_ahead_end_a_tick_before_the_threshold(y0, v0, a):
    """With the robot's lookahead_t, a flight step is as long as the look-ahead allows (at most
    k_max ticks): the touchdown is seen less than a tick past the 5 N crossing, as with the
    bound on the foot's acceleration, in fewer steps (a long step to the last tick before the
    crossing, then that tick); none counts as late. A look-ahead of -1 (nothing predicted)
    leaves the bound's rule."""
    p = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True)
    c = LookingAhead(y0, v0, a, horizon=50 * 2e-4)
    t_cross = next(i * 1e-7 for i in range(10 ** 6) if c.force(i * 1e-7) > 5.0)
    steps = steps_while(c, p, 0)
    assert t_cross <= c.t < t_cross + 2e-4 + 1e-7, (c.t - t_cross) / 2e-4
    assert p.late_contacts == 0
    assert steps <= math.ceil(t_cross / (50 * 2e-4)) + 1
    q, d = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True), Landing(y0, v0, a)
    assert steps_while(d, q, 0) > steps
    unknown = LookingAhead(y0, v0, a, horizon=50 * 2e-4)
    unknown.values["robot"]["lookahead_t"] = -1.0
    fresh = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True)
    assert fresh.ticks(unknown) == ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True).ticks(
        Landing(y0, v0, a))


def test_switch_height_is_where_the_law_reaches_the_threshold():
    """switch_height inverts the terrain's law at the foot's speed: the force there is F_switch,
    for the Hunt-Crossley and Kelvin-Voigt forms; no law, no height."""
    p = ContactAdaptiveStep(k_max=50, anticipate_edge=True, F_switch=5.0)
    for form, v in ((1, -0.6), (1, 0.0), (2, -0.6), (2, -0.01)):
        tr = {"law": form, "law_y_ref": -0.002, "law_stiffness": 2e5, "law_b_g": 5.0 if form == 2 else 4e4,
              "law_n": 1.5}
        y = p.switch_height(tr, v)
        d = tr["law_y_ref"] - y
        F = (2e5 * d ** 1.5 - 5.0 * v) if form == 2 else (2e5 - 4e4 * v) * d ** 1.5
        assert F == pytest.approx(5.0, rel=1e-9)
    assert p.switch_height({"law": 0}, -0.6) is None
    with pytest.raises(ValueError, match="F_switch"):
        ContactAdaptiveStep(k_max=50, F_switch=20.0)


def test_a_stance_step_on_plastic_ground_covers_the_hand_overs_the_law_carries():
    """On plastic ground a stance step is at most k_handover ticks for each maximum compression
    the terrain's law carries a hand-over for (law_handovers); with k_rise, at most k_rise once
    the body rises (the paper's identification: a long step on a foot bouncing as the body rises
    moved the Fig. 8 x-MP as published 0.40 mm off the reference engine at 4 ms); a step in
    which the robot went through more maximum compressions than that counts as a missed
    hand-over."""
    for handovers, body_vy, k_rise, longest in ((1, -0.1, None, 10), (6, -0.1, None, 60), (6, 0.2, None, 60),
                                                (6, -0.1, 10, 60), (6, 0.2, 10, 10)):
        c = Contact(180.0, 0.08, law_ratio=0.9)
        c.values["robot"]["vy"] = body_vy
        c.values["terrain"]["law_handovers"] = handovers
        p = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True, k_handover=10, k_rise=k_rise)
        assert max(stance_steps(c, p)) == longest and p.missed_handovers == 0
    with pytest.raises(ValueError, match="k_rise"):
        ContactAdaptiveStep(k_max=50, k_handover=10, k_rise=0)
    c = Contact(180.0, 0.08, law_ratio=0.9)
    c.values["terrain"]["law_handovers"] = 2
    p = ContactAdaptiveStep(k_max=50, k_stance=100, anticipate_edge=True, k_handover=10)
    for turns in (0, 2, 3, 1):
        c.tick += 1
        c.update()
        c.values["robot"]["turns"] = turns
        p.ticks(c)
    assert p.missed_handovers == 1


def test_no_shipped_run_limits_a_rising_stance():
    """The Fig. 8 runs, the x-MP as published (ident = 1) included, take no k_rise: without it
    the paper's identification gives the same apexes (tests/integration/test_paper_switches_cosim)."""
    from orchestrator import paths
    from orchestrator.runs.spec import load_scenario
    from orchestrator.runs.wiring import step_policy
    paper = load_scenario(str(paths.SCENARIOS / "fig8_paper.toml")).runs[0]
    ours = load_scenario(str(paths.SCENARIOS / "fig8.toml")).runs[0]
    assert paper.controller_params.ident == 1 and ours.controller_params.ident == 0
    assert step_policy(paper).k_rise is None and step_policy(ours).k_rise is None
    assert step_policy(paper).k_handover == 10
