"""Contact points, the impact state machine and energy bookkeeping (paper eqs. 6-10, 21).

Two layers:
- pure transitions of one impact instance (start, maximum compression, recompression), used
  both by the sampled `Terrain` below and by the event-driven reference engine;
- `Terrain`, one call per sample: foot state in, `ContactResult` out. It remembers, per contact
  point along x, the permanent depth y_e, the impact index i and lambda_r (bounded memory).

Contact rules (docs/physics.md, section 3): a contact starts only when the foot moves into the
ground (y_dot > 0) across the surface at its current position. A foot that is below the local
surface without having crossed it (it swung sideways out of a crater) is "submerged": it makes
no contact until it has risen above the surface (bulldozing is neglected, assumption iii).
"""
from __future__ import annotations

import bisect
import functools
import math
from dataclasses import asdict, dataclass, replace

from fmu_common import hermite

from . import law
from .params import TerrainParams
from .profile import Profile, uniform

COMPRESSION = 0
RESTITUTION = 1


@dataclass(frozen=True)
class Instance:
    """Impact instance i at one contact point.

    y_start: y_e^{i-1}, m, the surface depth the instance started from.
    y_max:   depth of maximum compression, m (nan while compressing).
    y_end:   y_e^i, m, the permanent depth after this instance (nan while compressing).
    """

    i: int
    phase: int
    y_start: float
    lambda_c: float
    lambda_r: float
    params: TerrainParams
    y_max: float = math.nan
    y_end: float = math.nan

    @functools.cached_property
    def spring(self) -> law.Spring:
        """The active spring of eq. (6) in the current phase (built once per instance)."""
        p = self.params
        if self.phase == COMPRESSION:
            return law.Spring(self.y_start, self.lambda_c * p.k_g, p.b_g, p.n, p.linear_damping)
        return law.Spring(self.y_end, self.lambda_r * p.k_g, p.b_g, p.n, p.linear_damping)

    @property
    def y_ref(self) -> float:
        return self.y_start if self.phase == COMPRESSION else self.y_end


def start_instance(i: int, y_start: float, lambda_r_prev: float, params: TerrainParams) -> Instance:
    """Instance i (>= 1) in compression from the surface y_start = y_e^{i-1}, eq. (7)."""
    lc, lr = law.instance_lambdas(i, lambda_r_prev, params)
    return Instance(i, COMPRESSION, y_start, lc, lr, params)


def reach_max_compression(inst: Instance, y_max: float) -> tuple[Instance, float]:
    """Switch to restitution at depth y_max, eq. (9): returns (instance, plastic loss in J)."""
    p = inst.params
    y_end = law.y_e(p.ye_rule, y_max, inst.y_start, inst.lambda_c, inst.lambda_r, p.n)
    y_end = min(max(y_end, inst.y_start), y_max)
    nxt = replace(inst, phase=RESTITUTION, y_max=y_max, y_end=y_end)
    return nxt, law.plastic_loss(inst.spring, nxt.spring, y_max)


def recompress(inst: Instance) -> Instance:
    """The foot turns back into the ground during restitution: instance i+1 starts from
    y_e^i with lambda_c^{i+1} = lambda_r^i (the recompression of the paper's Fig. 5)."""
    return start_instance(inst.i + 1, inst.y_end, inst.lambda_r, inst.params)


@dataclass(frozen=True)
class ContactPoint:
    """Memory of one spot of ground: horizontal position x (m), permanent depth y_e (m, >= 0),
    index i of the last impact instance there, its lambda_r, and the material there."""

    x: float
    y_e: float
    i: int
    lambda_r: float
    params: TerrainParams


