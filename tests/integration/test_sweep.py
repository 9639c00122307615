"""Parameter sweeps: sweep-file validation and expansion, run ids, the result row of one run,
the per-worker FMU cache, and a 4-run sweep on a Dask LocalCluster (rows, outcomes, resume,
a fall as a row, values against direct run_cosim calls)."""
import json
import os
import tempfile
from unittest import mock

import pyarrow.parquet as pq
import pytest
from distributed import LocalCluster

from orchestrator import files
from orchestrator.app import cli
from orchestrator.engine.fmu import Fmu
from orchestrator.engine.master import Outcome
from orchestrator.runs.spec import parse_scenario
from orchestrator.runs.wiring import ORDER, run_cosim
from orchestrator.studies import sweep_run
from orchestrator.studies.sweep import RESULT_COLUMNS, STANDARD_INPUTS, SweepError, failure_row, parse_sweep, run_id, run_row
from orchestrator.studies.sweep_run import _WORKER_FMUS, FmuPlugin, ReusedFmu, batch_size, run_batch, run_sweep, run_task

BASE = {"run": {"step": 2e-4, "t_end": 3.0, "max_hops": 3, "decimation": 5},
        "robot": {"max_substep": 4e-5, "y0": 0.33, "vx0": 1.0},
        "terrain": {"beta": 1.0, "a": 3.0},
        "setpoints": {"h_des": 0.32, "vx_des": 0.8}}
# k_g = 5e4 with max lambda 4: the robot sinks and falls in its second stance, whatever the
# controller (the first gait is planned alike); k_g = 4e5 completes the three hops
TINY = """
name = "tiny"
[base]
scenario = "fig8"
from_run = "xmp"
[base.run]
t_end = 3.0
max_hops = 3
decimation = 5
[base.terrain]
segment = []
a = 3.0
[grid]
"terrain.k_g" = [4e5, 5e4]
"controller.mode" = [0, 1]
"""


def sweep_of(**tables):
    data = {"base": dict(BASE)}
    data.update(tables)
    return parse_sweep(data, None)


# --- validation: errors name the key, before anything runs ------------------------------------
@pytest.mark.parametrize("data, words", [
    ({"gird": {}}, ["unknown key 'gird'"]),
    ({"base": {"terrain": {"kg": 1e5}}}, ["[base].terrain", "'kg'"]),
    ({"grid": {"terrain.stiffness": [1e5]}}, ["[grid]", "'terrain.stiffness'", "k_g"]),
    ({"grid": {"ground.k_g": [1e5]}}, ["'ground.k_g'", "component"]),
    ({"grid": {"terrain.k_g": ["soft"]}}, ["'terrain.k_g'", "'soft'", "k_g", "finite number"]),
    ({"grid": {"controller.mode": [0.5]}}, ["'controller.mode'", "mode", "integer"]),
    ({"grid": {"terrain.k_g": [-1.0]}}, ["'terrain.k_g'", "k_g = -1.0", "positive"]),
    ({"grid": {"terrain.k_g": {"logspace": [5e4, 1e6], "num": 0}}}, ["'terrain.k_g'", "num = 0"]),
    ({"grid": {"terrain.k_g": {"logspace": [0.0, 1e6], "num": 3}}}, ["'terrain.k_g'", "positive"]),
    ({"grid": {"terrain.k_g": 4e5}}, ["'terrain.k_g'", "list of values"]),
    ({"grid": {"run.record": [["robot.y"]]}}, ["'run.record'"]),
    ({"random": {"terrain.c_a": {"uniform": [0.1, 0.3]}}}, ["[random]", "samples"]),
    ({"random": {"samples": 2, "terrain.c_a": {"normal": [0.1, 0.3]}}}, ["'terrain.c_a'", "uniform"]),
    ({"random": {"samples": 2, "terrain.c_a": {"uniform": [0.3, 0.1]}}}, ["'terrain.c_a'", "lo <= hi"]),
    ({"grid": {"run.engine": ["ecos"]}}, ["run.engine = 'ecos'", "cosim or reference"]),
    ({"grid": {"terrain.a": [1.0]}, "random": {"samples": 1, "terrain.a": {"choice": [1.0]}}},
     ["'terrain.a'", "both"]),
])
def test_bad_sweeps_raise_naming_the_key(data, words):
    full = {"base": dict(BASE)}
    full.update({k: v for k, v in data.items() if k != "base"})
    if "base" in data:
        full["base"] = {**BASE, **data["base"]}
    with pytest.raises(SweepError) as err:
        parse_sweep(full, "bad.toml")
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_an_axis_that_every_region_overrides_is_refused():
    with pytest.raises(SweepError, match="every terrain region of the base sets k_g"):
        parse_sweep({"base": {"scenario": "fig8"}, "grid": {"terrain.k_g": [1e5, 2e5]}}, None)
    # with the regions dropped the same axis is fine
    s = parse_sweep({"base": {"scenario": "fig8", "terrain": {"segment": []}}, "grid": {"terrain.k_g": [1e5, 2e5]}}, None)
    assert [sp.terrain["k_g"] for sp in s.specs] == [1e5, 2e5] and all("segment" not in sp.terrain for sp in s.specs)


