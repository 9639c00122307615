"""One FMU's lifecycle over fmpy: the slave wrapper of the co-simulation master.

Value references are resolved once, at construction; each step costs at most one set and one
get per variable type. Failures are values: `do_step` returns the FMI status instead of
raising, and every message the FMU logs is kept in `messages` with its status, so the master
can say who failed, when and why. Call order guaranteed to the FMU: instantiate ->
setup_experiment -> enter_initialization -> parameters -> exit_initialization -> (set inputs,
do_step, get outputs)* -> terminate -> free; `free` is safe to call at any point.
"""
from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from ctypes import CFUNCTYPE, byref, c_int, c_size_t, c_void_p, cast
from dataclasses import dataclass

from fmpy import platform as fmpy_platform
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2Boolean,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Integer,
    fmi2OK,
    fmi2Real,
    fmi2True,
    fmi2ValueReference,
)

from .. import files
from ..packaging import archive
from . import unpacked

_BARE = CFUNCTYPE(c_int)
"""An FMI get/set function called with ready ctypes arguments (component, value references,
count, values) and returning its status."""
STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")
EXTRACTED: set[str] = set()
"""Folders of the FMUs unpacked now: their Python code runs in this interpreter (interrupt.py)."""
PREFIX = "hopper_fmu_"
"""Extraction folders in the temporary folder: `hopper_fmu_*`, each with its owner's pid
(orchestrator.files.claim_owner); those of dead processes are removed by the next one."""
_swept = []
_SHARED_USERS: dict[str, int] = {}
"""Kept unpacked copies (engine.unpacked) in use, by folder: the Fmu objects of this process on each."""


@dataclass(frozen=True)
class LogMessage:
    status: int
    category: str
    text: str

    @property
    def label(self) -> str:
        return STATUS_LABELS[self.status] if 0 <= self.status < len(STATUS_LABELS) else str(self.status)


class FmuCallError(RuntimeError):
    """An FMI call returned discard or worse; carries the status and the FMU's messages."""

    def __init__(self, fmu: str, function: str, status: int, messages):
        self.fmu, self.function, self.status = fmu, function, status
        self.messages = list(messages)
        reason = "; ".join(m.text for m in self.messages if m.status >= 2) or "no message logged"
        super().__init__("%s: %s returned %s: %s" % (fmu, function, STATUS_LABELS[status] if status < 6 else status,
                                                     reason))


class Fmu:
    """An extracted FMU archive (shared by its instances)."""

    def __init__(self, path, unzip_dir: str | None = None):
        """`unzip_dir`: the folder to unpack into (kept); by default the FMU's kept copy
        (engine.unpacked: unpacked once per archive content), else a temporary folder."""
        self.path = str(path)
        kept = unpacked.folder(self.path, keep=needed_here, tag=fmpy_platform) if unzip_dir is None else None
        self.shared = kept is not None
        if not self.shared:
            archive.check(self.path)   # path traversal, symlinks, zip bombs: before anything is read
        self.owns_dir = unzip_dir is None and not self.shared
        if self.owns_dir and not _swept:   # once per process: what killed processes left
            _swept.append(files.remove_orphans(tempfile.gettempdir(), PREFIX))
        self.unzip_dir = kept or unzip_dir or tempfile.mkdtemp(prefix=PREFIX)
        self.resources = os.path.join(os.path.abspath(self.unzip_dir), "resources")
        EXTRACTED.add(os.path.abspath(self.unzip_dir))
        self._released = False
        if self.shared:
            _SHARED_USERS[self.unzip_dir] = _SHARED_USERS.get(self.unzip_dir, 0) + 1
        try:
            if self.owns_dir:
                files.claim_owner(self.unzip_dir)
            if self.shared:
                self.md = unpacked.model_description(self.unzip_dir)
            else:
                archive.extract(self.path, self.unzip_dir, keep=needed_here)
                self.md = read_model_description(self.unzip_dir)
        except BaseException:
            self.cleanup()
            raise
        self.variables = {v.name: v for v in self.md.modelVariables}

    def instance(self, name: str, logging: bool = True) -> FmuSlave:
        return FmuSlave(self, name, logging)

    def cleanup(self):
        """Remove the extracted folder (if this object made it; a kept copy stays), its entry
        in sys.path and the modules imported from it (instances still alive keep their classes).
        A kept copy that another Fmu of this process still uses keeps them; a second call does
        nothing."""
        if self._released:
            return
        self._released = True
        if self.shared:
            _SHARED_USERS[self.unzip_dir] -= 1
            if _SHARED_USERS[self.unzip_dir] > 0:
                return
            del _SHARED_USERS[self.unzip_dir]
        if self.owns_dir or self.shared:
            forget_folder(self.resources)
            EXTRACTED.discard(os.path.abspath(self.unzip_dir))
        if self.owns_dir:
            shutil.rmtree(self.unzip_dir, ignore_errors=True)