class ContactMemory:
    """Contact points along x, at most `capacity` of them (least recently used are forgotten).

    A position within `footprint` of a stored point (the nearest one) belongs to that point.
    Lookup is a bisection over the points sorted by x.
    """

    def __init__(self, footprint: float, capacity: int = 1024):
        if not capacity >= 1:
            raise ValueError("contact memory capacity = %r: must be >= 1" % (capacity,))
        self.footprint = footprint
        self.capacity = int(capacity)
        self._xs: list[float] = []
        self._points: list[ContactPoint] = []
        self._last_use: list[int] = []
        self._clock = 0

    def __len__(self):
        return len(self._points)

    def _nearest_index(self, x: float) -> int | None:
        k = bisect.bisect_left(self._xs, x)
        best, best_d = None, self.footprint
        for j in (k - 1, k):
            if 0 <= j < len(self._xs) and abs(self._xs[j] - x) < best_d:
                best, best_d = j, abs(self._xs[j] - x)
        return best

    def nearest(self, x: float) -> ContactPoint | None:
        """The contact point x belongs to, or None on fresh ground."""
        j = self._nearest_index(x)
        return None if j is None else self._points[j]

    def surface_depth(self, x: float) -> float:
        """Depth of the surface at x, m: y_e of its contact point, 0 on fresh ground."""
        j = self._nearest_index(x)
        return 0.0 if j is None else self._points[j].y_e

    def store(self, point: ContactPoint) -> None:
        """Insert or update the point at exactly point.x, evicting the least recently used."""
        self._clock += 1
        k = bisect.bisect_left(self._xs, point.x)
        if k < len(self._xs) and self._xs[k] == point.x:
            self._points[k] = point
            self._last_use[k] = self._clock
            return
        if len(self._points) >= self.capacity:
            old = min(range(len(self._last_use)), key=self._last_use.__getitem__)
            del self._xs[old], self._points[old], self._last_use[old]
            k = bisect.bisect_left(self._xs, point.x)
        self._xs.insert(k, point.x)
        self._points.insert(k, point)
        self._last_use.insert(k, self._clock)

    def points(self) -> list[ContactPoint]:
        return list(self._points)

    def to_data(self) -> dict:
        """Plain data (JSON-safe) of the memory, for FMU states."""
        return {"clock": self._clock, "last_use": list(self._last_use),
                "points": [_point_data(p) for p in self._points]}

    def load_data(self, data: dict) -> None:
        self._clock = int(data["clock"])
        self._last_use = [int(v) for v in data["last_use"]]
        self._points = [_point_from(d) for d in data["points"]]
        self._xs = [p.x for p in self._points]


@dataclass(frozen=True)
class ContactResult:
    """What the terrain reports for one sample.

    F:          N, vertical ground force on the foot, >= 0.
    depth:      m, max(0, -foot_y).
    surface_y:  m, height of the surface under the foot (-y_e of its contact point).
    impact_index: impact instance i at the current contact point (0 before any).
    in_contact: F > 0.
    phase:      -1 free, COMPRESSION or RESTITUTION.
    dF_dy, dF_dvy: N/m, N s/m, partials of F with respect to foot_y and foot_vy.
    E_damping, E_plastic: J, cumulative terrain losses; E_stored: J, elastic energy held now.
    law:        the force law for the next step (Law), for a foot that integrates it itself (clear
                of the ground: that of the instance a touchdown here would open).
    """

    F: float
    depth: float
    surface_y: float
    impact_index: int
    in_contact: bool
    phase: int
    dF_dy: float
    dF_dvy: float
    E_damping: float
    E_plastic: float
    E_stored: float
    law: Law | None = None


LAW_NONE, LAW_HUNT_CROSSLEY, LAW_KELVIN_VOIGT = 0, 1, 2


@dataclass(frozen=True)
class Law:
    """The force law of the impact instance open now, in the foot's frame, for the next step:
    F = (stiffness - b_g foot_vy) (y_ref - foot_y)^n (form LAW_HUNT_CROSSLEY, eq. 6) or
    stiffness (y_ref - foot_y)^n - b_g foot_vy (LAW_KELVIN_VOIGT), clamped at zero. At the next
    maximum compression (the foot turning from moving down to moving up, at its lowest height
    y_turn) the spring hands over to stiffness_r with y_ref' = y_turn + (y_ref - y_turn) ratio
    (eq. 9): in compression that of this instance; in restitution that of the instance a
    recompression would start (which starts with this same spring, lambda_c^{i+1} = lambda_r^i
    from y_e^i). ratio = 1 and stiffness_r = stiffness: no hand-over (viscoelastic ground).
    Form LAW_NONE: no instance open, no force (Terrain.sample hands the law of the instance a
    touchdown would open while the foot is at or above the surface, and LAW_NONE below it)."""

    form: int = LAW_NONE
    y_ref: float = 0.0
    stiffness: float = 0.0
    b_g: float = 0.0
    n: float = 1.5
    stiffness_r: float = 0.0
    ratio: float = 1.0
    later: tuple = ()
    """(stiffness_r, ratio) of the 2nd, 3rd, ... maximum compressions from now (HANDOVERS - 1 of
    them), each after a recompression: the instances that follow, lambda_c^{i+1} = lambda_r^i."""


