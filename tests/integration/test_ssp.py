"""SSP export and the exported system in other engines: ecos (C++, via ecospy), libcosim (C++,
via libcosimpy) and fmpy's simulate_ssp. Each couples by Jacobi from zero-initialized
connectors at a fixed step; with the same FMUs, parameters and step our Jacobi master must give
the same apexes, and the engines must apply every parameter of the SSP (read back after
initialization) and stop at an FMU's error with its message."""
import copy
import zipfile
from pathlib import Path

import pytest
from fmpy.ssp.ssd import read_ssd, read_ssv

from orchestrator.app import cli
from orchestrator.interop import foreign, libcosim, ssp
from orchestrator.runs import engines
from orchestrator.runs.spec import load_scenario
from orchestrator.runs.wiring import ORDER, connections, run_cosim

ROOT = Path(__file__).resolve().parents[2]

APEX_TOL = 1e-6
"""m and m/s: the apexes of the same system at the same step in two engines. Measured: 4e-15 m
and 4e-14 m/s (the engines run the same FMU code; only the order of float operations in the
exchange may differ). 1e-6 m is far below what a wrong parameter does (the MP against the x-MP:
0.1 mm and more after two hops; max_substep 2e-5 against 4e-4: 1e-5 m)."""
FMPY_TOL = 5e-5
"""fmpy's simulate_ssp starts from connectors set to zero, not from the FMUs' initial outputs:
its first step gives the robot no torque (the others: the controller's initial 10 N m) and the
controller zero sensors. That one step moves the apexes by 3.3e-6 m and 1.2e-5 m/s (measured);
it is not quite the Jacobi of ours, ecos and libcosim. (The apex times, interpolated between
samples: 4.6e-6 s.)"""


def fig7(run="xmp", max_hops=3, t_end=0.9):
    spec = next(r for r in load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs if r.name == run)
    spec = copy.deepcopy(spec)
    # the other engines step at a fixed step with Jacobi; ours does the same here
    spec.max_hops, spec.t_end, spec.algorithm = max_hops, t_end, "jacobi"
    spec.step_stance = spec.step_flight = None
    spec.schedule = []   # its set-point changes (at x = 4 and 8 m, not reached here) are refused by SSP engines
    return spec


def uniform(spec):
    """The run on uniform ground (fmpy's simulate_ssp cannot set the String parameter profile)."""
    spec = copy.deepcopy(spec)
    spec.terrain = {k: v for k, v in spec.terrain.items() if k != "segment"}
    spec.terrain["k_g"] = 4e5
    return spec


