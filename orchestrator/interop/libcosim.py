"""The exported SSP run by libcosim (the Open Simulation Platform's C++ engine, through
libcosimpy), fixed-step Jacobi like ecos and fmpy's simulate_ssp.

libcosim loads the three FMUs into this process (their Python code runs in this interpreter)
and reads the component-level parameter bindings of the SSP. It ends the process with
std::terminate when an FMU returns fmi2Error (libcosim 0.0.6: a cosim::error thrown in its
worker thread), so `run_libcosim` runs it in a child process (`python -m
orchestrator.interop.libcosim`), which steps one communication step at a time, reads every
FMU's `status` after each step (libcosim initializes the instances in its first step), reads
every bound parameter back after the first, records the usual variables, and writes them to an
.npz file; the parent turns a dead child into an fmu_error outcome with the FMU's message from
libcosim's log.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time

import numpy as np

from ..engine.master import Outcome
from ..runs import engines
from ..runs.results import RunResult
from ..runs.spec import RunSpec
from ..runs.wiring import DEFAULT_RECORD, ORDER
from . import foreign
from .ssp import check_ssp, export_ssp

NS_PER_S = 1_000_000_000


def libcosim_missing() -> str | None:
    """Why libcosim cannot run here (None when it can)."""
    import importlib.util
    if importlib.util.find_spec("libcosimpy") is None:
        return "libcosimpy is not installed (pip install -e '.[test]')"
    return None


def run_libcosim(spec: RunSpec, work_dir: str, fmu_dir=None, ssp_path: str | None = None, progress=False,
                 plan=None, report: dict | None = None) -> RunResult:
    """Run the exported system in libcosim (in a child process) and read its series back.
    `report`, if given, receives the parameters read back ({component.variable: value}) and
    the child's wall time."""
    foreign.refuse_schedule(spec, "libcosim")
    ssp_path = ssp_path or export_ssp(spec, os.path.join(work_dir, "%s.ssp" % spec.name), fmu_dir)
    check_ssp(ssp_path)
    foreign.extract_profile(ssp_path, work_dir)
    out = os.path.join(work_dir, "%s.libcosim.npz" % spec.name)
    if os.path.exists(out):
        os.unlink(out)
    cmd = [sys.executable, "-m", "orchestrator.interop.libcosim", os.path.abspath(ssp_path), repr(spec.step),
           repr(spec.t_end), out]
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=work_dir, env=env, capture_output=True, text=True)
    wall_process = time.perf_counter() - t0
    if not os.path.exists(out):
        who, message = _fmu_error_from_log(proc.stderr + proc.stdout)
        return RunResult(spec.name, Outcome("fmu_error", 0.0, 0, who=who, status=3, message=message,
                                            wall=wall_process), ["time"], np.zeros((0, 1)), [])
    with np.load(out, allow_pickle=False) as data:
        times = data["time"]
        columns = {k[4:]: data[k] for k in data.files if k.startswith("col:")}
        meta = json.loads(str(data["meta"]))
    if report is not None:
        report.update(parameters=meta["read_back"], wall=meta["wall"], wall_process=wall_process)
    o = meta["outcome"]
    outcome = Outcome(o["reason"], o["t"], o["steps"], who=o.get("who"), status=o.get("status"),
                      message=o.get("message", ""), wall=meta["wall"])
    if not outcome.ok and not len(times):
        return RunResult(spec.name, outcome, ["time"], np.zeros((0, 1)), [])
    return foreign.results_from_series(spec, times, columns, outcome)


def _fmu_error_from_log(text: str):
    """(who, message) from libcosim's log of a run it aborted."""
    m = re.search(r"\[FMI status=(?:error|fatal)[^\]]*\]\s*(.+)", text)
    message = m.group(1).strip() if m else ""
    if not message:
        m = re.search(r"what\(\):\s*(.+)", text)
        message = m.group(1).strip() if m else "libcosim ended without results: %s" % text.strip()[-500:]
    who = next((c for c in ORDER if message.startswith(c + " ") or message.startswith(c + ".")), None)
    return who, "libcosim stopped: %s" % message


def _child(ssp_path: str, step: float, t_end: float, out: str) -> int:
    """Run in the child process: step, check, record, write `out`."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    expected = foreign.bound_parameters(ssp_path)
    t0 = time.perf_counter()
    ex = CosimExecution.from_ssp_file(ssp_path, step_size=int(round(step * NS_PER_S)))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    index = {c: ex.slave_index_from_instance_name(c) for c in ORDER}
    refs = {c: {v.name.decode(): (v.reference, CosimVariableType(v.type)) for v in ex.slave_variables(index[c])}
            for c in ORDER}
    readers = {"Real": obs.last_real_values, "Integer": obs.last_integer_values,
               "Boolean": obs.last_boolean_values, "String": obs.last_string_values}
    record = {c: {} for c in ORDER}   # component -> type -> [(name, vr)]
    for c in ORDER:
        for name, vtype in DEFAULT_RECORD[c].items():
            record[c].setdefault(vtype, []).append((name, refs[c][name][0]))
    n = int(round(t_end / step))
    rows, times = [], []
    outcome = {"reason": "t_end", "t": 0.0, "steps": 0}
    read_back = {}
    for k in range(n):
        ex.step(1)
        statuses = {c: obs.last_integer_values(index[c], [0])[0] for c in ORDER}
        if k == 0:
            for c in ORDER:
                for name, vtype, _ in expected[c]:
                    value = readers[vtype](index[c], [refs[c][name][0]])[0]
                    read_back["%s.%s" % (c, name)] = value.decode() if isinstance(value, bytes) else value
        bad = next((c for c in ORDER if statuses[c] != 0), None)
        if bad:
            message = obs.last_string_values(index[bad], [refs[bad]["message"][0]])[0].decode()
            fallen = bad == "robot" and obs.last_boolean_values(index["robot"], [refs["robot"]["fallen"][0]])[0]
            outcome = {"reason": "fall" if fallen else "fmu_error", "t": k * step, "steps": k, "who": bad,
                       "status": statuses[bad], "message": message}
            break
        row = []
        for c in ORDER:
            for vtype, items in record[c].items():
                row += [float(v) for v in readers[vtype](index[c], [vr for _, vr in items])]
        rows.append(row)
        times.append((k + 1) * step)
    else:
        outcome = {"reason": "t_end", "t": n * step, "steps": n}
    wall = time.perf_counter() - t0
    names = ["%s.%s" % (c, name) for c in ORDER for vtype, items in record[c].items() for name, _ in items]
    data = np.asarray(rows, dtype=float).reshape(len(rows), len(names))
    meta = {"outcome": outcome, "read_back": read_back, "wall": wall}
    np.savez(out, time=np.asarray(times), meta=np.asarray(json.dumps(meta)),
             **{"col:" + name: data[:, i] for i, name in enumerate(names)})
    return 0


engines.bind("libcosim", run_libcosim)

if __name__ == "__main__":
    sys.exit(_child(sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]))