HANDOVERS = 6
"""Maximum compressions whose hand-over a Law describes: a robot that integrates the law applies
up to this many in one step (a foot oscillating on stiff plastic ground turns every 2 to 3 ms)."""


def instance_law(inst: Instance | None, surface: float) -> Law:
    """The Law of an open instance (None: none open; `surface` is then the depth under the foot)."""
    if inst is None:
        return Law(y_ref=-surface)
    s, p = inst.spring, inst.params
    form = LAW_KELVIN_VOIGT if s.linear_damping else LAW_HUNT_CROSSLEY
    nxt = inst if inst.phase == COMPRESSION else recompress(inst)
    table = []
    for _ in range(HANDOVERS):   # the instance each maximum compression ends, then the one its recompression starts
        table.append((nxt.lambda_r * p.k_g, law.handover_ratio(p.ye_rule, nxt.lambda_c, nxt.lambda_r, p.n)))
        nxt = start_instance(nxt.i + 1, nxt.y_start, nxt.lambda_r, nxt.params)
    return Law(form, -s.y_ref, s.stiffness, s.b_g, s.n, table[0][0], table[0][1], tuple(table[1:]))


class Terrain:
    """The viscoplastic terrain sampled at discrete times: one `sample` call per sample.

    Between samples the foot path is taken as the cubic Hermite curve through the two samples'
    depth and rate: it locates the maximum compression (y_max sets y_e, eq. 9-10), and the
    damping loss is integrated along it (damping_between). Continuous-time engines use the
    instance transitions above directly instead.
    """

    def __init__(self, profile: Profile | TerrainParams | None = None, capacity: int = 1024):
        if profile is None:
            profile = TerrainParams()
        if isinstance(profile, TerrainParams):
            profile = uniform(profile)
        self.profile = profile
        self.capacity = capacity
        self.reset()

    def reset(self) -> None:
        footprint = min(s.params.footprint for s in self.profile.segments)
        self.memory = ContactMemory(footprint, self.capacity)
        self.instance: Instance | None = None
        self.contact_x = math.nan
        self.submerged = False
        self.prev: tuple[float, float, float] | None = None  # (t, y, y_dot)
        self.prev_dissipation = 0.0
        self._ended: Instance | None = None   # the instance the last sample ended
        self._law_of: tuple = (None, None)   # (instance, its Law), computed once per instance
        self._armed = None   # (point, params, instance): the instance a touchdown would open
        self.E_damping = 0.0
        self.E_plastic = 0.0
        self.n_instances = 0

    def sample(self, t: float, foot_x: float, foot_y: float, foot_vy: float, turns=None,
               damping: float | None = None) -> ContactResult:
        """Advance the contact state to time t (s) with the foot at (foot_x, foot_y) m moving
        vertically at foot_vy m/s; return the ground force and what goes with it.

        `turns`: None, or the foot heights (m, in order) at which a robot that integrated this
        terrain's law over the step found the foot's maximum compressions (its turns from moving
        down to moving up below the unloaded level): the terrain takes each as a maximum
        compression (after a recompression, or the touchdown the law was handed for, where the
        instance open is in restitution or none is), so that its instances are those the robot
        integrated, however many the foot went through in the step. Without them a maximum
        compression is located on the Hermite curve between samples (one per sample interval).

        `damping`: None, or the energy (J) this terrain's law dissipated in its damping since the
        last sample as that robot integrated it along its substeps: added to E_damping as it
        is. Without it the loss is integrated along the Hermite curve between the samples
        (damping_between), which is only as good as that curve over a long step."""
        y, y_dot = -foot_y, -foot_vy
        prev = self.prev
        before, self._ended = self.instance, None
        for y_turn in turns or ():
            self._take_turn(foot_x, -y_turn)
        if self.instance is None:
            self._maybe_touch_down(foot_x, y, y_dot, prev)
        else:
            self._advance_instance(y, y_dot, t, prev)

        inst = self.instance
        if inst is None:
            F = dF = dFv = stored = dissipation = 0.0
            phase = -1
            point = self.memory.nearest(foot_x)
            surface = 0.0 if point is None else point.y_e
            index = 0 if point is None else point.i
        else:
            s = inst.spring
            F = law.force(y, y_dot, s)
            dF, dFv = law.partials(y, y_dot, s)
            stored = law.stored_energy(y, s)
            dissipation = law.dissipation_rate(y, y_dot, s)
            phase, surface, index = inst.phase, inst.y_ref, inst.i
        if damping is not None:
            self.E_damping += damping
        elif prev is not None and t > prev[0]:
            first = before or inst or self._ended
            if first is not None:
                last = inst or self._ended or before
                self.E_damping += damping_between(prev[0], prev[1], prev[2], t, y, y_dot, first.spring, last.spring)
        self.prev = (t, y, y_dot)
        self.prev_dissipation = dissipation
        if inst is None and y <= surface:   # clear of the ground: the law a touchdown here would start
            inst = self._touchdown_instance(foot_x, point)
        if inst is not None and self._law_of[0] is inst:   # an instance's law changes only with it
            w = self._law_of[1]
        else:
            w = instance_law(inst, surface)
            self._law_of = (inst, w)
        return ContactResult(F, max(0.0, y), -surface, index, F > 0.0, phase, -dF, -dFv,
                             self.E_damping, self.E_plastic, stored, w)

    def _touchdown_instance(self, foot_x: float, point: ContactPoint | None) -> Instance:
        """The instance a touchdown at foot_x would open (what _maybe_touch_down starts), kept
        while it stays the same: the ground at the foot is the same point (or fresh ground of
        the same segment)."""
        params = self.profile.params_at(foot_x) if point is None else point.params
        key = (point, params)
        armed = self._armed
        if armed is None or armed[0] is not key[0] or armed[1] is not key[1]:
            inst = start_instance(1, 0.0, 1.0, params) if point is None else \
                start_instance(point.i + 1, point.y_e, point.lambda_r, params)
            armed = self._armed = (point, params, inst)
        return armed[2]

    def _take_turn(self, foot_x: float, y_max: float) -> None:
        """A maximum compression at depth y_max reported by the robot (sample's `turns`)."""
        inst = self.instance
        if inst is None:       # the touchdown the armed law was for
            inst = self._open(foot_x)
        elif inst.phase == RESTITUTION:   # the foot turned back into the ground: a recompression
            inst = recompress(inst)
            self.n_instances += 1
        inst, loss = reach_max_compression(inst, y_max)
        self.E_plastic += loss
        self.instance = inst

    def _open(self, foot_x: float) -> Instance:
        """Open the impact instance of a touchdown at foot_x (on its contact point, stored)."""
        point = self.memory.nearest(foot_x)
        if point is None:
            point = ContactPoint(foot_x, 0.0, 0, 1.0, self.profile.params_at(foot_x))
            self.memory.store(point)
        self.contact_x = point.x
        self.submerged = False
        self.n_instances += 1
        return start_instance(point.i + 1, point.y_e, point.lambda_r, point.params)

    def _maybe_touch_down(self, foot_x, y, y_dot, prev):
        surface = self.memory.surface_depth(foot_x)
        if y <= surface:
            self.submerged = False
            return
        crossed_here = prev is not None and prev[1] <= surface
        if self.submerged or not crossed_here or y_dot <= 0.0:
            self.submerged = True   # below the local surface without crossing it: no bulldozing
            return
        self.instance = self._open(foot_x)

    def _advance_instance(self, y, y_dot, t, prev):
        inst = self.instance
        if inst.phase == COMPRESSION and y_dot < 0.0:
            y_max = max(y, prev[1]) if prev is None else hermite_max(prev[0], prev[1], prev[2], t, y, y_dot)
            inst, loss = reach_max_compression(inst, y_max)
            self.E_plastic += loss
        elif inst.phase == RESTITUTION and y_dot >= 0.0 and y > inst.y_end:
            inst = recompress(inst)
            self.n_instances += 1
        if inst.phase == RESTITUTION and y <= inst.y_end:
            self._end_contact(inst)
            return
        self.instance = inst

    def _end_contact(self, inst: Instance):
        """Restitution reached y_e^i: the spot keeps its crater, the foot is free."""
        point = ContactPoint(self.contact_x, inst.y_end, inst.i, inst.lambda_r, inst.params)
        self.memory.store(point)
        self.instance, self._ended = None, inst

    # --- state as plain data (for FMU get/set/serialize) -------------------------------
    def get_state(self) -> dict:
        return {
            "memory": self.memory.to_data(),
            "instance": None if self.instance is None else _instance_data(self.instance),
            "contact_x": self.contact_x, "submerged": self.submerged,
            "prev": None if self.prev is None else list(self.prev),
            "prev_dissipation": self.prev_dissipation,
            "E_damping": self.E_damping, "E_plastic": self.E_plastic,
            "n_instances": self.n_instances,
        }

    def set_state(self, data: dict) -> None:
        self.memory.load_data(data["memory"])
        self.instance = None if data["instance"] is None else _instance_from(data["instance"])
        self.contact_x = float(data["contact_x"])
        self.submerged = bool(data["submerged"])
        self.prev = None if data["prev"] is None else tuple(float(v) for v in data["prev"])
        self.prev_dissipation = float(data["prev_dissipation"])
        self.E_damping = float(data["E_damping"])
        self.E_plastic = float(data["E_plastic"])
        self.n_instances = int(data["n_instances"])


