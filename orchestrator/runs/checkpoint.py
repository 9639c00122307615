"""Checkpoints of co-simulation runs: write one every N communication steps, resume in a new
process, continue bit for bit.

The format and its writer; `runs.resume` continues from it.

`hopper run SCENARIO --checkpoint-every N` keeps, for each run, `DIR/checkpoint/<run>.json`
(written after initialization and then after every N-th communication step, each time
replaced atomically: a temporary file in the same folder, then os.replace). `hopper resume DIR`
continues every unfinished run from its file to its end and writes the outputs an uninterrupted
run writes (DIR/<run>.csv, DIR/hops.csv, outcome files and plots), byte for byte the same.

One file holds, as JSON (format "hopper-checkpoint", version 2):
  run, runs, scenario   this run's name, every run of the scenario in order (hops.csv holds them
                        in that order), the scenario's name;
  every                 the checkpoint interval, communication steps;
  spec                  the run as a scenario table (scenario.run_spec_data), read back through
                        the scenario checks;
  master                Master.snapshot(): t (s, the float itself, never recomputed from a step
                        count), step_index, algorithm, latest outputs, set points, algorithm_state;
  observers             [{type, data}] of the observers that keep data (Recorder, HopsObserver);
  fmu_states            {slave: FMU state}, null once the run has finished;
  finished              null while the run can go on; at a final outcome (t_end, stop, fall,
                        fmu_error) the outcome, with the observers' data up to the end. An
                        interrupted run (Ctrl-C) or one stopped by an exception stays unfinished
                        and resumes from its last checkpoint;
  sha256                the last member: the SHA-256 of the file's bytes without it. An edited
                        or damaged file (a changed number in an FMU state, a flipped bit) is
                        refused, saying so; numbers are finite (NaN and infinities refused,
                        naming the field).

Untrusted input: a checkpoint file is data, never code. It is parsed with json (no pickle,
no eval, nothing imported or called by name), and every field is checked, with an error that
names the field and its value, before it reaches the master, an observer or an FMU.
FMU states: pythonfmu 0.7 serializes a slave's state with json.dumps of a dict of its
variables plus the slave's own plain-data memory (terrain craters, robot integrator state,
controller estimator), and deserializes with json.loads, so the bytes are already plain data;
the checkpoint stores them decoded, as JSON objects, so they can be checked. They are checked
against the state of the freshly initialized instance they are about to be loaded into (same
keys at every level, numbers, integers, booleans and strings where that state has them), then
encoded again and handed to fmi2DeSerializeFMUstate. This matters beyond code: pythonfmu turns a
Python exception inside a slave's state loader into fmi2Fatal (the instance is lost), some
loaders take unknown keys as attributes, and in a probe bytes that json could not parse left
the controller instance crashing the process (segfault); so no byte of the file goes to an FMU
unchecked.

Cost: each checkpoint rewrites the recorded samples so far (keep `decimation` large or N large
for long runs).
"""
from __future__ import annotations

import glob
import hashlib
import json
import math
import os
import re
import sys

from .. import files
from ..engine import plaindata as pd
from ..engine.fmu import FmuCallError
from ..engine.master import Outcome
from ..engine.observers import Recorder
from .hops import HopsObserver
from .spec import COMPONENTS as SLAVES
from .spec import ScenarioError, run_spec_data, run_spec_from_data

FORMAT = "hopper-checkpoint"
VERSION = 2
"""2: with the checksum (sha256, the last member)."""
FOLDER = "checkpoint"
MAX_BYTES = 1 << 30
"""Larger files are refused before they are read (1 GiB)."""
FINAL = ("t_end", "stop", "fall", "fmu_error")
"""Outcomes that end a run for good: resuming would only repeat them."""
FIELDS = ("format", "version", "run", "runs", "scenario", "every", "spec", "master", "observers", "fmu_states",
          "finished")
OUTCOME_FIELDS = ("reason", "t", "steps", "who", "status", "message", "wall", "t_start")


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed; the message names the file and the field."""


def folder(out_dir: str) -> str:
    return os.path.join(out_dir, FOLDER)


def path_for(out_dir: str, run: str) -> str:
    return os.path.join(folder(out_dir), "%s.json" % run)


def clear(out_dir: str) -> None:
    """Remove the checkpoints of an earlier run in out_dir (a new run makes them stale), and
    the temporary files of writes that were cut short."""
    for path in glob.glob(os.path.join(folder(out_dir), "*.json")) + stale_temporaries(out_dir):
        os.remove(path)


def stale_temporaries(out_dir: str) -> list[str]:
    """Temporary files of checkpoint writes cut short (the writer was killed mid-write)."""
    return files.stale_temporaries(folder(out_dir))


CHECKSUM = re.compile(rb',"sha256":"([0-9a-f]{64})"\}\s*\Z')
"""The last member of a checkpoint: the SHA-256 of the file's bytes without that member."""