def test_a_bad_sweep_file_exits_2_and_runs_nothing(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(TINY.replace('"controller.mode"', '"controller.moed"'))
    out = tmp_path / "out"
    assert cli.main(["sweep", str(path), "--out", str(out), "--quiet"]) == 2
    assert "'controller.moed'" in capsys.readouterr().err
    assert not out.exists()


# --- expansion and run ids -----------------------------------------------------------------------
def test_grid_is_the_product_in_file_order_with_end_points_included():
    s = sweep_of(grid={"terrain.k_g": {"logspace": [5e4, 1e6], "num": 6}, "controller.mode": [0, 1]})
    assert len(s.specs) == 12
    kg = [5e4 * 20 ** (k / 5) for k in range(6)]      # 20 = 1e6 / 5e4
    assert [p["terrain.k_g"] for p in s.points[::2]] == pytest.approx(kg, rel=1e-11)
    assert [p["controller.mode"] for p in s.points[:4]] == [0, 1, 0, 1]
    assert [sp.controller["mode"] for sp in s.specs[:2]] == [0, 1]
    assert s.specs[0].terrain == {"beta": 1.0, "a": 3.0, "k_g": 5e4}
    assert s.specs[0].robot["y0"] == 0.33 and s.specs[0].max_hops == 3


def test_random_draws_are_seeded_bounded_and_shared_by_every_grid_point():
    rnd = {"samples": 5, "seed": 3, "terrain.c_a": {"uniform": [0.1, 0.3]},
           "terrain.k_g": {"loguniform": [5e4, 1e6]}, "setpoints.h_des": {"choice": [0.31, 0.32]}}
    a = sweep_of(grid={"controller.mode": [0, 1]}, random=rnd)
    b = sweep_of(grid={"controller.mode": [0, 1]}, random=rnd)
    c = sweep_of(grid={"controller.mode": [0, 1]}, random={**rnd, "seed": 4})
    assert len(a.specs) == 10
    assert a.points == b.points and a.points != c.points
    for p in a.points:
        assert 0.1 <= p["terrain.c_a"] <= 0.3 and 5e4 <= p["terrain.k_g"] <= 1e6
        assert p["setpoints.h_des"] in (0.31, 0.32)
    draws = [{k: v for k, v in p.items() if k != "controller.mode"} for p in a.points]
    assert draws[:5] == draws[5:]       # MP and x-MP see the same random grounds
    assert [sp.setpoints["h_des"] for sp in a.specs] == [p["setpoints.h_des"] for p in a.points]


def test_run_ids_are_stable_hashes_of_the_inputs():
    grid = {"terrain.k_g": [1e5, 2e5], "controller.mode": [0, 1]}
    a = sweep_of(grid=grid)
    b = sweep_of(grid=dict(reversed(list(grid.items()))))     # other order, same runs
    ids = [sp.name for sp in a.specs]
    assert len(set(ids)) == 4 and all(len(i) == 16 for i in ids)
    assert set(ids) == {sp.name for sp in b.specs}
    # the id is a function of the resolved inputs alone: a scenario written out by hand agrees
    data = {k: dict(v) for k, v in BASE.items()}
    data["terrain"]["k_g"] = 1e5
    data["controller"] = {"mode": 0}
    assert run_id(parse_scenario(data).runs[0]) == ids[0]
    data["run"]["max_hops"] = 4
    assert run_id(parse_scenario(data).runs[0]) not in ids
    # points that resolve to the same run are one run
    assert len(sweep_of(grid={"terrain.beta": [1.0, 1]}).specs) == 1


# --- one run's row --------------------------------------------------------------------------------
def hop(hop, t, x, y, vx, E_act, tau_s=-1.0):
    return {"run": "r", "hop": hop, "t": t, "x": x, "apex_height": y, "apex_vx": vx, "h_des": 0.32,
            "vx_des": 0.8, "tau_s": tau_s, "k_g": 4e5, "a": 0.0, "E_act": E_act}


def test_row_of_a_completed_run_by_hand():
    ys = [0.33, 0.30, 0.31, 0.314, 0.322, 0.3205, 0.3199, 0.3201, 0.3202]
    vs = [1.0, 0.70, 0.75, 0.79, 0.81, 0.80, 0.801, 0.799, 0.80]
    hops = [hop(k, 0.2 * k, 0.16 * k, ys[k], vs[k], 0.1 * k * k, tau_s=-k) for k in range(9)]
    header = ["time", "robot.E_act"]
    # E_act over time: rises and dips; positive increments inside [t(hop 3), t(hop 8)] = [0.6, 1.6]
    samples = [[0.5, 9.0], [0.65, 1.0], [0.8, 2.0], [1.0, 1.5], [1.2, 3.0], [1.55, 3.5], [1.8, 100.0]]
    row = run_row(parse_scenario(BASE).runs[0], Outcome("stop", 1.7, 8500), hops, header, samples)
    assert set(row) == set(RESULT_COLUMNS)
    # hops 1..8; from hop 4 on every hop is within 5 mm and 0.02 m/s: index 3 of the region
    assert row["outcome"] == "settled" and row["hops_to_settle"] == 3 and row["hops"] == 8
    assert row["final_apex_error"] == pytest.approx((0.322 + 0.3205 + 0.3199 + 0.3201 + 0.3202) / 5 - 0.32)
    assert row["final_speed_error"] == pytest.approx((0.81 + 0.80 + 0.801 + 0.799 + 0.80) / 5 - 0.8)
    assert row["energy_per_hop"] == pytest.approx((6.4 - 0.9) / 5)
    assert row["mean_stance_torque"] == pytest.approx(-(4 + 5 + 6 + 7 + 8) / 5)
    assert row["positive_work"] == pytest.approx(1.0 + 1.5 + 0.5)
    assert row["distance"] == pytest.approx(0.16 * 5)
    assert row["cost_of_transport"] == pytest.approx(3.0 / (4.1 * 9.81 * 0.8))
    assert row["fell_at_hop"] is None
    spec = parse_scenario(BASE).runs[0]
    off = [dict(h, apex_height=0.30) if h["hop"] == 8 else h for h in hops]
    assert run_row(spec, Outcome("stop", 1.7, 1), off, header, samples)["outcome"] == "not_settled"
    # in the band only from hop 5 on: four hops do not confirm it yet
    late = [dict(h, apex_height=0.30) if h["hop"] == 4 else h for h in hops]
    row = run_row(spec, Outcome("stop", 1.7, 1), late, header, samples)
    assert row["outcome"] == "not_settled" and row["hops_to_settle"] == 4


def test_row_of_a_fall_says_in_which_gait_and_has_no_final_errors():
    hops = [hop(0, 0.0, 0.0, 0.33, 1.0, 0.0), hop(1, 0.2, 0.2, 0.31, 0.9, 0.1), hop(2, 0.4, 0.4, 0.3, 0.9, 0.2)]
    out = Outcome("fall", 0.55, 2750, who="robot", message="body height y = 0.0999 m below y_fall = 0.1 m")
    row = run_row(parse_scenario(BASE).runs[0], out, hops, ["time", "robot.E_act"], [[0.0, 0.0]])
    assert row["outcome"] == "fell" and row["fell_at_hop"] == 3
    assert "below y_fall" in row["reason"] and row["final_apex_error"] is None and row["hops_to_settle"] is None


def test_an_exception_in_a_task_becomes_a_row_with_its_message():
    spec = parse_scenario(BASE).runs[0]
    spec.controller = {"mode": 7}          # past validation: the task itself meets it
    row = run_task(spec, "reference")
    assert row["outcome"] == "exception" and "mode = 7" in row["reason"]
    assert set(row) == set(RESULT_COLUMNS)


# --- the per-worker FMU cache ---------------------------------------------------------------------
def test_runs_on_cached_fmus_equal_a_fresh_run_and_leave_the_extraction(tmp_path):
    from orchestrator.packaging import build
    spec = parse_scenario({**BASE, "run": {**BASE["run"], "max_hops": 1}}).runs[0]
    fresh = run_cosim(spec, str(tmp_path), progress=False)
    paths = build.ensure_built()
    plugin = FmuPlugin({p.stem: p.read_bytes() for p in paths})
    plugin.setup()
    try:
        fmus = _WORKER_FMUS[plugin.key]
        assert sorted(fmus) == sorted(ORDER) and all(isinstance(f, ReusedFmu) for f in fmus.values())
        runs = [run_cosim(spec, str(tmp_path), progress=False, fmus=fmus) for _ in range(2)]
        for f in fmus.values():
            assert os.path.isfile(os.path.join(f.fmu.unzip_dir, "modelDescription.xml"))
            assert f.created == 1 and len(f.idle) == 1     # the second run reused the first's instance
        for r in runs:
            assert r.outcome.reason == fresh.outcome.reason == "stop"
            assert r.hops == fresh.hops
            assert (r.samples == fresh.samples).all()
        # a task's scratch folder is made inside the worker's folder, whose owner is recorded:
        # a worker killed mid-run leaves nothing that the next setup does not sweep
        seen = []
        real = tempfile.TemporaryDirectory

        def spy(*args, **kwargs):
            seen.append(kwargs.get("dir"))
            return real(*args, **kwargs)
        with mock.patch("tempfile.TemporaryDirectory", spy):
            row = run_task(spec, "cosim", plugin.key)
        assert row["outcome"] != "exception", row
        assert seen == [plugin.folder] and os.path.isfile(os.path.join(plugin.folder, files.OWNER_FILE))
    finally:
        plugin.teardown()
    assert plugin.key not in _WORKER_FMUS and not os.path.exists(plugin.folder)


def test_reset_instances_give_the_runs_of_fresh_ones_whatever_ran_before(tmp_path):
    """A worker's instances are reset between runs (fmi2Reset), not freed: a sequence of
    different runs (parameters set in one and left at their defaults in the next, a fall, an
    FMU error) on reused instances gives each run's samples and hops exactly as on instances
    made for it; an instance after an FMU error is reset too, and one the run made fatal is
    replaced."""
    from orchestrator.packaging import build
    paths = {p.stem: str(p) for p in build.ensure_built()}
    base = {**BASE, "run": {**BASE["run"], "max_hops": 2}}
    specs = [
        parse_scenario({**base, "terrain": {"k_g": 4e5, "a": 1.0, "c_a": 0.3},
                        "robot": {**base["robot"], "k": 11000.0}}).runs[0],
        parse_scenario({**base, "terrain": {"k_g": 2e5}}).runs[0],             # a, c_a, k at defaults again
        parse_scenario({**base, "terrain": {"k_g": 5e4, "a": 3.0}}).runs[0],   # falls in its second stance
        parse_scenario({**base, "controller": {"mode": 0}}).runs[0],
    ]
    bad = parse_scenario(base).runs[0]
    bad.robot = {**bad.robot, "max_substep": -1.0}      # past validation: the robot FMU refuses it
    specs.insert(2, bad)
    specs.append(specs[0])
    reused = {name: ReusedFmu(Fmu(paths[name])) for name in ORDER}
    try:
        got = [run_cosim(s, str(tmp_path), progress=False, fmus=reused) for s in specs]
        assert [r.outcome.reason for r in got] == ["stop", "stop", "fmu_error", "fall", "stop", "stop"]
        assert all(f.created == 1 for f in reused.values())
        for spec, r in zip(specs, got):
            fresh = {name: Fmu(paths[name]) for name in ORDER}
            try:
                want = run_cosim(spec, str(tmp_path), progress=False, fmus=fresh)
            finally:
                for f in fresh.values():
                    f.cleanup()
            # who: the fresh instance beside the pooled one is named "run.robot#2"
            assert (r.outcome.reason, r.outcome.who, r.outcome.steps) == \
                (want.outcome.reason, want.outcome.who and want.outcome.who.split("#")[0], want.outcome.steps)
            assert r.outcome.message == want.outcome.message.replace("run.robot#2", "run.robot")
            assert r.hops == want.hops and r.header == want.header
            assert r.samples.shape == want.samples.shape and (r.samples == want.samples).all()
    finally:
        for f in reused.values():
            f.close()
            f.fmu.cleanup()


# --- a sweep on a LocalCluster ----------------------------------------------------------------------
def direct_expectation(spec, tmp_path):
    """Outcome and figures of one spec by a direct run_cosim, computed here from its hop rows."""
    res = run_cosim(spec, str(tmp_path), progress=False)
    apexes = [r for r in res.hops if r["hop"] > 0]
    exp = {"hops": apexes[-1]["hop"] if apexes else 0, "sim_outcome": res.outcome.reason}
    if res.outcome.reason == "fall":
        exp.update(outcome="fell", fell_at_hop=exp["hops"] + 1)
        return exp
    last = apexes[-5:]
    exp["final_apex_error"] = sum(r["apex_height"] - 0.32 for r in last) / len(last)
    exp["final_speed_error"] = sum(r["apex_vx"] - 0.8 for r in last) / len(last)
    near = [abs(r["apex_height"] - 0.32) <= 5e-3 and abs(r["apex_vx"] - 0.8) <= 0.02 for r in apexes]
    settle = next((i for i in range(len(near)) if all(near[i:])), None)
    confirmed = settle is not None and len(apexes) - settle >= 5     # five hops in the band
    exp.update(outcome="settled" if confirmed else "not_settled", hops_to_settle=settle)
    first, end = res.hops[-4], res.hops[-1]       # three hops: the window starts at hop 0
    exp["energy_per_hop"] = (end["E_act"] - first["E_act"]) / 3
    exp["distance"] = end["x"] - first["x"]
    return exp


def test_a_four_run_sweep_on_a_local_cluster_writes_the_table_and_resumes(tmp_path, capsys, monkeypatch):
    # three runs to a task (the first task carries runs 0 to 2, the second run 3; the resume's
    # one run is a task of one): the rows are those of direct runs all the same
    monkeypatch.setattr(sweep_run, "batch_size", lambda runs, workers: 3)
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(path), "--workers", "2", "--out", str(out), "--quiet"]) == 0
    assert "4 runs (4 ran now, 0 already" in capsys.readouterr().out

    from orchestrator.studies.sweep import load_sweep
    sweep = load_sweep(str(path))
    ids = [s.name for s in sweep.specs]
    table = pq.read_table(out / "runs.parquet")
    rows = table.to_pylist()
    assert table.num_rows == 4 and [r["run_id"] for r in rows] == ids and [r["index"] for r in rows] == [0, 1, 2, 3]
    for col in ("run_id", "index", "max_lambda", "controller") + STANDARD_INPUTS + RESULT_COLUMNS:
        assert col in table.column_names, col
    assert [r["terrain.k_g"] for r in rows] == [4e5, 4e5, 5e4, 5e4]
    assert [r["controller"] for r in rows] == ["MP", "x-MP", "MP", "x-MP"]
    assert all(r["max_lambda"] == 4.0 for r in rows)
    # the falls are rows with their reason, the other runs completed
    for r in rows[2:]:
        assert r["outcome"] == "fell" and "y_fall" in r["reason"] and r["fell_at_hop"] >= 1
    assert {r["outcome"] for r in rows[:2]} <= {"settled", "not_settled"} and all(r["hops"] == 3 for r in rows[:2])
    # the same values as direct runs of the same specs
    for spec, r in zip(sweep.specs, rows):
        exp = direct_expectation(spec, tmp_path)
        for k, v in exp.items():
            assert r[k] == (pytest.approx(v, rel=1e-12, abs=1e-15) if isinstance(v, float) else v), (spec.name, k)
        if r["outcome"] != "fell":
            assert r["positive_work"] >= r["energy_per_hop"] * 3 - 1e-12 and r["positive_work"] > 0
            assert r["cost_of_transport"] == pytest.approx(r["positive_work"] / (4.1 * 9.81 * r["distance"]))

    # resume, on a cluster that is already running (--scheduler): nothing left to do, nothing rewritten
    stamps = {i: os.stat(out / "runs" / ("%s.json" % i)).st_mtime_ns for i in ids}
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        assert cli.main(["sweep", str(path), "--scheduler", cluster.scheduler_address, "--out", str(out),
                         "--quiet"]) == 0
        assert "4 runs (0 ran now, 4 already" in capsys.readouterr().out
        assert {i: os.stat(out / "runs" / ("%s.json" % i)).st_mtime_ns for i in ids} == stamps
        assert pq.read_table(out / "runs.parquet").to_pylist() == rows
        # a run whose file is gone runs again, and only that one
        os.unlink(out / "runs" / ("%s.json" % ids[1]))
        rep = run_sweep(sweep, str(out), scheduler=cluster.scheduler_address, progress=False)
    assert (rep.total, rep.skipped, rep.submitted) == (4, 3, 1)
    again = json.loads((out / "runs" / ("%s.json" % ids[1])).read_text())
    assert {k: again[k] for k in ("outcome", "final_apex_error", "hops")} == \
        {k: rows[1][k] for k in ("outcome", "final_apex_error", "hops")}

    # the heat maps
    assert cli.main(["plot-sweep", str(out), "-o", str(tmp_path / "map.png")]) == 0
    assert (tmp_path / "map.png").stat().st_size > 10_000
    assert cli.main(["plot-sweep", str(out), "--x", "terrain.nope"]) == 2