_GAUSS3 = ((0.5 - 0.5 * math.sqrt(0.6), 5.0 / 18.0), (0.5, 8.0 / 18.0), (0.5 + 0.5 * math.sqrt(0.6), 5.0 / 18.0))
"""Three-point Gauss-Legendre nodes and weights on [0, 1] (exact to degree 5)."""


def damping_between(t0, y0, v0, t1, y1, v1, first: law.Spring, last: law.Spring) -> float:
    """The terrain's damping loss between two samples, J: the dissipation rate integrated along
    the cubic Hermite curve through the samples' depths and rates (three-point Gauss-Legendre),
    with the spring `first` until the rate changes sign and `last` after it (maximum
    compression, or a recompression). Accurate to the order of the curve when the samples are
    far apart (a robot that integrates the terrain's law takes long steps inside a contact),
    where the trapezoidal rule on the two samples is not."""
    h = t1 - t0
    m0, m1 = h * v0, h * v1
    s_turn = None
    if first != last and (v0 >= 0.0) != (v1 >= 0.0):   # the rate changes sign: split at the first root
        inside = [r for r in hermite.stationary_points(y0, m0, y1, m1) if 0.0 < r < 1.0]
        s_turn = min(inside) if inside else None
    pieces = [(0.0, 1.0, first)] if s_turn is None else [(0.0, s_turn, first), (s_turn, 1.0, last)]
    total = 0.0
    for a, b, spring in pieces:
        for node, weight in _GAUSS3:
            u = a + (b - a) * node
            y, v = hermite.value(u, y0, m0, y1, m1), hermite.slope(u, y0, m0, y1, m1) / h
            total += weight * (b - a) * h * law.dissipation_rate(y, v, spring)
    return total