def encode(data: dict) -> bytes:
    """A checkpoint's bytes: compact JSON, then its checksum as the last member, over every
    byte before it (FMU states included)."""
    body = json.dumps(data, separators=(",", ":")).encode("utf-8")
    return body[:-1] + b',"sha256":"' + hashlib.sha256(body).hexdigest().encode() + b'"}'


def write_atomic(path: str, data: dict) -> None:
    """Write a checkpoint to path atomically (orchestrator.files): a reader (or a crash) sees
    the old file or the new one, never half of one."""
    files.make_folder(os.path.dirname(path) or ".")
    files.write_bytes(path, encode(data))


# --- reading -----------------------------------------------------------------------------------
def load(path: str) -> dict:
    """Read and check a checkpoint file (everything but the FMU states' inner shape, which is
    checked against the live FMU instances on resume); raise CheckpointError naming the field."""
    try:
        size = os.path.getsize(path)
        if size > MAX_BYTES:
            raise CheckpointError("checkpoint %s: %d bytes, more than the %d accepted" % (path, size, MAX_BYTES))
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as exc:
        raise CheckpointError("checkpoint %s: cannot read: %s" % (path, exc)) from None
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise CheckpointError("checkpoint %s: not UTF-8 text: %s" % (path, exc)) from None
    except (ValueError, RecursionError) as exc:
        raise CheckpointError("checkpoint %s: not valid JSON (truncated or damaged?): %s" % (path, exc)) from None
    try:
        verify(raw, data)
        data.pop("sha256")
        pd.table(data, "checkpoint")
        where = non_finite_value(data)
        if where:
            raise pd.DataError("%s = %r: not a finite number (FMU variables and the master's values are finite)"
                               % where)
        check(data)
    except (pd.DataError, ScenarioError) as exc:
        raise CheckpointError("checkpoint %s: %s" % (path, exc)) from None
    return data


def verify(raw: bytes, data) -> None:
    """The checksum of a checkpoint's bytes (raises DataError saying what failed)."""
    if not isinstance(data, dict) or "sha256" not in data:
        raise pd.DataError("no checksum (field sha256): not written by this hopper, or cut short")
    match = CHECKSUM.search(raw)
    if match is None or match.group(1).decode() != data["sha256"]:
        raise pd.DataError("sha256: the checksum must be the file's last field, as hopper writes it")
    body = raw[:match.start()] + b"}"
    actual = hashlib.sha256(body).hexdigest()
    if actual != data["sha256"]:
        raise pd.DataError("checksum mismatch: the file was changed after it was written (edited or damaged; "
                           "sha256 of its contents %s..., recorded %s...)" % (actual[:12], data["sha256"][:12]))


def non_finite_value(data: dict):
    """(field, value) of the first NaN or infinity where none can be, or None: in the master's
    state and among the FMU variables of the saved FMU states (the FMUs refuse non-finite
    inputs and never output one). NaN ("not yet") and infinity (an open-ended terrain segment)
    are sentinels of the slaves' private memory (keys starting with "_") and of the observers,
    which the checksum protects."""
    where = non_finite(data.get("master"), "master")
    states = data.get("fmu_states")
    for name, state in (states.items() if isinstance(states, dict) else ()):
        if where is None and isinstance(state, dict):
            where = non_finite({k: v for k, v in state.items() if not str(k).startswith("_")},
                               "fmu_states.%s" % name)
    return where


def non_finite(node, where: str):
    """(path, value) of the first NaN or infinity in parsed JSON, or None."""
    stack = [(where, node)]
    while stack:
        name, v = stack.pop()
        if isinstance(v, float) and not math.isfinite(v):
            return name, v
        if isinstance(v, dict):
            stack.extend(reversed([("%s.%s" % (name, k), x) for k, x in v.items()]))
        elif isinstance(v, list):
            stack.extend(reversed([("%s[%d]" % (name, i), x) for i, x in enumerate(v)]))
    return None


