"""Step policies of the master: how many base steps (ticks) the next communication step spans.

The contact is the stiff part of a hop: the terrain's force, its phase logic and the
controller's touchdown and liftoff detection are sampled at communication points. In flight
nothing stiff crosses the interface: the ground force is zero, and with the controller's torque
Jacobian the robot applies the flight servo continuously inside its step. So the master may
take long steps while the foot is clear of the ground, as long as the foot cannot reach the
surface within one (a touchdown inside a long step would reach the terrain late and deep).
"""
from __future__ import annotations

import math


def rising_ticks(rise_speed: float, h: float, k_max: int, accel_bound: float) -> int:
    """The largest k <= k_max such that a foot rising at `rise_speed` m/s, with at most
    `accel_bound` m/s^2 of downward acceleration, is still rising at the end of k h seconds
    (k h <= rise_speed / accel_bound): it moves up over the whole step, so it cannot cross a
    surface downward in it, whatever the ground around; at least 1."""
    if not (rise_speed > 0.0 and accel_bound > 0.0):
        return 1
    return max(1, min(k_max, int(math.floor(rise_speed / accel_bound / h * (1 - 1e-12)))))


def clear_ticks(clearance: float, descent_speed: float, h: float, k_max: int, accel_bound: float) -> int:
    """The largest k <= k_max such that a foot `clearance` m above the surface, descending at
    `descent_speed` m/s (negative: rising) with at most `accel_bound` m/s^2 of downward
    acceleration, stays above it for k h seconds: v T + a T^2 / 2 < clearance; at least 1."""
    if clearance <= 0.0:
        return 1
    v, a = max(descent_speed, 0.0), accel_bound
    # the largest T with a T^2 / 2 + v T = clearance
    T = 2.0 * clearance / (v + math.sqrt(v * v + 2.0 * a * clearance)) if a > 0 or v > 0 else math.inf
    return max(1, min(k_max, int(math.floor(T / h * (1 - 1e-12)))))


class ContactAdaptiveStep:
    """One tick at the edges of a contact, k_stance ticks inside it, up to k_max in flight.

    In contact (the terrain reports a force, or the controller is in stance) a step is one tick
    while F_g <= F_edge (N: touchdown, liftoff, the hold starting and ending), else k_stance
    ticks. In flight it is as long as clear_ticks allows for the foot's height above the surface
    less `margin` (m): surface_y is the terrain's surface under the foot (a crater's floor; 0 if
    higher), the foot's vertical velocity is taken as it is now, and `accel_bound` (m/s^2)
    covers gravity and the leg spring's pull on the foot while it oscillates (it is not a strict
    bound: a saturated flight servo pulls the foot harder; the 1 mm margin covers that, 0.1 mm
    did not: a late contact and a fall in the noisy-sensor Fig. 7 run). A rising body's
    step also ends at the first tick past its ballistic apex (t = vy / g), so that the apex is
    sampled as closely as with the base step: the body's vx changes in flight as the leg swings,
    and the apex state is what the controller and the hops table measure. A foot that rises
    out of a contact is below that margin for a while (in its own crater, below y = 0, on soft
    ground for tens of ticks); while it rises and is at or above the surface under it (so the
    terrain has no impact instance open: restitution ends when the foot reaches y_e), or below
    it with the terrain reporting no instance open (its phase, read at that step: a foot that
    slid out of its crater's footprint rises out of the ground beside it), a step may also be as
    long as the foot keeps rising (rising_ticks): a foot moving up cannot start a contact,
    which needs it to cross a surface moving down. `late_contacts`
    counts flight steps longer than a tick at whose end the foot was in contact all the same
    (it should stay 0)."""

    def __init__(self, k_max: int, k_stance: int = 1, F_edge: float = 10.0, margin: float = 1e-3,
                 accel_bound: float = 200.0, g: float = 9.81):
        for name, k in (("k_max", k_max), ("k_stance", k_stance)):
            if not (isinstance(k, int) and k >= 1):
                raise ValueError("%s = %r: must be an integer >= 1" % (name, k))
        self.k_max, self.k_stance, self.F_edge = k_max, k_stance, F_edge
        self.margin, self.accel_bound, self.g = margin, accel_bound, g
        self.late_contacts = 0
        self._long_flight_step = False

    def ticks(self, master) -> int:
        r, tr, c = master.values["robot"], master.values["terrain"], master.values["controller"]
        touching = tr["F_g"] > 0.0 or c.get("phase", 0) == 1
        if touching:
            self.late_contacts += self._long_flight_step
            self._long_flight_step = False
            return self.k_stance if tr["F_g"] > self.F_edge else 1
        clearance = r["foot_y"] - max(tr.get("surface_y", 0.0), 0.0) - self.margin
        k = clear_ticks(clearance, -r["foot_vy"], master.h, self.k_max, self.accel_bound)
        if r["foot_vy"] > 0.0 and (r["foot_y"] >= tr.get("surface_y", 0.0) or self._no_contact(master)):
            k = max(k, rising_ticks(r["foot_vy"], master.h, self.k_max, self.accel_bound))
        if r["vy"] > 0.0:
            k = min(k, max(1, int(r["vy"] / self.g / master.h)))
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
        return {"late_contacts": self.late_contacts, "long_flight_step": self._long_flight_step}

    def load_data(self, data: dict) -> None:
        """Take back to_data() (checked by orchestrator.checkpoint)."""
        self.late_contacts, self._long_flight_step = int(data["late_contacts"]), bool(data["long_flight_step"])
