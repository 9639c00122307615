"""Runs of a scenario's exported SSP in other engines: ecos (C++, via ecospy) and fmpy's
simulate_ssp (libcosim is in interop.libcosim). All couple by fixed-step Jacobi; their time
series become the usual results (run table and hops rows) so `hopper compare` can set them
beside our master. Importing this module binds these engines in runs.engines.

What every foreign runner does that the engines do not: it reads every parameter bound in the
SSP back from the instances after initialization and refuses to run when one did not apply
(ecos and libcosim once silently ignored all of them), and it reads each FMU's `status`
(value reference 0: 0 ok, 2 discard, 3 error) after initialization and after every step,
stopping with the FMU's `message` at the first failure (ecos keeps stepping after fmi2Error)."""
from __future__ import annotations

import math
import os
import time
import zipfile

import numpy as np

from ..engine.master import Outcome
from ..packaging import archive
from ..runs import engines
from ..runs.hops import HopsObserver
from ..runs.results import RunResult
from ..runs.spec import RunSpec, setpoints_at
from ..runs.wiring import DEFAULT_RECORD, ORDER, terrain_profile
from .ssp import PARAMETER_SET, PROFILE_PATH, SSV_PATH, check_ssp, component_ssv_path, export_ssp


class ParametersNotApplied(RuntimeError):
    """An engine did not apply a parameter of the SSP."""


class ScheduleNotApplied(ValueError):
    """A run that changes its set points, given to an engine that runs the exported SSP (which
    carries only the initial set points)."""


def refuse_schedule(spec: RunSpec, engine: str) -> None:
    why = engines.schedule_refusal(spec, engine)
    if why:
        raise ScheduleNotApplied(why)


def bound_parameters(ssp_path: str) -> dict:
    """{component: [(variable, type, value)]} of the component-level parameter sets of an
    exported SSP (values as typed: float, int, str)."""
    from fmpy.ssp.ssd import read_ssv
    out = {}
    for comp in ORDER:
        ssv = read_ssv(ssp_path, resource=component_ssv_path(comp))
        conv = {"Real": float, "Integer": int, "Boolean": lambda v: v in ("true", "1", True), "String": str}
        out[comp] = [(p.name, p.type, conv[p.type](p.value)) for p in ssv.parameters]
    return out


def parameter_mismatches(expected: dict, read_back: dict) -> list[str]:
    """What an engine did not apply: `expected` as bound_parameters gives it, `read_back`
    {component.variable: value} as the engine reports it after initialization. Reals must agree
    to the last bit of a double printed with repr (the SSV holds repr(float))."""
    bad = []
    for comp, items in expected.items():
        for name, vtype, value in items:
            key = "%s.%s" % (comp, name)
            got = read_back.get(key)
            same = got is not None and (float(got) == float(value) if vtype in ("Real", "Integer", "Boolean")
                                        else str(got) == str(value))
            if not same:
                bad.append("%s = %r in the engine, %r in the SSP" % (key, got, value))
    return bad


def extract_profile(ssp_path: str, work_dir: str) -> None:
    """Put the SSP's terrain profile where its relative path points from the run folder (the
    engines' working directory)."""
    with zipfile.ZipFile(ssp_path) as zf:
        has_profile = PROFILE_PATH in zf.namelist()
    if has_profile:
        os.makedirs(os.path.join(work_dir, os.path.dirname(PROFILE_PATH)), exist_ok=True)
        with open(os.path.join(work_dir, PROFILE_PATH), "wb") as f:
            f.write(archive.read_member(ssp_path, PROFILE_PATH, max_bytes=2_000_000))


class _Frame:
    """What HopsObserver reads from a master, filled from one row of a time series."""

    def __init__(self):
        self.values = {c: {} for c in ORDER}
        self.external = {"controller": {}}
        self.t = 0.0
        self.step_index = 0


