"""The co-simulation algorithm: connections and fixed-step stepping of named slaves.

Roles (after libcosim): a *slave* is one FMU instance behind orchestrator.fmu.FmuSlave (or a
mock with the same methods); the *algorithm* here owns connections and stepping; *observers*
record; *events* change inputs (set points) and decide when to stop.

Call order the master guarantees:
1. every slave enters initialization with its parameters; then in `order`, each gets the inputs
   whose sources are already initialized, exits initialization, and its outputs are read;
2. connections are seeded from these initialized outputs (not zeros);
3. for step n = 0, 1, ...: the step starts at t = t0 + T h, where T is an integer tick counter
   (never t += h) and h the base step; a step policy may make a step k ticks long (k h), chosen
   from the outputs at t (a fixed step: k = 1, so T = n); events.before_step(n, t) may change
   external inputs;
   Gauss-Seidel: for each slave in `order`: set its inputs from the latest outputs, doStep(t, h),
   read its outputs (so later slaves see this step's values);
   Jacobi: set every slave's inputs from the outputs at t, doStep all, read all;
   outputs read after doStep(t, h) are stamped t + h; observers.after_step(n + 1, t + h);
4. a slave that returns discard or error stops the run: the outcome names who, when and why;
5. `finally`: every slave is freed, whatever happened.
Per slave and step: one set per type of its inputs, one get per type of its *watched* outputs
(connection sources and `watch`); the other outputs asked for (records) are read on demand by
refresh(), which observers call before they look at them, and once more before the slaves are
freed.
Resuming (orchestrator/checkpoint.py): run(start=...) initializes as in 1., then calls
start(master) instead of seeding and observers' start; start restores the slaves' FMU states
and the master's state (restore: t, step_index, tick, values, external, algorithm_state with
the step policy's state), and the loop continues from the restored tick and step count.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from .fmu import STATUS_LABELS


def _known(snapshot):
    return {(src, var) for src, vals in snapshot.items() for var in vals}


@dataclass(frozen=True)
class Connection:
    """Output `src_var` of slave `src` feeds input `dst_var` of slave `dst` (Real or Integer, by the FMUs' types)."""

    src: str
    src_var: str
    dst: str
    dst_var: str


@dataclass
class Outcome:
    """How a run ended: `reason` in {"t_end", "stop", "fall", "fmu_error", "interrupted",
    "exception"}; who failed (slave name), the start time t of the step that failed (or the
    end time of a completed run), and the FMU's message."""

    reason: str
    t: float
    steps: int
    who: str | None = None
    status: int | None = None
    message: str = ""
    wall: float = 0.0
    t_start: float = 0.0   # where this run's stepping started (s): t0, or the time it resumed from

    @property
    def ok(self) -> bool:
        return self.reason in ("t_end", "stop")

    def describe(self) -> str:
        if self.ok:
            return "finished (%s) at t = %.4f s after %d steps" % (self.reason, self.t, self.steps)
        who = "%s " % self.who if self.who else ""
        return "%s: %sat t = %.6f s (step %d): %s" % (self.reason, who, self.t, self.steps, self.message)


@dataclass
class _Port:
    """Resolved value references of one slave: inputs (Real or Integer), and outputs by type."""

    in_names: list = field(default_factory=list)
    in_vrs: list = field(default_factory=list)
    in_types: list = field(default_factory=list)  # FMI type of each input
    out: dict = field(default_factory=dict)     # type -> (names, vrs), read every step
    cold: dict = field(default_factory=dict)    # type -> (names, vrs), read by refresh()
    setter: object = None                       # batched input writer (one FMI set per type)
    getters: list = field(default_factory=list)       # [(names, reader)] for `out`
    cold_getters: list = field(default_factory=list)  # [(names, reader)] for `cold`


def _by_type(variables: dict) -> dict:
    out: dict = {}
    for var, vtype in variables.items():
        out.setdefault(vtype, []).append(var)
    return out


def _reader(slave, vtype, vrs):
    """A function returning the current values of `vrs` (one batched FMI get)."""
    if hasattr(slave, "reader"):
        return slave.reader(vtype, vrs)
    get = slave.get_real if vtype == "Real" else slave.get_integer if vtype == "Integer" else slave.get_boolean
    return lambda: get(vrs)


def _writer(slave, vrs, types=None):
    """A function setting the inputs `vrs` from a list (one batched FMI set per type): Real,
    or Integer where `types` says so. The Integer ones are set only when one changed (an input
    holds its value in the FMU until set again; the terrain's law switches a few times a hop):
    two FMI calls a step fewer; its `forget()` makes the next call set them all (after the
    FMU's state was set from elsewhere)."""
    if not types or all(t == "Real" for t in types):
        if hasattr(slave, "real_writer"):
            return slave.real_writer(vrs)
        return lambda values: slave.set_real(vrs, [float(v) for v in values])
    reals = [i for i, t in enumerate(types) if t == "Real"]
    ints = [i for i, t in enumerate(types) if t == "Integer"]
    if len(reals) + len(ints) != len(types):
        raise ValueError("inputs of type %s cannot be connected" % sorted(set(types) - {"Real", "Integer"}))
    set_reals = _writer(slave, [vrs[i] for i in reals]) if reals else None
    int_vrs = [vrs[i] for i in ints]
    set_ints = slave.integer_writer(int_vrs) if hasattr(slave, "integer_writer") else \
        (lambda values: slave.set_integer(int_vrs, [int(v) for v in values]))

    last = []   # the Integer values last set

    def write(values):
        if set_reals is not None:
            set_reals([values[i] for i in reals])
        now = [values[i] for i in ints]
        if now != last:
            set_ints(now)
            last[:] = now
    write.forget = last.clear
    return write


def _type_of(slave, var) -> str:
    """The FMI type of a slave's variable (Real for slaves that do not say)."""
    return slave.type_of(var) if hasattr(slave, "type_of") else "Real"


class FixedStep:
    """The step policy of a fixed communication step: every step is one tick."""

    def ticks(self, master) -> int:
        return 1


class Master:
    """Co-simulation of `slaves` (dict name -> slave) joined by `connections`, stepping with a
    base step h (ticks) and an optional step policy (variable steps of whole ticks).

    outputs: name -> {var: type} to keep in `values` (read by refresh() unless watched);
    watch: name -> {var: type} read after every step (what events, stop rules, observers and
    the step policy look at each step; default: all of `outputs`); connection sources are
    always watched.
    terminal: name -> (Boolean output, reason): a discard from that slave while its output
    reads true ends the run with that reason (e.g. the robot's `fallen` -> "fall"); any other
    failed step ends it as "fmu_error"."""

    def __init__(self, slaves: dict, connections, order, algorithm: str = "gauss-seidel",
                 outputs: dict | None = None, external_inputs: dict | None = None,
                 watch: dict | None = None, extrapolate: bool = False, terminal: dict | None = None):
        if algorithm not in ("gauss-seidel", "jacobi"):
            raise ValueError("algorithm = %r: must be 'gauss-seidel' or 'jacobi'" % (algorithm,))
        self.slaves = slaves
        self.connections = list(connections)
        self.order = list(order)
        self.algorithm = algorithm
        self.terminal = dict(terminal or {})
        self.external = {name: dict(v) for name, v in (external_inputs or {}).items()}
        hot = {name: dict(v) for name, v in ((outputs if watch is None else watch) or {}).items()}
        for c in self.connections:
            hot.setdefault(c.src, {})[c.src_var] = _type_of(slaves[c.src], c.src_var)
        self.ports = {}
        for name, slave in slaves.items():
            port = _Port()
            port.in_names = [c.dst_var for c in self.connections if c.dst == name] + list(self.external.get(name, {}))
            port.in_vrs = slave.refs(port.in_names) if port.in_names else []
            port.in_types = [_type_of(slave, v) for v in port.in_names]
            port.setter = _writer(slave, port.in_vrs, port.in_types) if port.in_vrs else None
            watched = hot.get(name, {})
            cold = {v: t for v, t in (outputs or {}).get(name, {}).items() if v not in watched}
            port.out = {t: (names, slave.refs(names)) for t, names in _by_type(watched).items()}
            port.cold = {t: (names, slave.refs(names)) for t, names in _by_type(cold).items()}
            port.getters = [(names, _reader(slave, t, vrs)) for t, (names, vrs) in port.out.items()]
            port.cold_getters = [(names, _reader(slave, t, vrs)) for t, (names, vrs) in port.cold.items()]
            self.ports[name] = port
        self._feeds = {name: [(c.src, c.src_var) for c in self.connections if c.dst == name] for name in slaves}
        self.values = {name: {} for name in slaves}   # latest outputs, by variable name
        self.extrapolate = extrapolate
        self._previous = {name: {} for name in slaves}   # watched outputs one read earlier
        self._stamp = {name: (0.0, 0.0) for name in slaves}   # (time of values, of _previous)
        self._step_end = 0.0
        self.t = 0.0
        self.step_index = 0     # completed communication steps
        self.tick = 0           # completed base steps: t = t0 + tick h
        self.h = 0.0            # base step, s
        self.last_step = 0.0    # length of the last completed step, s
        self._fresh = True      # cold outputs match the current time
        self.algorithm_state: dict = {}
        """What a stepping algorithm keeps between steps, as plain (JSON-safe) data; snapshot
        and restore carry it (and the step policy's to_data/load_data, under "policy")."""
        self._policy = None

    # --- value exchange ------------------------------------------------------------------
    def _read(self, name, t=None):
        vals = self.values[name]
        if self.extrapolate and t is not None:
            self._previous[name] = dict(vals)
            self._stamp[name] = (t, self._stamp[name][0])
        for names, read in self.ports[name].getters:
            vals.update(zip(names, read()))

    def read_now(self, name: str, var: str):
        """One output of slave `name` as it is now (one FMI get), for a step policy that needs
        it only now and then; not kept in `values`."""
        slave = self.slaves[name]
        return _reader(slave, slave.type_of(var), slave.refs([var]))()[0]

    def refresh(self) -> None:
        """Read the outputs that are not watched (records) at the current time."""
        if self._fresh:
            return
        for name in self.order:
            vals = self.values[name]
            for names, read in self.ports[name].cold_getters:
                vals.update(zip(names, read()))
        self._fresh = True

    def _inputs_for(self, name, snapshot, partial=False):
        ext = self.external.get(name, {})
        if self.extrapolate and not partial:
            feeds = [self._extrapolated(src, var, snapshot[src][var]) for src, var in self._feeds[name]]
        else:
            feeds = [snapshot[src].get(var, math.nan) if partial else snapshot[src][var]
                     for src, var in self._feeds[name]]
        return feeds + list(ext.values())

    def _extrapolated(self, src, var, value):
        """Input extrapolation: an output not yet updated in this step (stamped at its start t)
        is extrapolated linearly from its last two values to mid-step, t + h/2; the slave
        then holds a value that matches a linearly varying input to second order."""
        t_now, t_before = self._stamp[src]
        prev = self._previous[src].get(var)
        if prev is None or not t_now > t_before or t_now >= self._step_end:
            return value
        mid = 0.5 * (self._step_start + self._step_end)
        return value + (value - prev) * (mid - t_now) / (t_now - t_before)

    def _push(self, name, snapshot, partial=False):
        port = self.ports[name]
        if not port.in_vrs:
            return
        if partial:   # during initialization: only the inputs whose sources are known yet
            known = [(src, var) in _known(snapshot) for src, var in self._feeds[name]]
            known += [True] * len(self.external.get(name, {}))
            vrs = [vr for vr, k in zip(port.in_vrs, known) if k]
            types = [t for t, k in zip(port.in_types, known) if k]
            vals = [v for v, k in zip(self._inputs_for(name, snapshot, partial=True), known) if k]
            if vrs:
                _writer(self.slaves[name], vrs, types)(vals)
            return
        port.setter(self._inputs_for(name, snapshot))

    def set_external(self, slave: str, var: str, value: float) -> None:
        """Change an external input (a set point); takes effect at the next step."""
        if var not in self.external.get(slave, {}):
            raise KeyError("%s has no external input %s" % (slave, var))
        self.external[slave][var] = value

    # --- state between two steps (for checkpoints) -------------------------------------------
    def snapshot(self) -> dict:
        """The master's own state between two steps as plain data: time `t` (s, the float
        itself), `step_index`, `tick`, `last_step` (s), `algorithm`, the latest outputs `values`
        (refreshed) and the `external` inputs (by slave and variable), and `algorithm_state`:
        its own entries, the step policy's to_data() under "policy", and the extrapolation
        history under "extrapolation". FMU states are apart (slave_states)."""
        self.refresh()
        state = dict(self.algorithm_state)
        if self._policy is not None and hasattr(self._policy, "to_data"):
            state["policy"] = self._policy.to_data()
        if self.extrapolate:
            state["extrapolation"] = {"previous": {n: dict(v) for n, v in self._previous.items()},
                                      "stamp": {n: list(v) for n, v in self._stamp.items()},
                                      "step_start": self._step_start, "step_end": self._step_end}
        return {"t": self.t, "step_index": self.step_index, "tick": self.tick, "last_step": self.last_step,
                "algorithm": self.algorithm,
                "values": {name: dict(v) for name, v in self.values.items()},
                "external": {name: dict(v) for name, v in self.external.items()},
                "algorithm_state": state}

    def restore(self, data: dict) -> None:
        """Take back a snapshot (already validated by the caller: orchestrator.checkpoint)."""
        if data["algorithm"] != self.algorithm:
            raise ValueError("snapshot algorithm = %r: this master runs %r" % (data["algorithm"], self.algorithm))
        self.t, self.step_index, self.tick, self.last_step = data["t"], data["step_index"], data["tick"], \
            data["last_step"]
        self.values = {name: dict(data["values"][name]) for name in self.slaves}
        self.external = {name: dict(v) for name, v in data["external"].items()}
        state = dict(data["algorithm_state"])
        policy = state.pop("policy", None)
        if policy is not None and hasattr(self._policy, "load_data"):
            self._policy.load_data(policy)
        ex = state.pop("extrapolation", None)
        if ex is not None:
            self._previous = {n: dict(ex["previous"][n]) for n in self.slaves}
            self._stamp = {n: tuple(ex["stamp"][n]) for n in self.slaves}
            self._step_start, self._step_end = ex["step_start"], ex["step_end"]
        self.algorithm_state = state
        self._fresh = False

    def slave_states(self) -> dict:
        """Every slave's serialized FMU state (bytes), by name."""
        out = {}
        for name in self.order:
            slave = self.slaves[name]
            state = slave.get_state()
            try:
                out[name] = slave.serialize(state)
            finally:
                slave.free_state(state)
        return out

    def restore_slave_states(self, blobs: dict) -> None:
        """Set every slave to its serialized FMU state (bytes, by name), inputs included: the
        next step sets every input again."""
        for name in self.order:
            slave = self.slaves[name]
            forget = getattr(self.ports[name].setter, "forget", None)
            if forget is not None:
                forget()
            state = slave.deserialize(blobs[name])
            try:
                slave.set_state(state)
            finally:
                slave.free_state(state)

    # --- the run ---------------------------------------------------------------------------
    def run(self, parameters: dict, t0: float, h: float, n_max: int, observers=(), events=None,
            stop=None, policy=None, start=None) -> Outcome:
        """Initialize, then step until n_max ticks of h (s), `stop(master)` is true, or a slave
        fails. `policy.ticks(master)` gives the length of each step in ticks (default 1).
        With `start` (a callable), resume: start(master) restores a saved state after
        initialization (observers then are not started: they carry their restored data)."""
        wall = time.perf_counter()
        self.t, self.step_index, self.tick, self.h = t0, 0, 0, h
        policy = policy or FixedStep()
        self._policy = policy
        outcome = None
        t_start = t0
        try:
            for name in self.order:
                self.slaves[name].enter_initialization(parameters.get(name, {}), t0)
            for name in self.order:   # in order, each sees the outputs of those before it
                self._push(name, self.values, partial=True)
                self.slaves[name].exit_initialization()
                self._read(name, t0)
            self._fresh = False
            self.refresh()
            self._step_start = self._step_end = t0
            if start is None:
                for name in self.order:   # seed every input from the initialized outputs
                    self._push(name, self.values)
                for ob in observers:
                    ob.start(self)
            else:
                start(self)
                t_start = self.t
                if self.t != t0 + self.tick * h:
                    raise ValueError("restored t = %r s is not t0 + tick h = %r + %d * %r" % (self.t, t0, self.tick, h))
                if stop is not None and stop(self):   # saved at the step that met the stop rule
                    outcome = Outcome("stop", self.t, self.step_index)
            n = self.step_index
            while outcome is None and self.tick < n_max:
                t = t0 + self.tick * h
                if events is not None:
                    events.before_step(self, n, t)
                k = max(1, min(int(policy.ticks(self)), n_max - self.tick))
                failure = self._gauss_seidel(t, k * h) if self.algorithm == "gauss-seidel" else self._jacobi(t, k * h)
                self._fresh = False
                if failure is not None:   # the step from t did not complete: time stays at t
                    who, status = failure
                    outcome = self._failure(who, status, t)
                    break
                n += 1
                self.tick += k
                self.step_index, self.t, self.last_step = n, t0 + self.tick * h, k * h
                for ob in observers:
                    ob.after_step(self)
                if stop is not None and stop(self):
                    outcome = Outcome("stop", self.t, self.step_index)
                    break
            if outcome is None:
                outcome = Outcome("t_end", self.t, self.step_index)
        except KeyboardInterrupt as exc:   # Ctrl-C, or SIGTERM / SIGHUP named (engine.interrupt)
            outcome = Outcome("interrupted", self.t, self.step_index,
                              message="interrupted by %s" % (exc.args[0] if exc.args else "the user"))
        except Exception as exc:  # a bug or an FMU call failure outside doStep
            who = getattr(exc, "fmu", None)
            outcome = Outcome("fmu_error" if who else "exception", self.t, self.step_index, who=who,
                              status=getattr(exc, "status", None), message=str(exc))
        finally:
            try:
                self.refresh()    # the last values of every output, before the slaves go
            except Exception:
                pass
            for name in self.order:
                self.slaves[name].free()
        outcome.wall = time.perf_counter() - wall
        outcome.t_start = t_start
        for ob in observers:
            ob.finish(self, outcome)
        return outcome

    def _gauss_seidel(self, t, h):
        self._step_start, self._step_end = t, t + h
        for name in self.order:
            self._push(name, self.values)
            status = self.slaves[name].do_step(t, h)
            if status > 1:
                return name, status
            self._read(name, t + h)
        return None

    def _jacobi(self, t, h):
        self._step_start, self._step_end = t, t + h
        for name in self.order:   # every input from the outputs at t: nothing is read until all stepped
            self._push(name, self.values)
        for name in self.order:
            status = self.slaves[name].do_step(t, h)
            if status > 1:
                return name, status
        for name in self.order:
            self._read(name, t + h)
        return None

    def _failure(self, who, status, t) -> Outcome:
        slave = self.slaves[who]
        errors = [m.text for m in slave.errors()] if hasattr(slave, "errors") else []
        message = errors[-1] if errors else "doStep returned %s" % STATUS_LABELS[status]
        reason = "fmu_error"
        if status == 2 and who in self.terminal:
            flag, terminal_reason = self.terminal[who]
            try:
                if slave.get_values([flag])[flag]:
                    reason = terminal_reason
            except Exception:   # the flag cannot be read: the failure stays an FMU error
                pass
        return Outcome(reason, t, self.step_index, who=who, status=status, message=message)
