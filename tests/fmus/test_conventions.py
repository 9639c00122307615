"""The FMUs' conventions, as the Modelica Reference FMUs have them: documentation/index.html,
a DefaultExperiment, a unit on every Real, and start values that are what our scenarios run
with (a tool that uses the FMU's own start values gets `hopper run`'s behaviour)."""
import os
import zipfile
from pathlib import Path
from xml.etree.ElementTree import fromstring

import pytest

from orchestrator.packaging import build
from orchestrator.runs.spec import load_scenario

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def fmus():
    build.ensure_built(log=lambda m: None)
    out = {}
    for spec in build.SPECS:
        with zipfile.ZipFile(build.fmu_path(spec)) as zf:
            out[spec.identifier] = (fromstring(zf.read("modelDescription.xml")),
                                    zf.read("documentation/index.html").decode("utf-8"))
    return out


def starts(md):
    return {sv.get("name"): sv[0].get("start") for sv in md.find("ModelVariables")}


def test_default_experiment_is_the_default_scenarios(fmus):
    fig7 = load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs[0]
    for name, (md, _) in fmus.items():
        de = md.find("DefaultExperiment")
        assert de is not None, name
        assert float(de.get("startTime")) == 0.0
        assert float(de.get("stopTime")) == fig7.t_end and float(de.get("stepSize")) == fig7.step


def test_every_real_has_a_declared_unit(fmus):
    for name, (md, _) in fmus.items():
        declared = {u.get("name") for u in md.find("UnitDefinitions")}
        for sv in md.find("ModelVariables"):
            if sv[0].tag == "Real":
                assert sv[0].get("unit") in declared, "%s.%s" % (name, sv.get("name"))
    # the dimensionless ones (the public interface (docs/fmus.md): c_a, n, a, beta have unit "1")
    t = {sv.get("name"): sv[0].get("unit") for sv in fmus["terrain"][0].find("ModelVariables")}
    assert [t[k] for k in ("c_a", "n", "a", "beta")] == ["1"] * 4 and t["k_g"] == "N/m^1.5"


def test_documentation_lists_every_variable_and_the_host_needs(fmus):
    for name, (md, page) in fmus.items():
        fromstring(page.replace("<!DOCTYPE html>", ""))        # well-formed
        for sv in md.find("ModelVariables"):
            assert "<td><code>%s</code></td>" % sv.get("name") in page, "%s: %s" % (name, sv.get("name"))
        assert "Python 3.10 or newer" in page and "LD_PRELOAD" in page and "<h2>Example</h2>" in page


def test_start_values_are_the_default_scenarios(fmus):
    """Every FMU parameter the default scenario (Fig. 7) sets, in both its runs alike, is the
    FMU's start value (the terrain's k_g: its first region; the runs choose the controller
    mode), and the controller's meters are connected (1) as run_cosim runs them."""
    runs = load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs
    for comp in ("robot", "terrain", "controller"):
        s = starts(fmus[comp][0])
        for k in set.intersection(*(set(getattr(r, comp)) for r in runs)) - {"segment", "profile", "mode"}:
            assert len({repr(getattr(r, comp)[k]) for r in runs}) == 1
            assert float(s[k]) == float(getattr(runs[0], comp)[k]), "%s.%s" % (comp, k)
    assert float(starts(fmus["terrain"][0])["k_g"]) == runs[0].terrain["segment"][0]["k_g"]
    assert starts(fmus["controller"][0])["meters"] == "1"


@pytest.mark.parametrize("scenario", ["fig7", "fig8", "fig2", "open_loop"])
def test_numerical_settings_are_what_every_locomotion_scenario_runs(fmus, scenario):
    """The robot's substeps: what every locomotion scenario runs (the Fig. 5 drop alone sets a
    finer one)."""
    s = starts(fmus["robot"][0])
    for r in load_scenario(str(ROOT / "scenarios" / ("%s.toml" % scenario))).runs:
        for k in ("max_substep", "max_substep_flight"):
            assert float(s[k]) == r.robot[k], "%s %s.%s" % (scenario, r.name, k)


def test_message_variable_is_a_local_string(fmus):
    for name, (md, _) in fmus.items():
        sv = next(sv for sv in md.find("ModelVariables") if sv.get("name") == "message")
        assert sv.get("causality") == "local" and sv[0].tag == "String" and sv[0].get("start") == ""
