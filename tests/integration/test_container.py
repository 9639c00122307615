"""`hopper export-fmu`: the whole system as one FMI 2.0 co-simulation FMU (an
fmu-manipulation-toolbox container, sequential), run by fmpy. Sequential stepping in the order
robot, terrain, controller with each output handed on at once is our Gauss-Seidel: with the
same FMUs, parameters and fixed step the container's run and our master's are the same floating-
point computation, so the apexes agree exactly (tolerance 1e-12 m, m/s; measured: 0)."""
import copy
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from orchestrator.app import cli
from orchestrator.interop import container
from orchestrator.runs.spec import load_scenario
from orchestrator.runs.wiring import run_cosim

ROOT = Path(__file__).resolve().parents[2]
TOL = 1e-12


def fig7(run="xmp", t_end=0.9):
    spec = copy.deepcopy(next(r for r in load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs if r.name == run))
    spec.t_end, spec.max_hops, spec.algorithm = t_end, 0, "gauss-seidel"
    spec.step_stance = spec.step_flight = None
    return spec


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    from conftest import require_toolbox
    require_toolbox()
    work = tmp_path_factory.mktemp("container")
    out = {}
    for run in ("mp", "xmp"):
        spec = fig7(run)
        path = container.export_fmu(spec, str(work / ("hopper_%s.fmu" % run)))
        out[run] = (spec, path, run_cosim(spec, str(work), progress=False), container.simulate_container(spec, path))
    return out


def test_container_is_a_valid_fmu_with_the_runs_start_values(built):
    spec, path, _, _ = built["mp"]
    assert validate_fmu(path) == []
    md = read_model_description(path)
    assert md.coSimulation is not None and md.coSimulation.modelIdentifier == "hopper_mp"
    names = {v.name: v for v in md.modelVariables}
    for c, v in container.outputs():
        assert names["%s.%s" % (c, v)].causality == "output"
    assert names["h_des"].causality == "input" and float(names["h_des"].start) == 0.32
    with zipfile.ZipFile(path) as zf:
        assert any(n.endswith("resources/profile.toml") for n in zf.namelist()), "the profile travels inside"
    starts = {(f, v): val for f, v, val in container.description(spec, "x.fmu", "profile.toml")["start"]}
    assert starts["controller_fmu.fmu", "mode"] == "0" and starts["robot_fmu.fmu", "max_substep"] == "0.0004"
    assert starts["terrain_fmu.fmu", "profile"] == "profile.toml" and starts["controller_fmu.fmu", "meters"] == "1"


@pytest.mark.slow
@pytest.mark.parametrize("run", ["mp", "xmp"])
def test_container_run_by_fmpy_is_our_gauss_seidel(built, run):
    spec, path, ours, theirs = built[run]
    assert theirs.outcome.ok, theirs.outcome.describe()
    assert len(ours.hops) == len(theirs.hops) >= 4
    for a, b in zip(ours.hops, theirs.hops):
        assert b["apex_height"] == pytest.approx(a["apex_height"], abs=TOL)
        assert b["apex_vx"] == pytest.approx(a["apex_vx"], abs=TOL)
        assert b["t"] == pytest.approx(a["t"], abs=1e-12)


@pytest.mark.slow
def test_container_mp_and_xmp_differ_as_ours_do(built):
    """The start values apply: the container's MP is not its x-MP."""
    mp, xmp = built["mp"][3].hops, built["xmp"][3].hops
    assert max(abs(a["apex_height"] - b["apex_height"]) for a, b in zip(mp, xmp)) > 1e-4


def test_export_fmu_cli(tmp_path, capsys):
    from conftest import require_toolbox
    require_toolbox()
    target = tmp_path / "hopper.fmu"
    assert cli.main(["export-fmu", "fig7", "-o", str(target), "--run", "xmp"]) == 0
    assert target.exists() and validate_fmu(str(target)) == []
    err = capsys.readouterr().err
    assert "changes its set points" in err and "fmpy simulate" in err
    assert cli.main(["export-fmu", "fig7", "-o", str(target), "--run", "nope"]) == 2
    assert "nope" in capsys.readouterr().err
    assert cli.main(["export-fmu", "fig7", "-o", str(tmp_path / "not-an-identifier.fmu")]) == 2
    assert "identifier" in capsys.readouterr().err
