"""The FMU-shell base class of the terrain, robot and controller FMUs (pythonfmu).

What it gives a shell, so each `*_slave.py` keeps only what is its own:
- `register(VARIABLES)`: the variable table (name, causality, type, unit, description, range;
  "status" first, value reference 0, read by the status shim) registered with pythonfmu;
- `status` and `_fail(message)`: an expected failure sets status = 3 (the status shim turns it
  into fmi2Error) and logs the message at error level; it never raises (pythonfmu would turn
  an exception into fmi2Fatal and drop the instance). The message is also kept in the String
  variable `message` (added to every table by `register`), so a host that does not show the
  FMU's log (ecos; any host while pythonfmu's logging is off) can read why;
- the host check: a shell's REQUIREMENTS (fmu_common.host) are checked at instantiation;
  what this interpreter lacks fails the instance (status 3) with one message naming the
  interpreter, logged at error level and kept in `message`;
- fast get/set of Real and Integer variables as plain attributes (pythonfmu's generic loop goes
  through a closure and a type check per variable; the status shim has checked references and
  types already), the attribute names of each list of references found once; a reference of
  another type falls back to pythonfmu;
- the time checks of doStep (`step_problem`) and the FMU state: the registered variables plus
  the shell's private entries (`_private_state` / `_restore_private`), serialized as JSON
  (never code), checked on the way in (`state_problem`), a malformed blob refused with the
  reason instead of an exception.
"""
from __future__ import annotations

import json
import math
import operator

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from . import host

STATUS_OK, STATUS_DISCARD, STATUS_ERROR = 0, 2, 3
MESSAGE = ("message", "local", "String", "", "the last error or discard message ('' while all is well): why status "
           "is 2 or 3, for hosts that do not show the FMU's log", None)
"""The variable `register` appends to every FMU's table."""
KINDS = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}


class Shell(Fmi2Slave):
    """Base of the FMU shells. Subclasses set PRIVATE_STATE (the keys their state adds) and
    implement _private_state() -> dict and _restore_private(dict) (raise ValueError, TypeError,
    LookupError, AttributeError or ArithmeticError on a bad state)."""

    author = "deformable-hopper"
    PRIVATE_STATE: tuple = ()
    FMU = ""
    """The FMU's model identifier (for messages)."""
    REQUIREMENTS: dict = {}
    """The FMU's host needs, as fmu_common.host.host_problem reads them."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.status = STATUS_OK
        self.message = ""
        self.host_problem = host.host_problem(self.FMU, self.REQUIREMENTS)
        if self.host_problem:
            self._fail(self.host_problem)
        self._t_start = None  # start time of setupExperiment, s
        self._t_next = None   # end time of the last step, s (None before the first)

    def register(self, variables) -> None:
        """Register the variable table; every variable's attribute must be set before."""
        for name, causality, vtype, _unit, description, _range in tuple(variables) + (MESSAGE,):
            if causality == "parameter":
                variability = Fmi2Variability.fixed
            elif vtype == "Real":
                variability = Fmi2Variability.continuous
            else:
                variability = Fmi2Variability.discrete
            self.register_variable(KINDS[vtype](name, causality=getattr(Fmi2Causality, causality),
                                                variability=variability, description=description))
        self._names_by_type = {kind.__name__: {vr: v.local_name for vr, v in self.vars.items() if isinstance(v, kind)}
                               for kind in (Real, Integer)}
        self._attr_cache = {"Real": {}, "Integer": {}}

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._t_start = start_time if isinstance(start_time, (int, float)) and math.isfinite(start_time) else None

    def _fail(self, message):
        self.status = STATUS_ERROR
        self.message = message
        self.log(message, Fmi2Status.error)
        return False

    def _discard(self, message):
        self.status = STATUS_DISCARD
        self.message = message
        self.log(message, Fmi2Status.discard)
        return False

    def _check_step(self, who, current_time, step_size):
        """Why doStep cannot run, as a failed status (False), or None when it can; on success
        the end of this step is remembered for the next check."""
        reason = step_problem(current_time, step_size, self._t_next)
        if reason:
            return self._fail("%s doStep: %s" % (who, reason))
        self._t_next = current_time + step_size
        return None

    # --- value access ------------------------------------------------------------------
    # the attribute names of a list of value references once (a host passes the same lists
    # step after step; pythonfmu hands a new list each call): then one C-level attrgetter read,
    # or a setattr per value. A reference of another type falls back to pythonfmu.
    def _attributes(self, kind, vrs):
        key = tuple(vrs)
        cache = self._attr_cache[kind]
        attrs = cache.get(key)
        if attrs is None:
            names = self._names_by_type[kind]
            if not all(vr in names for vr in key):
                return None
            attrs = tuple(names[vr] for vr in key)
            read = operator.attrgetter(*attrs)
            cache[key] = attrs = (attrs, read if len(attrs) > 1 else (lambda obj, r=read: (r(obj),)))
        return attrs

    def get_real(self, vrs):
        found = self._attributes("Real", vrs)
        if found is None:
            return super().get_real(vrs)
        return list(map(float, found[1](self)))

    def set_real(self, vrs, values):
        found = self._attributes("Real", vrs)
        if found is None:
            return super().set_real(vrs, values)
        for name, value in zip(found[0], values):
            setattr(self, name, value)

    def get_integer(self, vrs):
        found = self._attributes("Integer", vrs)
        if found is None:
            return super().get_integer(vrs)
        return list(map(int, found[1](self)))

    def set_integer(self, vrs, values):
        found = self._attributes("Integer", vrs)
        if found is None:
            return super().set_integer(vrs, values)
        for name, value in zip(found[0], values):
            setattr(self, name, value)

    # --- FMU state ----------------------------------------------------------------------
    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        state.update(self._private_state())
        state["_t_next"] = self._t_next
        return state

    _fmu_state_from_bytes = staticmethod(lambda data: state_from_bytes(data))

    def _set_fmu_state(self, state):
        problem = state_problem(self, state, self.PRIVATE_STATE + ("_t_next",))
        if problem:
            return self._fail(problem)
        try:
            state = dict(state)
            private = {k: state.pop(k, None) for k in self.PRIVATE_STATE}
            t_next = state.pop("_t_next", None)
            super()._set_fmu_state(state)
            self._t_next = None if t_next is None else float(t_next)
            self._restore_private(private)
        except (ArithmeticError, LookupError, TypeError, ValueError, AttributeError) as exc:
            self._fail("FMU state rejected: %s: %s" % (type(exc).__name__, exc))

    def _private_state(self) -> dict:
        return {}

    def _restore_private(self, private: dict) -> None:
        pass


