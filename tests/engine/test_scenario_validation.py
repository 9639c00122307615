"""Scenario files: unknown keys at every level, wrong types and out-of-range values are refused
by load_scenario, before anything runs, with a ScenarioError naming the key (and the value).
Sweep files (issue 8, orchestrator/sweep.py) live on another branch and are not tested here.

The rules asserted are those of the scenario docstring, the public interface (docs/fmus.md) and the parameter
docstrings (e.g. masses and stiffnesses positive, step in [1e-7, 0.1] s).
"""
import pytest

from orchestrator.app import cli
from orchestrator.runs.spec import ScenarioError, load_scenario, parse_scenario

BAD = [
    # unknown keys, level by level
    ("bogus = 1\n", ["unknown key 'bogus'"]),
    ("[run]\nstepp = 1e-4\n", ["[run]", "unknown key 'stepp'"]),
    ("[robot]\nmass = 4.0\n", ["[robot]", "unknown key 'mass'"]),
    ("[terrain]\nstiffness = 1e5\n", ["[terrain]", "unknown key 'stiffness'"]),
    ("[controller]\ngain = 1.0\n", ["[controller]", "unknown key 'gain'"]),
    ("[setpoints]\nh = 0.3\n", ["[setpoints]", "unknown key 'h'"]),
    ("[[setpoints.change]]\nhop = 1\nh_des = 0.3\nwhen = 2\n", ["change[0]", "unknown key 'when'"]),
    ("[[runs]]\nname = 'a'\nextra = 1\n", ["runs[0]", "unknown key 'extra'"]),
    ("[[runs]]\nname = 'a'\nrobot = { mass = 1.0 }\n", ["runs[0].robot", "unknown key 'mass'"]),
    ("[[runs]]\nname = 'a'\nrun = { t_stop = 1.0 }\n", ["runs[0].run", "unknown key 't_stop'"]),
    ("[[terrain.segment]]\nx_end = 1.0\n[[terrain.segment]]\nhardness = 2\n", ["segment[1]", "unknown key 'hardness'"]),
    # wrong types
    ("name = 3\n", ["name = 3"]),
    ("[run]\nstep = 'fast'\n", ["step = 'fast'"]),
    ("[run]\nt_end = true\n", ["t_end = True"]),
    ("[run]\nmax_hops = 2.5\n", ["max_hops = 2.5", "integer"]),
    ("[run]\nrecord = 'robot.y'\n", ["record = 'robot.y'"]),
    ("[robot]\nM = '4'\n", ["M = '4'"]),
    ("[terrain]\nye_rule = 1.0\n", ["ye_rule = 1.0"]),
    ("[controller]\nmode = true\n", ["mode = True"]),
    ("[setpoints]\nh_des = [0.3]\n", ["h_des = [0.3]"]),
    ("runs = 3\n", ["runs must be a non-empty array"]),
    ("[terrain]\nsegment = 5\n", ["segment must be an array"]),
    # non-finite numbers (TOML has nan and inf)
    ("[run]\nstep = nan\n", ["step = nan"]),
    ("[robot]\nk = inf\n", ["k = inf"]),
    ("[setpoints]\nvx_des = -inf\n", ["vx_des = -inf"]),
    # out of range: run options
    ("[run]\nstep = -1e-4\n", ["step = -0.0001"]),
    ("[run]\nstep = 0.0\n", ["step = 0.0"]),
    ("[run]\nt_end = 0.0\n", ["t_end = 0.0"]),
    ("[run]\nt_end = -5.0\n", ["t_end = -5.0"]),
    ("[run]\ndecimation = 0\n", ["decimation = 0"]),
    ("[run]\nflight_lookahead = 1\n", ["flight_lookahead = 1", "must be"]),
    ("[run]\nmax_hops = -1\n", ["max_hops = -1"]),
    ("[run]\nengine = 'matlab'\n", ["engine = 'matlab'"]),
    ("[run]\ncoupling = 'magic'\n", ["coupling = 'magic'"]),
    ("[run]\nt_end = 1e-3\nstep = 0.01\n", ["step = 0.01", "t_end"]),
    ("[run]\nrecord = ['robot.nosuch']\n", ["record entry 'robot.nosuch'", "'nosuch'"]),
    ("[run]\nrecord = ['ground.F_g']\n", ["record = ['ground.F_g']"]),
    ("[run]\nrecord = ['terrain.F_g.x']\n", ["record"]),
    # out of range: parameters, through the kernels' own rules
    ("[robot]\nM = 0.0\n", ["[robot]", "M = 0.0"]),
    ("[robot]\nm = -0.1\n", ["m = -0.1"]),
    ("[robot]\nk = -12000.0\n", ["k = -12000.0"]),
    ("[robot]\ngamma_fall = 2.0\n", ["gamma_fall = 2.0"]),
    ("[robot]\nmax_substep = 0.0\n", ["max_substep = 0.0"]),
    ("[terrain]\nk_g = -4e5\n", ["[terrain]", "k_g = -400000.0"]),
    ("[terrain]\nn = 0.0\n", ["n = 0.0"]),
    ("[terrain]\nye_rule = 2\n", ["ye_rule = 2"]),
    ("[terrain]\nn = 0.5\nye_rule = 1\n", ["n = 0.5 with ye_rule = 1"]),
    ("[terrain]\nmemory_capacity = 0\n", ["memory_capacity = 0"]),
    ("[terrain]\nlambda_c_fixed = 0.5\nlambda_r_fixed = 2.0\n", ["lambda_c_fixed = 0.5"]),
    ("[[terrain.segment]]\nx_end = 1.0\nk_g = -1.0\n[[terrain.segment]]\n", ["segment[0]", "k_g = -1.0"]),
    ("[controller]\nmode = 5\n", ["[controller]", "mode = 5"]),
    ("[controller]\nkp = -1.0\n", ["kp = -1.0"]),
    ("[controller]\nident = 3\n", ["ident = 3"]),
    ("[[runs]]\nname = 'a'\nterrain = { c_a = -0.2 }\n", ["runs[0]", "c_a = -0.2"]),
    # out of range: set points
    ("[setpoints]\nh_des = -0.3\n", ["h_des = -0.3"]),
    ("[[setpoints.change]]\nhop = -2\nh_des = 0.3\n", ["hop = -2"]),
    ("[[setpoints.change]]\nt = -1.0\nvx_des = 0.5\n", ["t = -1.0"]),
    # names become file names
    ("name = '../escape'\n", ["name = '../escape'"]),
    ("[[runs]]\nname = '/etc/x'\n", ["runs[0]", "name = '/etc/x'"]),
    ("[[runs]]\nname = ''\n", ["name = ''"]),
    ("[[runs]]\nname = 'a'\n[[runs]]\nname = 'a'\n", ["runs[1]", "used twice"]),
]


