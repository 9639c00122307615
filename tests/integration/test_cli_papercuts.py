"""The command line's papercuts, one test each: `hopper report` reuses what is there and says
where it wrote; reference-engine runs show progress; every option of every subcommand has a
help text; a scenario or sweep name that is not shipped lists the shipped ones; `hopper
compare` names the runs found on one side only; a bad value in a file without [[runs]] is not
reported as runs[0]; the examples write their figures into results/; the stability sweep's
comment says what the sweep is."""
import csv
import importlib
import os
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestrator.app import cli
from orchestrator.engine import progress as progress_mod
from orchestrator.runs import execute
from orchestrator.runs.hops import HOPS_COLUMNS
from orchestrator.runs.reference_run import run_reference
from orchestrator.runs.results import load_results
from orchestrator.runs.spec import parse_scenario
from orchestrator.studies.sweep import load_sweep

ROOT = Path(__file__).resolve().parents[2]

TINY = """
name = "tiny"
[run]
t_end = 0.45
max_hops = 2
decimation = 20
[robot]
vx0 = 0.5
[controller]
mode = 2
gamma_td_fixed = 0.05
[[runs]]
name = "mp"
[[runs]]
name = "xmp"
"""


# --- hopper report --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_results(tmp_path_factory):
    """A results folder with runs mp and xmp (the run names of fig7, fig7_paper; fig8 and
    fig8_paper have xmp), plots included."""
    d = tmp_path_factory.mktemp("tiny")
    (d / "tiny.toml").write_text(TINY)
    assert cli.main(["run", str(d / "tiny.toml"), "--out", str(d / "out"), "--quiet"]) == 0
    return d / "out"


def _fake_runner(template, calls):
    def run_scenario(scenario, folder, **kw):
        calls.append(scenario.name)
        shutil.copytree(template, folder, dirs_exist_ok=True)
        return load_results(folder)
    return run_scenario