@pytest.mark.parametrize("runs, workers, size", [
    (4, 2, 1), (48, 2, 1), (79, 2, 1), (80, 2, 2), (200, 2, 5), (10_000, 2, 8), (10_000, 64, 7), (0, 0, 1)])
def test_a_task_carries_up_to_eight_runs_while_every_worker_gets_twenty_tasks(runs, workers, size):
    assert batch_size(runs, workers) == size


def test_a_batch_stops_at_an_interrupted_run_and_runs_each_on_its_own_engine(monkeypatch):
    seen = []

    def fake(spec, engine, key=None):
        seen.append((spec, engine, key))
        return {"outcome": "interrupted" if spec == "b" else "settled"}
    monkeypatch.setattr(sweep_run, "run_task", fake)
    specs = [mock.Mock(engine="cosim"), mock.Mock(engine="reference")]
    assert run_batch(specs, "k") == [{"outcome": "settled"}] * 2
    assert seen == [(specs[0], "cosim", "k"), (specs[1], "reference", "k")]
    seen.clear()
    b = mock.Mock(engine="cosim")
    b.__eq__ = lambda self, other: other == "b"
    assert [r["outcome"] for r in run_batch([specs[0], b, specs[1]], "k")] == ["settled", "interrupted"]
    assert len(seen) == 2   # the run after the interrupted one did not start


