"""Documentation of built FMUs, generated from their modelDescription.xml.

Pure functions (bytes and text in, text out; no file access):
- `variables(xml)`: every ScalarVariable as a dict (name, causality, variability, type, unit,
  min, max, start, description, value_reference), with FMI 2.0's defaults applied and the unit
  and range of a `declaredType` filled in where the variable leaves them out;
- `model_info(xml)`: the model's header (identifier, FMI version, description, author, ...),
  its co-simulation capabilities, units and default experiment;
- `markdown(models)`: docs/fmus.md, one section per FMU. It holds nothing that changes from
  build to build (no guid, no generation tool or date), so it changes only when an FMU's
  interface does;
- `index_html(xml, requirements, example)`: an FMU's documentation/index.html, as the Modelica
  Reference FMUs ship one: what it models, each variable with unit and range, what a host
  needs, a minimal example; one self-contained, well-formed file with inline CSS.
`requirements_text` states an FMU's host needs from its slave's REQUIREMENTS table (fmu_common.host),
and `EXAMPLES` holds an fmpy example for each of our FMUs.

Script: `python -m orchestrator.packaging.write_docs [FMU_DIR] [--check]` builds what is stale in FMU_DIR
(default fmus/) and writes docs/fmus.md; with --check it writes nothing and exits 1 with a
one-line message when docs/fmus.md is not current.
"""
from __future__ import annotations

import html
from pathlib import Path
from xml.etree import ElementTree as ET

from .archive import read_member

TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
CAUSALITY_ORDER = ("input", "output", "parameter", "calculatedParameter", "local", "independent")
CS_CAPABILITIES = ("needsExecutionTool", "canHandleVariableCommunicationStepSize", "canInterpolateInputs",
                   "maxOutputDerivativeOrder", "canRunAsynchronuously", "canBeInstantiatedOnlyOncePerProcess",
                   "canNotUseMemoryManagementFunctions", "canGetAndSetFMUstate", "canSerializeFMUstate",
                   "providesDirectionalDerivative")
"""The capability attributes of FMI 2.0's <CoSimulation> element, in the standard's order
(`canRunAsynchronuously` is the standard's spelling). All default to false (the order to 0)."""


class ModelDescriptionError(ValueError):
    """A modelDescription.xml that cannot be documented; the message says what is wrong."""


# --- parsing ----------------------------------------------------------------------------------
def _root(xml: bytes) -> ET.Element:
    if not isinstance(xml, (bytes, bytearray)):
        raise ModelDescriptionError("modelDescription.xml must be bytes, got %s" % type(xml).__name__)
    if b"<!DOCTYPE" in xml or b"<!ENTITY" in xml:
        # a model description never needs one; refusing them rules out entity expansion attacks
        raise ModelDescriptionError("modelDescription.xml has a DOCTYPE or ENTITY declaration: not allowed")
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise ModelDescriptionError("modelDescription.xml is not well-formed XML: %s" % exc) from None
    if root.tag != "fmiModelDescription":
        raise ModelDescriptionError("modelDescription.xml: root element is <%s>, expected <fmiModelDescription>"
                                    % root.tag)
    return root


def _simple_types(root: ET.Element) -> dict:
    """TypeDefinitions: SimpleType name -> its type element (<Real unit=... min=...>, ...)."""
    out = {}
    defs = root.find("TypeDefinitions")
    for st in (() if defs is None else defs.findall("SimpleType")):
        typed = next((c for c in st if c.tag in TYPES), None)
        if typed is not None:
            out[st.get("name")] = typed
    return out