def test_report_reuses_the_results_there_and_prints_where_it_wrote(tiny_results, tmp_path, monkeypatch, capsys):
    out = tmp_path / "report"
    for name in cli.REPORT_SCENARIOS:
        shutil.copytree(tiny_results, out / name)
    calls = []
    monkeypatch.setattr(execute, "run_scenario", _fake_runner(tiny_results, calls))
    monkeypatch.setattr("orchestrator.app.plots.plot_runs", lambda results, folder: [])
    assert cli.main(["report", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert calls == [], "nothing runs when every folder is complete"
    report = out / "report.md"
    assert captured.out.startswith("wrote %s" % report) and captured.out.count("\n") == 1
    assert "| region |" not in captured.out and "| region |" in report.read_text()
    assert captured.err.count("(--rerun runs it again)") == 4

    os.remove(out / "fig8" / "xmp.outcome.txt")          # fig8 incomplete: that one runs again
    (out / "fig7_paper" / "mp.outcome.txt").write_text("interrupted: by the user at t = 0.1 s (step 3): \n")
    assert cli.main(["report", "--out", str(out)]) == 0
    assert calls == ["fig8", "fig7_paper"]
    assert "running fig8 (cosim) -> %s" % (out / "fig8") in capsys.readouterr().err

    calls.clear()
    assert cli.main(["report", "--out", str(out), "--rerun"]) == 0
    assert calls == list(cli.REPORT_SCENARIOS)


# --- progress of reference-engine runs -------------------------------------------------------------
class FakeClock:
    """perf_counter advancing 0.6 s of wall time per reading: every progress update shows."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        self.now += 0.6
        return self.now


def test_a_reference_engine_run_reports_time_and_hops_as_it_goes(tmp_path, monkeypatch, capsys):
    spec = parse_scenario({"run": {"engine": "reference", "t_end": 0.9}, "robot": {"vx0": 0.8}}, None).runs[0]
    monkeypatch.setattr(progress_mod, "time", FakeClock())
    result = run_reference(spec, str(tmp_path), progress="lines")
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    shown = [(float(m.group(1)), int(m.group(2))) for m in
             (re.search(r"t = +([0-9.]+) s .* hop +(\d+)", ln) for ln in lines) if m]
    assert len(shown) == len(lines) >= 4, lines
    times, hops = zip(*shown)
    assert all(b > a for a, b in zip(times, times[1:])) and times[-1] <= spec.t_end
    # the hop shown at time t is the number of liftoffs before t, as the hops table has them
    apexes = [(r["t"], r["hop"]) for r in result.hops if r["hop"] >= 1]
    assert max(hops) >= 2
    for t, hop in shown:
        passed = [h for ta, h in apexes if ta <= t]
        assert hop in ((passed[-1] if passed else 0), (passed[-1] if passed else 0) + 1)


def test_no_progress_without_asking(tmp_path, monkeypatch, capsys):
    spec = parse_scenario({"run": {"engine": "reference", "t_end": 0.3}}, None).runs[0]
    monkeypatch.setattr(progress_mod, "time", FakeClock())
    run_reference(spec, str(tmp_path), progress=False)
    assert capsys.readouterr().err == ""


# --- help texts ---------------------------------------------------------------------------------------
def _help(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        cli.main(argv + ["--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def _entries(text: str) -> dict:
    """{(section, invocation): help} of the entries of an argparse help text: in the sections
    (lines ending in ':'), an entry starts on a line indented by 2 spaces (4 for the
    subcommands under their {a,b,...} line); its help follows two or more spaces on that line
    and the more indented lines below it."""
    entries, current, section = {}, None, None
    for line in text.splitlines():
        indent = len(line) - len(line.lstrip())
        if line and not indent and line.endswith(":"):
            section, current = line, None
        elif section is None or not line.strip():
            current = None
        elif indent in (2, 4):
            name, _, rest = line.strip().partition("  ")
            current = (section, name)
            entries[current] = rest.strip()
        elif current is not None:
            entries[current] = (entries[current] + " " + line.strip()).strip()
    return entries


def test_every_option_of_every_subcommand_has_a_help_text(capsys):
    top = _help([], capsys)
    subcommands = re.search(r"\{([a-z,-]+)\}", top).group(1).split(",")
    assert {"run", "report", "compare", "sweep", "animate", "plot", "reference", "export-ssp"} <= set(subcommands)
    top_entries = _entries(top)
    listed = {name for (_, name), text in top_entries.items() if not name.startswith("{")}
    assert listed >= set(subcommands) | {"-h, --help"}
    empty = [name for (_, name), text in top_entries.items() if not text and not name.startswith("{")]
    for sub in subcommands:
        entries = _entries(_help([sub], capsys))
        assert any(name == "-h, --help" for _, name in entries), sub
        empty += ["%s %s" % (sub, name) for (_, name), text in entries.items() if not text]
    assert empty == []


def test_the_help_parser_sees_a_missing_help():
    text = ("usage: x\n\npositional arguments:\n  dir_a\n  dir_b       the other\n\noptions:\n"
            "  -h, --help  show this help message and exit\n  --engine {cosim,reference}\n"
            "  --jobs JOBS\n  --out OUT   output\n              directory\n")
    entries = {name: text for (_, name), text in _entries(text).items()}
    assert entries == {"dir_a": "", "dir_b": "the other", "-h, --help": "show this help message and exit",
                       "--engine {cosim,reference}": "", "--jobs JOBS": "", "--out OUT": "output directory"}


# --- names that are not shipped -------------------------------------------------------------------------
def test_a_scenario_name_that_is_not_shipped_lists_the_shipped_ones(capsys):
    shipped = sorted(f[:-5] for f in os.listdir(ROOT / "scenarios") if f.endswith(".toml"))
    assert {"fig2", "fig5", "fig7", "fig8"} <= set(shipped)
    assert cli.main(["run", "fig9"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: no scenario 'fig9' (no such file); shipped: %s" % ", ".join(shipped)
    assert cli.main(["export-ssp", "fig9", "-o", "x.ssp"]) == 2
    assert "shipped: fig2, " in capsys.readouterr().err


def test_a_sweep_name_that_is_not_shipped_lists_the_shipped_ones(capsys):
    shipped = sorted(f[:-5] for f in os.listdir(ROOT / "sweeps") if f.endswith(".toml"))
    assert cli.main(["sweep", "stabilty", "--quiet"]) == 2
    assert capsys.readouterr().err.strip() == "error: no sweep 'stabilty' (no such file); shipped: %s" \
        % ", ".join(shipped)


# --- hopper compare ---------------------------------------------------------------------------------
def _hops_file(folder: Path, rows):
    folder.mkdir()
    with open(folder / "hops.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=HOPS_COLUMNS)
        w.writeheader()
        for run, hop, apex in rows:
            row = dict.fromkeys(HOPS_COLUMNS, 0.0)
            row.update(run=run, hop=hop, t=0.2 * hop, x=0.15 * hop, apex_height=apex, apex_vx=0.8)
            w.writerow(row)


def test_compare_names_the_runs_present_on_one_side_only(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    _hops_file(a, [("both", 1, 0.320), ("both", 2, 0.321), ("onlyA", 1, 0.3)])
    _hops_file(b, [("both", 1, 0.310), ("both", 2, 0.321), ("onlyB", 1, 0.3), ("onlyB", 2, 0.3)])
    assert cli.main(["compare", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^both +1 +10\.0000 ", out, re.M)          # (0.320 - 0.310) m in mm
    assert re.search(r"^onlyA +only in %s \(%s has no run 'onlyA'\)" % (re.escape(str(a)), re.escape(str(b))),
                     out, re.M)
    assert re.search(r"^onlyB +only in %s \(%s has no run 'onlyB'\)" % (re.escape(str(b)), re.escape(str(a))),
                     out, re.M)
    assert "max |d_apex| = 10.0000 mm" in out


def test_compare_of_a_folder_without_hops_is_an_error_not_a_traceback(tmp_path, capsys):
    _hops_file(tmp_path / "a", [("r", 1, 0.3)])
    assert cli.main(["compare", str(tmp_path / "a"), str(tmp_path / "nothing")]) == 5   # a folder problem
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nothing" in err and "no such folder" in err and "Traceback" not in err
    (tmp_path / "empty").mkdir()
    assert cli.main(["compare", str(tmp_path / "a"), str(tmp_path / "empty")]) == 5
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "empty" in err and "no hops.csv" in err and "Traceback" not in err


# --- the bad-value message of a file without [[runs]] --------------------------------------------------
def test_a_bad_value_in_a_file_without_runs_is_not_called_runs0(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[robot]\nM = -1.0\n")
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "%s: [robot] robot parameter M = -1.0: must be positive" % path in err and "runs[" not in err
    path.write_text("[robot]\nM = -1.0\n[[runs]]\nname = 'a'\n[[runs]]\nname = 'b'\n")   # with [[runs]]: named
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "%s: runs[0]: [robot] robot parameter M = -1.0" % path in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# --- the examples write into results/ -------------------------------------------------------------------
def _example(name):
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.pop(0)


def test_the_ball_example_writes_its_figure_into_a_results_folder(tmp_path, monkeypatch):
    ex = _example("ball_on_terrain_ssp")
    t = np.linspace(0.0, 0.5, 501)
    depth = np.clip(0.01 * np.sin(np.pi * (t - 0.3) / 0.05), 0.0, None) * (t > 0.3) * (t < 0.35)
    fake = {"terrain.F_g": 1e5 * depth ** 1.5, "terrain.depth": depth, "terrain.surface_y": np.zeros_like(t)}
    monkeypatch.setattr(ex, "build_ssp", lambda terrain, out_dir: "unused.ssp")
    monkeypatch.setattr(ex, "simulate_ssp", lambda path, stop_time, step_size: fake)
    monkeypatch.chdir(tmp_path)
    ex.main(["--terrain", "unused.fmu"])
    png = tmp_path / "results" / "ball_on_terrain" / "ball_on_terrain.png"
    assert png.stat().st_size > 10_000
    assert os.listdir(tmp_path) == ["results"]


def test_the_terrain_alone_example_writes_its_figure_into_a_results_folder(fmu_dir, tmp_path, monkeypatch):
    ex = _example("terrain_alone")
    monkeypatch.chdir(tmp_path)
    ex.main([str(fmu_dir / "terrain.fmu")])
    assert (tmp_path / "results" / "terrain_alone" / "terrain_alone.png").stat().st_size > 10_000
    assert os.listdir(tmp_path) == ["results"]


# --- the stability sweep's comment ---------------------------------------------------------------------
def test_the_stability_sweep_comment_says_what_the_sweep_is():
    path = ROOT / "sweeps" / "stability.toml"
    comment = "\n".join(ln[1:] for ln in path.read_text().splitlines() if ln.startswith("#"))
    assert "minutes" not in comment
    n = int(re.search(r"= (\d+) runs", comment).group(1))
    assert n == len(load_sweep(str(path)).specs) == 48
    m = re.search(r"about (\d+) to (\d+) s on 2 idle cores", comment)
    assert m and int(m.group(1)) < int(m.group(2)) <= 30
    commands = [ln.strip().split()[1:] for ln in comment.splitlines() if ln.strip().startswith("hopper ")]
    assert len(commands) == 2
    for argv in commands:
        args = cli.build_parser().parse_args(argv)
        assert args.func in (cli._sweep, cli._plot_sweep)
