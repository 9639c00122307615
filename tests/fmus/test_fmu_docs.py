"""FMU documentation generated from modelDescription.xml (orchestrator.packaging.fmu_docs).

The parser is checked against a small handwritten model description whose expected values are
written out by hand; the HTML against xml.etree and html.parser; docs/fmus.md against the FMUs
built in this session; the shipped fmpy examples by running them against those FMUs and
comparing with closed forms.
"""
import contextlib
import io
import math
import os
import subprocess
import sys
import zipfile
from html.parser import HTMLParser
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

from orchestrator.packaging import fmu_docs, write_docs

ROOT = Path(__file__).resolve().parents[2]

HANDWRITTEN = b"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Spring &amp; ball" guid="{0000-1111}"
    description="A ball on a spring: x'' = -k/m x" author="someone" version="1.2"
    generationTool="handwritten" generationDateAndTime="2024-01-01T00:00:00Z">
  <CoSimulation modelIdentifier="springball" canGetAndSetFMUstate="true" maxOutputDerivativeOrder="1"/>
  <UnitDefinitions>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="N/m"><BaseUnit kg="1" s="-2"/></Unit>
  </UnitDefinitions>
  <TypeDefinitions>
    <SimpleType name="Position"><Real quantity="Length" unit="m" min="-5" max="5"/></SimpleType>
    <SimpleType name="Mode"><Integer min="0" max="3"/></SimpleType>
  </TypeDefinitions>
  <DefaultExperiment startTime="0" stopTime="2"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="7" causality="output" description="position, &lt;= 5 m">
      <Real declaredType="Position" max="4"/>
    </ScalarVariable>
    <ScalarVariable name="k" valueReference="1" causality="parameter" variability="fixed" description="stiffness | per metre">
      <Real unit="N/m" start="12000" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="mode" valueReference="2" causality="parameter" variability="tunable">
      <Integer declaredType="Mode" start="1"/>
    </ScalarVariable>
    <ScalarVariable name="on" valueReference="3" causality="input" variability="discrete">
      <Boolean start="false"/>
    </ScalarVariable>
    <ScalarVariable name="file" valueReference="4" causality="parameter" variability="fixed" description="a path">
      <String start="data.txt"/>
    </ScalarVariable>
    <ScalarVariable name="internal" valueReference="5">
      <Real/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure/>