def test_our_own_cluster_starts_without_the_dashboards_feeds(tmp_path, monkeypatch):
    """The LocalCluster a sweep starts is made under OWN_CLUSTER_CONFIG (its workers take the
    settings with them), and every key of it is one Dask knows (a misspelt key is ignored)."""
    import dask
    import distributed

    for key in sweep_run.OWN_CLUSTER_CONFIG:
        assert dask.config.get(key) is not None, key
    seen = {}

    class Cluster:   # records the settings it was made under, then stops the sweep as a Ctrl-C would
        def __init__(self, **kw):
            seen.update({key: dask.config.get(key) for key in sweep_run.OWN_CLUSTER_CONFIG})
            raise KeyboardInterrupt
    monkeypatch.setattr(distributed, "LocalCluster", Cluster)
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    from orchestrator.studies.sweep import load_sweep
    rep = run_sweep(load_sweep(str(path)), str(tmp_path / "out"), progress=False)
    assert rep.interrupted and seen == sweep_run.OWN_CLUSTER_CONFIG
    assert dask.config.get("distributed.worker.profile.enabled") is True   # only while the cluster is made


def test_a_lost_task_makes_a_row_of_each_of_its_runs(tmp_path, monkeypatch):
    """A task that raises (as when its worker dies) gives every run it carried an "exception"
    row with the reason; the other tasks' rows are kept (threads in this process, so that the
    patch reaches the worker)."""
    from distributed import Client

    from orchestrator.studies.sweep import load_sweep
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    sweep = load_sweep(str(path))
    lost_ids = {s.name for s in sweep.specs[2:]}

    def batch(specs, key=None):
        if {s.name for s in specs} & lost_ids:
            raise RuntimeError("worker gone")
        return [dict(failure_row("fall", "y_fall"), outcome="fell") for _ in specs]
    monkeypatch.setattr(sweep_run, "run_batch", batch)
    monkeypatch.setattr(sweep_run, "batch_size", lambda runs, workers: 2)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        rep = run_sweep(sweep, str(tmp_path / "out"), client=client, progress=False)
    rows = rep.rows
    assert [r["run_id"] for r in rows] == [s.name for s in sweep.specs]
    assert [r["outcome"] for r in rows] == ["fell", "fell", "exception", "exception"]
    assert all(r["reason"] == "RuntimeError: worker gone" for r in rows[2:])


