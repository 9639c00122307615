"""Step policies of the master: how many base steps (ticks) the next communication step spans.

The contact is the stiff part of a hop: the terrain's force, its phase logic and the
controller's touchdown and liftoff detection are sampled at communication points. In flight
nothing stiff crosses the interface: the ground force is zero, and with the controller's torque
Jacobian the robot applies the flight servo continuously inside its step. So the master may
take long steps while the foot is clear of the ground, as long as the foot cannot reach the
surface within one (a touchdown inside a long step would reach the terrain late and deep),
unless the robot integrates the touchdown itself with the law the terrain hands it for one
(coupling "law"): then only the controller's switches need the short steps.
"""
from __future__ import annotations

import math


def ticks_reaching(T: float, h: float) -> int:
    """The fewest whole ticks of h (s) that reach T s: the first tick at or past T (T on a tick
    itself, to 1e-12 of a tick, counts as reached); at least 1."""
    return max(1, int(math.ceil(T / h * (1 - 1e-12))))


def ticks_before(T: float, h: float) -> int:
    """The most whole ticks of h (s) that end before T s (T on a tick, to 1e-12 of a tick, is
    not before it); at least 1."""
    return max(1, int(math.floor(T / h * (1 - 1e-12))))


def rising_ticks(rise_speed: float, h: float, k_max: int, accel_bound: float) -> int:
    """The largest k <= k_max such that a foot rising at `rise_speed` m/s, with at most
    `accel_bound` m/s^2 of downward acceleration, is still rising at the end of k h seconds
    (k h <= rise_speed / accel_bound): it moves up over the whole step, so it cannot cross a
    surface downward in it, whatever the ground around; at least 1."""
    if not (rise_speed > 0.0 and accel_bound > 0.0):
        return 1
    return min(k_max, ticks_before(rise_speed / accel_bound, h))


def clear_ticks(clearance: float, descent_speed: float, h: float, k_max: int, accel_bound: float) -> int:
    """The largest k <= k_max such that a foot `clearance` m above the surface, descending at
    `descent_speed` m/s (negative: rising) with at most `accel_bound` m/s^2 of downward
    acceleration, stays above it for k h seconds: v T + a T^2 / 2 < clearance; at least 1."""
    if clearance <= 0.0:
        return 1
    v, a = max(descent_speed, 0.0), accel_bound
    # the largest T with a T^2 / 2 + v T = clearance
    T = 2.0 * clearance / (v + math.sqrt(v * v + 2.0 * a * clearance)) if a > 0 or v > 0 else math.inf
    return min(k_max, ticks_before(T, h))


def time_to_level(history, level: float) -> float:
    """How long (s) until a force sampled at `history` ([(t, F)], the last two or three
    samples, oldest first, the newest above `level`) reaches `level` N, extrapolating the
    line through the last two samples, or the parabola through three (which sees a force
    that has peaked and falls ever faster); inf if neither reaches it."""
    (t1, F1), (t2, F2) = history[-2:]
    slope = (F2 - F1) / (t2 - t1)
    curve = 0.0
    if len(history) == 3:
        t0, F0 = history[0]
        curve = (slope - (F1 - F0) / (t1 - t0)) / (0.5 * (t2 - t0))   # F'' of the parabola
        slope += 0.5 * curve * (t2 - t1)                              # its slope at t2
    # F2 + slope T + curve T^2 / 2 = level: the smallest T > 0
    a, b, c = 0.5 * curve, slope, F2 - level
    if a == 0.0:
        return c / -b if b < 0.0 else math.inf
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return math.inf
    roots = [r for r in ((-b - math.sqrt(disc)) / (2.0 * a), (-b + math.sqrt(disc)) / (2.0 * a)) if r > 0.0]
    return min(roots) if roots else math.inf


def _hands_over(terrain: dict) -> bool:
    """The terrain's force law changes at the next maximum compression (plastic ground: a
    permanent depth, a stiffer spring): its law_ratio below 1 or law_stiffness_r changed."""
    return terrain.get("law_ratio", 1.0) < 1.0 or terrain.get("law_stiffness_r") != terrain.get("law_stiffness")


