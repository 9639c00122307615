"""orchestrator.api: the README's example and docs/api.md's run exactly as written (in a
temporary working folder), their results checked against the command line on the equivalent
scenario file and against closed forms; then each function's checks and errors."""
import csv
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import orchestrator.api as hopper
from orchestrator.app import cli
from orchestrator.runs.spec import load_scenario, parse_scenario, tomllib

ROOT = Path(__file__).resolve().parents[2]


def python_blocks(path: Path, heading: str | None = None) -> list[str]:
    """The ```python blocks of a Markdown file (under `heading` up to the next heading of its
    level, when given)."""
    text = path.read_text(encoding="utf-8")
    if heading is not None:
        start = text.index("\n" + heading + "\n")
        level = heading.split(" ")[0]
        end = text.find("\n" + level + " ", start + len(heading) + 2)
        text = text[start:end if end > 0 else None]
    return re.findall(r"^```python\n(.*?)^```", text, re.S | re.M)


def run_blocks(blocks, where) -> dict:
    namespace = {"__name__": "__main__"}   # as a script run by `python example.py`
    for k, code in enumerate(blocks):
        exec(compile(code, "%s[%d]" % (where, k), "exec"), namespace)
    return namespace


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --- the README's example ------------------------------------------------------------------------------
def test_the_readme_example_runs_as_written(tmp_path, monkeypatch, capsys):
    blocks = python_blocks(ROOT / "README.md", "## Python API")
    assert len(blocks) == 1 and "hopper.run(" in blocks[0]
    monkeypatch.chdir(tmp_path)
    ns = run_blocks(blocks, "README.md")
    printed = capsys.readouterr().out
    short, soft = tmp_path / "results" / "fig7_short", tmp_path / "results" / "xmp_soft"

    # the same scenario as a file, through the command line: the same bytes
    text = (ROOT / "scenarios" / "fig7.toml").read_text()
    assert text.count("t_end = 16.0") == 1
    (tmp_path / "fig7_short.toml").write_text(text.replace("t_end = 16.0", "t_end = 2.0"))
    assert cli.main(["run", str(tmp_path / "fig7_short.toml"), "--out", str(tmp_path / "cli"), "--quiet"]) == 0
    for name in ("hops.csv", "mp.csv", "xmp.csv"):
        assert (short / name).read_bytes() == (tmp_path / "cli" / name).read_bytes(), name

    # the DataFrames are the files
    res = ns["res"]
    on_disk = rows(short / "hops.csv")
    assert len(res.hops) == len(on_disk) > 15 and list(res.hops.columns) == list(on_disk[0])
    assert np.allclose(res.hops["apex_height"], [float(r["apex_height"]) for r in on_disk], rtol=1e-12)
    with open(short / "xmp.csv", newline="") as f:
        header = next(csv.reader(f))
    series = ns["xmp"]
    assert series.index.name == "time" and list(series.columns) == header[1:]
    samples = np.loadtxt(short / "xmp.csv", delimiter=",", skiprows=1)
    assert np.array_equal(series.index.to_numpy(), samples[:, 0]) and series.index[-1] == pytest.approx(2.0)
    assert list(res.outcome["reason"]) == ["t_end", "t_end"] and res.ok
    assert "peak ground force %.0f N" % samples[:, header.index("terrain.F_g")].max() in printed

    # the figures: 1 s of run at 25 frames per simulated second, end points included
    assert (short / "plot_robot.y_terrain.F_g.png").stat().st_size > 20_000
    from PIL import Image
    assert Image.open(short / "xmp.gif").n_frames == 26

    # the changed scenario reached the FMUs: uniform ground k_g = 8e4, a = 1 under every hop,
    # and only there permanent deformation (a = 0 in Fig. 7 leaves no crater)
    assert ns["soft"].runs == ("xmp",)
    soft_hops = rows(soft / "hops.csv")
    assert {r["run"] for r in soft_hops} == {"xmp"} and len(soft_hops) >= 6
    assert all(float(r["k_g"]) == 8e4 and float(r["a"]) == 1.0 for r in soft_hops if int(r["hop"]) >= 1)
    plastic = [float(r["E_terrain_plastic"]) for r in soft_hops]
    assert plastic[-1] > 0.5 and all(b > a for a, b in zip(plastic[1:], plastic[2:]))
    assert all(float(r["E_terrain_plastic"]) == 0.0 for r in on_disk)
    assert not (soft / "xmp.profile.toml").exists() and (short / "xmp.profile.toml").exists()


