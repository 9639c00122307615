"""SSP 1.0 export of a scenario run (interop.foreign runs the exported system in other engines).

`export_ssp` writes an SSP archive: SystemStructure.ssd (the three components with their
connectors, the connections of runs.wiring.connections, parameter bindings, the default experiment)
and the FMUs under resources/. The parameters are the run's FMU parameters and the initial set
points (controller inputs h_des, vx_des). They are bound twice, with the same values: on each
`ssd:Component` (resources/<component>.ssv, names without prefix), which is where ecos and
libcosim read bindings, and on the `ssd:System` (resources/parameters.ssv, names
`component.variable`), for tools that read the system's set (fmpy). Both are valid SSP 1.0. A
terrain profile file travels as resources/profile.toml, named by the String parameter
`terrain.profile` (relative to the engine's working directory, where the runners put it;
fmpy's simulate_ssp cannot set String parameters, so run_fmpy_ssp refuses an SSP with a profile
instead of running it on uniform ground).

"""
from __future__ import annotations

import os
import tempfile
import zipfile
from xml.dom.minidom import parseString
from xml.etree.ElementTree import Element, SubElement, tostring

from ..packaging import archive, build
from ..runs.spec import RunSpec, setpoints_at
from ..runs.wiring import DEFAULT_RECORD, ORDER, connections, uses_sensor_model, write_inline_profile

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
SSV_PATH = "resources/parameters.ssv"
PARAMETER_SET = "scenario"
"""The name of every parameter set of the export (ecos applies a set by name)."""


def component_ssv_path(comp: str) -> str:
    """The component-level parameter set of component `comp` inside the SSP."""
    return "resources/%s.ssv" % comp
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


def component_values(values, comp: str) -> list[tuple[str, str, object]]:
    """The entries of `values` (as parameter_values gives them) that belong to component
    `comp`, with the `comp.` prefix stripped: the content of that component's own SSV."""
    prefix = comp + "."
    return [(name[len(prefix):], vtype, value) for name, vtype, value in values if name.startswith(prefix)]


def ssv_xml(values) -> bytes:
    root = Element(_q("ssv", "ParameterSet"), {"version": "1.0", "name": PARAMETER_SET})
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
        # ecos and libcosim read parameter bindings only here, on the component
        comp_bindings = SubElement(c, _q("ssd", "ParameterBindings"))
        SubElement(comp_bindings, _q("ssd", "ParameterBinding"),
                   {"source": component_ssv_path(comp), "type": "application/x-ssp-parameter-set"})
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
    values = parameter_values(spec, profile_path)
    entries[SSV_PATH] = ssv_xml(values)
    for comp in ORDER:
        entries[component_ssv_path(comp)] = ssv_xml(component_values(values, comp))
    for comp in ORDER:
        entries["resources/%s.fmu" % comp] = open(os.path.join(fmu_dir, "%s.fmu" % comp), "rb").read()
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, entries[name])
    return path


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