def check(data) -> None:
    """The checks of `load` on parsed data (raises DataError or ScenarioError)."""
    pd.table(data, "checkpoint")
    if data.get("format") != FORMAT:
        raise pd.DataError("format = %r: not a hopper checkpoint (expected %r)" % (data.get("format"), FORMAT))
    if data.get("version") != VERSION:
        raise pd.DataError("version = %r: this hopper reads version %d" % (data.get("version"), VERSION))
    pd.table(data, "checkpoint", keys=FIELDS)
    run = pd.string(data["run"], "run")
    runs = [pd.string(r, "runs[%d]" % i) for i, r in enumerate(pd.array(data["runs"], "runs"))]
    if run not in runs:
        raise pd.DataError("run = %r is not among runs = %r" % (run, runs))
    pd.string(data["scenario"], "scenario")
    pd.integer(data["every"], "every", minimum=1)
    spec = run_spec_from_data(data["spec"], "spec")
    if spec.name != run:
        raise pd.DataError("spec.name = %r: the checkpoint is of run %r" % (spec.name, run))
    if spec.engine != "cosim":
        raise pd.DataError("spec.run.engine = %r: only co-simulation runs resume" % spec.engine)
    _check_master(data["master"], spec)
    for i, ob in enumerate(pd.array(data["observers"], "observers")):
        pd.table(ob, "observers[%d]" % i, keys=("type", "data"))
        pd.string(ob["type"], "observers[%d].type" % i)
        pd.table(ob["data"], "observers[%d].data" % i)
    saved_observers(data)
    finished = data["finished"]
    if finished is None:
        states = pd.table(data["fmu_states"], "fmu_states", keys=SLAVES)
        for name in SLAVES:
            pd.table(states[name], "fmu_states.%s" % name)
    else:
        outcome_of(finished)
        if data["fmu_states"] is not None:
            raise pd.DataError("fmu_states: must be null in a finished checkpoint")


def _check_master(m, spec) -> None:
    pd.table(m, "master", keys=("t", "step_index", "tick", "last_step", "algorithm", "values", "external",
                                "algorithm_state"))
    pd.number(m["t"], "master.t", finite=True)
    pd.real(m["t"], "master.t")
    pd.integer(m["step_index"], "master.step_index", minimum=0)
    pd.integer(m["tick"], "master.tick", minimum=m["step_index"])
    pd.number(m["last_step"], "master.last_step", finite=True)
    if m["algorithm"] != spec.algorithm:
        raise pd.DataError("master.algorithm = %r: the run uses %r" % (m["algorithm"], spec.algorithm))
    values = pd.table(m["values"], "master.values", keys=SLAVES)
    for name in SLAVES:
        for var, v in pd.table(values[name], "master.values.%s" % name).items():
            if not (pd.is_number(v) or isinstance(v, bool)):
                raise pd.DataError("master.values.%s.%s = %r: must be a number or a boolean" % (name, var, v))
    for name, inputs in pd.table(m["external"], "master.external").items():
        for var, v in pd.table(inputs, "master.external.%s" % name).items():
            pd.real(v, "master.external.%s.%s" % (name, var))
    state = pd.table(m["algorithm_state"], "master.algorithm_state")
    if "policy" in state:
        w = "master.algorithm_state.policy"
        policy = pd.table(state["policy"], w)
        # forces and contact_start: what the policy keeps inside a contact under coupling "law";
        # y_switch: the touchdown height its last flight step aimed above; missed_handovers and
        # given: its count of steps with more turns than hand-overs, and the last step's
        # hand-overs; stance_before: the controller was in stance at the last step inside a
        # contact (checkpoints written before them have none of these)
        pd.table({k: v for k, v in policy.items()
                  if k not in ("forces", "contact_start", "y_switch", "missed_handovers", "given", "stance_before")},
                 w, keys=("late_contacts", "long_flight_step"))
        pd.integer(policy["late_contacts"], w + ".late_contacts", minimum=0)
        pd.boolean(policy["long_flight_step"], w + ".long_flight_step")
        for i, sample in enumerate(pd.array(policy.get("forces", []), w + ".forces")):
            for j, v in enumerate(pd.array(sample, "%s.forces[%d]" % (w, i), length=2)):
                pd.number(v, "%s.forces[%d][%d]" % (w, i, j), finite=True)
        if policy.get("contact_start") is not None:
            pd.integer(policy["contact_start"], w + ".contact_start", minimum=0)
        if policy.get("y_switch") is not None:
            pd.number(policy["y_switch"], w + ".y_switch", finite=True)
        for key in ("missed_handovers", "given"):
            if policy.get(key) is not None:
                pd.integer(policy[key], w + "." + key, minimum=0)
        if "stance_before" in policy:
            pd.boolean(policy["stance_before"], w + ".stance_before")
    if "extrapolation" in state:
        w = "master.algorithm_state.extrapolation"
        ex = pd.table(state["extrapolation"], w, keys=("previous", "stamp", "step_start", "step_end"))
        pd.number(ex["step_start"], w + ".step_start")
        pd.number(ex["step_end"], w + ".step_end")
        previous = pd.table(ex["previous"], w + ".previous", keys=SLAVES)
        stamp = pd.table(ex["stamp"], w + ".stamp", keys=SLAVES)
        for name in SLAVES:
            for var, v in pd.table(previous[name], "%s.previous.%s" % (w, name)).items():
                pd.number(v, "%s.previous.%s.%s" % (w, name, var))
            for i, v in enumerate(pd.array(stamp[name], "%s.stamp.%s" % (w, name), 2)):
                pd.number(v, "%s.stamp.%s[%d]" % (w, name, i))


