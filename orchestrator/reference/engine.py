"""Monolithic reference engine: plant, terrain and controller solved as one ODE with events.

The same kernels as the FMUs (terrain_fmu.law/contact, robot_fmu.dynamics, controller.xmp),
integrated by scipy `solve_ivp` between located events. Each discrete change happens exactly at
an event; between events the right-hand side is smooth. Named events:

- terrain: `touchdown` (the foot crosses the surface at its position moving down; a crossing
  that is not a genuine entry, e.g. a sideways move out of a crater, makes the foot
  `submerged` until it `emerge`s), `max_compression` (y_dot = 0: y_e^i set, eq. 9-10),
  `recompression` (back into the ground during restitution: instance i+1), `end_of_restitution`
  (depth back at y_e^i: the spot keeps its crater), `clamp` (the bracket of eq. 6 crosses 0;
  a kink only);
- robot: `hold` (F_g reaches F_stick: static friction stops the foot, its horizontal kinetic
  energy is lost), `liftoff` (F_g falls below F_stick: the foot is free), `fall`;
- controller: `controller_touchdown`, `controller_liftoff` (F_g falls below F_contact while the
  body rises; a dip while it descends is a `controller_contact_dip`, after which the stance
  ends when the body starts rising or goes on at `controller_recontact`), `apex` (body vy
  crosses 0 downward in flight).

Energy integrals ride along as extra states: leg damping, actuator work, work done on the
terrain and terrain damping loss; plastic and touchdown losses are added at their events.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from controller.xmp import FLIGHT, GaitController
from terrain_fmu import law
from terrain_fmu.contact import (
    COMPRESSION,
    RESTITUTION,
    ContactMemory,
    ContactPoint,
    Instance,
    reach_max_compression,
    recompress,
    start_instance,
)
from terrain_fmu.params import TerrainParams
from terrain_fmu.profile import Profile, uniform

EXTRAS = ("E_damp", "E_act", "W_ground", "D_terrain", "L2")
"""Integrated alongside the plant state: leg damping loss, actuator work, work done by the foot
on the terrain (integral of F_g y_dot), terrain damping loss (J), integral of l_dot^2 (m^2/s)."""


@dataclass(frozen=True)
class Event:
    t: float
    name: str
    info: dict = field(default_factory=dict)


@dataclass
class ImpactRecord:
    """One impact instance: index i, the depths (m) it started from, reached and left, its
    lambdas, times (s) and peak force (N)."""

    i: int
    x: float
    y_start: float
    lambda_c: float
    lambda_r: float
    t_start: float
    y_max: float = math.nan
    y_e: float = math.nan
    t_max: float = math.nan
    t_end: float = math.nan
    F_peak: float = math.nan


@dataclass
class ReferenceResult:
    """Samples at the solver's steps plus everything located at events.

    t (s); z: plant states; extras: EXTRAS columns; F (N), tau (N m) and the step-wise
    cumulative E_plastic, E_impact (J) and terrain stored energy E_stored (J) at each sample.
    """

    plant_name: str
    t: np.ndarray
    z: np.ndarray
    extras: np.ndarray
    F: np.ndarray
    tau: np.ndarray
    E_plastic: np.ndarray
    E_impact: np.ndarray
    E_stored: np.ndarray
    events: list
    impacts: list
    apexes: list
    stopped_by: str
    fall_reason: str | None

    def extra(self, name: str) -> np.ndarray:
        return self.extras[:, EXTRAS.index(name)]

    def events_named(self, name: str) -> list:
        return [e for e in self.events if e.name == name]


def stop_on(*names):
    """Stop predicate: stop at the first event with one of these names."""
    return lambda event, engine: event.name in names


def stop_after_hops(n: int):
    """Stop predicate: stop at the apex after the n-th liftoff."""
    return lambda event, engine: event.name == "apex" and engine.controller.hop >= n


class ReferenceEngine:
    """Event-driven monolithic simulation of one plant on the viscoplastic terrain.

    Call order guaranteed to the controller: torque() between events with the phase it set;
    on_touchdown / on_liftoff / on_apex exactly at the located crossings, in time order.
    """

    def __init__(self, plant, terrain: Profile | TerrainParams | None = None,
                 controller: GaitController | None = None, *, method: str = "DOP853",
                 rtol: float = 1e-10, atol: float = 1e-12, max_step: float = 1e-3,
                 capacity: int = 1024):
        self.plant = plant
        if terrain is None:
            terrain = TerrainParams()
        self.profile = uniform(terrain) if isinstance(terrain, TerrainParams) else terrain
        self.controller = controller or GaitController()
        self.solver = dict(method=method, rtol=rtol, atol=atol, max_step=max_step)
        footprint = min(s.params.footprint for s in self.profile.segments)
        self.memory = ContactMemory(footprint, capacity)
        self.n = plant.n_states

    # --- continuous part -------------------------------------------------------------
    def _foot(self, Y):
        x, y, vx, vy = self.plant.foot(Y)
        return x, -y, -vy            # position, depth y_g, depth rate

    def _ground(self, Y) -> tuple[float, law.Spring | None]:
        if self.instance is None:
            return 0.0, None
        _, y, y_dot = self._foot(Y)
        s = self.instance.spring
        return law.force(y, y_dot, s), s

    def _torque(self, Y, F, t=None):
        if not self.plant.has_actuator:
            return 0.0
        return self.plant.saturate(self.controller.torque(self.plant.sensors(Y, F, t)))

    def _rhs(self, t, Y):
        z = Y[: self.n]
        F, s = self._ground(Y)
        tau = self._torque(Y, F, t)
        out = np.empty_like(Y)
        out[: self.n] = self.plant.derivatives(z, tau, F, self.held)
        _, y, y_dot = self._foot(Y)
        out[self.n + 0] = self.plant.damping_power(z)
        out[self.n + 1] = self.plant.actuator_power(z, tau)
        out[self.n + 2] = F * y_dot
        out[self.n + 3] = 0.0 if s is None else law.dissipation_rate(y, y_dot, s)
        out[self.n + 4] = self.plant.leg_rate_sq(z)
        return out

    # --- event functions of the current mode ------------------------------------------
    def _event_specs(self):
        """[(name, g(t, Y), direction)] active in the current discrete mode."""
        specs = []
        inst = self.instance
        if inst is None:
            def surface_gap(t, Y):
                x, y, _ = self._foot(Y)
                return y - self.memory.surface_depth(x)
            specs.append(("emerge", surface_gap, -1) if self.submerged else ("touchdown", surface_gap, 1))
        elif inst.phase == COMPRESSION:
            specs.append(("max_compression", lambda t, Y: self._foot(Y)[2], -1))
        else:
            specs.append(("recompression", lambda t, Y: self._foot(Y)[2], 1))
            specs.append(("end_of_restitution", lambda t, Y: self._foot(Y)[1] - inst.y_end, -1))
            s = inst.spring
            specs.append(("clamp", lambda t, Y: law.clamp_margin(*self._foot(Y)[1:], s), 0))
        if inst is not None:
            force_minus = lambda level: (lambda t, Y: self._ground(Y)[0] - level)
            # the controller sees the force through the foot force sensor (the true force
            # unless the robot has a sensor model)
            read_minus = lambda level: (lambda t, Y: self.plant.force_reading(self._ground(Y)[0], t) - level)
            c = self.controller
            if c.phase == FLIGHT:
                specs.append(("controller_touchdown", read_minus(c.p.F_contact), 1))
            elif not self.liftoff_pending:
                specs.append(("controller_liftoff", read_minus(c.p.F_contact), -1))
            else:   # contact lost while the body descends: wait for re-contact or for it to rise
                specs.append(("controller_recontact", read_minus(c.p.F_contact), 1))
            if math.isfinite(self.plant.F_stick):
                specs.append(("liftoff", force_minus(self.plant.F_stick), -1) if self.held
                             else ("hold", force_minus(self.plant.F_stick), 1))
        if self.liftoff_pending:
            specs.append(("controller_liftoff", lambda t, Y: self.plant.body_vy(Y), 1))
        if self.controller.phase == FLIGHT:
            specs.append(("apex", lambda t, Y: self.plant.body_vy(Y), -1))
        for k in range(self.plant.n_fall_margins):
            specs.append(("fall", (lambda k: lambda t, Y: self.plant.fall_margins(Y)[k])(k), -1))
        return [s for s in specs if s[0] not in self._muted]

    # --- discrete transitions ----------------------------------------------------------
    def _apply(self, name, t, Y):
        """Carry out event `name` at time t in state Y; returns the (possibly changed) Y."""
        x, y, y_dot = self._foot(Y)
        self.current = (t, Y)     # the state at this event, for hosts' callbacks (set points)
        info = {}
        if name == "touchdown":
            surface = self.memory.surface_depth(x)
            if y_dot > 0.0 and abs(y - surface) < 1e-9:
                point = self.memory.nearest(x)
                if point is None:
                    point = ContactPoint(x, 0.0, 0, 1.0, self.profile.params_at(x))
                    self.memory.store(point)
                self.contact_x = point.x
                self._start(start_instance(point.i + 1, point.y_e, point.lambda_r, point.params), t)
                info = {"i": self.instance.i, "x": point.x}
            else:
                self.submerged = True
                name = "submerge"
                info = {"x": x, "depth": y, "surface": surface}
        elif name == "emerge":
            self.submerged = False
        elif name == "max_compression" and self.instance is not None and self.instance.phase == COMPRESSION:
            F = law.force(y, 0.0, self.instance.spring)
            self.instance, loss = reach_max_compression(self.instance, y)
            self.E_plastic += loss
            rec = self.impacts[-1]
            rec.y_max, rec.y_e, rec.t_max, rec.F_peak = y, self.instance.y_end, t, F
            info = {"i": self.instance.i, "y_max": y, "y_e": self.instance.y_end, "plastic": loss}
        elif name == "recompression" and self.instance is not None and self.instance.phase == RESTITUTION:
            self.impacts[-1].t_end = t
            self._start(recompress(self.instance), t)
            info = {"i": self.instance.i}
        elif name == "end_of_restitution" and self.instance is not None:
            inst = self.instance
            self.memory.store(ContactPoint(self.contact_x, inst.y_end, inst.i, inst.lambda_r, inst.params))
            self.impacts[-1].t_end = t
            self.instance = None
            self.submerged = y > self.memory.surface_depth(x) + 1e-9
            info = {"i": inst.i, "y_e": inst.y_end}
            # no force is left: release what a tie at exactly this instant might have missed
            if self.held:
                self.events.append(Event(t, name, info))
                name, info, self.held = "liftoff", {}, False
            if self.controller.phase != FLIGHT and self.controller.liftoff_confirmed(self.plant.sensors(Y, 0.0, t)):
                self.events.append(Event(t, name, info))
                self._controller_integrals(Y)
                self.controller.on_liftoff(t, self.plant.sensors(Y, 0.0, t))
                self.liftoff_pending = False
                name, info = "controller_liftoff", {"hop": self.controller.hop}
            elif self.controller.phase != FLIGHT:
                self.liftoff_pending = True
        elif name == "hold":
            self._hold_vx = (t, self.plant.foot(Y)[2])
            z, lost = self.plant.hold(Y[: self.n])
            Y = Y.copy()
            Y[: self.n] = z
            self.held = True
            self.E_impact += lost
            info = {"E_impact": lost}
        elif name == "liftoff":
            self.held = False
        elif name == "controller_touchdown":
            F, _ = self._ground(Y)
            self._controller_integrals(Y)
            before = self._hold_vx[1] if self._hold_vx[0] == t else None
            self.controller.on_touchdown(t, self.plant.sensors(Y, F, t), foot_vx_before=before)
        elif name == "controller_liftoff":
            F, _ = self._ground(Y)
            s = self.plant.sensors(Y, F, t)
            if self.liftoff_pending or self.controller.liftoff_confirmed(s):
                self._controller_integrals(Y)
                self.controller.on_liftoff(t, s)
                self.liftoff_pending = False
                info = {"hop": self.controller.hop}
            else:
                self.liftoff_pending = True
                name, info = "controller_contact_dip", {"vy": s.vy}
        elif name == "controller_recontact":
            self.liftoff_pending = False
        elif name == "apex":
            F, _ = self._ground(Y)
            self.controller.on_apex(t, self.plant.sensors(Y, F, t))
            n = self.n
            self.apexes.append({
                "hop": self.controller.hop, "t": t, "x": Y[0], "y": Y[1], "vx": Y[2],
                "gamma_td": self.controller.gamma_td, "tau_s": self.controller.tau_s,
                "E_act": Y[n + 1], "E_damp": Y[n], "E_impact": self.E_impact,
                "E_terrain_damping": Y[n + 3], "E_terrain_plastic": self.E_plastic,
                "E_mech": self.plant.mechanical_energy(Y[:n]),
                "k_est": getattr(self.controller, "k_est", math.nan), "b_est": getattr(self.controller, "b_est", math.nan),
                "E_gdis": getattr(self.controller, "E_gdis", math.nan),
                "E_dampgait": getattr(self.controller, "E_dampgait", math.nan)})
            info = dict(self.apexes[-1])
        elif name == "fall":
            self.fall = self.plant.fall_reason(Y[: self.n], tol=1e-9) or "fall margin crossed"
            info = {"reason": self.fall}
        self.events.append(Event(t, name, info))
        return Y

    def _controller_integrals(self, Y):
        """Hand a sensor-based controller the exact gait integrals (work on the ground, the
        integral of l_dot^2, the hip torque's work) instead of the sums it would form from samples."""
        if hasattr(self.controller, "set_integrals"):
            self.controller.set_integrals(Y[self.n + 2], Y[self.n + 4], Y[self.n + 1])

    def _start(self, inst: Instance, t):
        self.instance = inst
        self.impacts.append(ImpactRecord(inst.i, self.contact_x, inst.y_start, inst.lambda_c, inst.lambda_r, t))

    # --- driver ---------------------------------------------------------------------------
    def run(self, z0, t_end: float, stop=None, t0: float = 0.0, progress=None) -> ReferenceResult:
        """Simulate from plant state z0 at t0 until t_end, a fall, or `stop(event, engine)`.
        `progress(t, engine)`, if given, is called before each integration segment (at t0 and
        after every event), with the simulated time t (s) reached."""
        self.instance, self.contact_x, self.submerged, self.held = None, math.nan, False, False
        self.E_plastic = self.E_impact = 0.0
        self.events, self.impacts, self.apexes = [], [], []
        self.fall = None
        self._muted = set()
        self.controller.reset()
        self._hold_vx = (math.nan, 0.0)
        self.liftoff_pending = False
        Y = np.concatenate([np.asarray(z0, dtype=float), np.zeros(len(EXTRAS))])
        x, y, _ = self._foot(Y)
        self.submerged = y > self.memory.surface_depth(x)
        rows_t, rows_Y, rows_F, rows_tau, rows_P, rows_I, rows_U = [t0], [Y], [], [], [], [], []
        self._record_mode_columns([Y], rows_F, rows_tau, rows_P, rows_I, rows_U)
        self.current = (t0, Y)
        self.controller.start(t0, self.plant.sensors(Y, 0.0, t0))
        stopped_by, t, mute_until = "t_end", t0, -math.inf
        for _ in range(1_000_000):
            if t >= t_end:
                break
            if progress is not None:
                progress(t, self)
            specs = self._event_specs()
            fns = []
            for _name, g, direction in specs:
                g.terminal, g.direction = True, direction
                fns.append(g)
            t_stop = min(t_end, mute_until) if self._muted else t_end
            sol = solve_ivp(self._rhs, (t, t_stop), Y, events=fns, **self.solver)
            seg_t, seg_Y = sol.t[1:], sol.y.T[1:]
            rows_t.extend(seg_t)
            rows_Y.extend(seg_Y)
            if len(seg_Y) and self.controller.phase != FLIGHT and hasattr(self.controller, "y_min"):
                # lowest body height in stance, for the paper's identification (eq. 18)
                self.controller.y_min = min(self.controller.y_min, float(np.min(seg_Y[:, 1])))
            self._record_mode_columns(seg_Y, rows_F, rows_tau, rows_P, rows_I, rows_U)
            if sol.status == -1:
                stopped_by, self.fall = "solver", "solver failed: %s" % sol.message
                break
            if self._muted and sol.status == 0 and t_stop < t_end:
                self._muted, t, Y = set(), sol.t[-1], sol.y[:, -1]
                continue
            if sol.status == 0:
                t, Y = sol.t[-1], sol.y[:, -1]
                break
            hits = [(te[0], k) for k, te in enumerate(sol.t_events) if len(te)]
            t_e, k = min(hits)
            Y_e = sol.y_events[k][0]
            if t_e - t <= 1e-12:
                # already at zero where the segment starts (e.g. the apex of a drop released
                # at rest): mute this event for an instant instead of looping on it
                self._muted, mute_until = {specs[k][0]}, t + 1e-9
                continue
            fired = [k] + self._ties(specs, k, t_e, Y_e)
            self._muted = set()
            for j in fired:
                Y_e = self._apply(specs[j][0], t_e, Y_e)
            if self.events[-1].name == "touchdown":
                Y_e = self._apply_jumps(t_e, Y_e)
            t, Y = t_e, Y_e
            # record the post-event state so the samples show discrete changes
            rows_t.append(t)
            rows_Y.append(Y)
            self._record_mode_columns([Y], rows_F, rows_tau, rows_P, rows_I, rows_U)
            if self.fall:
                stopped_by = "fall"
                break
            if stop is not None and any(stop(e, self) for e in self.events[-len(fired):]):
                stopped_by = self.events[-1].name
                break
        Z = np.array(rows_Y)
        return ReferenceResult(
            self.plant.name, np.array(rows_t), Z[:, : self.n], Z[:, self.n:], np.array(rows_F),
            np.array(rows_tau), np.array(rows_P), np.array(rows_I), np.array(rows_U),
            self.events, self.impacts, self.apexes, stopped_by, self.fall)

    JUMP_EVENTS = ("hold", "controller_touchdown")
    """Force-level events a discontinuous force can cross at an event instead of between
    events: a Kelvin-Voigt contact starts at F = b_g y_dot, possibly above F_stick and F_contact."""

    def _apply_jumps(self, t, Y):
        """Carry out the force-level events whose threshold the force jumped over at a touchdown
        (hold first, so the controller sees the foot speed it lost). Elsewhere the force is
        continuous and these events are located as crossings."""
        for name in self.JUMP_EVENTS:
            for spec_name, g, direction in self._event_specs():
                if spec_name == name and direction == 1 and g(t, Y) > 0.0:
                    Y = self._apply(name, t, Y)
        return Y

    def _ties(self, specs, k, t_e, Y_e):
        """Other events of the same mode that cross zero at t_e too (within ~10 ns)."""
        dY = self._rhs(t_e, Y_e)
        Y_next = Y_e + 1e-9 * dY
        out = []
        for j, (_name, g, direction) in enumerate(specs):
            if j == k or direction == 0:
                continue
            g0, g1 = g(t_e, Y_e), g(t_e, Y_next)
            if abs(g0) <= 10.0 * abs(g1 - g0) and (g1 - g0) * direction > 0 and g1 * direction > 0:
                out.append(j)
        return out

    def _record_mode_columns(self, Ys, rows_F, rows_tau, rows_P, rows_I, rows_U):
        for Y in Ys:
            F, s = self._ground(Y)
            rows_F.append(F)
            rows_tau.append(self._torque(Y, F))
            rows_P.append(self.E_plastic)
            rows_I.append(self.E_impact)
            _, y, _ = self._foot(Y)
            rows_U.append(0.0 if s is None else law.stored_energy(y, s))