def needed_here(member: str) -> bool:
    """An FMU's member an instance on this host may read: all but other platforms' binaries
    and the documentation (a third of our FMUs' bytes, left in the archive)."""
    parts = member.split("/")
    if parts[0] == "documentation":
        return False
    return not (parts[0] == "binaries" and len(parts) > 2 and parts[1] != fmpy_platform)


def forget_folder(resources: str) -> None:
    """Drop `resources` from sys.path and the modules loaded from it from sys.modules."""
    sys.path[:] = [p for p in sys.path if p != resources]
    inside = os.path.join(resources, "")
    for name, module in list(sys.modules.items()):
        where = getattr(module, "__file__", None) or ""
        if where.startswith(inside):
            del sys.modules[name]


def _keep_one_path(resources: str) -> None:
    """pythonfmu inserts the FMU's resources folder into sys.path at each fmi2Instantiate; one
    entry is all the imports need (a long sweep worker would otherwise gain one per run)."""
    while sys.path.count(resources) > 1:
        sys.path.remove(resources)


class FmuSlave:
    """One instance of an FMU, driven through fmpy with value references resolved once."""

    def __init__(self, fmu: Fmu, name: str, logging: bool = True):
        self.fmu = fmu
        self.name = _unique_name(name)
        self.messages: list[LogMessage] = []
        _SINKS[self.name] = self.messages
        md = fmu.md
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=fmu.unzip_dir,
                               modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.name)
        self.instantiated = False
        try:
            self.slave.instantiate(callbacks=_shared_callbacks(), loggingOn=logging)
        except Exception as exc:
            _SINKS.pop(self.name, None)
            raise FmuCallError(self.name, "fmi2Instantiate", 3, self.messages) from exc
        finally:
            _keep_one_path(fmu.resources)
        self.instantiated = True
        self._do_step = self._raw("fmi2DoStep")

    def errors(self) -> list[LogMessage]:
        return [m for m in self.messages if m.status >= 2]

    # --- value references ------------------------------------------------------------------
    def refs(self, names) -> list[int]:
        """Value references of `names` (resolve once, reuse every step)."""
        try:
            return [self.fmu.variables[n].valueReference for n in names]
        except KeyError as exc:
            raise KeyError("%s has no variable %s" % (self.name, exc)) from None

    def type_of(self, name: str) -> str:
        return self.fmu.variables[name].type

    # --- lifecycle ------------------------------------------------------------------------
    def _call(self, function, *args):
        try:
            return getattr(self.slave, function)(*args)
        except FMICallException as exc:
            raise FmuCallError(self.name, exc.function, exc.status, self.messages) from None

    def initialize(self, parameters: dict | None = None, t0: float = 0.0) -> None:
        """setupExperiment, enterInitializationMode, set parameters, exitInitializationMode."""
        self.enter_initialization(parameters, t0)
        self.exit_initialization()

    def enter_initialization(self, parameters: dict | None = None, t0: float = 0.0) -> None:
        """setupExperiment, enterInitializationMode and the parameters (inputs may follow)."""
        self._call("setupExperiment", None, t0)
        self._call("enterInitializationMode")
        if parameters:
            self.set_values(parameters)

    def exit_initialization(self) -> None:
        self._call("exitInitializationMode")

    def set_values(self, values: dict) -> None:
        """Set variables of any type by name (for parameters and one-off changes)."""
        by_type: dict[str, tuple[list, list]] = {}
        for name, value in values.items():
            vr, = self.refs([name])
            t = self.type_of(name)
            by_type.setdefault(t, ([], []))
            by_type[t][0].append(vr)
            by_type[t][1].append(value)
        for t, (vrs, vals) in by_type.items():
            setter = {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean", "String": "setString"}[t]
            if t == "Real":
                vals = [float(v) for v in vals]
            elif t == "Integer":
                vals = [int(v) for v in vals]
            elif t == "Boolean":
                vals = [bool(v) for v in vals]
            else:
                vals = [str(v) for v in vals]
            self._call(setter, vrs, vals)

    def get_values(self, names) -> dict:
        """Get variables of any type by name."""
        out = {}
        for n in names:
            vr, = self.refs([n])
            getter = {"Real": "getReal", "Integer": "getInteger", "Boolean": "getBoolean", "String": "getString"}[self.type_of(n)]
            out[n] = self._call(getter, [vr])[0]
        return out

    def set_real(self, vrs, values) -> None:
        self._call("setReal", vrs, values)

    def set_integer(self, vrs, values) -> None:
        self._call("setInteger", vrs, values)

    # --- the per-step hot path: value-reference and value arrays built once -----------------
    def reader(self, vtype: str, vrs):
        """A function returning the current values of `vrs` (a list), with one fmi2Get call
        into buffers allocated here once."""
        ctype, fname = {"Real": (fmi2Real, "fmi2GetReal"), "Integer": (fmi2Integer, "fmi2GetInteger"),
                        "Boolean": (fmi2Boolean, "fmi2GetBoolean")}[vtype]
        n = len(vrs)
        vr_array, out = (fmi2ValueReference * n)(*vrs), (ctype * n)()
        raw = self._bare(fname)
        if raw is None:   # an fmpy without the loaded-function table: the public call
            get = {"Real": self.get_real, "Integer": self.get_integer, "Boolean": self.get_boolean}[vtype]
            return lambda: get(vrs)
        component, as_bool, n = c_void_p(self.slave.component), vtype == "Boolean", c_size_t(n)

        def read():
            status = raw(component, vr_array, n, out)
            if status > 1:
                raise FmuCallError(self.name, fname, status, self.messages)
            return [v != 0 for v in out] if as_bool else out[:]
        return read

    def real_writer(self, vrs):
        """A function setting the Real inputs `vrs` from a list of numbers (one fmi2SetReal)."""
        return self._writer(vrs, fmi2Real, "fmi2SetReal", lambda values: self.set_real(vrs, [float(v) for v in values]))

    def integer_writer(self, vrs):
        """A function setting the Integer inputs `vrs` from a list of whole numbers (one
        fmi2SetInteger)."""
        return self._writer(vrs, fmi2Integer, "fmi2SetInteger",
                            lambda values: self.set_integer(vrs, [int(v) for v in values]))

    def _writer(self, vrs, ctype, fname, fallback):
        n = len(vrs)
        vr_array, buf = (fmi2ValueReference * n)(*vrs), (ctype * n)()
        raw = self._bare(fname)
        if raw is None:
            return fallback
        component, n = c_void_p(self.slave.component), c_size_t(n)
        as_int = ctype is fmi2Integer

        def write(values):
            buf[:] = [int(v) for v in values] if as_int else values
            status = raw(component, vr_array, n, buf)
            if status > 1:
                raise FmuCallError(self.name, fname, status, self.messages)
        return write

    def _raw(self, fname):
        functions = getattr(self.slave, "_functions", None)
        return functions.get(fname) if isinstance(functions, dict) else None

    def _bare(self, fname):
        """The FMI function `fname` without argument conversion (every argument a ctypes
        object the caller built once): 0.7 us less per call than through fmpy's argtypes."""
        raw = self._raw(fname)
        return None if raw is None else cast(raw, _BARE)

    def get_real(self, vrs) -> list[float]:
        return self._call("getReal", vrs)

    def get_integer(self, vrs) -> list[int]:
        return self._call("getInteger", vrs)

    def get_boolean(self, vrs) -> list[bool]:
        return self._call("getBoolean", vrs)

    def do_step(self, t: float, h: float) -> int:
        """One doStep; returns the FMI status (0 ok, 2 discard, 3 error, ...) without raising."""
        raw = self._do_step
        if raw is not None:
            return raw(self.slave.component, t, h, fmi2True)
        try:
            self.slave.doStep(t, h)
            return fmi2OK
        except FMICallException as exc:
            return exc.status

    def get_state(self):
        return self._call("getFMUstate")

    def set_state(self, state) -> None:
        self._call("setFMUstate", state)

    def free_state(self, state) -> None:
        self._call("freeFMUstate", state)

    def serialize(self, state) -> bytes:
        return self._call("serializeFMUstate", state)

    def deserialize(self, data: bytes):
        return self._call("deSerializeFMUstate", data)

    def reset(self) -> None:
        self._call("reset")

    def terminate(self) -> None:
        self._call("terminate")

    def free(self) -> None:
        """Terminate (if possible) and free the instance; never raises."""
        if not self.instantiated:
            return
        try:
            self.slave.terminate()
        except Exception:
            pass
        try:
            self.slave.freeInstance()
        finally:
            self.instantiated = False
            _SINKS.pop(self.name, None)


# fmpy's native logger proxy (which formats the variadic message) holds one Python logger for
# the whole process, so every instance shares one callback that dispatches by instance name.
_SINKS: dict[str, list] = {}
_CALLBACKS = []


def _log(env, instance, status, category, message):
    name = (instance or b"").decode("utf-8", "replace")
    sink = _SINKS.get(name)
    if sink is not None:
        sink.append(LogMessage(int(status), (category or b"").decode("utf-8", "replace"),
                               (message or b"").decode("utf-8", "replace")))


def _shared_callbacks():
    if not _CALLBACKS:
        from fmpy.fmi2 import calloc, free
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(_log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(cb))
        except Exception:  # pragma: no cover - fmpy without its native logging proxy
            pass
        _CALLBACKS.append(cb)
    return _CALLBACKS[0]


def _unique_name(name: str) -> str:
    if name not in _SINKS:
        return name
    k = 2
    while "%s#%d" % (name, k) in _SINKS:
        k += 1
    return "%s#%d" % (name, k)


# --- extracted FMUs, once per process ------------------------------------------------------
_EXTRACTED: dict = {}


def extracted(path: str) -> Fmu:
    """The FMU at `path`, extracted once per process while the file stays the same (path,
    size and modification time); the extracted copies are removed at exit."""
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_size, st.st_mtime_ns)
    fmu = _EXTRACTED.get(key)
    if fmu is None:
        for old in [k for k in _EXTRACTED if k[0] == key[0]]:   # a rebuilt file: drop the stale copy
            _EXTRACTED.pop(old).cleanup()
        if not _EXTRACTED:
            atexit.register(_cleanup_extracted)
        fmu = _EXTRACTED[key] = Fmu(path)
    return fmu


def _cleanup_extracted():
    while _EXTRACTED:
        _EXTRACTED.popitem()[1].cleanup()
