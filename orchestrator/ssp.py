"""SSP 1.0 export of a scenario run, and runs of the exported system in other engines.

`export_ssp` writes an SSP archive: SystemStructure.ssd (the three components with their
connectors, the connections of cosim.connections, a parameter binding of resources/
parameters.ssv, the default experiment) and the FMUs under resources/. The SSV holds the run's
FMU parameters and the initial set points (controller inputs h_des, vx_des) as
`component.variable`. A terrain profile file travels as resources/profile.toml, named by the
String parameter `terrain.profile` (relative to the SSP's extraction folder, so a host that
cannot set String parameters, such as fmpy's simulate_ssp, runs with uniform ground).

`run_ecos` and `run_fmpy_ssp` execute the archive in ecos (C++, via ecospy) and in fmpy's
simulate_ssp. Both couple by fixed-step Jacobi and start every connector at zero; their time
series become the usual results (run table and hops rows) so `hopper compare` can set them
beside our master.
"""
from __future__ import annotations

import math
import os
import tempfile
import time
import zipfile
from xml.dom.minidom import parseString
from xml.etree.ElementTree import Element, SubElement, tostring

import numpy as np

from . import archive, build
from .cosim import DEFAULT_RECORD, ORDER, RunResult, connections, terrain_profile, uses_sensor_model, write_inline_profile
from .master import Outcome
from .observers import HopsObserver
from .scenario import RunSpec, setpoints_at

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
SSV_PATH = "resources/parameters.ssv"
PROFILE_PATH = "resources/profile.toml"


def _q(prefix, tag):
    return "{%s}%s" % (NS[prefix], tag)


_MD_CACHE: dict = {}


def _model_descriptions(fmu_dir):
    key = str(fmu_dir)
    if key not in _MD_CACHE:
        from fmpy import read_model_description
        _MD_CACHE[key] = {c: read_model_description(os.path.join(fmu_dir, "%s.fmu" % c)) for c in ORDER}
    return _MD_CACHE[key]


def parameter_values(spec: RunSpec, profile_path: str | None) -> list[tuple[str, str, object]]:
    """[(component.variable, type, value)] for the SSV: FMU parameters and initial set points."""
    out = []
    for comp, params in (("robot", spec.robot), ("terrain", spec.terrain), ("controller", spec.controller)):
        for k, v in params.items():
            if k in ("segment", "profile"):
                continue
            out.append(("%s.%s" % (comp, k), "Integer" if isinstance(v, int) and not isinstance(v, bool) else "Real", v))
    if "meters" not in spec.controller:   # the robot's energy meters are connected, as in run_cosim
        out.append(("controller.meters", "Integer", 1))
    if profile_path:
        out.append(("terrain.profile", "String", profile_path))
    for k, v in setpoints_at(spec, 0, 0.0).items():
        out.append(("controller.%s" % k, "Real", v))
    return out


def ssv_xml(values) -> bytes:
    root = Element(_q("ssv", "ParameterSet"), {"version": "1.0", "name": "scenario"})
    params = SubElement(root, _q("ssv", "Parameters"))
    for name, vtype, value in values:
        p = SubElement(params, _q("ssv", "Parameter"), {"name": name})
        SubElement(p, _q("ssv", vtype), {"value": repr(float(value)) if vtype == "Real" else str(value)})
    return _pretty(root)


