"""The whole system as one FMI 2.0 co-simulation FMU: `hopper export-fmu SCENARIO -o hopper.fmu`.

fmu-manipulation-toolbox (2.0) builds an FMU container from a JSON description: the three
FMUs embedded, our connections (runs.wiring.connections) as links, stepped `sequential`ly in
the order robot, terrain, controller at the scenario's base step, each FMU's outputs handed on
at once: Gauss-Seidel, as our master steps by default (without the contact-adaptive step: the
container steps at one fixed step). The run's parameters (the SSP's: FMU parameters, meters,
the initial set points) are the embedded FMUs' start values; a terrain profile travels inside
the embedded terrain FMU's resources (the terrain looks a relative profile path up there). The
outputs a user plots are exposed as `component.variable`; the set points h_des, vx_des are
container inputs (starting at the run's initial values), so a host can change them; the
scenario's set-point changes themselves are not in the container (nor in the SSP).

We write the JSON ourselves: the toolbox's SSP import drops every start value and output.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from pathlib import Path

from ..packaging import build
from ..runs.spec import RunSpec
from ..runs.wiring import DEFAULT_RECORD, ORDER, connections
from .ssp import PROFILE_PATH, parameter_values

SETPOINTS = ("h_des", "vx_des")
EXTRA_OUTPUTS = {"robot": ("gamma_dot", "l_dot", "fallen"), "terrain": ("in_contact",), "controller": ()}
"""Beyond the recorded variables (runs.wiring.DEFAULT_RECORD): what a user plots as well."""


class ContainerError(RuntimeError):
    pass


def embedded_name(comp: str) -> str:
    """The file name of an embedded FMU inside the container. Not `<comp>.fmu`: the toolbox
    names the variables of its links `<stem>.<port>`, which would clash with our outputs
    `<comp>.<variable>`."""
    return "%s_fmu.fmu" % comp


def toolbox_missing() -> str | None:
    """Why fmu-manipulation-toolbox cannot build here (None when it can)."""
    import importlib.util
    if importlib.util.find_spec("fmu_manipulation_toolbox") is None:
        return "fmu-manipulation-toolbox is not installed (pip install -e '.[test]')"
    return None


def outputs() -> list[tuple[str, str]]:
    """(component, variable) of the container's outputs."""
    return [(c, v) for c in ORDER for v in list(DEFAULT_RECORD[c]) + list(EXTRA_OUTPUTS[c])]


def description(spec: RunSpec, name: str, profile_file: str | None) -> dict:
    """The toolbox's JSON description of the container for run `spec`."""
    fmu = {c: embedded_name(c) for c in ORDER}
    start = []
    for key, vtype, value in parameter_values(spec, profile_file):
        comp, var = key.split(".", 1)
        if var in SETPOINTS:
            continue   # container inputs, below
        if vtype == "Real":
            text = repr(float(value))
        elif vtype == "Integer":
            text = str(int(value))
        else:
            text = str(value)
        start.append([fmu[comp], var, text])
    setpoints = {k.split(".", 1)[1]: v for k, _, v in parameter_values(spec, None) if k.split(".", 1)[1] in SETPOINTS}
    for var in SETPOINTS:
        start.append([fmu["controller"], var, repr(float(setpoints[var]))])
    return {
        "name": name,
        "step_size": spec.step,
        "sequential": True, "mt": False, "profiling": False,
        "auto_link": False, "auto_input": False, "auto_output": False, "auto_parameter": False, "auto_local": False,
        "fmu": [fmu[c] for c in ORDER],
        "link": [[fmu[cn.src], cn.src_var, fmu[cn.dst], cn.dst_var] for cn in connections(spec.coupling)],
        "input": [[var, fmu["controller"], var] for var in SETPOINTS],
        "output": [[fmu[c], v, "%s.%s" % (c, v)] for c, v in outputs()],
        "start": start,
    }