</fmiModelDescription>
"""


def _by_name(vs):
    return {v["name"]: v for v in vs}


# --- the parser -------------------------------------------------------------------------------
def test_variables_of_a_handwritten_description():
    vs = fmu_docs.variables(HANDWRITTEN)
    assert [v["name"] for v in vs] == ["x", "k", "mode", "on", "file", "internal"]   # the file's order
    v = _by_name(vs)
    # unit and min from the declaredType; max from the variable, which overrides the type's 5
    assert v["x"] == {"name": "x", "causality": "output", "variability": "continuous", "type": "Real",
                      "unit": "m", "min": "-5", "max": "4", "start": None, "description": "position, <= 5 m",
                      "value_reference": 7}
    assert v["k"] == {"name": "k", "causality": "parameter", "variability": "fixed", "type": "Real",
                      "unit": "N/m", "min": "0", "max": None, "start": "12000",
                      "description": "stiffness | per metre", "value_reference": 1}
    # Integer: range from its declaredType, never a unit
    assert (v["mode"]["type"], v["mode"]["unit"], v["mode"]["min"], v["mode"]["max"], v["mode"]["start"]) == \
        ("Integer", None, "0", "3", "1")
    assert v["mode"]["description"] == ""
    assert (v["on"]["type"], v["on"]["causality"], v["on"]["variability"], v["on"]["start"]) == \
        ("Boolean", "input", "discrete", "false")
    assert (v["file"]["type"], v["file"]["start"]) == ("String", "data.txt")
    # FMI 2.0 defaults: causality local, variability continuous
    assert (v["internal"]["causality"], v["internal"]["variability"], v["internal"]["unit"]) == \
        ("local", "continuous", None)


def test_model_info_of_a_handwritten_description():
    info = fmu_docs.model_info(HANDWRITTEN)
    assert info["model_name"] == "Spring & ball"
    assert info["fmi_version"] == "2.0"
    assert info["author"] == "someone" and info["version"] == "1.2"
    cs = info["cosimulation"]
    assert cs["model_identifier"] == "springball"
    assert cs["canGetAndSetFMUstate"] == ("true", True)
    assert cs["canSerializeFMUstate"] == ("false", False)      # absent: the standard's default
    assert cs["maxOutputDerivativeOrder"] == ("1", True)
    assert info["model_exchange_identifier"] is None
    assert info["units"] == [("m", {"m": "1"}), ("N/m", {"kg": "1", "s": "-2"})]
    assert info["default_experiment"] == {"startTime": "0", "stopTime": "2"}
    assert fmu_docs.identifier(HANDWRITTEN) == "springball"


def test_markdown_has_no_build_stamp_and_keeps_tables_intact():
    text = fmu_docs.markdown({"springball": HANDWRITTEN})
    assert "{0000-1111}" not in text and "guid" not in text.lower()
    assert "handwritten" not in text and "2024-01-01" not in text     # generation tool and date
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert len(rows) == 6
    k_row = next(r for r in rows if r.startswith("| `k` "))
    # the pipe in the description is escaped, so the row still has the header's 8 cells
    assert k_row.replace("\\|", "").count("|") == 9
    assert "stiffness \\| per metre" in k_row and ">= 0" in k_row and "12000" in k_row and "N/m" in k_row
    x_row = next(r for r in rows if r.startswith("| `x` "))
    assert "[-5, 4]" in x_row and "&lt;= 5 m" in x_row
    # inputs first, then outputs, parameters, the rest
    assert [r.split("`")[1] for r in rows] == ["on", "x", "k", "mode", "file", "internal"]
    assert "| canSerializeFMUstate | false (default) |" in text


@pytest.mark.parametrize("bad, words", [
    (b"<fmiModelDescription><ModelVariables>", "not well-formed"),
    (b"<other/>", "root element"),
    (b'<!DOCTYPE x [<!ENTITY a "aaaa">]><fmiModelDescription/>', "DOCTYPE"),
    (b'<fmiModelDescription><ModelVariables><ScalarVariable name="v" valueReference="1"/>'
     b'</ModelVariables></fmiModelDescription>', "'v' has no type element"),
    (b'<fmiModelDescription><ModelVariables><ScalarVariable name="v" valueReference="1"><Real declaredType="T"/>'
     b'</ScalarVariable></ModelVariables></fmiModelDescription>', "declaredType 'T'"),
    (b'<fmiModelDescription><ModelVariables><ScalarVariable name="v" valueReference="one"><Real/>'
     b'</ScalarVariable></ModelVariables></fmiModelDescription>', "valueReference 'one'"),
])
def test_malformed_descriptions_are_refused_with_the_reason(bad, words):
    with pytest.raises(fmu_docs.ModelDescriptionError, match=words):
        fmu_docs.variables(bad)


# --- index.html -------------------------------------------------------------------------------
class _Strict(HTMLParser):
    """Collects start/end tags and fails on any unbalanced element."""

    VOID = {"meta", "br", "hr", "img", "link", "input"}

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack, self.text, self.problems = [], [], []

    def handle_starttag(self, tag, attrs):
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        pass

    def handle_endtag(self, tag):
        if not self.stack or self.stack.pop() != tag:
            self.problems.append(tag)

    def handle_data(self, data):
        self.text.append(data)


def test_index_html_is_well_formed_and_escapes_descriptions():
    example = 'print("a < b && c > d")  # <script>alert(1)</script>'
    page = fmu_docs.index_html(HANDWRITTEN, "- needs <numpy> & scipy\n- and \"quotes\"", example)
    root = ET.fromstring(page)                       # well-formed as XML
    assert root.tag == "html"
    parser = _Strict()
    parser.feed(page)
    parser.close()
    assert parser.problems == [] and parser.stack == []
    # '<' in a description, the requirements and the example arrive escaped, and come back as text
    assert "position, &lt;= 5 m" in page and "position, <= 5 m" not in page
    assert "&lt;numpy&gt; &amp; scipy" in page
    assert "<script>" not in page and "&lt;script&gt;" in page
    text = "".join(parser.text)
    assert "position, <= 5 m" in text and example in text and "needs <numpy> & scipy" in text
    # every variable with its unit and range, and nothing that links outside the file
    cells = [[c.text or "".join(c.itertext()) for c in tr] for tr in root.iter("tr")]
    x_row = next(r for r in cells if r and r[0] == "x")
    assert x_row[4:6] == ["m", "[-5, 4]"]
    assert "href" not in page and "src=" not in page
    assert "{0000-1111}" not in page


# --- the FMUs of this session ------------------------------------------------------------------
def _models(fmu_dir):
    return fmu_docs.read_models([Path(fmu_dir) / ("%s.fmu" % name) for name in ("terrain", "robot", "controller")])


def test_docs_fmus_md_is_current(fmu_dir):
    expected = fmu_docs.markdown(_models(fmu_dir))
    shipped = (ROOT / "docs" / "fmus.md").read_text(encoding="utf-8")
    assert shipped == expected, "docs/fmus.md is not current: run python -m orchestrator.packaging.write_docs"


def test_built_descriptions_document_every_variable_with_its_unit(fmu_dir):
    """What the INTERFACES contract promises is what the generated tables show."""
    models = _models(fmu_dir)
    terrain = _by_name(fmu_docs.variables(models["terrain"]))
    assert (terrain["k_g"]["unit"], terrain["k_g"]["start"], terrain["k_g"]["causality"]) == \
        ("N/m^1.5", "400000", "parameter")
    assert (terrain["ye_rule"]["min"], terrain["ye_rule"]["max"]) == ("0", "1")
    robot = _by_name(fmu_docs.variables(models["robot"]))
    assert (robot["tau"]["causality"], robot["tau"]["unit"]) == ("input", "N.m")
    controller = _by_name(fmu_docs.variables(models["controller"]))
    assert (controller["kp"]["start"], controller["kd"]["start"]) == ("150", "2.4")   # eq. (2)
    for name, xml in models.items():
        assert fmu_docs.model_info(xml)["cosimulation"]["canGetAndSetFMUstate"] == ("true", True)
        for v in fmu_docs.variables(xml):
            assert v["description"], "%s.%s has no description" % (name, v["name"])
        page = fmu_docs.index_html(xml, fmu_docs.requirements_text(name, {"python": (3, 10)}), fmu_docs.EXAMPLES[name])
        ET.fromstring(page)


def _run_example(name, fmu_dir):
    """Run the shipped example in the FMUs' folder; returns (what it printed, its `result`)."""
    out = io.StringIO()
    namespace = {"__name__": "__example__"}
    cwd = os.getcwd()
    os.chdir(fmu_dir)
    try:
        with contextlib.redirect_stdout(out):
            exec(compile(fmu_docs.EXAMPLES[name], "%s example" % name, "exec"), namespace)
    finally:
        os.chdir(cwd)
    return out.getvalue(), namespace["result"]