def test_exported_ssp_validates_and_binds_parameters_on_each_component(tmp_path):
    spec = fig7()
    path = ssp.export_ssp(spec, str(tmp_path / "fig7.ssp"))
    ssd = read_ssd(path, validate=True)                          # SSD and bound SSVs against the XSDs
    assert [e.name for e in ssd.system.elements] == ["robot", "terrain", "controller"]
    assert len(ssd.system.connections) == len(connections(spec.coupling))
    values = {p.name: p.value for p in read_ssv(path, resource=ssp.SSV_PATH, validate=True).parameters}
    assert values["controller.mode"] == "1" and float(values["robot.vx0"]) == 1.0
    assert float(values["controller.h_des"]) == 0.32 and values["terrain.profile"] == ssp.PROFILE_PATH
    for element in ssd.system.elements:            # where ecos and libcosim read them
        sources = [b.source for b in element.parameterBindings]
        assert sources == [ssp.component_ssv_path(element.name)]
        own = {p.name: p.value for p in read_ssv(path, resource=sources[0], validate=True).parameters}
        assert own == {k.split(".", 1)[1]: v for k, v in values.items() if k.startswith(element.name + ".")}
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        assert {"resources/robot.fmu", "resources/terrain.fmu", "resources/controller.fmu", ssp.PROFILE_PATH} <= names
        ssd_text = zf.read("SystemStructure.ssd").decode()
    assert 'DefaultExperiment' in ssd_text and 'stopTime="0.9"' in ssd_text
    # unconnected inputs are no connectors (engines would write zeros into them every step)
    assert 'name="h_des"' not in ssd_text


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Ours, ecos and libcosim on the Fig. 7 MP and x-MP runs; ours and fmpy on uniform ground."""
    from conftest import require_ecos, require_libcosim
    require_ecos()
    require_libcosim()
    out = {}
    for run in ("mp", "xmp"):
        work = tmp_path_factory.mktemp(run)
        spec = fig7(run)
        path = ssp.export_ssp(spec, str(work / "fig7.ssp"))
        out["ours", run] = run_cosim(spec, str(work), progress=False)
        for name, fn in (("ecos", foreign.run_ecos), ("libcosim", libcosim.run_libcosim)):
            report = {}
            out[name, run] = fn(spec, str(work), ssp_path=path, report=report)
            out[name, run].report = report
        out["expected", run] = foreign.bound_parameters(path)
    work = tmp_path_factory.mktemp("uniform")
    spec = uniform(fig7("xmp"))
    path = ssp.export_ssp(spec, str(work / "uniform.ssp"))
    out["ours", "uniform"] = run_cosim(spec, str(work), progress=False)
    report = {}
    out["fmpy", "uniform"] = foreign.run_fmpy_ssp(spec, str(work), ssp_path=path, report=report)
    out["fmpy", "uniform"].report = report
    out["expected", "uniform"] = foreign.bound_parameters(path)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("engine, run", [("ecos", "mp"), ("ecos", "xmp"), ("libcosim", "mp"), ("libcosim", "xmp"),
                                         ("fmpy", "uniform")])
def test_engines_apply_every_parameter_of_the_ssp(runs, engine, run):
    read_back = runs[engine, run].report["parameters"]
    expected = runs["expected", run]
    assert foreign.parameter_mismatches(expected, read_back) == []
    assert sum(len(v) for v in expected.values()) >= 10
    # the four the engines used to ignore
    assert read_back["robot.max_substep"] == 4e-4 and read_back["controller.meters"] == 1
    assert read_back["controller.mode"] == {"mp": 0, "xmp": 1, "uniform": 1}[run]
    if run != "uniform":
        assert read_back["terrain.profile"] == ssp.PROFILE_PATH


OFF_DEFAULT = {"robot": {"max_substep": 3e-4, "max_substep_flight": 4e-4, "y0": 0.33, "vx0": 0.9, "gamma0": 0.01,
                         "M": 4.1, "F_stick": 6.0},
               "terrain": {"k_g": 3.5e5, "c_a": 0.25, "n": 1.4, "a": 0.1, "beta": 1.2, "ye_rule": 1,
                           "footprint": 0.02},
               "controller": {"mode": 0, "meters": 0, "kp": 140.0, "kd": 2.5, "F_contact": 6.0}}
"""A value off the FMU's start value for parameters of every type and component: a read-back
that equals these was applied by the engine, not left at the FMU's default."""


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["ecos", "libcosim", "fmpy"])
def test_engines_apply_parameters_that_differ_from_the_fmu_defaults(tmp_path, engine):
    from conftest import require_ecos, require_libcosim
    {"ecos": require_ecos, "libcosim": require_libcosim, "fmpy": lambda: None}[engine]()
    spec = uniform(fig7(t_end=0.002))
    for comp, values in OFF_DEFAULT.items():
        getattr(spec, comp).update(values)
    spec.setpoints = dict(spec.setpoints, h_des=0.31, vx_des=0.7)
    path = ssp.export_ssp(spec, str(tmp_path / "off.ssp"))
    starts = {}
    from fmpy import read_model_description
    for comp in ORDER:
        md = read_model_description(str(Path(ssp.build.FMU_DIR) / ("%s.fmu" % comp)))
        starts.update({"%s.%s" % (comp, v.name): v.start for v in md.modelVariables})
    expected = foreign.bound_parameters(path)
    for comp, items in expected.items():      # the test's premise: nothing is at its default
        for name, _vtype, value in items:
            assert float(starts["%s.%s" % (comp, name)]) != float(value), "%s.%s" % (comp, name)
    report = {}
    fn = {"ecos": foreign.run_ecos, "libcosim": libcosim.run_libcosim, "fmpy": foreign.run_fmpy_ssp}[engine]
    fn(spec, str(tmp_path), ssp_path=path, report=report)
    assert foreign.parameter_mismatches(expected, report["parameters"]) == []
    assert sum(len(v) for v in expected.values()) == sum(len(v) for v in OFF_DEFAULT.values()) + 2