def results_from_series(spec: RunSpec, times, columns: dict, outcome: Outcome) -> RunResult:
    """columns: {"component.variable": array}. Rebuilds the hops rows with HopsObserver."""
    profile, _ = terrain_profile(spec)
    hops = HopsObserver(spec.name, profile, g=spec.robot_params.g)
    frame = _Frame()
    names = sorted(columns)
    data = np.column_stack([np.asarray(times)] + [np.asarray(columns[n], dtype=float) for n in names])
    for k, row in enumerate(data):
        frame.t, frame.step_index = row[0], k
        for n, v in zip(names, row[1:]):
            comp, var = n.split(".", 1)
            frame.values[comp][var] = v
        frame.external["controller"] = setpoints_at(spec, int(frame.values["controller"].get("hop", 0)), row[0],
                                                    frame.values["robot"].get("x", -math.inf))
        if k == 0:
            hops.start(frame)
        else:
            hops.after_step(frame)
    return RunResult(spec.name, outcome, ["time"] + names, data, _until_max_hops(hops.rows, spec.max_hops))


def _until_max_hops(rows, max_hops):
    return [r for r in rows if not max_hops or r["hop"] <= max_hops]


def ecos_read(sim, comp: str, name: str, vtype: str):
    """One variable of an ecos instance."""
    ident = "%s::%s" % (comp, name)
    return {"Real": sim.get_real, "Integer": sim.get_integer, "Boolean": sim.get_bool,
            "String": sim.get_string}[vtype](ident)


def _ecos_failure(sim, t: float, steps: int, statuses: dict, wall: float) -> Outcome | None:
    """The outcome of the first FMU whose status is not ok, or None."""
    bad = next((c for c in ORDER if statuses[c] != 0), None)
    if bad is None:
        return None
    message = sim.get_string("%s::message" % bad)
    fallen = bad == "robot" and sim.get_bool("robot::fallen")
    return Outcome("fall" if fallen else "fmu_error", t, steps, who=bad, status=statuses[bad],
                   message=message or "status %d" % statuses[bad], wall=wall)


def run_ecos(spec: RunSpec, work_dir: str, fmu_dir=None, ssp_path: str | None = None, progress=False,
             plan=None, report: dict | None = None) -> RunResult:
    """Run the exported system in ecos (ecospy) and read its CSV back. `report`, if given,
    receives the parameters read back ({component.variable: value})."""
    from ecospy import EcosSimulation
    refuse_schedule(spec, "ecos")
    ssp_path = ssp_path or export_ssp(spec, os.path.join(work_dir, "%s.ssp" % spec.name), fmu_dir)
    check_ssp(ssp_path)
    expected = bound_parameters(ssp_path)
    extract_profile(ssp_path, work_dir)
    wanted = [(c, v, t) for c in ORDER for v, t in DEFAULT_RECORD[c].items()]
    n = int(round(spec.t_end / spec.step))
    t0 = time.perf_counter()
    cwd = os.getcwd()
    os.chdir(work_dir)   # relative resources (the terrain profile) resolve against the run folder
    outcome = None
    rows = []
    try:
        with EcosSimulation(ssp_path=ssp_path, step_size=spec.step) as sim:
            # every value read through ecospy at full precision (ecos' CSV writer prints 6 decimals)
            getters = [({"Real": sim.get_real, "Integer": sim.get_integer, "Boolean": sim.get_bool}[t],
                        "%s::%s" % (c, v)) for c, v, t in wanted]
            status_ids = ["%s::status" % c for c in ORDER]
            sim.init(parameter_set=PARAMETER_SET)
            statuses = {c: sim.get_integer(i) for c, i in zip(ORDER, status_ids)}
            outcome = _ecos_failure(sim, 0.0, 0, statuses, time.perf_counter() - t0)
            if outcome is None:
                read_back = {"%s.%s" % (c, name): ecos_read(sim, c, name, vtype)
                             for c in ORDER for name, vtype, _ in expected[c]}
                if report is not None:
                    report["parameters"] = read_back
                bad = parameter_mismatches(expected, read_back)
                if bad:
                    raise ParametersNotApplied("ecos did not apply %d parameters of %s: %s"
                                               % (len(bad), ssp_path, "; ".join(bad)))
                rows.append([0.0] + [float(get(i)) for get, i in getters])
            k = 0
            while outcome is None and k < n:
                sim.step(1)
                k += 1
                statuses = {c: sim.get_integer(i) for c, i in zip(ORDER, status_ids)}
                outcome = _ecos_failure(sim, (k - 1) * spec.step, k - 1, statuses, time.perf_counter() - t0)
                if outcome is None:
                    rows.append([k * spec.step] + [float(get(i)) for get, i in getters])
            sim.terminate()
    finally:
        os.chdir(cwd)
    wall = time.perf_counter() - t0
    if outcome is None:
        outcome = Outcome("t_end", n * spec.step, n, wall=wall)
    if len(rows) < 2:
        return RunResult(spec.name, outcome, ["time"], np.zeros((0, 1)), [])
    data = np.asarray(rows)
    columns = {"%s.%s" % (c, v): data[:, 1 + i] for i, (c, v, _) in enumerate(wanted)}
    return results_from_series(spec, data[:, 0], columns, outcome)