# --- docs/api.md's example -------------------------------------------------------------------------------
def test_the_api_doc_example_runs_as_written(tmp_path, monkeypatch):
    blocks = python_blocks(ROOT / "docs" / "api.md")
    assert len(blocks) == 2
    monkeypatch.chdir(tmp_path)
    ns = run_blocks(blocks, "docs/api.md")
    table = ns["drops"].table
    assert list(table["lambda_r"]) == [1.0, 2.0]
    g, m, h = 9.81, 1.0, 0.5
    # free fall: v_in = sqrt(2 g h); over the impact the ball's kinetic energy and the work of
    # gravity down to the crater's floor y_e go into terrain damping and permanent deformation
    assert np.allclose(table["v_in"], math.sqrt(2 * g * h), rtol=1e-9)
    balance = 0.5 * m * table["v_in"] ** 2 + m * g * table["y_e"] - 0.5 * m * table["v_out"] ** 2
    assert np.allclose(balance, table["E_damping"] + table["E_plastic"], rtol=1e-7)
    assert table["y_e"][0] == 0.0 and table["E_plastic"][0] == 0.0 and table["y_e"][1] > 0.005
    curves = ns["drops"].curves
    assert (curves["F_g"] >= 0).all() and set(curves["lambda_r"]) == {1.0, 2.0}
    assert curves.groupby("lambda_r")["depth"].max().to_numpy() == pytest.approx(table["y_max"], rel=1e-3)

    sw = ns["sw"]
    t = sw.table
    assert sorted(t["terrain.k_g"]) == [1e5, 4e5] and set(t["run.engine"]) == {"reference"}
    assert set(t["outcome"]) <= {"settled", "not_settled"} and (t["hops"] == 6).all()
    assert sum(sw.counts().values()) == 2
    assert len(list((tmp_path / "results" / "api_sweep" / "runs").glob("*.json"))) == 2


# --- scenarios -------------------------------------------------------------------------------------------
def test_shipped_scenarios_and_the_ways_to_name_one(tmp_path):
    names = hopper.scenarios()
    assert names == sorted(p.stem for p in (ROOT / "scenarios").glob("*.toml"))
    by_name, by_path = hopper.scenario("fig7"), hopper.scenario(ROOT / "scenarios" / "fig7.toml")
    assert by_name.runs == by_path.runs == ("mp", "xmp") and by_name.specs == by_path.specs
    assert by_name.specs == load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs
    inline = hopper.scenario({"name": "mine", "run": {"t_end": 1.0}, "runs": [{"name": "a"}, {"name": "b"}]})
    assert inline.name == "mine" and inline.runs == ("a", "b") and inline.specs[1].t_end == 1.0
    with pytest.raises(hopper.ScenarioError, match=r"no scenario 'fig9' \(no such file\); shipped: fig2, "):
        hopper.scenario("fig9")
    with pytest.raises(hopper.ScenarioError, match=r"scenario\(12\): give a shipped name"):
        hopper.scenario(12)
    with pytest.raises(hopper.ScenarioError, match=r"scenario\(dict\): \[robot\]: unknown key 'mass'"):
        hopper.scenario({"robot": {"mass": 4.0}})


def test_with_params_equals_the_same_change_made_in_the_file():
    fig7 = hopper.scenario("fig7")
    changed = fig7.with_params("mp", controller={"kp": 100.0}, robot={"vx0": np.float64(0.9)},
                               run_options={"t_end": 3.0})
    with open(ROOT / "scenarios" / "fig7.toml", "rb") as f:
        data = tomllib.load(f)
    data["runs"][0]["controller"]["kp"] = 100.0
    data["runs"][0]["robot"] = {"vx0": 0.9}
    data["runs"][0]["run"] = {"t_end": 3.0}
    expected = parse_scenario(data, str(ROOT / "scenarios" / "fig7.toml")).runs
    assert changed.specs == expected
    assert changed.specs[1] == fig7.specs[1] and changed.specs[0] != fig7.specs[0]
    assert fig7.specs == load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs, "the original is unchanged"
    assert type(changed.specs[0].robot["vx0"]) is float