@pytest.mark.parametrize("text, words", BAD, ids=[t.strip().replace("\n", " | ")[:60] for t, _ in BAD])
def test_bad_scenario_is_refused_naming_the_key(tmp_path, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(str(path))
    msg = str(err.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, msg


def test_the_shipped_scenarios_are_valid():
    from pathlib import Path
    for path in sorted((Path(__file__).resolve().parents[2] / "scenarios").glob("*.toml")):
        assert load_scenario(str(path)).runs


def test_valid_edge_values_are_accepted():
    s = parse_scenario({"run": {"step": 1e-7, "t_end": 1e-7, "decimation": 1, "max_hops": 0,
                                "record": ["robot.W_ground", "terrain.E_stored"]},
                        "robot": {"b": 0.0, "g": 0.0}, "terrain": {"c_a": 0.0, "a": 0.0, "lambda_c_fixed": 0.0,
                                                                   "lambda_r_fixed": 0.0},
                        "runs": [{"name": "a.b-c_1"}]})
    assert s.runs[0].name == "a.b-c_1" and s.runs[0].record == ["robot.W_ground", "terrain.E_stored"]


def test_a_refused_scenario_runs_nothing_and_writes_nothing(tmp_path, capsys):
    """Valid keys first, one bad parameter deep in the second run: no FMU is built or run."""
    path = tmp_path / "s.toml"
    path.write_text("[run]\nt_end = 0.1\n[[runs]]\nname = 'ok'\n[[runs]]\nname = 'bad'\nrobot = { L = -0.3 }\n")
    code = cli.main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert "runs[1]" in err and "L = -0.3" in err
    assert not (tmp_path / "o").exists()
