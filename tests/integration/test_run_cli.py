"""End to end: `hopper run` on short scenarios, failures, scenario validation, compare."""
import csv

import pytest

from orchestrator.app import cli
from orchestrator.runs.hops import HOPS_COLUMNS
from orchestrator.runs.spec import ScenarioError, parse_scenario

SHORT = """
name = "short"
[run]
t_end = 0.5
max_hops = 1
decimation = 20
[robot]
vx0 = 0.5
[controller]
mode = 2
gamma_td_fixed = 0.05
[[runs]]
name = "a"
[[runs]]
name = "b"
controller = { tau_s_fixed = -0.5 }
"""


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_hopper_run_writes_runs_hops_plots_and_summary(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["run", write(tmp_path, SHORT), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "a " in text and "b " in text and "hops.csv" in text
    for name in ("a.csv", "b.csv", "hops.csv", "hops.png", "torque.png", "force_penetration.png", "energy.png"):
        assert (out / name).exists(), name
    hops = rows(out / "hops.csv")
    assert tuple(hops[0].keys()) == HOPS_COLUMNS
    assert {r["run"] for r in hops} == {"a", "b"} and max(int(r["hop"]) for r in hops) == 1
    run_a = rows(out / "a.csv")
    assert {"time", "robot.y", "terrain.F_g", "controller.tau"} <= set(run_a[0])
    assert float(run_a[-1]["time"]) > 0.1
    assert "finished" in (out / "a.outcome.txt").read_text()


def test_reference_engine_writes_the_same_files_and_compare_reads_them(tmp_path, capsys):
    a, b = tmp_path / "co", tmp_path / "ref"
    path = write(tmp_path, SHORT)
    assert cli.main(["run", path, "--out", str(a), "--quiet"]) == 0
    assert cli.main(["run", path, "--out", str(b), "--quiet", "--engine", "reference"]) == 0
    assert tuple(rows(b / "hops.csv")[0].keys()) == HOPS_COLUMNS
    capsys.readouterr()
    assert cli.main(["compare", str(a), str(b)]) == 0
    text = capsys.readouterr().out
    assert "max |d_apex|" in text
    worst = float(text.split("max |d_apex| = ")[1].split(" mm")[0])
    assert worst < 1.0


def test_a_fall_stops_cleanly_keeps_what_it_had_and_exits_with_3(tmp_path, capsys):
    falling = SHORT.replace("[robot]\nvx0 = 0.5", "[robot]\nvx0 = 0.5\ny_fall = 0.295").replace(
        '[[runs]]\nname = "a"\n[[runs]]\nname = "b"\ncontroller = { tau_s_fixed = -0.5 }\n', "")
    out = tmp_path / "fall"
    code = cli.main(["run", write(tmp_path, falling), "--out", str(out), "--quiet"])
    assert code == 3
    text = capsys.readouterr().out
    assert "fall" in text and "robot" in text and "body height" in text
    outcome = (out / "short.outcome.txt").read_text()
    assert outcome.startswith("fall: robot at t =")
    data = rows(out / "short.csv")
    assert len(data) > 3 and float(data[-1]["time"]) > 0.0


@pytest.mark.parametrize("text, words", [
    ("[run]\nstepp = 1e-4\n", "unknown key 'stepp'"),
    ("[run]\nstep = 'fast'\n", "step = 'fast'"),
    ("[run]\nstep = 5.0\n", "step = 5.0"),
    ("[robot]\nmass = 4\n", "unknown key 'mass'"),
    ("[terrain]\nk_g = true\n", "k_g = True"),
    ("[controller]\nmode = 1.5\n", "mode = 1.5"),
    ("[run]\nalgorithm = 'newton'\n", "algorithm = 'newton'"),
    ("[setpoints]\n[[setpoints.change]]\nhop = 3\n", "no set point"),
    ("[terrain]\nprofile = 'missing.toml'\n", "profile = 'missing.toml': no such file"),
    ("bogus = 1\n", "unknown key 'bogus'"),
    ("[run]\nstep = 2e-4\nstep_stance = 3e-4\n", "step_stance = 0.0003: must be a whole multiple of step"),
    ("[run]\nstep = 2e-4\nstep_flight = 1e-4\n", "step_flight = 0.0001: must be a whole multiple of step"),
    ("[run]\nstep_flight = -1.0\n", "step_flight = -1.0"),
    ("[run]\ncoupling = 'implicit'\n", "coupling = 'implicit'"),
    ("[controller]\nmeters = 2.5\n", "meters = 2.5"),
    ("[controller]\ntau_max = 5.0\n", "controller tau_max = 5.0 is below robot tau_max = 10.0"),
])
def test_bad_scenarios_are_rejected_naming_the_key(tmp_path, capsys, text, words):
    code = cli.main(["run", write(tmp_path, text), "--out", str(tmp_path / "o"), "--quiet"])
    assert code == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "o").exists(), "nothing ran"


def test_setpoint_schedule_by_hop_and_time():
    from orchestrator.runs.spec import setpoints_at
    spec = parse_scenario({"setpoints": {"h_des": 0.32, "change": [{"hop": 3, "h_des": 0.33},
                                                                   {"t": 2.0, "vx_des": 0.5}]}}).runs[0]
    assert setpoints_at(spec, 0, 0.0) == {"h_des": 0.32, "vx_des": 0.8}
    assert setpoints_at(spec, 3, 1.0) == {"h_des": 0.33, "vx_des": 0.8}
    assert setpoints_at(spec, 1, 2.5) == {"h_des": 0.32, "vx_des": 0.5}
    spec_x = parse_scenario({"setpoints": {"change": [{"x": 4.0, "h_des": 0.33}]}}).runs[0]
    assert setpoints_at(spec_x, 50, 9.0, 3.9)["h_des"] == 0.32
    assert setpoints_at(spec_x, 0, 0.0, 4.0)["h_des"] == 0.33
    with pytest.raises(ScenarioError, match="exactly one of hop, t and x"):
        parse_scenario({"setpoints": {"change": [{"hop": 1, "t": 1.0, "h_des": 0.3}]}})