def _with_profile(src: str, dest: str, profile: bytes) -> None:
    """A copy of the terrain FMU with the profile in its resources."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            zout.writestr(info, zin.read(info))
        info = zipfile.ZipInfo("resources/profile.toml", date_time=(1980, 1, 1, 0, 0, 0))
        info.compress_type = zipfile.ZIP_DEFLATED
        zout.writestr(info, profile)


def export_fmu(spec: RunSpec, path: str, fmu_dir=None) -> str:
    """Write the run `spec` as one co-simulation FMU at `path` (model identifier: the file's
    stem)."""
    from .ssp import export_ssp  # the profile as the SSP export writes it
    why = toolbox_missing()
    if why:
        raise ContainerError("hopper export-fmu needs fmu-manipulation-toolbox: %s" % why)
    from fmu_manipulation_toolbox.assembly import Assembly, AssemblyError
    fmu_dir = fmu_dir or build.FMU_DIR
    build.ensure_built(fmu_dir, log=lambda m: None)
    name = os.path.basename(path)
    if not name.endswith(".fmu") or not name[:-4].isidentifier():
        raise ContainerError("output %r: the file name must be <identifier>.fmu (it names the model)" % path)
    with tempfile.TemporaryDirectory(prefix="hopper_container_") as tmp:
        ssp_path = export_ssp(spec, os.path.join(tmp, "run.ssp"), fmu_dir)
        with zipfile.ZipFile(ssp_path) as zf:
            profile = zf.read(PROFILE_PATH) if PROFILE_PATH in zf.namelist() else None
        for comp in ORDER:
            src = os.path.join(fmu_dir, "%s.fmu" % comp)
            if comp == "terrain" and profile is not None:
                _with_profile(src, os.path.join(tmp, embedded_name(comp)), profile)
            else:
                shutil.copyfile(src, os.path.join(tmp, embedded_name(comp)))
        desc = description(spec, name, "profile.toml" if profile is not None else None)
        with open(os.path.join(tmp, "container.json"), "w") as f:
            json.dump(desc, f, indent=1)
        try:
            Assembly("container.json", fmu_directory=Path(tmp)).make_fmu(filename=name)
        except AssemblyError as exc:
            raise ContainerError("fmu-manipulation-toolbox could not build the container: %s" % exc) from None
        built = os.path.join(tmp, name)
        if not os.path.exists(built):
            raise ContainerError("fmu-manipulation-toolbox wrote no %s (see its log above)" % name)
        shutil.move(built, path)
    return path


def simulate_container(spec: RunSpec, fmu_path: str, report: dict | None = None):
    """Run a container FMU with fmpy's simulate_fmu at the run's step (one container step per
    communication step, every step recorded) and turn it into the usual results. `report`, if
    given, receives the start values the container applied, read back from its embedded FMUs'
    outputs is not possible (the container exposes outputs only), and fmpy's wall time."""
    import time

    import numpy as np
    from fmpy import simulate_fmu

    from ..engine.master import Outcome
    from ..runs.results import RunResult
    from .foreign import results_from_series
    t0 = time.perf_counter()
    try:
        res = simulate_fmu(fmu_path, stop_time=spec.t_end, step_size=spec.step, output_interval=spec.step,
                           output=["%s.%s" % cv for cv in outputs()])
    except Exception as exc:   # fmpy raises at an FMI error of the container
        return RunResult(spec.name, Outcome("fmu_error", 0.0, 0, message="fmpy simulate_fmu of %s stopped: %s"
                                            % (fmu_path, exc), wall=time.perf_counter() - t0),
                         ["time"], np.zeros((0, 1)), [])
    wall = time.perf_counter() - t0
    if report is not None:
        report["wall"] = wall
    columns = {n: res[n].astype(float) for n in res.dtype.names if n != "time"}
    outcome = Outcome("t_end", float(res["time"][-1]), len(res) - 1, wall=wall)
    return results_from_series(spec, res["time"], columns, outcome)
