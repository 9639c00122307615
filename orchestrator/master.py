"""The co-simulation algorithm: connections and fixed-step stepping of named slaves.

Roles (after libcosim): a *slave* is one FMU instance behind orchestrator.fmu.FmuSlave (or a
mock with the same methods); the *algorithm* here owns connections and stepping; *observers*
record; *events* change inputs (set points) and decide when to stop.

Call order the master guarantees:
1. every slave enters initialization with its parameters; then in `order`, each gets the inputs
   whose sources are already initialized, exits initialization, and its outputs are read;
2. connections are seeded from these initialized outputs (not zeros);
3. for step n = 0, 1, ...: t = t0 + n h (an integer step counter, never t += h);
   events.before_step(n, t) may change external inputs;
   Gauss-Seidel: for each slave in `order`: set its inputs from the latest outputs, doStep(t, h),
   read its outputs (so later slaves see this step's values);
   Jacobi: set every slave's inputs from the outputs at t, doStep all, read all;
   outputs read after doStep(t, h) are stamped t + h; observers.after_step(n + 1, t + h);
4. a slave that returns discard or error stops the run: the outcome names who, when and why;
5. `finally`: every slave is freed, whatever happened.
Resuming (orchestrator/checkpoint.py): run(start=...) initializes as in 1., then calls
start(master) instead of seeding and observers' start; start restores the slaves' FMU states
and the master's state (restore: t, step_index, values, external, algorithm_state), and the
loop continues with step n = step_index from the restored t.
Per slave and step: one set for its Real inputs, one get per type of its outputs.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field


STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")


def _known(snapshot):
    return {(src, var) for src, vals in snapshot.items() for var in vals}


@dataclass(frozen=True)
class Connection:
    """Output `src_var` of slave `src` feeds input `dst_var` of slave `dst` (Real)."""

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
    """Resolved value references of one slave: Real inputs, and outputs by type."""

    in_names: list = field(default_factory=list)
    in_vrs: list = field(default_factory=list)
    out: dict = field(default_factory=dict)     # type -> (names, vrs)


class Master:
    """Fixed-step co-simulation of `slaves` (dict name -> slave) joined by `connections`."""

    def __init__(self, slaves: dict, connections, order, algorithm: str = "gauss-seidel",
                 outputs: dict | None = None, external_inputs: dict | None = None):
        if algorithm not in ("gauss-seidel", "jacobi"):
            raise ValueError("algorithm = %r: must be 'gauss-seidel' or 'jacobi'" % (algorithm,))
        self.slaves = slaves
        self.connections = list(connections)
        self.order = list(order)
        self.algorithm = algorithm
        self.external = {name: dict(v) for name, v in (external_inputs or {}).items()}
        wanted = {name: dict(v) for name, v in (outputs or {}).items()}   # name -> {var: type}
        for c in self.connections:
            wanted.setdefault(c.src, {})[c.src_var] = "Real"
        self.ports = {}
        for name, slave in slaves.items():
            port = _Port()
            port.in_names = [c.dst_var for c in self.connections if c.dst == name] + list(self.external.get(name, {}))
            port.in_vrs = slave.refs(port.in_names) if port.in_names else []
            by_type: dict = {}
            for var, vtype in wanted.get(name, {}).items():
                by_type.setdefault(vtype, []).append(var)
            port.out = {t: (names, slave.refs(names)) for t, names in by_type.items()}
            self.ports[name] = port
        self._feeds = {name: [(c.src, c.src_var) for c in self.connections if c.dst == name] for name in slaves}
        self.values = {name: {} for name in slaves}   # latest outputs, by variable name
        self.t = 0.0
        self.step_index = 0
        self.algorithm_state: dict = {}
        """What a stepping algorithm or policy keeps between steps, as plain (JSON-safe) data;
        snapshot/restore carry it. Empty for the fixed step."""

    # --- value exchange ------------------------------------------------------------------
    def _read(self, name):
        slave, port, vals = self.slaves[name], self.ports[name], self.values[name]
        for vtype, (names, vrs) in port.out.items():
            got = slave.get_real(vrs) if vtype == "Real" else slave.get_integer(vrs) if vtype == "Integer" \
                else slave.get_boolean(vrs)
            vals.update(zip(names, got))

    def _inputs_for(self, name, snapshot, partial=False):
        ext = self.external.get(name, {})
        feeds = [snapshot[src].get(var, math.nan) if partial else snapshot[src][var] for src, var in self._feeds[name]]
        return feeds + list(ext.values())

    def _push(self, name, snapshot, partial=False):
        port = self.ports[name]
        if not port.in_vrs:
            return
        if partial:   # during initialization: only the inputs whose sources are known yet
            known = [(src, var) in _known(snapshot) for src, var in self._feeds[name]]
            known += [True] * len(self.external.get(name, {}))
            vrs = [vr for vr, k in zip(port.in_vrs, known) if k]
            vals = [v for v, k in zip(self._inputs_for(name, snapshot, partial=True), known) if k]
            if vrs:
                self.slaves[name].set_real(vrs, [float(v) for v in vals])
            return
        self.slaves[name].set_real(port.in_vrs, [float(v) for v in self._inputs_for(name, snapshot)])

    def set_external(self, slave: str, var: str, value: float) -> None:
        """Change an external input (a set point); takes effect at the next step."""
        if var not in self.external.get(slave, {}):
            raise KeyError("%s has no external input %s" % (slave, var))
        self.external[slave][var] = value

    # --- state between two steps (for checkpoints) -------------------------------------------
    def snapshot(self) -> dict:
        """The master's own state between two steps as plain data: time `t` (s, the float
        itself), `step_index`, `algorithm`, the latest outputs `values` and the `external`
        inputs (by slave and variable) and `algorithm_state`. FMU states are apart
        (slave_states)."""
        return {"t": self.t, "step_index": self.step_index, "algorithm": self.algorithm,
                "values": {name: dict(v) for name, v in self.values.items()},
                "external": {name: dict(v) for name, v in self.external.items()},
                "algorithm_state": dict(self.algorithm_state)}

    def restore(self, data: dict) -> None:
        """Take back a snapshot (already validated by the caller: orchestrator.checkpoint)."""
        if data["algorithm"] != self.algorithm:
            raise ValueError("snapshot algorithm = %r: this master runs %r" % (data["algorithm"], self.algorithm))
        self.t, self.step_index = data["t"], data["step_index"]
        self.values = {name: dict(data["values"][name]) for name in self.slaves}
        self.external = {name: dict(v) for name, v in data["external"].items()}
        self.algorithm_state = dict(data["algorithm_state"])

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
        """Set every slave to its serialized FMU state (bytes, by name)."""
        for name in self.order:
            slave = self.slaves[name]
            state = slave.deserialize(blobs[name])
            try:
                slave.set_state(state)
            finally:
                slave.free_state(state)

    # --- the run ---------------------------------------------------------------------------
    def run(self, parameters: dict, t0: float, h: float, n_max: int, observers=(), events=None,
            stop=None, start=None) -> Outcome:
        """Initialize, then step until n_max steps, `stop(master)` is true, or a slave fails.
        With `start` (a callable), resume: start(master) restores a saved state after
        initialization (observers then are not started: they carry their restored data)."""
        wall = time.perf_counter()
        self.t, self.step_index = t0, 0
        outcome = None
        try:
            for name in self.order:
                self.slaves[name].enter_initialization(parameters.get(name, {}), t0)
            for name in self.order:   # in order, each sees the outputs of those before it
                self._push(name, self.values, partial=True)
                self.slaves[name].exit_initialization()
                self._read(name)
            if start is None:
                for name in self.order:   # seed every input from the initialized outputs
                    self._push(name, self.values)
                for ob in observers:
                    ob.start(self)
            else:
                start(self)
                if stop is not None and stop(self):   # saved at the step that met the stop rule
                    outcome = Outcome("stop", self.t, self.step_index)
            for n in range(self.step_index, n_max if outcome is None else self.step_index):
                t = self.t   # = t0 + n h: set below from the step counter, or restored as saved
                if events is not None:
                    events.before_step(self, n, t)
                failure = self._gauss_seidel(t, h) if self.algorithm == "gauss-seidel" else self._jacobi(t, h)
                if failure is not None:   # the step from t did not complete: time stays at t
                    who, status = failure
                    outcome = self._failure(who, status, t)
                    break
                self.step_index, self.t = n + 1, t0 + (n + 1) * h
                for ob in observers:
                    ob.after_step(self)
                if stop is not None and stop(self):
                    outcome = Outcome("stop", self.t, self.step_index)
                    break
            if outcome is None:
                outcome = Outcome("t_end", self.t, self.step_index)
        except KeyboardInterrupt:
            outcome = Outcome("interrupted", self.t, self.step_index, message="interrupted by the user")
        except Exception as exc:  # a bug or an FMU call failure outside doStep
            who = getattr(exc, "fmu", None)
            outcome = Outcome("fmu_error" if who else "exception", self.t, self.step_index, who=who,
                              status=getattr(exc, "status", None), message=str(exc))
        finally:
            for name in self.order:
                self.slaves[name].free()
        outcome.wall = time.perf_counter() - wall
        for ob in observers:
            ob.finish(self, outcome)
        return outcome

    def _gauss_seidel(self, t, h):
        for name in self.order:
            self._push(name, self.values)
            status = self.slaves[name].do_step(t, h)
            if status > 1:
                return name, status
            self._read(name)
        return None

    def _jacobi(self, t, h):
        snapshot = {name: dict(v) for name, v in self.values.items()}
        for name in self.order:
            self._push(name, snapshot)
        for name in self.order:
            status = self.slaves[name].do_step(t, h)
            if status > 1:
                return name, status
        for name in self.order:
            self._read(name)
        return None

    def _failure(self, who, status, t) -> Outcome:
        slave = self.slaves[who]
        errors = [m.text for m in slave.errors()] if hasattr(slave, "errors") else []
        message = errors[-1] if errors else "doStep returned %s" % STATUS_LABELS[status]
        fallen = status == 2 and ("fell" in message or "fallen" in message)
        return Outcome("fall" if fallen else "fmu_error", t, self.step_index, who=who, status=status,
                       message=message)