@pytest.mark.slow
@pytest.mark.parametrize("engine, run", [("ecos", "mp"), ("ecos", "xmp"), ("libcosim", "mp"), ("libcosim", "xmp"),
                                         ("fmpy", "uniform")])
def test_engines_agree_with_our_jacobi_master(runs, engine, run):
    ours, theirs = runs["ours", run], runs[engine, run]
    assert theirs.outcome.ok, theirs.outcome.describe()
    assert [h["hop"] for h in ours.hops] == [0, 1, 2, 3]
    assert [h["hop"] for h in theirs.hops] == [0, 1, 2, 3], "ran to the end, nothing crashed or fell"
    # hop 0 is the initial state, sampled at t = 0 by ours and ecos and after the first step by
    # libcosim and fmpy (they record after stepping): compare the apexes the engines computed
    tol = FMPY_TOL if engine == "fmpy" else APEX_TOL
    for a, b in zip(ours.hops[1:], theirs.hops[1:]):
        assert b["apex_height"] == pytest.approx(a["apex_height"], abs=tol)
        assert b["apex_vx"] == pytest.approx(a["apex_vx"], abs=tol)
        assert b["t"] == pytest.approx(a["t"], abs=2e-5 if engine == "fmpy" else 1e-9)   # fmpy: 4.6e-6 s


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["ecos", "libcosim"])
def test_the_mp_run_is_the_mp(runs, engine):
    """The MP and the x-MP part after the first gait; each engine's MP run is our MP, not our
    x-MP (ecos once ran the x-MP as the MP)."""
    gap = max(abs(a["apex_height"] - b["apex_height"]) for a, b in zip(runs["ours", "mp"].hops, runs["ours", "xmp"].hops))
    assert gap > 100 * APEX_TOL
    for a, b in zip(runs["ours", "mp"].hops[1:], runs[engine, "mp"].hops[1:]):
        assert b["apex_height"] == pytest.approx(a["apex_height"], abs=APEX_TOL)


def test_fmpy_refuses_an_ssp_with_a_string_parameter(tmp_path):
    spec = fig7()
    path = ssp.export_ssp(spec, str(tmp_path / "fig7.ssp"))
    with pytest.raises(foreign.ParametersNotApplied, match="terrain.profile"):
        foreign.run_fmpy_ssp(spec, str(tmp_path), ssp_path=path)


def test_parameter_mismatches_names_each_one():
    expected = {"robot": [("max_substep", "Real", 4e-4)], "terrain": [("profile", "String", "p.toml")],
                "controller": [("mode", "Integer", 0)]}
    got = {"robot.max_substep": 2e-5, "terrain.profile": "", "controller.mode": 0}
    bad = foreign.parameter_mismatches(expected, got)
    assert len(bad) == 2 and "robot.max_substep = 2e-05 in the engine, 0.0004 in the SSP" in bad[0]
    assert "terrain.profile" in bad[1]


def bad_parameter(run="xmp"):
    spec = fig7(run, t_end=0.01)
    spec.robot["M"] = -1.0
    return spec


@pytest.mark.slow
def test_ecos_stops_at_an_fmu_error_with_its_message(tmp_path):
    from conftest import require_ecos
    require_ecos()
    res = foreign.run_ecos(bad_parameter(), str(tmp_path))
    assert res.outcome.reason == "fmu_error" and res.outcome.who == "robot" and res.outcome.status == 3
    assert "robot parameter M = -1.0" in res.outcome.message and res.outcome.steps == 0