def test_terrain_example_gives_the_closed_form_crater(fmu_dir):
    """5 mm press on k_g = 8e4, a = 1: lambda_r = 1 + (1 - e^-1) (eq. 8), the crater y_e =
    y_max (1 - lambda_r^(-1/n)) (force continuity at y_max), the peak force near k_g y_max^1.5
    (the damping term b_g y_dot is 3 % of k_g at 0.1 m/s, and vanishes at y_max)."""
    text, result = _run_example("terrain", fmu_dir)
    assert text.startswith("peak force ") and "crater left" in text
    lam_r = 1 + (1 - math.exp(-1))
    crater = -result["surface_y"][-1]
    assert crater == pytest.approx(0.005 * (1 - lam_r ** (-1 / 1.5)), rel=2e-3)   # 1.393 mm
    assert result["F_g"].max() == pytest.approx(8e4 * 0.005 ** 1.5, rel=3e-3)     # 28.3 N
    assert result["F_g"][-1] == 0.0 and result["depth"].max() == pytest.approx(0.005, rel=1e-9)


def test_robot_and_controller_examples_give_the_closed_forms(fmu_dir):
    text, result = _run_example("robot", fmu_dir)
    assert text.startswith("after 0.2 s: x = ")
    t = result["time"]
    assert t[-1] == pytest.approx(0.2)
    assert result["x"] == pytest.approx(1.0 * t, abs=1e-12)                       # vx0 t
    assert result["y"] == pytest.approx(0.4 - 0.5 * 9.81 * t ** 2, abs=1e-12)     # ballistic
    assert result["E_mech"] == pytest.approx(result["E_mech"][0], rel=1e-12)      # no loss in flight
    text, result = _run_example("controller", fmu_dir)
    assert text.startswith("tau = ")
    assert result["tau"][-1] == pytest.approx(150 * 0.05, abs=1e-12)                 # eq. (2)
    assert result["gamma_td"][-1] == 0.05 and result["phase"][-1] == 0


# --- the script ---------------------------------------------------------------------------------
def test_check_reports_a_stale_file_in_one_line(fmu_dir, tmp_path, monkeypatch):
    doc = tmp_path / "fmus.md"
    monkeypatch.setattr(write_docs, "DOC_PATH", doc)
    monkeypatch.setattr(write_docs, "ROOT", tmp_path)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert write_docs.main([str(fmu_dir), "--check"]) == 1
    assert err.getvalue().count("\n") == 1 and "fmus.md is missing" in err.getvalue()
    with contextlib.redirect_stdout(io.StringIO()):
        assert write_docs.main([str(fmu_dir)]) == 0
        assert write_docs.main([str(fmu_dir), "--check"]) == 0
    doc.write_text(doc.read_text(encoding="utf-8").replace("hip torque", "hip torques"), encoding="utf-8")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert write_docs.main([str(fmu_dir), "--check"]) == 1
    assert err.getvalue().count("\n") == 1 and "not current" in err.getvalue()


def test_script_refuses_a_file_as_fmu_dir(tmp_path):
    not_a_dir = tmp_path / "plain.txt"
    not_a_dir.write_text("x")
    res = subprocess.run([sys.executable, "-m", "orchestrator.packaging.write_docs", str(not_a_dir), "--check"],
                         cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 2
    assert "is not a folder" in res.stderr and "Traceback" not in res.stderr