class ContactAdaptiveStep:
    """One tick at the edges of a contact, k_stance ticks inside it, up to k_max in flight.

    In contact (the terrain reports a force, or the controller is in stance) a step is one tick
    while F_g <= F_edge (N: touchdown, liftoff, the hold starting and ending), else k_stance
    ticks. In flight it is as long as clear_ticks allows for the foot's height above the surface
    less `margin` (m): surface_y is the terrain's surface under the foot (a crater's floor; 0 if
    higher), the foot's vertical velocity is taken as it is now, and `accel_bound` (m/s^2)
    covers gravity and the leg spring's pull on the foot while it oscillates (it is not a strict
    bound: a saturated flight servo pulls the foot harder; the 1 mm margin covers that, 0.1 mm
    did not: a late contact and a fall in the noisy-sensor Fig. 7 run). A foot that rises
    out of a contact is below that margin for a while (in its own crater, below y = 0, on soft
    ground for tens of ticks); while it rises and is at or above the surface under it (so the
    terrain has no impact instance open: restitution ends when the foot reaches y_e), or below
    it with the terrain reporting no instance open (its phase, read at that step: a foot that
    slid out of its crater's footprint rises out of the ground beside it), a step may also be as
    long as the foot keeps rising (rising_ticks): a foot moving up cannot start a contact,
    which needs it to cross a surface moving down. `late_contacts`
    counts flight steps longer than a tick at whose end the foot was in contact all the same
    (it should stay 0). Flight steps do not stop at the body's apex: the hops table and the
    controller locate it between the samples around it (hops.apex_between).

    With `anticipate_edge` (coupling "law": the robot integrates the terrain's force law, so the
    force needs no short steps, only the controller's switches do; F_switch is the controller's
    contact threshold, 5 N):
    - in flight, the terrain hands the law of the instance a touchdown would open, and the robot
      integrates a touchdown inside its step: a step need only end before the force can reach
      F_switch, the foot above switch_height (clear_ticks without a margin). The last such step
      is a tick, so the controller sees the touchdown within a tick of its threshold;
      `late_contacts` then counts the contacts seen more than a tick of the foot's travel past
      switch_height;
    - in contact, one tick while F_g <= F_edge only until the controller has switched (in stance
      with the force not falling: stance steps; in flight with the force falling and the foot
      rising: rising_ticks; touching down, the controller still in flight: clear_ticks to
      switch_height); a stance step is at most as many ticks as the contact is old, and ends
      before the force can fall to F_switch (time_to_level through the last samples, divided by
      `edge_safety`: 1.25; with 2, the shipped runs took 6 to 10 % more steps at the same
      accuracy, the k_land rule ending the approach either way), or, once that is at most
      `k_land` ticks away with the controller in stance, at the first tick past it (where the
      controller sees the liftoff); and while the terrain's law changes at the next maximum
      compression (on plastic ground the foot turns inside a stance every few milliseconds, each
      turn a new impact instance), it is at most `k_handover` ticks for each maximum compression
      the law's hand-overs cover (law_handovers), and with `k_rise` (optional; no shipped run
      sets it since session 10) at most that many ticks once the body rises: before the robot
      handed the terrain its damping and before the look-ahead, a long step there on a foot
      bouncing in its crater moved the Fig. 8 x-MP as published (ident = 1) 0.40 mm off the
      reference engine at 4 ms; now its apexes are the same without the limit (to 1e-9 m);
      `missed_handovers` counts steps with more maximum compressions than that (it should
      stay 0).

    With the robot's look-ahead (its output `lookahead_t`, watched when the run sets the robot's
    lookahead_F: run key flight_lookahead): a flight step ends at the last tick before the armed
    law's force reaches F_switch as the robot predicts it, and while the body rises at the first
    tick past its apex if that comes sooner (the robot's `lookahead_apex`: the apex is located
    between the samples around it), except while the foot is below the undeformed surface (in
    its crater, whose law holds only over its footprint) or, the body rising, less than
    `margin` above it (where it may graze the ground beside its crater); a stance step,
    from the second the controller is in stance, at the first tick past the force falling below
    F_switch, however long the contact has lasted (the robot integrates the force and hands the
    terrain the damping loss it integrated, law_damping, so a long step books it exactly)."""

    def __init__(self, k_max: int, k_stance: int = 1, F_edge: float = 10.0, margin: float = 1e-3,
                 accel_bound: float = 200.0, g: float = 9.81, anticipate_edge: bool = False,
                 edge_safety: float = 1.25, k_handover: int | None = None, F_switch: float = 5.0,
                 k_land: int = 3, k_rise: int | None = None):
        for name, k in (("k_max", k_max), ("k_stance", k_stance), ("k_handover", 1 if k_handover is None else k_handover),
                        ("k_land", k_land), ("k_rise", 1 if k_rise is None else k_rise)):
            if not (isinstance(k, int) and k >= 1):
                raise ValueError("%s = %r: must be an integer >= 1" % (name, k))
        self.k_handover, self.k_rise = k_handover, k_rise
        if not edge_safety >= 1.0:
            raise ValueError("edge_safety = %r: must be >= 1" % (edge_safety,))
        if not 0.0 < F_switch <= F_edge:
            raise ValueError("F_switch = %r: must be in (0, F_edge = %r] N" % (F_switch, F_edge))
        self.k_max, self.k_stance, self.F_edge = k_max, k_stance, F_edge
        self.margin, self.accel_bound, self.g = margin, accel_bound, g
        self.anticipate_edge, self.edge_safety = bool(anticipate_edge), float(edge_safety)
        self.F_switch, self.k_land = float(F_switch), k_land
        self.late_contacts = 0
        self.missed_handovers = 0
        self._given = None   # hand-overs the last step had (plastic ground), None: no limit to watch
        self._long_flight_step = False
        self._forces = []   # (t, F_g) at the start of the last three steps of this contact
        self._contact_start = None   # the tick the contact began at
        self._y_switch = None   # foot height at which the armed law reaches F_switch (the last flight step)
        self._stance_before = False   # the controller was in stance at the last step's start (inside a contact)

    def switch_height(self, tr: dict, foot_vy: float) -> float | None:
        """The foot height (m) at which the terrain's law for the step (an instance open, or the
        one a touchdown would open: law > 0) reaches F_switch at the foot's vertical velocity
        now; None without a law."""
        form = tr.get("law", 0)
        if not form:
            return None
        K, B, n, down = tr["law_stiffness"], tr["law_b_g"], tr["law_n"], max(-foot_vy, 0.0)
        if form == 2:   # Kelvin-Voigt: K d^n + B v
            spring = self.F_switch - B * down
            d = (spring / K) ** (1.0 / n) if spring > 0.0 and K > 0.0 else 0.0
        else:           # Hunt-Crossley: (K + B v) d^n
            d = (self.F_switch / (K + B * down)) ** (1.0 / n) if K + B * down > 0.0 else math.inf
        return tr["law_y_ref"] - d

    def ticks(self, master) -> int:
        r, tr, c = master.values["robot"], master.values["terrain"], master.values["controller"]
        touching = tr["F_g"] > 0.0 or c.get("phase", 0) == 1
        h = master.h
        if self._given is not None and r.get("turns", 0) > self._given:
            self.missed_handovers += 1    # more maximum compressions in the last step than hand-overs for them
        self._given = tr.get("law_handovers", 1) if self.anticipate_edge and _hands_over(tr) else None
        if touching:
            if self._long_flight_step:
                y_sw = self._y_switch
                # with an armed law a long step may reach the ground: late only if the force passed
                # the controller's threshold more than a tick before the step ended
                late = y_sw is None or r["foot_y"] < y_sw - h * max(-r["foot_vy"], 0.0)
                self.late_contacts += late
            self._long_flight_step = False
            F = tr["F_g"]
            if not self.anticipate_edge:
                return self.k_stance if F > self.F_edge else 1
            history = self._forces = (self._forces + [(master.t, F)])[-3:]
            if self._contact_start is None:
                self._contact_start = master.tick
            falling = len(history) >= 2 and F < history[-2][1]
            stance = c.get("phase", 0) == 1
            if F > self.F_edge or (stance and F > 0.0 and (not falling or F > self.F_switch)):
                # inside the contact, or the controller has seen the touchdown: no longer than the
                # contact has lasted, so that a short contact is not stepped over before its force
                # is seen turning. With the robot's look-ahead of the liftoff (its last step already
                # ran with the stance torque): up to the first tick past the force falling to
                # F_switch, the look-ahead seeing the contact's end
                ahead = r.get("lookahead_t", -1.0) if stance and self._stance_before else -1.0
                self._stance_before = stance
                k = self.k_stance if ahead >= 0.0 else min(self.k_stance, max(1, master.tick - self._contact_start))
                if self.k_handover is not None and _hands_over(tr):
                    # k_handover ticks for each maximum compression the robot can hand over at in one
                    # step; with k_rise, at most that once the body rises (where the paper's
                    # identification needs the stance sampled finely: k_rise below)
                    k = min(k, self.k_handover * max(1, tr.get("law_handovers", 1)) if r["vy"] <= 0.0 or
                            self.k_rise is None else self.k_rise)
                if ahead >= 0.0:
                    if ahead < k * h:
                        k = ticks_reaching(ahead, h)
                elif len(history) >= 2 and F > self.F_switch:
                    T = time_to_level(history, self.F_switch)
                    if stance and falling and T <= self.k_land * h:
                        # the liftoff is near: end the step just past it, where the controller sees it
                        k = min(k, ticks_reaching(T, h))
                    elif T / self.edge_safety < k * h:
                        k = ticks_before(T / self.edge_safety, h)
                return k
            self._stance_before = stance
            if not stance and falling and r["foot_vy"] > 0.0:   # the controller has seen the liftoff
                return rising_ticks(r["foot_vy"], h, self.k_max, self.accel_bound)
            if not stance and F <= self.F_switch and r["foot_vy"] < 0.0:
                # touching down, the controller not yet in stance: until the force can reach its threshold
                y_sw = self.switch_height(tr, r["foot_vy"])
                if y_sw is not None:
                    return clear_ticks(r["foot_y"] - y_sw, -r["foot_vy"], h, self.k_max, self.accel_bound)
            return 1
        self._forces, self._contact_start, self._stance_before = [], None, False
        y_sw = self.switch_height(tr, r["foot_vy"]) if self.anticipate_edge else None
        ground = max(tr.get("surface_y", 0.0), 0.0)   # the undeformed surface, or a crater's floor above it
        if y_sw is not None:
            # the robot integrates a touchdown inside its step with the law the terrain armed: the
            # step need only end before the force can reach the controller's threshold
            clearance = r["foot_y"] - y_sw
        else:
            clearance = r["foot_y"] - ground - self.margin
        self._y_switch = y_sw
        ahead = r.get("lookahead_t", -1.0) if y_sw is not None else -1.0
        apex = -1.0
        if r["foot_y"] < ground:
            # in a crater: the law armed belongs to where the foot is now, and a foot moving on may
            # leave its footprint within a long step (into the hollow beside it, where the terrain
            # would arm none): the bound's short steps let the terrain re-arm
            ahead = -1.0
        elif r["vy"] > 0.0:
            # the body still rising: the apex is located between the samples around it, so the step
            # ends at the first tick past the apex as the robot predicts it (lookahead_apex), and
            # the later sample lies within a tick of it. Not with the foot within the margin of the
            # surface, just out of its crater: the flight servo swings the leg forward hard after
            # a liftoff, and the foot may graze the ground beside its crater (0.9 mm deep, three
            # ticks, 8 ms after a foot 0.0 mm up in a stability-map run; a 20 ms step passed over
            # it, the first apex came out 0.011 m/s off the reference engine, and the x-MP aims
            # its next liftoff by it): the bound's steps there, and without a prediction
            apex = r.get("lookahead_apex", -1.0) if r["foot_y"] >= ground + self.margin else -1.0
            if apex < 0.0:
                ahead = -1.0
        if ahead >= 0.0:
            # the robot's look-ahead (its own integration of the coming flight with the law armed
            # and the torque law held): the step ends at the last tick before the force can reach
            # the controller's threshold, so that the next step, a tick, is the one the controller
            # sees the touchdown at
            k = self.k_max if ahead >= self.k_max * h else ticks_before(ahead, h)
            if apex >= 0.0 and apex < k * h:
                k = ticks_reaching(apex, h)
        else:
            k = clear_ticks(clearance, -r["foot_vy"], h, self.k_max, self.accel_bound)
            if r["foot_vy"] > 0.0 and (r["foot_y"] >= tr.get("surface_y", 0.0) or self._no_contact(master)):
                k = max(k, rising_ticks(r["foot_vy"], h, self.k_max, self.accel_bound))
        self._long_flight_step = k > 1
        return k

    @staticmethod
    def _no_contact(master) -> bool:
        """The terrain has no impact instance open (its phase is -1), read now: a foot that
        slid out of its crater at the end of a stance is below `surface_y` (the undeformed
        level beside the crater) with no force and no instance, and rises out of the ground as
        out of a contact; a touchdown needs the foot moving down."""
        read = getattr(master, "read_now", None)
        return read is not None and read("terrain", "phase") == -1

    def to_data(self) -> dict:
        """What the policy keeps between steps (for checkpoints), as plain data."""
        return {"late_contacts": self.late_contacts, "long_flight_step": self._long_flight_step,
                "forces": [list(v) for v in self._forces], "contact_start": self._contact_start,
                "y_switch": self._y_switch, "missed_handovers": self.missed_handovers, "given": self._given,
                "stance_before": self._stance_before}

    def load_data(self, data: dict) -> None:
        """Take back to_data() (checked by orchestrator.checkpoint)."""
        self.late_contacts, self._long_flight_step = int(data["late_contacts"]), bool(data["long_flight_step"])
        self._forces = [(float(t), float(F)) for t, F in data.get("forces", [])]
        start = data.get("contact_start")
        self._contact_start = None if start is None else int(start)
        y_switch = data.get("y_switch")
        self._y_switch = None if y_switch is None else float(y_switch)
        self.missed_handovers = int(data.get("missed_handovers", 0))
        given = data.get("given")
        self._given = None if given is None else int(given)
        self._stance_before = bool(data.get("stance_before", False))