@pytest.mark.slow
def test_ecos_stops_at_a_fall_during_the_run(tmp_path):
    """Status read after every step: an open-loop run that falls stops at the step of the fall
    with the robot's reason, as our master stops."""
    from conftest import require_ecos
    require_ecos()
    spec = fig7(t_end=1.5, max_hops=0)
    spec.controller = {"mode": 2, "gamma_td_fixed": -0.26, "tau_s_fixed": 0.0}
    ours = run_cosim(spec, str(tmp_path), progress=False)
    assert ours.outcome.reason == "fall", ours.outcome.describe()
    res = foreign.run_ecos(spec, str(tmp_path))
    assert res.outcome.reason == "fall" and res.outcome.who == "robot"
    assert res.outcome.t == pytest.approx(ours.outcome.t, abs=1e-9)
    # the same reason (ecos sums its time, so the time in the message may differ in the last digits)
    assert res.outcome.message.split(": ", 1)[1] == ours.outcome.message.split(": ", 1)[1]
    assert "leg angle" in res.outcome.message


@pytest.mark.slow
def test_libcosim_stops_at_an_fmu_error_with_its_message(tmp_path):
    """libcosim ends its process at an fmi2Error; the child process dies, the parent says why."""
    from conftest import require_libcosim
    require_libcosim()
    res = libcosim.run_libcosim(bad_parameter(), str(tmp_path))
    assert res.outcome.reason == "fmu_error" and res.outcome.who == "robot"
    assert "robot parameter M = -1.0" in res.outcome.message


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["ecos", "libcosim"])
def test_hopper_run_with_a_foreign_master_writes_the_usual_results(tmp_path, capsys, engine):
    from conftest import require_ecos, require_libcosim
    (require_ecos if engine == "ecos" else require_libcosim)()
    text = (ROOT / "scenarios" / "fig5.toml").read_text().replace("t_end = 0.4", "t_end = 0.2")
    scen = tmp_path / "drop.toml"
    scen.write_text(text)
    out = tmp_path / "out"
    assert cli.main(["run", str(scen), "--out", str(out), "--master", engine, "--quiet"]) == 0
    for name in ("fig5.csv", "hops.csv", "hops.png"):
        assert (out / name).exists()
    assert "fig5" in capsys.readouterr().out


def test_export_ssp_cli_and_bad_run_name(tmp_path, capsys):
    target = tmp_path / "x.ssp"
    assert cli.main(["export-ssp", "fig7", "-o", str(target), "--run", "mp"]) == 0
    assert target.exists() and read_ssd(str(target), validate=True)
    assert cli.main(["export-ssp", "fig7", "-o", str(target), "--run", "nope"]) == 2
    assert "nope" in capsys.readouterr().err


def test_order_is_the_gauss_seidel_order():
    assert ORDER == ("robot", "terrain", "controller") or list(ORDER) == ["robot", "terrain", "controller"]


@pytest.mark.parametrize("engine", ["ecos", "libcosim", "fmpy-ssp"])
def test_an_ssp_engine_refuses_a_run_that_changes_its_set_points(tmp_path, engine, capsys):
    """The SSP carries only the initial set points: Fig. 7 in ecos used to run with h_des = 0.32 m
    throughout (31.8 mm off the reference's apexes after x = 4 m, 72 hops instead of 66), without
    a word. Now the run is refused before anything runs (exit 2, the reason named), and the
    export warns."""
    spec = copy.deepcopy(next(r for r in load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs if r.name == "xmp"))
    with pytest.raises(foreign.ScheduleNotApplied, match="changes its set points 2 times"):
        engines.runner(engine)(spec, str(tmp_path))
    assert not list(tmp_path.iterdir())                       # nothing exported, nothing run
    assert cli.main(["run", "fig7", "--master", engine, "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "engine %r runs the exported SSP" % engine in err and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()
    assert cli.main(["export-ssp", "fig7", "-o", str(tmp_path / "f.ssp")]) == 0
    assert "changes its set points 2 times" in capsys.readouterr().err