def test_ctrl_c_stops_the_sweep_and_keeps_what_was_written(tmp_path):
    """SIGINT to `hopper sweep` once the first run is on disk: exit 130, and runs.parquet holds
    exactly the runs written (a resume would do the rest)."""
    import signal
    import subprocess
    import sys
    import time

    path = tmp_path / "slow.toml"
    path.write_text(TINY.replace("max_hops = 3", "max_hops = 12").replace("t_end = 3.0", "t_end = 10.0")
                    .replace('"terrain.k_g" = [4e5, 5e4]', '"terrain.k_g" = [4e5, 2e5, 1e5]'))
    out = tmp_path / "out"
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    log = open(tmp_path / "log.txt", "w")      # a file, not a pipe nobody reads while it runs
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.app.cli", "sweep", str(path), "--workers", "1",
                             "--out", str(out), "--quiet"], cwd=root, env=env, stdout=log, stderr=log)
    def written():
        return {p.stem for p in (out / "runs").glob("*.json")} if (out / "runs").exists() else set()

    try:
        deadline = time.time() + 120
        while not written():
            assert proc.poll() is None and time.time() < deadline, (tmp_path / "log.txt").read_text()
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    assert proc.returncode == 130, (tmp_path / "log.txt").read_text()
    done = written()
    table = pq.read_table(out / "runs.parquet").to_pylist()
    assert 1 <= len(done) < 6 and {r["run_id"] for r in table} == done