def test_with_params_removes_keys_and_swaps_profile_and_regions(tmp_path):
    fig7 = hopper.scenario("fig7")
    uniform = fig7.with_params(terrain={"segment": None, "k_g": 1e5})
    assert all("segment" not in s.terrain and s.terrain["k_g"] == 1e5 for s in uniform.specs)
    profile = tmp_path / "ground.toml"
    profile.write_text("[[segment]]\nx_end = 1.0\nk_g = 3e5\n\n[[segment]]\nk_g = 9e4\n")
    from_file = fig7.with_params(terrain={"profile": str(profile)})
    assert all("segment" not in s.terrain and s.terrain["profile"] == str(profile) for s in from_file.specs)
    back = from_file.with_params(terrain={"segment": [{"k_g": 2e5}]})
    assert all("profile" not in s.terrain for s in back.specs)
    sp = fig7.with_params(setpoints={"h_des": 0.31, "change": []})
    assert all(s.setpoints == {"h_des": 0.31, "vx_des": 0.8} and s.schedule == [] for s in sp.specs)
    assert len(fig7.specs[0].schedule) == 2
    renamed = fig7.with_params(name="fig7_b")
    assert renamed.name == "fig7_b" and renamed.specs == fig7.specs
    assert fig7.select("xmp", "mp").runs == ("xmp", "mp")


@pytest.mark.parametrize("kwargs, message", [
    ({"robot": {"M": -1.0}}, r"fig7.with_params\(robot=\{'M': -1.0\}\), run 'mp': \[robot\] robot parameter "
                             r"M = -1.0: must be positive"),
    ({"robot": {"Mass": 4.0}}, r"\[robot\]: unknown key 'Mass' \(allowed: F_stick, L, M"),
    ({"run_options": {"t_end": "long"}}, r"\[run\]: t_end = 'long': must be a finite number"),
    ({"controller": {"mode": 1.5}}, r"\[controller\]: mode = 1.5: must be an integer"),
    ({"run": "nope", "robot": {"M": 3.0}}, r"with_params\(run='nope'\): scenario fig7 has runs mp, xmp"),
    ({"terrain": {"profile": "nowhere.toml"}}, r"profile = 'nowhere.toml': no such file"),
    ({"terrain": 4e5}, r"with_params\(terrain=400000.0\): give a dict of terrain values"),
    ({"name": "../x"}, r"name = '../x': must be 1-100 letters"),
    ({"setpoints": {"h_des": 0.0}}, r"h_des = 0.0: must be a positive apex height in m"),
])
def test_with_params_refuses_bad_values_naming_them(kwargs, message):
    with pytest.raises(hopper.ScenarioError, match=message):
        hopper.scenario("fig7").with_params(**kwargs)


def test_select_and_params_name_the_runs_there_are():
    fig7 = hopper.scenario("fig7")
    with pytest.raises(hopper.ScenarioError, match=r"select\(run='xpm'\): scenario fig7 has runs mp, xmp"):
        fig7.select("xpm")
    with pytest.raises(hopper.ScenarioError, match=r"select\('xmp', 'xmp'\): a run is named twice"):
        fig7.select("xmp", "xmp")
    with pytest.raises(hopper.ScenarioError, match=r"params\(\): scenario fig7 has runs mp, xmp: name one"):
        fig7.params()
    p = fig7.params("xmp")
    assert p["controller"] == {"mode": 1} and p["run"]["t_end"] == 16.0 and p["setpoints"]["h_des"] == 0.32
    p["controller"]["mode"] = 0
    assert fig7.params("xmp")["controller"] == {"mode": 1}, "a copy"