def ssd_xml(spec: RunSpec, fmu_dir) -> bytes:
    conns = connections(spec.coupling, sensors=uses_sensor_model(spec))
    mds = _model_descriptions(fmu_dir)
    root = Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": spec.name})
    system = SubElement(root, _q("ssd", "System"), {"name": "hopper"})
    bindings = SubElement(system, _q("ssd", "ParameterBindings"))
    SubElement(bindings, _q("ssd", "ParameterBinding"), {"source": SSV_PATH, "type": "application/x-ssp-parameter-set"})
    elements = SubElement(system, _q("ssd", "Elements"))
    for comp in ORDER:
        c = SubElement(elements, _q("ssd", "Component"), {
            "name": comp, "source": "resources/%s.fmu" % comp, "type": "application/x-fmu-sharedlibrary"})
        connectors = SubElement(c, _q("ssd", "Connectors"))
        variables = {v.name: v for v in mds[comp].modelVariables}
        # unconnected inputs (the set points h_des, vx_des) are no connectors: engines such as
        # fmpy write every input connector each step (zero when nothing feeds it); their values
        # come from the parameter set instead
        names = [cn.dst_var for cn in conns if cn.dst == comp] + \
            list(dict.fromkeys([cn.src_var for cn in conns if cn.src == comp] + list(DEFAULT_RECORD[comp])))
        for name in dict.fromkeys(names):
            v = variables[name]
            cn = SubElement(connectors, _q("ssd", "Connector"), {"name": name, "kind": v.causality})
            SubElement(cn, _q("ssc", v.type), {"unit": v.unit} if v.type == "Real" and v.unit else {})
    links = SubElement(system, _q("ssd", "Connections"))
    for cn in conns:
        SubElement(links, _q("ssd", "Connection"), {"startElement": cn.src, "startConnector": cn.src_var,
                                                   "endElement": cn.dst, "endConnector": cn.dst_var})
    SubElement(root, _q("ssd", "DefaultExperiment"), {"startTime": "0", "stopTime": repr(float(spec.t_end))})
    return _pretty(root)


def _pretty(root) -> bytes:
    for prefix, uri in NS.items():
        import xml.etree.ElementTree as ET
        ET.register_namespace(prefix, uri)
    return parseString(tostring(root, "UTF-8")).toprettyxml(encoding="UTF-8")


def export_ssp(spec: RunSpec, path: str, fmu_dir=None) -> str:
    """Write the run `spec` as an SSP 1.0 archive at `path`."""
    fmu_dir = fmu_dir or build.FMU_DIR
    build.ensure_built(fmu_dir, log=lambda m: None)
    entries = {}
    profile_path = None
    if "segment" in spec.terrain or spec.terrain.get("profile"):
        with tempfile.TemporaryDirectory() as tmp:
            if "segment" in spec.terrain:
                write_inline_profile(spec.terrain["segment"], os.path.join(tmp, "p.toml"))
                src = os.path.join(tmp, "p.toml")
            else:
                src = spec.terrain["profile"]
            entries[PROFILE_PATH] = open(src, "rb").read()
        profile_path = PROFILE_PATH
    entries["SystemStructure.ssd"] = ssd_xml(spec, fmu_dir)
    entries[SSV_PATH] = ssv_xml(parameter_values(spec, profile_path))
    for comp in ORDER:
        entries["resources/%s.fmu" % comp] = open(os.path.join(fmu_dir, "%s.fmu" % comp), "rb").read()
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, entries[name])
    return path


# --- results from another engine's time series ------------------------------------------------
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
    hops = HopsObserver(spec.name, profile, g=spec.robot.get("g", 9.81))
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


def check_ssp(path: str) -> None:
    """Check an SSP archive and every FMU inside it before another engine unpacks them
    (archive.check: path traversal, symlinks, zip bombs); raises archive.ArchiveError."""
    import io
    for info in archive.check(path):
        if info.filename.endswith(".fmu"):
            with zipfile.ZipFile(path) as zf, zf.open(info) as f:
                inner = f.read(archive.DEFAULT.max_bytes + 1)
            try:
                nested = zipfile.ZipFile(io.BytesIO(inner))
            except zipfile.BadZipFile as exc:
                raise archive.ArchiveError("archive %s: member %r is not a ZIP file: %s"
                                           % (path, info.filename, exc)) from None
            with nested:
                archive.check_members(nested, "%s!%s" % (path, info.filename))


def run_ecos(spec: RunSpec, work_dir: str, fmu_dir=None, ssp_path: str | None = None) -> RunResult:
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
    import csv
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


def run_fmpy_ssp(spec: RunSpec, work_dir: str, fmu_dir=None, ssp_path: str | None = None) -> RunResult:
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