def outcome_of(d) -> Outcome:
    pd.table(d, "finished", keys=OUTCOME_FIELDS)
    reason = pd.string(d["reason"], "finished.reason")
    if reason not in FINAL:
        raise pd.DataError("finished.reason = %r: must be one of %s" % (reason, ", ".join(FINAL)))
    who = d["who"] if d["who"] is None else pd.string(d["who"], "finished.who")
    status = d["status"] if d["status"] is None else pd.integer(d["status"], "finished.status")
    return Outcome(reason, pd.number(d["t"], "finished.t"), pd.integer(d["steps"], "finished.steps", minimum=0),
                   who=who, status=status, message=pd.string(d["message"], "finished.message"),
                   wall=pd.number(d["wall"], "finished.wall"), t_start=pd.number(d["t_start"], "finished.t_start"))


# --- writing and resuming: the hook of cosim.run_cosim ------------------------------------------
class Plan:
    """What run_cosim does about checkpoints: write one to `path` after initialization and every
    `every` communication steps (0: never), and/or resume from the checkpoint file `resume`.
    `scenario` and `runs` (the scenario's run names, in order) go into the file for resume."""

    def __init__(self, path: str, every: int = 0, scenario: str = "", runs=(), resume: str | None = None):
        if isinstance(every, bool) or not isinstance(every, int) or every < 0:
            raise ValueError("checkpoint every = %r: must be an integer >= 0 (communication steps)" % (every,))
        self.path, self.every, self.scenario, self.runs, self.resume = path, every, scenario, list(runs), resume

    def attach(self, master, observers: list, spec):
        """Called by run_cosim before the run: add the writer to `observers` (last, so it sees
        this step's data) and, when resuming, load the observers' data and return the `start`
        of Master.run (None otherwise)."""
        data = load(self.resume) if self.resume else None
        keepers = [ob for ob in observers if hasattr(ob, "to_data")]
        if data is not None:
            if data["finished"] is not None:
                raise CheckpointError("checkpoint %s: run %r has finished (%s)" % (
                    self.resume, data["run"], data["finished"]["reason"]))
            if run_spec_from_data(data["spec"]) != spec:
                raise CheckpointError("checkpoint %s: spec differs from the run it is loaded into" % self.resume)
            self.every, self.scenario, self.runs = data["every"], data["scenario"], data["runs"]
            _load_observers(data["observers"], keepers, self.resume)
        if self.every:
            header = {"format": FORMAT, "version": VERSION, "run": spec.name, "runs": self.runs or [spec.name],
                      "scenario": self.scenario, "every": self.every, "spec": run_spec_data(spec)}
            observers.append(CheckpointWriter(self.path, self.every, header, keepers))
        if data is None:
            return None
        return lambda m: restore(m, data, self.resume)


def _load_observers(saved, keepers, path) -> None:
    if [ob["type"] for ob in saved] != [type(k).__name__ for k in keepers]:
        raise CheckpointError("checkpoint %s: observers are %s, this run has %s" % (
            path, [ob["type"] for ob in saved], [type(k).__name__ for k in keepers]))
    for i, (ob, keeper) in enumerate(zip(saved, keepers)):
        try:
            keeper.load_data(ob["data"], "observers[%d].data" % i)
        except pd.DataError as exc:
            raise CheckpointError("checkpoint %s: %s" % (path, exc)) from None