def variables(xml: bytes) -> list[dict]:
    """The ScalarVariables of a modelDescription.xml (FMI 2.0), in the file's order.

    Each is a dict: name, causality (default "local"), variability (default "continuous"),
    type ("Real", "Integer", "Boolean", "String" or "Enumeration"), unit (Real only: the
    variable's `unit`, else its declaredType's; None without one), min, max (the variable's,
    else its declaredType's), start (None without one), description ("" without one), all as
    the text the file holds; and value_reference (int).
    """
    root = _root(xml)
    types = _simple_types(root)
    mv = root.find("ModelVariables")
    out = []
    for k, sv in enumerate(() if mv is None else mv.findall("ScalarVariable")):
        name = sv.get("name")
        if not name:
            raise ModelDescriptionError("modelDescription.xml: ScalarVariable %d has no name" % (k + 1))
        typed = next((c for c in sv if c.tag in TYPES), None)
        if typed is None:
            raise ModelDescriptionError("modelDescription.xml: variable %r has no type element (one of %s)"
                                        % (name, ", ".join(TYPES)))
        declared = types.get(typed.get("declaredType"))
        if typed.get("declaredType") is not None and declared is None:
            raise ModelDescriptionError("modelDescription.xml: variable %r has declaredType %r, which "
                                        "TypeDefinitions does not define" % (name, typed.get("declaredType")))

        def attr(key, typed=typed, declared=declared):
            value = typed.get(key)
            return declared.get(key) if value is None and declared is not None else value

        try:
            vr = int(sv.get("valueReference"))
        except (TypeError, ValueError):
            raise ModelDescriptionError("modelDescription.xml: variable %r has valueReference %r: not an integer"
                                        % (name, sv.get("valueReference"))) from None
        out.append({
            "name": name,
            "causality": sv.get("causality", "local"),
            "variability": sv.get("variability", "continuous"),
            "type": typed.tag,
            "unit": attr("unit") if typed.tag == "Real" else None,
            "min": attr("min"),
            "max": attr("max"),
            "start": typed.get("start"),
            "description": sv.get("description", ""),
            "value_reference": vr,
        })
    return out


def model_info(xml: bytes) -> dict:
    """The model's header and capabilities, without what changes with every build.

    Keys: model_name, description, fmi_version, author, version, copyright, license,
    variable_naming; cosimulation (None if the FMU has no co-simulation interface, else a dict
    with model_identifier and every CS_CAPABILITIES entry as (value text, given: bool));
    model_exchange_identifier (or None); units (list of (name, {base unit: exponent})); and
    default_experiment (dict of its attributes, empty without one).
    """
    root = _root(xml)
    cs = root.find("CoSimulation")
    cosim = None
    if cs is not None:
        cosim = {"model_identifier": cs.get("modelIdentifier")}
        for key in CS_CAPABILITIES:
            default = "0" if key == "maxOutputDerivativeOrder" else "false"
            cosim[key] = (cs.get(key, default), key in cs.attrib)
    me = root.find("ModelExchange")
    units = []
    ud = root.find("UnitDefinitions")
    for u in (() if ud is None else ud.findall("Unit")):
        base = u.find("BaseUnit")
        units.append((u.get("name"), {} if base is None else dict(base.attrib)))
    de = root.find("DefaultExperiment")
    return {
        "model_name": root.get("modelName", ""),
        "description": root.get("description", ""),
        "fmi_version": root.get("fmiVersion", ""),
        "author": root.get("author", ""),
        "version": root.get("version", ""),
        "copyright": root.get("copyright", ""),
        "license": root.get("license", ""),
        "variable_naming": root.get("variableNamingConvention", "flat"),
        "cosimulation": cosim,
        "model_exchange_identifier": None if me is None else me.get("modelIdentifier"),
        "units": units,
        "default_experiment": {} if de is None else dict(de.attrib),
    }


def identifier(xml: bytes) -> str:
    """The model identifier (co-simulation, else model exchange, else the model name)."""
    info = model_info(xml)
    if info["cosimulation"] is not None:
        return info["cosimulation"]["model_identifier"] or info["model_name"]
    return info["model_exchange_identifier"] or info["model_name"]


# --- presentation helpers ---------------------------------------------------------------------
def range_text(v: dict) -> str:
    """The range of a variable as text: "[min, max]", ">= min", "<= max" or ""."""
    lo, hi = v["min"], v["max"]
    if lo is not None and hi is not None:
        return "[%s, %s]" % (lo, hi)
    if lo is not None:
        return ">= %s" % lo
    if hi is not None:
        return "<= %s" % hi
    return ""


def start_text(v: dict) -> str:
    if v["start"] is None:
        return ""
    if v["type"] == "String":
        return '"%s"' % v["start"]
    return v["start"]


def _ordered(vs: list[dict]) -> list[dict]:
    """Inputs, outputs, parameters, then the rest; the file's order within each group."""
    rank = {c: k for k, c in enumerate(CAUSALITY_ORDER)}
    return sorted(vs, key=lambda v: rank.get(v["causality"], len(rank)))


