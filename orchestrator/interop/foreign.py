"""Runs of a scenario's exported SSP in other engines: ecos (C++, via ecospy) and fmpy's
simulate_ssp. Both couple by fixed-step Jacobi; their time series become the usual results (run
table and hops rows) so `hopper compare` can set them beside our master. Importing this module
binds these engines in runs.engines."""
from __future__ import annotations

import csv
import math
import os
import time
import zipfile

import numpy as np

from ..engine.master import Outcome
from ..runs import engines
from ..runs.hops import HopsObserver
from ..runs.results import RunResult
from ..runs.spec import RunSpec, setpoints_at
from ..runs.wiring import DEFAULT_RECORD, ORDER, terrain_profile
from ..packaging import archive
from .ssp import PROFILE_PATH, SSV_PATH, check_ssp, export_ssp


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


def run_ecos(spec: RunSpec, work_dir: str, fmu_dir=None, ssp_path: str | None = None, progress=False,
             plan=None) -> RunResult:
    """Run the exported system in ecos (ecospy) and read its CSV back."""
    from ecospy import EcosSimulation
    ssp_path = ssp_path or export_ssp(spec, os.path.join(work_dir, "%s.ssp" % spec.name), fmu_dir)
    check_ssp(ssp_path)
    csv_path = os.path.join(work_dir, "%s.ecos.csv" % spec.name)
    with zipfile.ZipFile(ssp_path) as zf:   # the profile, where the relative path points
        has_profile = PROFILE_PATH in zf.namelist()
    if has_profile:
        os.makedirs(os.path.join(work_dir, os.path.dirname(PROFILE_PATH)), exist_ok=True)
        with open(os.path.join(work_dir, PROFILE_PATH), "wb") as f:
            f.write(archive.read_member(ssp_path, PROFILE_PATH, max_bytes=2_000_000))
    wanted = [(c, v) for c in ORDER for v in DEFAULT_RECORD[c]]
    t0 = time.perf_counter()
    cwd = os.getcwd()
    os.chdir(work_dir)   # relative resources (the terrain profile) resolve against the run folder
    try:
        with EcosSimulation(ssp_path=ssp_path, step_size=spec.step) as sim:
            sim.add_csv_writer(csv_path, identifiers=["%s::%s" % cv for cv in wanted])
            sim.init(parameter_set="scenario")
            sim.step_until(spec.t_end)
            sim.terminate()
    finally:
        os.chdir(cwd)
    wall = time.perf_counter() - t0
    times, columns = _read_ecos_csv(csv_path)
    outcome = Outcome("t_end", float(times[-1]), len(times), wall=wall)
    return results_from_series(spec, times, columns, outcome)


def _read_ecos_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header = [h.strip() for h in rows[0]]
    data = np.array([[float(v) for v in r] for r in rows[1:] if r])
    times = data[:, header.index("time")]
    columns = {}
    for k, h in enumerate(header):
        if "::" in h:
            comp, rest = h.split("::", 1)
            columns["%s.%s" % (comp, rest.split("[")[0])] = data[:, k]
    return times, columns


def run_fmpy_ssp(spec: RunSpec, work_dir: str, fmu_dir=None, ssp_path: str | None = None, progress=False,
                 plan=None) -> RunResult:
    """Run the exported system with fmpy.ssp.simulation.simulate_ssp (String parameters dropped)."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv
    ssp_path = ssp_path or export_ssp(spec, os.path.join(work_dir, "%s.ssp" % spec.name), fmu_dir)
    check_ssp(ssp_path)   # fmpy unpacks the SSP and its FMUs itself
    params = read_ssv(ssp_path, resource=SSV_PATH)
    params.parameters = [p for p in params.parameters if p.type != "String"]
    t0 = time.perf_counter()
    res = simulate_ssp(ssp_path, stop_time=spec.t_end, step_size=spec.step, parameter_set=params)
    wall = time.perf_counter() - t0
    # fmpy records each row before advancing time: values after the step from t belong to t + h
    times = res["time"] + spec.step
    columns = {name: res[name] for name in res.dtype.names if name != "time"}
    outcome = Outcome("t_end", float(times[-1]), len(times), wall=wall)
    return results_from_series(spec, times, columns, outcome)


engines.bind("ecos", run_ecos)
engines.bind("fmpy-ssp", run_fmpy_ssp)