def hermite_max(t0, y0, v0, t1, y1, v1) -> float:
    """Maximum of the cubic Hermite curve through (t0, y0, slope v0) and (t1, y1, slope v1),
    where v0 >= 0 > v1 brackets one stationary point."""
    h = t1 - t0
    if not h > 0.0:
        return max(y0, y1)
    m0, m1 = h * v0, h * v1
    best = max(y0, y1)
    for s in hermite.stationary_points(y0, m0, y1, m1):
        if 0.0 <= s <= 1.0:
            best = max(best, hermite.value(s, y0, m0, y1, m1))
    return best


def _params_data(p: TerrainParams) -> dict:
    return asdict(p)


def _point_data(p: ContactPoint) -> dict:
    return {"x": p.x, "y_e": p.y_e, "i": p.i, "lambda_r": p.lambda_r, "params": _params_data(p.params)}


def _point_from(d: dict) -> ContactPoint:
    return ContactPoint(float(d["x"]), float(d["y_e"]), int(d["i"]), float(d["lambda_r"]),
                        TerrainParams(**d["params"]))


def _instance_data(inst: Instance) -> dict:
    d = asdict(inst)
    d["params"] = _params_data(inst.params)
    return d


def _instance_from(d: dict) -> Instance:
    d = dict(d)
    d["params"] = TerrainParams(**d["params"])
    return Instance(**d)