def test_a_reference_engine_task_agrees_with_co_simulation(tmp_path):
    spec = parse_scenario({**BASE, "run": {**BASE["run"], "max_hops": 2}}).runs[0]
    ref = run_task(spec, "reference")
    res = run_cosim(spec, str(tmp_path), progress=False)
    co = run_row(spec, res.outcome, res.hops, res.header, res.samples)
    assert ref["sim_outcome"] == co["sim_outcome"] == "stop" and ref["hops"] == co["hops"] == 2
    # two integrators, two sample grids: within 0.1 mm, 2 mm/s, 1 % and 3 %
    assert ref["final_apex_error"] == pytest.approx(co["final_apex_error"], abs=1e-4)
    assert ref["final_speed_error"] == pytest.approx(co["final_speed_error"], abs=2e-3)
    assert ref["energy_per_hop"] == pytest.approx(co["energy_per_hop"], rel=0.01)
    assert ref["positive_work"] == pytest.approx(co["positive_work"], rel=0.03)


def test_a_sweep_run_records_one_column_and_gives_the_row_of_the_full_record(tmp_path):
    """run_task records only robot.E_act (sweep_run.RECORD): the row is the one computed
    from the full default record, every column but the timings."""
    from orchestrator.studies.sweep_run import RECORD
    for kg in (4e5, 5e4):       # one completes, one falls
        spec = parse_scenario({**BASE, "terrain": {**BASE["terrain"], "k_g": kg}}).runs[0]
        full = run_cosim(spec, str(tmp_path), progress=False)
        lean = run_cosim(spec, str(tmp_path), progress=False, record=RECORD)
        assert lean.header == ["time", "robot.E_act"] and len(full.header) > 30
        rows = [run_row(spec, r.outcome, r.hops, r.header, r.samples) for r in (full, lean)]
        for row in rows:
            row.pop("wall")
        assert rows[0] == rows[1]
        assert lean.hops == full.hops