def restore(master, data: dict, path: str = "checkpoint") -> None:
    """The `start` of Master.run on resume: check the saved master state against this master's
    ports and the saved FMU states against the states of the freshly initialized slaves, then
    load both. Raises CheckpointError naming the field (the master reports it as the outcome)."""
    saved = data["master"]
    try:
        policy = saved["algorithm_state"].get("policy")
        if (policy is not None) != hasattr(master._policy, "to_data"):
            raise pd.DataError("master.algorithm_state.policy: %s, but this run's step policy is %s" % (
                "present" if policy is not None else "missing", type(master._policy).__name__))
        if ("extrapolation" in saved["algorithm_state"]) != bool(master.extrapolate):
            raise pd.DataError("master.algorithm_state.extrapolation: does not match the run's coupling")
        for name in master.order:
            port = master.ports[name]
            want = {var: vtype for ports in (port.out, port.cold) for vtype, (names, _) in ports.items()
                    for var in names}
            vals = pd.table(saved["values"][name], "master.values.%s" % name, keys=want)
            for var, vtype in want.items():
                pd.of_type(vals[var], vtype, "master.values.%s.%s" % (name, var))
        pd.table(saved["external"], "master.external", keys=master.external)
        for name, inputs in master.external.items():
            pd.table(saved["external"][name], "master.external.%s" % name, keys=inputs)
        fresh = master.slave_states()
        for name in master.order:
            pd.same_shape(data["fmu_states"][name], json.loads(fresh[name].decode("utf-8")), "fmu_states.%s" % name,
                          depth=8)
    except pd.DataError as exc:
        raise CheckpointError("checkpoint %s: %s" % (path, exc)) from None
    blobs = {name: json.dumps(data["fmu_states"][name]).encode("utf-8") for name in master.order}
    try:
        master.restore_slave_states(blobs)
    except FmuCallError as exc:
        raise CheckpointError("checkpoint %s: fmu_states.%s: the FMU refused the state: %s" % (
            path, exc.fmu, exc)) from None
    master.restore(saved)


class CheckpointWriter:
    """Observer: writes the run's checkpoint after initialization, after every `every`-th step,
    and at a final outcome (then with the observers' data to the end, without FMU states).
    A checkpoint that cannot be written stops the run like any exception (the run still writes
    what it had); at the end, a failure to mark it finished is only reported."""

    def __init__(self, path: str, every: int, header: dict, keepers):
        self.path, self.every, self.header, self.keepers = path, every, header, list(keepers)

    def _data(self, master, states: bool, finished=None) -> dict:
        data = dict(self.header)
        data["master"] = master.snapshot()
        data["observers"] = [{"type": type(k).__name__, "data": k.to_data()} for k in self.keepers]
        data["fmu_states"] = {name: json.loads(blob.decode("utf-8")) for name, blob in master.slave_states().items()} \
            if states else None
        data["finished"] = finished
        return data

    def write(self, master) -> None:
        write_atomic(self.path, self._data(master, states=True))

    def start(self, master):
        self.write(master)

    def after_step(self, master):
        if master.step_index % self.every == 0:
            self.write(master)

    def finish(self, master, outcome):
        if outcome.reason not in FINAL:
            return   # interrupted or broken: the last checkpoint stays, to resume from
        finished = {k: getattr(outcome, k) for k in OUTCOME_FIELDS}
        try:
            write_atomic(self.path, self._data(master, states=False, finished=finished))
        except OSError as exc:
            print("warning: checkpoint %s: cannot mark the run finished: %s" % (self.path, exc), file=sys.stderr)


# --- the observers a checkpoint carries ---------------------------------------------------------
def saved_observers(data: dict):
    """The Recorder and HopsObserver of a checkpoint, rebuilt from its data (validated)."""
    saved = {ob["type"]: ob["data"] for ob in data["observers"]}
    if [ob["type"] for ob in data["observers"]] != ["Recorder", "HopsObserver"]:
        raise pd.DataError("observers: %s, expected Recorder and HopsObserver" % [ob["type"] for ob in data["observers"]])
    rec = saved["Recorder"]
    columns = pd.array(rec.get("columns"), "observers[0].data.columns")
    for i, c in enumerate(columns):
        if not (isinstance(c, str) and c.count(".") == 1):
            raise pd.DataError("observers[0].data.columns[%d] = %r: must be 'component.variable'" % (i, c))
    recorder = Recorder([tuple(c.split(".")) for c in columns],
                        pd.integer(rec.get("decimation"), "observers[0].data.decimation", 1))
    recorder.load_data(rec, "observers[0].data")
    hops = HopsObserver(data["run"], None)
    hops.load_data(saved["HopsObserver"], "observers[1].data")
    return recorder, hops


def describe(out_dir: str) -> str:
    """One line per checkpoint in out_dir: run, step, t, finished or not."""
    lines = []
    for path in sorted(glob.glob(os.path.join(folder(out_dir), "*.json"))):
        data = load(path)
        m = data["master"]
        state = "finished (%s)" % data["finished"]["reason"] if data["finished"] else "to resume"
        lines.append("%-10s step %8d  t = %9.4f s  %s" % (data["run"], m["step_index"], m["t"], state))
    return "\n".join(lines)