# --- runs, results, sweeps, the terrain alone: errors ---------------------------------------------------------
def test_run_refuses_an_unknown_engine_and_bad_jobs_before_anything_runs(tmp_path):
    with pytest.raises(hopper.ScenarioError, match=r"run\(engine='warp'\): must be one of cosim, reference"):
        hopper.run("fig7", out=str(tmp_path / "x"), engine="warp")
    with pytest.raises(hopper.ScenarioError, match=r"run\(jobs=0\): must be a whole number >= 1"):
        hopper.run("fig7", out=str(tmp_path / "x"), jobs=0)
    assert not (tmp_path / "x").exists()


def test_results_of_a_folder_and_its_errors(viz_results, tmp_path):
    res = hopper.results(viz_results)
    assert res.runs == ["xmp", "mp"]
    assert set(res.hops["run"]) == {"xmp", "mp"} and res.outcome.loc["xmp", "reason"] in ("t_end", "stop")
    assert res.outcome.loc["mp", "wall"] == 0.0
    with pytest.raises(hopper.ResultsError, match=r"series\(\): .* has runs xmp, mp: name one"):
        res.series()
    with pytest.raises(hopper.ResultsError, match=r"series\('pm'\): .* has runs xmp, mp"):
        res.series("pm")
    with pytest.raises(hopper.ResultsError, match=r"plot\(\): name at least one variable"):
        res.plot()
    with pytest.raises(hopper.ResultsError, match=r"unknown variable robot.z"):
        res.plot("robot.z")
    with pytest.raises(hopper.ResultsError, match=r"no such directory"):
        hopper.results(tmp_path / "none")
    copy = tmp_path / "copy"
    shutil.copytree(viz_results, copy)
    figures = hopper.results(copy).figures()
    assert [Path(p).name for p in figures] == ["hops.png", "torque.png", "force_penetration.png", "energy.png"]


@pytest.mark.parametrize("kwargs, message", [
    ({"lambda_r": 0.5}, r"terrain_alone\(lambda_r=0.5\): terrain parameter lambda_r_fixed = 0.5: must be >= "),
    ({"lambda_r": "x"}, r"terrain_alone\(lambda_r='x'\): give a number"),
    ({"lambda_r": []}, r"terrain_alone\(lambda_r=\[\]\): give a number"),
    ({"lambda_r": [1.0], "k_g": -1.0}, r"terrain parameter k_g = -1.0: must be positive"),
    ({"height": 0.0}, r"terrain_alone\(height=0.0\): must be a positive number"),
])
def test_terrain_alone_refuses_bad_values_naming_them(kwargs, message):
    with pytest.raises(hopper.ScenarioError, match=message):
        hopper.terrain_alone(**kwargs)


@pytest.mark.parametrize("grid, message", [
    ({}, r"sweep\(grid=\{\}\): give a dict of axes"),
    ({"terrain.kg": [1e5]}, r"unknown key 'terrain.kg': not a scenario key"),
    ({"terrain.k_g": [1e5]}, r"every terrain region of the base sets k_g.*with_params\(terrain=\{'segment': None\}\)"),
    ({"robot.M": [-1.0]}, r"'robot.M' = -1.0: .*M = -1.0: must be positive"),
])
def test_sweep_refuses_a_bad_grid_before_anything_runs(grid, message, tmp_path):
    with pytest.raises(hopper.SweepError, match=message):
        hopper.sweep("fig8", grid, out=str(tmp_path / "sw"))
    assert not (tmp_path / "sw").exists()


def test_a_script_that_sweeps_without_a_main_guard_is_told_so(tmp_path):
    import os
    import subprocess
    import sys
    script = tmp_path / "noguard.py"
    script.write_text("import orchestrator.api as hopper\n"
                      "base = hopper.scenario('fig8').select('xmp').with_params(terrain={'segment': None},\n"
                      "                                                        run_options={'t_end': 0.5})\n"
                      "hopper.sweep(base, {'terrain.k_g': [1e5, 2e5]}, engine='reference', workers=1,\n"
                      "             out='results/noguard')\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("orchestrator.studies.sweep.SweepError: sweep(): the worker processes did not start")
    assert 'under `if __name__ == "__main__":`' in last
    assert "sweep() called while a worker process imports the script" in proc.stderr
    assert not list((tmp_path / "results" / "noguard" / "runs").glob("*.json"))