def step_problem(current_time, step_size, t_next):
    """Why doStep(current_time, step_size) cannot run (None if it can): a time that is not
    finite, or a step that starts before the previous one ended (steps backwards in time; an
    earlier time is reached by restoring an FMU state)."""
    if not (isinstance(current_time, (int, float)) and math.isfinite(current_time)
            and math.isfinite(current_time + step_size)):
        return "current_time = %r, step_size = %r: the step must start and end at finite times" % (
            current_time, step_size)
    if t_next is not None and current_time < t_next - 1e-9 * max(1.0, abs(t_next)):
        return "current_time = %r is before the end of the previous step, t = %r: steps backwards in time " \
               "are refused" % (current_time, t_next)
    return None


_TYPE_CHECKS = {"Real": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
                "Integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
                "Boolean": lambda v: isinstance(v, bool), "String": lambda v: isinstance(v, str)}


def state_problem(slave, state, private):
    """Why a deserialized or restored FMU state cannot be set (None if it can): not a table,
    unknown keys, or values of the wrong type for the registered variables."""
    if not isinstance(state, dict):
        return "FMU state is not a table"
    if "_invalid" in state:
        return state["_invalid"]
    kinds = {v.name: type(v).__name__ for v in slave.vars.values()}
    unknown = sorted(set(state) - set(kinds) - set(private))
    if unknown:
        return "FMU state has an unknown key %r" % unknown[0]
    for name, value in state.items():
        ok = _TYPE_CHECKS.get(kinds.get(name))
        if ok is not None and not ok(value):
            return "FMU state: %s = %r is not a %s" % (name, value, kinds[name])
    return None


def state_from_bytes(data):
    """The FMU state in serialized bytes (JSON, never code); a malformed blob gives a table
    that _set_fmu_state refuses with the reason, instead of an exception (fmi2Fatal)."""
    try:
        state = json.loads(bytes(data).decode("utf-8"))
    except (ValueError, UnicodeDecodeError, TypeError, RecursionError) as exc:
        return {"_invalid": "serialized FMU state is not JSON: %s: %s" % (type(exc).__name__, exc)}
    return state if isinstance(state, dict) else {"_invalid": "serialized FMU state is not a table"}