def fmpy_read_back(ssp_path: str, parameter_set, t_end: float) -> dict:
    """The bound parameters as fmpy's simulate_ssp applies them: each component instantiated
    and initialized by fmpy.ssp.simulation.instantiate_fmu with `parameter_set`, read, freed."""
    import shutil

    from fmpy import extract
    from fmpy.ssp.simulation import add_path, find_components, free_fmu, instantiate_fmu
    from fmpy.ssp.ssd import read_ssd
    ssd = read_ssd(ssp_path)
    add_path(ssd.system)
    unzipdir = extract(ssp_path)
    out = {}
    try:
        for comp in find_components(ssd.system):
            instantiate_fmu(comp, unzipdir, 0.0, t_end, parameter_set)
            try:
                for name, v in comp.variables.items():
                    if v.causality == "parameter" or name in ("h_des", "vx_des"):
                        getter = {"Real": comp.fmu.getReal, "Integer": comp.fmu.getInteger,
                                  "Boolean": comp.fmu.getBoolean, "String": comp.fmu.getString}[v.type]
                        value = getter([v.valueReference])[0]
                        out["%s.%s" % (comp.name, name)] = value.decode() if isinstance(value, bytes) else value
            finally:
                free_fmu(comp)
    finally:
        shutil.rmtree(unzipdir, ignore_errors=True)
    return out


def run_fmpy_ssp(spec: RunSpec, work_dir: str, fmu_dir=None, ssp_path: str | None = None, progress=False,
                 plan=None, report: dict | None = None) -> RunResult:
    """Run the exported system with fmpy.ssp.simulation.simulate_ssp. fmpy applies the
    system's parameter set given to it but cannot set String parameters: an SSP that binds one
    (a terrain profile) is refused, since fmpy would run it on uniform ground. fmpy checks every
    FMI call itself and raises at the first error; that becomes an fmu_error outcome."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv
    refuse_schedule(spec, "fmpy-ssp")
    ssp_path = ssp_path or export_ssp(spec, os.path.join(work_dir, "%s.ssp" % spec.name), fmu_dir)
    check_ssp(ssp_path)   # fmpy unpacks the SSP and its FMUs itself
    params = read_ssv(ssp_path, resource=SSV_PATH)
    strings = [p.name for p in params.parameters if p.type == "String"]
    if strings:
        raise ParametersNotApplied("fmpy's simulate_ssp cannot set String parameters; %s would not apply (%s): "
                                   "run this SSP with ecos or libcosim" % (", ".join(strings), ssp_path))
    expected = bound_parameters(ssp_path)
    read_back = fmpy_read_back(ssp_path, params, spec.t_end)
    if report is not None:
        report["parameters"] = read_back
    bad = parameter_mismatches(expected, read_back)
    if bad:
        raise ParametersNotApplied("fmpy did not apply %d parameters of %s: %s" % (len(bad), ssp_path, "; ".join(bad)))
    t0 = time.perf_counter()
    try:
        res = simulate_ssp(ssp_path, stop_time=spec.t_end, step_size=spec.step, parameter_set=params)
    except Exception as exc:   # fmpy raises FMICallException at an fmi2Error; nothing was recorded
        return RunResult(spec.name, Outcome("fmu_error", 0.0, 0, message="fmpy simulate_ssp stopped: %s" % exc,
                                            wall=time.perf_counter() - t0), ["time"], np.zeros((0, 1)), [])
    wall = time.perf_counter() - t0
    # fmpy records each row before advancing time: values after the step from t belong to t + h
    times = res["time"] + spec.step
    columns = {name: res[name] for name in res.dtype.names if name != "time"}
    outcome = Outcome("t_end", float(times[-1]), len(times), wall=wall)
    return results_from_series(spec, times, columns, outcome)


engines.bind("ecos", run_ecos)
engines.bind("fmpy-ssp", run_fmpy_ssp)