def _counts(vs: list[dict]) -> str:
    counts: dict = {}
    for v in vs:
        counts[v["causality"]] = counts.get(v["causality"], 0) + 1
    words = {"input": "inputs", "output": "outputs", "parameter": "parameters",
             "calculatedParameter": "calculated parameters", "local": "local", "independent": "independent"}
    order = [c for c in CAUSALITY_ORDER if c in counts] + sorted(c for c in counts if c not in CAUSALITY_ORDER)
    return ", ".join("%d %s" % (counts[c], words.get(c, c)) for c in order)


def _base_text(base: dict) -> str:
    return " ".join("%s^%s" % (k, e) if e != "1" else k for k, e in base.items()) if base else \
        "(no SI base-unit form)"


def _md(text: str) -> str:
    """Text for a Markdown table cell: pipes, '<', '*' and line breaks cannot break the table
    or turn into markup."""
    text = " ".join(str(text).split())
    return text.replace("\\", "\\\\").replace("|", "\\|").replace("<", "&lt;").replace("*", "\\*")


def _code(text: str) -> str:
    """A Markdown code span (backticks inside are avoided by widening the fence)."""
    text = str(text)
    fence = "``" if "`" in text else "`"
    return "%s%s%s" % (fence, text.replace("|", "\\|"), fence)


# --- docs/fmus.md -----------------------------------------------------------------------------
HEADER = """# The FMUs

Generated by `python -m orchestrator.packaging.write_docs` from the modelDescription.xml of the built FMUs
(`hopper build` writes them to `fmus/`); do not edit by hand. `python -m orchestrator.packaging.write_docs
--check` tells whether this file is current. Units are SI. A range is the min and max the
modelDescription declares; an FMU's own checks may be stricter (k_g must be positive, for
instance), and a value they refuse gives fmi2Error at initialization with a log message naming
it. The physics behind the variables is in `docs/physics.md`.
"""


def markdown(models: dict) -> str:
    """docs/fmus.md from {label: modelDescription.xml bytes}, one section per FMU in the dict's
    order: header, capabilities, variables (inputs, outputs, parameters, then the rest), units."""
    parts = [HEADER]
    for label, xml in models.items():
        info, vs = model_info(xml), variables(xml)
        ident = identifier(xml)
        parts.append("## %s\n" % ident)
        if info["description"]:
            parts.append("%s\n" % _md(info["description"]))
        rows = [("file", _code("%s.fmu" % label)), ("model identifier", _code(ident)),
                ("FMI version", info["fmi_version"]),
                ("interfaces", ", ".join(n for n, present in (("co-simulation", info["cosimulation"] is not None),
                                                              ("model exchange",
                                                               info["model_exchange_identifier"] is not None))
                                         if present) or "none"),
                ("model name", _md(info["model_name"])), ("author", _md(info["author"])),
                ("version", _md(info["version"])), ("license", _md(info["license"])),
                ("variable naming", info["variable_naming"])]
        rows += [("default experiment", ", ".join("%s = %s" % kv for kv in info["default_experiment"].items()))]
        parts.append("| | |\n|---|---|\n" + "".join("| %s | %s |\n" % (k, v) for k, v in rows if v))
        if info["cosimulation"] is not None:
            caps = info["cosimulation"]
            lines = ["Co-simulation capabilities:\n", "| capability | value |", "|---|---|"]
            for key in CS_CAPABILITIES:
                value, given = caps[key]
                lines.append("| %s | %s%s |" % (key, _md(value), "" if given else " (default)"))
            parts.append("\n".join(lines) + "\n")
        lines = ["Variables (%s):\n" % _counts(vs),
                 "| name | causality | variability | type | unit | range | start | description |",
                 "|---|---|---|---|---|---|---|---|"]
        for v in _ordered(vs):
            lines.append("| %s | %s | %s | %s | %s | %s | %s | %s |" % (
                _code(v["name"]), v["causality"], v["variability"], v["type"], _md(v["unit"] or ""),
                _md(range_text(v)), _md(start_text(v)), _md(v["description"])))
        parts.append("\n".join(lines) + "\n")
        if info["units"]:
            lines = ["Units:\n", "| unit | SI base units |", "|---|---|"]
            lines += ["| %s | %s |" % (_md(name), _md(_base_text(base))) for name, base in info["units"]]
            parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)


# --- documentation/index.html -----------------------------------------------------------------
CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; max-width: 70em;
       margin: 2em auto; padding: 0 1em; color: #222; line-height: 1.45; }
