"""SSP export and the exported system in other engines: ecos (C++, via ecospy) and fmpy's
simulate_ssp. Both couple by Jacobi from zero-initialized connectors; the Fig. 7 x-MP run must
agree with our master in Jacobi mode, hop by hop."""
import copy
import zipfile
from pathlib import Path

import pytest
from fmpy.ssp.ssd import read_ssd, read_ssv

from orchestrator.app import cli

from orchestrator.interop import foreign, ssp
from orchestrator.runs.wiring import connections, run_cosim
from orchestrator.runs.spec import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def fig7_xmp(max_hops=3, t_end=0.9):
    spec = next(r for r in load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs if r.name == "xmp")
    spec = copy.deepcopy(spec)
    # the other engines step at a fixed step with Jacobi; ours does the same here
    spec.max_hops, spec.t_end, spec.algorithm = max_hops, t_end, "jacobi"
    spec.step_stance = spec.step_flight = None
    return spec


def test_exported_ssp_validates_against_the_ssp_schemas(tmp_path):
    spec = fig7_xmp()
    path = ssp.export_ssp(spec, str(tmp_path / "fig7.ssp"))
    ssd = read_ssd(path, validate=True)                          # SSD and bound SSV against the XSDs
    assert [e.name for e in ssd.system.elements] == ["robot", "terrain", "controller"]
    assert len(ssd.system.connections) == len(connections(spec.coupling))
    ssv = read_ssv(path, resource=ssp.SSV_PATH, validate=True)
    values = {p.name: p.value for p in ssv.parameters}
    assert values["controller.mode"] == "1" and float(values["robot.vx0"]) == 1.0
    assert float(values["controller.h_des"]) == 0.32 and values["terrain.profile"] == ssp.PROFILE_PATH
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        assert {"resources/robot.fmu", "resources/terrain.fmu", "resources/controller.fmu", ssp.PROFILE_PATH} <= names
        ssd_text = zf.read("SystemStructure.ssd").decode()
    assert 'DefaultExperiment' in ssd_text and 'stopTime="0.9"' in ssd_text
    assert 'ParameterBinding' in ssd_text and ssp.SSV_PATH in ssd_text
    # unconnected inputs are no connectors (engines would write zeros into them every step)
    assert 'name="h_des"' not in ssd_text


@pytest.fixture(scope="module")
def engines(tmp_path_factory):
    from conftest import require_ecos
    require_ecos()
    work = tmp_path_factory.mktemp("engines")
    spec = fig7_xmp()
    path = ssp.export_ssp(spec, str(work / "fig7.ssp"))
    ours = run_cosim(spec, str(work), progress=False)
    out = {"ours": ours}
    out["fmpy"] = foreign.run_fmpy_ssp(spec, str(work), ssp_path=path)
    out["ecos"] = foreign.run_ecos(spec, str(work), ssp_path=path)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["ecos", "fmpy"])
def test_fig7_xmp_in_other_engines_agrees_with_our_jacobi_master(engines, engine):
    ours, theirs = engines["ours"], engines[engine]
    assert [h["hop"] for h in ours.hops] == [0, 1, 2, 3]
    assert [h["hop"] for h in theirs.hops] == [0, 1, 2, 3], "ran to the end, nothing crashed or fell"
    for a, b in zip(ours.hops, theirs.hops):
        assert b["apex_height"] == pytest.approx(a["apex_height"], abs=1e-3)
        assert b["apex_vx"] == pytest.approx(a["apex_vx"], abs=0.01)


@pytest.mark.slow
def test_hopper_run_with_the_ecos_master_writes_the_usual_results(tmp_path, capsys):
    from conftest import require_ecos
    require_ecos()
    text = (ROOT / "scenarios" / "fig5.toml").read_text().replace("t_end = 0.4", "t_end = 0.2")
    scen = tmp_path / "drop.toml"
    scen.write_text(text)
    out = tmp_path / "out"
    assert cli.main(["run", str(scen), "--out", str(out), "--master", "ecos", "--quiet"]) == 0
    for name in ("fig5.csv", "hops.csv", "hops.png"):
        assert (out / name).exists()
    assert "fig5" in capsys.readouterr().out


def test_export_ssp_cli_and_bad_run_name(tmp_path, capsys):
    target = tmp_path / "x.ssp"
    assert cli.main(["export-ssp", "fig7", "-o", str(target), "--run", "mp"]) == 0
    assert target.exists() and read_ssd(str(target), validate=True)
    assert cli.main(["export-ssp", "fig7", "-o", str(target), "--run", "nope"]) == 2
    assert "nope" in capsys.readouterr().err