def test_our_own_clusters_workers_are_quieted_before_it_closes():
    """A worker's heartbeat can fall in the moment the scheduler of our own LocalCluster has
    closed (dask/distributed#7105: an ERROR with a traceback on stderr at the end of a good
    sweep); `_close` first has every worker raise its distributed loggers to CRITICAL, then
    closes the client and the cluster. A user's scheduler (no cluster of ours) is left as it
    is."""
    import logging

    from orchestrator.studies import sweep_run
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    client = __import__("distributed").Client(cluster)
    try:
        levels = client.run(lambda: logging.getLogger("distributed.worker").getEffectiveLevel())
        assert all(level < logging.CRITICAL for level in levels.values())
        calls = []
        real_run = client.run

        def watched(fn, *a, **k):
            calls.append(fn)
            out = real_run(fn, *a, **k)
            calls.append(real_run(lambda: logging.getLogger("distributed.worker").level))
            return out

        client.run = watched
        sweep_run._close(client, cluster)
        assert calls[0] is sweep_run._quiet_at_close
        assert all(level == logging.CRITICAL for level in calls[1].values())
    finally:
        client.close()
        cluster.close()
    user = mock.Mock()
    sweep_run._close(user, None)
    user.run.assert_not_called()
    user.close.assert_called_once()