h1 { border-bottom: 2px solid #446; padding-bottom: .2em; }
h2 { margin-top: 1.6em; color: #334; }
table { border-collapse: collapse; margin: .6em 0; font-size: .92em; }
th, td { border: 1px solid #ccd; padding: .25em .6em; text-align: left; vertical-align: top; }
th { background: #eef0f6; }
tr:nth-child(even) td { background: #f8f9fc; }
code, pre { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, monospace; font-size: .92em; }
pre { background: #f4f5f8; border: 1px solid #dde; padding: .8em; overflow-x: auto; }
.muted { color: #667; }
"""


def _h(text) -> str:
    """Escaped text for HTML (and XML): & < > " ' all replaced."""
    return html.escape(str(text), quote=True)


def _paragraphs(text: str) -> str:
    """Plain text as HTML: blank-line separated paragraphs; lines starting with "- " make a list."""
    out = []
    for block in [b for b in str(text).strip().split("\n\n") if b.strip()]:
        lines = block.strip().splitlines()
        if all(line.startswith("- ") or (k > 0 and line.startswith("  ")) for k, line in enumerate(lines)):
            items, current = [], []
            for line in lines:
                if line.startswith("- ") and current:
                    items.append(" ".join(current))
                    current = []
                current.append(line[2:].strip() if line.startswith("- ") else line.strip())
            items.append(" ".join(current))
            out.append("<ul>\n%s\n</ul>" % "\n".join("<li>%s</li>" % _h(i) for i in items))
        else:
            out.append("<p>%s</p>" % _h(" ".join(line.strip() for line in lines)))
    return "\n".join(out)


def index_html(xml: bytes, requirements: str, example: str) -> str:
    """documentation/index.html of one FMU: what it models (the model's description), every
    variable with causality, type, unit, range, start and description, the co-simulation
    capabilities, what a host needs (`requirements`, plain text: paragraphs, "- " lists) and a
    minimal example (`example`, code shown as written). Self-contained (inline CSS, no
    scripts or links), every text escaped, well-formed XML as well as HTML."""
    info, vs = model_info(xml), variables(xml)
    ident = identifier(xml)
    out = ['<!DOCTYPE html>', '<html lang="en">', '<head>', '<meta charset="utf-8"/>',
           '<title>%s</title>' % _h(ident), '<style>%s</style>' % CSS, '</head>', '<body>',
           '<h1>%s</h1>' % _h(ident)]
    if info["description"]:
        out.append('<p>%s</p>' % _h(info["description"]))
    rows = [("model identifier", ident), ("FMI version", info["fmi_version"]),
            ("interface", "co-simulation" if info["cosimulation"] is not None else "model exchange"),
            ("author", info["author"]), ("version", info["version"]), ("license", info["license"]),
            ("variables", _counts(vs))]
    out.append('<table>')
    out += ['<tr><th>%s</th><td>%s</td></tr>' % (_h(k), _h(v)) for k, v in rows if v]
    out.append('</table>')

    out.append('<h2>Variables</h2>')
    out.append('<table>')
    out.append('<tr>%s</tr>' % "".join('<th>%s</th>' % h for h in
                                       ("name", "causality", "variability", "type", "unit", "range", "start",
                                        "description")))
    for v in _ordered(vs):
        cells = (v["name"], v["causality"], v["variability"], v["type"], v["unit"] or "", range_text(v),
                 start_text(v), v["description"])
        out.append('<tr><td><code>%s</code></td>%s</tr>' % (_h(cells[0]), "".join('<td>%s</td>' % _h(c)
                                                                                  for c in cells[1:])))
    out.append('</table>')

    if info["cosimulation"] is not None:
        out.append('<h2>Capabilities</h2>')
        out.append('<table>')
        for key in CS_CAPABILITIES:
            value, given = info["cosimulation"][key]
            out.append('<tr><th>%s</th><td>%s%s</td></tr>' % (
                _h(key), _h(value), "" if given else ' <span class="muted">(default)</span>'))
        out.append('</table>')
    if info["units"]:
        out.append('<h2>Units</h2>')
        out.append('<table>')
        out.append('<tr><th>unit</th><th>SI base units</th></tr>')
        out += ['<tr><td>%s</td><td>%s</td></tr>' % (_h(n), _h(_base_text(b))) for n, b in info["units"]]
        out.append('</table>')

    out.append('<h2>What a host needs</h2>')
    out.append(_paragraphs(requirements))
    out.append('<h2>Example</h2>')
    out.append('<pre><code>%s</code></pre>' % _h(str(example).strip("\n")))
    out += ['</body>', '</html>']
    return "\n".join(out) + "\n"


def requirements_text(fmu: str, requirements: dict) -> str:
    """What a host needs to run FMU `fmu`, as paragraphs and "- " lists."""
    py = "%d.%d" % tuple(requirements.get("python", (3, 10)))
    lines = ["%s.fmu is a pythonfmu FMU: its code runs in the Python interpreter of the host process." % fmu, "",
             "- Python %s or newer (CPython), 64-bit Linux or Windows." % py]
    modules = requirements.get("modules", {})
    if modules:
        lines += ["- the Python module %s (%s)" % (m, why) for m, why in modules.items()]
    else:
        lines.append("- no module beyond the standard library (pythonfmu's runtime is inside the FMU)")
    lines += ["- %s %s" % (m, why) for m, why in requirements.get("only_when", {}).items()]
    lines += ["", "A Python host (fmpy, libcosimpy) provides the interpreter. A C host (ecos, a C program) must "
              "load libpython first, for example LD_PRELOAD=/path/to/libpython3.11.so; without it the FMU "
              "cannot load. The FMU checks the interpreter at instantiation: what is missing fails the "
              "instance with fmi2Error and an error-level message naming the interpreter (sys.executable, "
              "its version) and the module; the message is also in the String variable `message`."]
    return "\n".join(lines)


EXAMPLES = {
    "terrain": '''import numpy as np
from fmpy import simulate_fmu

# the foot pressed 5 mm into soft, deforming ground at 0.1 m/s and withdrawn
t = np.linspace(0.0, 0.12, 121)
foot_y = 0.001 - 0.1 * np.minimum(t, 0.12 - t)      # m, 1 mm above the surface at both ends
foot_vy = np.where(t < 0.06, -0.1, 0.1)             # m/s
# turns, turn_y1, ..., law_damping: what a robot integrating the terrain's law reports over
# its step (maximum compressions, damping loss); -1: none reported, the terrain finds them
inputs = {"foot_x": 0.0 * t, "foot_y": foot_y, "foot_vy": foot_vy, "turns": -1 + 0 * t,
          **{"turn_y%d" % j: 0.0 * t for j in range(1, 7)}, "law_damping": -1 + 0 * t}
signals = np.array(list(zip(t, *inputs.values())), dtype=[("time", float)] + [
    (name, int if name == "turns" else float) for name in inputs])
result = simulate_fmu("terrain.fmu", stop_time=0.12, output_interval=1e-3, input=signals,
                      start_values={"k_g": 8e4, "a": 1.0}, output=["F_g", "depth", "surface_y"])
print("peak force %.1f N, crater left %.2f mm deep" % (result["F_g"].max(), -1e3 * result["surface_y"][-1]))
''',
    "robot": '''from fmpy import simulate_fmu

# no ground force and no torque: the robot flies ballistically from its initial apex
result = simulate_fmu("robot.fmu", stop_time=0.2, output_interval=1e-3,
                      start_values={"y0": 0.4, "vx0": 1.0}, output=["x", "y", "foot_y", "E_mech"])
print("after 0.2 s: x = %.3f m, y = %.4f m" % (result["x"][-1], result["y"][-1]))
''',
    "controller": '''from fmpy import simulate_fmu

# open loop (mode 2): the flight servo, eq. (2), drives the leg toward gamma_td_fixed
result = simulate_fmu("controller.fmu", stop_time=0.01, output_interval=1e-3,
                      start_values={"mode": 2, "gamma_td_fixed": 0.05, "y": 0.32, "l": 0.3},
                      output=["tau", "phase", "gamma_td"])
print("tau = %.2f N m" % result["tau"][-1])      # 150 * (0.05 - 0) - 2.4 * 0 = 7.5 N m
''',
}
"""A minimal fmpy example per model identifier (index_html's `example`); each runs as written
in a folder holding the FMU (tested)."""


# --- the script ---------------------------------------------------------------------------------
def read_models(paths) -> dict:
    """{file stem: modelDescription.xml bytes} of the FMU files `paths`, in their order."""
    out = {}
    for path in paths:
        path = Path(path)
        try:
            out[path.stem] = read_member(path, "modelDescription.xml", max_bytes=10 << 20)
        except KeyError:
            raise ModelDescriptionError("%s has no modelDescription.xml" % path) from None
    return out
