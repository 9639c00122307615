"""documentation/index.html of an FMU, from its modelDescription.xml (a minimal generator with
the signature of orchestrator.fmu_docs.index_html on branch `docs`; the integrator keeps one).

Also `requirements_text(fmu, requirements)`: the plain-text statement of an FMU's host needs
from its REQUIREMENTS table (fmu_common.host), used in the page and in the README.
"""
from __future__ import annotations

import html
from xml.etree.ElementTree import fromstring

CSS = ("body{font-family:sans-serif;max-width:60em;margin:1em auto;line-height:1.4}"
       "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 6px;text-align:left;"
       "vertical-align:top}pre{background:#f4f4f4;padding:.5em}")


def _h(text) -> str:
    return html.escape("" if text is None else str(text), quote=True)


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


def _text_html(text: str) -> str:
    out, items = [], []
    for para in text.split("\n\n"):
        for line in para.splitlines():
            if line.startswith("- "):
                items.append("<li>%s</li>" % _h(line[2:]))
            elif line.strip():
                if items:
                    out.append("<ul>%s</ul>" % "".join(items))
                    items = []
                out.append("<p>%s</p>" % _h(line))
        if items:
            out.append("<ul>%s</ul>" % "".join(items))
            items = []
    return "".join(out)


def index_html(xml: bytes, requirements: str, example: str) -> str:
    """The page: the model's description, its default experiment and capabilities, every
    variable (name, causality, variability, type, unit, range, start, description), what a host
    needs (`requirements`, plain text) and an example (`example`, code). Self-contained,
    escaped, well-formed XML."""
    root = fromstring(xml)
    cs = root.find("CoSimulation")
    ident = cs.get("modelIdentifier") if cs is not None else root.get("modelName")
    out = ['<!DOCTYPE html>', '<html lang="en">', '<head><meta charset="utf-8"/><title>%s</title>' % _h(ident),
           '<style>%s</style></head>' % CSS, '<body>', '<h1>%s</h1>' % _h(ident),
           '<p>%s</p>' % _h(root.get("description", ""))]
    facts = [("FMI version", root.get("fmiVersion")), ("interface", "co-simulation"),
             ("generation tool", root.get("generationTool")), ("guid", root.get("guid"))]
    de = root.find("DefaultExperiment")
    if de is not None:
        facts.append(("default experiment", ", ".join("%s = %s" % kv for kv in sorted(de.attrib.items()))))
    if cs is not None:
        facts.append(("capabilities", ", ".join(k for k, v in sorted(cs.attrib.items()) if v == "true")))
    out.append('<table>%s</table>' % "".join('<tr><th>%s</th><td>%s</td></tr>' % (_h(k), _h(v))
                                             for k, v in facts if v))
    out.append('<h2>Variables</h2><table><tr>%s</tr>' % "".join(
        '<th>%s</th>' % h for h in ("name", "causality", "variability", "type", "unit", "range", "start",
                                    "description")))
    for sv in root.find("ModelVariables"):
        typed = sv[0]
        rng = ""
        if typed.get("min") is not None or typed.get("max") is not None:
            rng = "[%s, %s]" % (typed.get("min", "-inf"), typed.get("max", "inf"))
        out.append('<tr>%s</tr>' % "".join('<td>%s</td>' % _h(v) for v in (
            sv.get("name"), sv.get("causality", "local"), sv.get("variability", "continuous"), typed.tag,
            typed.get("unit", ""), rng, typed.get("start", ""), sv.get("description", ""))))
    out.append('</table>')
    out.append('<h2>Host requirements</h2>%s' % _text_html(requirements))
    out.append('<h2>Example</h2><pre>%s</pre>' % _h(example))
    out.append('</body></html>')
    return "\n".join(out) + "\n"
