"""The Python interface of the orchestrated runs: what `hopper run`, `hopper sweep`, `hopper
plot` and `hopper animate` do, from a script or a notebook, with the results as pandas
DataFrames.

    import orchestrator.api as hopper

    s = hopper.scenario("fig7")                                  # a shipped name, or a file
    s = s.with_params(run_options={"t_end": 2.0}, terrain={"c_a": 0.3})
    res = hopper.run(s, out="results/fig7_short")                # the three FMUs, our master
    res.hops                                                     # one row per apex
    res.series("xmp")[["robot.y", "terrain.F_g"]]                # indexed by time, s
    res.plot("robot.y", "terrain.F_g")                           # -> the PNG's path
    res.animate("xmp", t_to=1.0)                                 # -> the GIF's path

Every value is in SI units, as in scenario files: lengths in m, speeds in m/s, times in s,
forces in N, torques in N m, energies in J, k_g in N/m^n (N/m^1.5 with the default n = 1.5).
Parameter names are those of the scenario files (orchestrator/runs/spec.py) and of the FMUs
(the public interface (docs/fmus.md), docs/fmus.md).

Mistakes raise an exception whose message is the whole explanation, naming the value:
ScenarioError (a scenario or a parameter), SweepError (a sweep grid), ResultsError (a results
folder, a run or a variable name). Every scenario, changed or not, goes through the checks a
scenario file goes through before anything runs.

This module is the top of the house: it may use every layer of the orchestrator, and nothing
in the project imports it.
"""
from __future__ import annotations

import copy
import math
import os
import sys
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from . import (
    interop,  # noqa: F401  (binds the foreign engines ecos, fmpy-ssp in runs.engines)
    paths,
)
from .app import animate as _animate
from .app import plot_cmd, plots, shipped, sweep_plots
from .app.results import ResultsError, run_names
from .reference import experiments
from .runs import execute
from .runs import spec as _spec
from .runs.engines import ENGINES
from .runs.results import load_results
from .runs.spec import ScenarioError
from .studies.sweep import SweepError, parse_sweep
from .studies.sweep_run import run_sweep

__all__ = ["Scenario", "Results", "SweepResults", "TerrainAlone", "ScenarioError", "SweepError", "ResultsError",
           "scenario", "scenarios", "run", "results", "sweep", "terrain_alone"]

TABLES = ("run", "robot", "terrain", "controller", "setpoints")
"""The tables of one run: [run] (run options) and the three components' parameters, then the set points."""


# --- scenarios ---------------------------------------------------------------------------------------
def scenarios() -> list[str]:
    """The names of the shipped scenarios (scenarios/*.toml), for `scenario(name)`."""
    return shipped.names(paths.SCENARIOS)


def _as_scenario(source) -> Scenario:
    return scenario(source)


def scenario(source) -> Scenario:
    """A validated scenario: a shipped name ("fig7", see scenarios()), the path of a scenario
    file (TOML, orchestrator/runs/spec.py gives the format), or the file's tables as a dict
    ({"run": {"t_end": 2.0}, "terrain": {"k_g": 2e5}, "runs": [...]}; relative profile paths
    then start from the working folder)."""
    if isinstance(source, Scenario):
        return source
    if isinstance(source, dict):
        return Scenario._from(_spec.parse_scenario(_plain(source), None, source="scenario(dict)"))
    if not isinstance(source, (str, os.PathLike)):
        raise ScenarioError("scenario(%r): give a shipped name, a file path or a dict of tables" % (source,))
    return Scenario._from(_spec.load_scenario(shipped.scenario_path(os.fspath(source))))


class Scenario:
    """One or several runs (`runs`: their names) ready to run, every parameter validated.

    Immutable: with_params and select return new scenarios. `specs` are the runs as the
    engines read them (orchestrator.runs.spec.RunSpec); params(run) the tables of one run."""

    def __init__(self, name: str, description: str, path, tables: list):
        self.name, self.description, self.path = name, description, path
        self._tables = tables                    # one dict per run: the tables of a one-run scenario file
        self.specs = [self._parse(t, "scenario %s, run %r" % (name, t["name"])) for t in tables]

    @classmethod
    def _from(cls, parsed: _spec.Scenario) -> Scenario:
        tables = []
        for rs in parsed.runs:
            data = _spec.run_spec_data(rs)
            data.pop("runs")                     # the one run is the file's own (named by `name`)
            tables.append(data)
        return cls(parsed.name, parsed.description, parsed.path, tables)

    @staticmethod
    def _parse(table: dict, source: str) -> _spec.RunSpec:
        return _spec.parse_scenario(table, None, source=source).runs[0]

    @property
    def runs(self) -> tuple[str, ...]:
        return tuple(t["name"] for t in self._tables)

    def params(self, run: str | None = None) -> dict:
        """The tables of one run (a copy): run options under "run", then "robot", "terrain",
        "controller" (only the values the scenario sets: the rest are the FMUs' defaults) and
        "setpoints" (h_des in m, vx_des in m/s, "change": the schedule)."""
        return copy.deepcopy(self._tables[self._index(run, "params")])

    def _index(self, run, what) -> int:
        names = self.runs
        if run is None:
            if len(names) == 1:
                return 0
            raise ScenarioError("%s(): scenario %s has runs %s: name one" % (what, self.name, ", ".join(names)))
        if run not in names:
            raise ScenarioError("%s(run=%r): scenario %s has run%s %s" % (
                what, run, self.name, "s" if len(names) > 1 else "", ", ".join(names)))
        return names.index(run)

    def with_params(self, run=None, *, robot: dict | None = None, terrain: dict | None = None,
                    controller: dict | None = None, setpoints: dict | None = None,
                    run_options: dict | None = None, name: str | None = None) -> Scenario:
        """A new scenario with these values changed, validated like a scenario file.

        run: the run (name) or runs (list of names) to change; None: every run.
        robot, terrain, controller: parameters by their scenario-file names (robot: M, m in kg,
        L in m, k in N/m, b in N s/m, tau_max in N m, initial apex x0, y0 in m, vx0 in m/s,
        gamma0 in rad; terrain: k_g in N/m^n, c_a, n, a, beta, footprint in m, profile, segment;
        controller: mode 0 MP / 1 x-MP / 2 fixed, gains, switches). A value None removes the
        key (back to the FMU's default; terrain={"segment": None} makes the ground uniform).
        A profile replaces the regions (segment) and the other way round.
        setpoints: h_des (m), vx_des (m/s), "change": a new schedule (list of tables with one
        of hop, t in s, x in m, and the set points from then on).
        run_options: the [run] table: t_end (s), max_hops, step, step_flight, step_stance (s),
        algorithm, coupling, engine, record (list of "component.variable"), decimation.
        name: the new scenario's name (default: unchanged), which names its results folder."""
        changes = {"robot": robot, "terrain": terrain, "controller": controller, "setpoints": setpoints,
                   "run": run_options}
        for table, values in changes.items():
            if values is not None and not isinstance(values, dict):
                raise ScenarioError("with_params(%s=%r): give a dict of %s" % (
                    "run_options" if table == "run" else table, values,
                    "run options" if table == "run" else "%s values" % table))
        if name is not None:
            if not isinstance(name, str):
                raise ScenarioError("with_params(name=%r): must be a string" % (name,))
            _spec._safe_name(name, "with_params()", "name")
        targets = set(self.runs) if run is None else {self.runs[self._index(r, "with_params")]
                                                     for r in ([run] if isinstance(run, str) else run)}
        tables = []
        for table in self._tables:
            table = copy.deepcopy(table)
            if table["name"] in targets:
                for key, values in changes.items():
                    if values:
                        _update(table, key, _plain(values))
            tables.append(table)
        out = Scenario.__new__(Scenario)
        out.name, out.description, out.path = name or self.name, self.description, self.path
        out._tables = tables
        label = "%s.with_params(%s)" % (self.name, ", ".join("%s=%r" % (k, v) for k, v in (
            ("robot", robot), ("terrain", terrain), ("controller", controller), ("setpoints", setpoints),
            ("run_options", run_options)) if v))
        out.specs = [Scenario._parse(t, "%s, run %r" % (label, t["name"])) if t["name"] in targets else s
                     for t, s in zip(tables, self.specs)]
        return out

    def select(self, *runs: str) -> Scenario:
        """The scenario with only these runs (names), in this order."""
        idx = [self._index(r, "select") for r in runs]
        if not idx:
            raise ScenarioError("select(): name at least one of the runs %s" % ", ".join(self.runs))
        if len(set(idx)) != len(idx):
            raise ScenarioError("select%r: a run is named twice (each writes DIR/<run>.csv)" % (runs,))
        out = Scenario.__new__(Scenario)
        out.name, out.description, out.path = self.name, self.description, self.path
        out._tables = [copy.deepcopy(self._tables[k]) for k in idx]
        out.specs = [self.specs[k] for k in idx]
        return out

    def _scenario(self) -> _spec.Scenario:
        return _spec.Scenario(self.name, self.description, self.path, [copy.deepcopy(s) for s in self.specs])

    def __repr__(self) -> str:
        return "Scenario(%r, runs=%s)" % (self.name, list(self.runs))


def _update(table: dict, key: str, values: dict) -> None:
    target = table.setdefault(key, {})
    if key == "terrain":
        if "profile" in values:
            target.pop("segment", None)
        if "segment" in values:
            target.pop("profile", None)
    for k, v in values.items():
        if v is None:
            target.pop(k, None)
        else:
            target[k] = v


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _plain(value):
    """numpy scalars and arrays as Python numbers and lists (the scenario checks take those)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return value.item()
    return value


# --- runs ----------------------------------------------------------------------------------------------
def run(scenario, out: str | None = None, engine: str | None = None, jobs: int | None = None,
        progress: bool | None = None) -> Results:
    """Run every run of `scenario` (a Scenario, or what scenario() accepts) and return its
    Results; writes what `hopper run` writes (DIR/<run>.csv, DIR/hops.csv, the outcome
    files) into `out` (default: results/<scenario name> under the working folder).

    engine: "cosim" (the three FMUs through our master), "reference" (the monolithic
    engine), "ecos" or "fmpy-ssp" (the exported SSP in that engine); None: each run's
    run.engine (cosim unless the scenario says otherwise). jobs: parallel processes when
    there are several runs (default: one per core). progress: a progress line on stderr
    (default: when stderr is a terminal).

    A run that falls or fails is not an exception: Results.outcome says how each ended."""
    s = _as_scenario(scenario)
    if engine is not None and engine not in ENGINES:
        raise ScenarioError("run(engine=%r): must be one of %s" % (engine, ", ".join(ENGINES)))
    if jobs is not None and not (isinstance(jobs, int) and jobs >= 1):
        raise ScenarioError("run(jobs=%r): must be a whole number >= 1 (processes)" % (jobs,))
    out = os.fspath(out) if out is not None else os.path.join("results", s.name)
    if progress is None:
        progress = sys.stderr.isatty()
    done = execute.run_scenario(s._scenario(), out, engine=engine, jobs=jobs, progress=progress)
    return Results(out, done)


def results(folder) -> Results:
    """The Results of a folder written earlier (`hopper run --out DIR` or run(out=DIR))."""
    folder = os.fspath(folder)
    run_names(folder)   # a clear error for a folder without runs
    return Results(folder)


_OUTCOME_COLUMNS = ("reason", "ok", "t", "steps", "wall", "message")


class Results:
    """What the runs of one results folder produced.

    folder: the folder (str). runs: the run names. hops: one row per apex of every run.
    series(run): the recorded samples of one run. outcome: how each run ended. plot(...),
    figures(), animate(...): figures of them (PNG, GIF), written into the folder by default."""

    def __init__(self, folder: str, run_results: list | None = None):
        self.folder = folder
        self._results = run_results

    def _loaded(self) -> list:
        if self._results is None:
            self._results = load_results(self.folder)
        return self._results

    @property
    def runs(self) -> list[str]:
        return [r.name for r in self._results] if self._results is not None else run_names(self.folder)

    @property
    def hops(self) -> pd.DataFrame:
        """hops.csv: one row per apex (hop 0 is the start), every run. Columns: run, hop, t (s),
        x (body, m), apex_height (m), apex_vx (m/s), h_des (m), vx_des (m/s) in force, gamma_td
        (rad), tau_s (N m), k_est (N/m), b_est (N s/m), E_gdis, E_dampgait (J, the last gait's
        ground and leg losses), k_g (N/m^n), a (the ground under the last touchdown),
        cumulative energies E_act, E_damp, E_impact, E_terrain_damping, E_terrain_plastic,
        E_mech and the hop's energy residual E_residual (J)."""
        path = os.path.join(self.folder, "hops.csv")
        if not os.path.exists(path):
            raise ResultsError("results folder %r has no hops.csv" % self.folder)
        return pd.read_csv(path)

    def series(self, run: str | None = None) -> pd.DataFrame:
        """The samples of one run (default: the only one), indexed by time (s), one column per
        recorded variable as component.variable (robot.y in m, terrain.F_g in N, controller.tau
        in N m, ...; units in docs/fmus.md), every `decimation` communication steps."""
        names = self.runs
        if run is None:
            if len(names) != 1:
                raise ResultsError("series(): %s has runs %s: name one" % (self.folder, ", ".join(names)))
            run = names[0]
        if run not in names:
            raise ResultsError("series(%r): %s has run%s %s" % (run, self.folder, "s" if len(names) > 1 else "",
                                                                ", ".join(names)))
        return pd.read_csv(os.path.join(self.folder, "%s.csv" % run), index_col="time")

    @property
    def outcome(self) -> pd.DataFrame:
        """How each run ended, indexed by run: reason ("t_end" or "stop": completed, "fall",
        "fmu_error", "exception", "interrupted"), ok (completed), t (s: the end, or the start
        of the step that failed), steps (communication steps), wall (s, 0 when read back from
        disk) and the message of the outcome file."""
        rows = [{"run": r.name, "reason": r.outcome.reason, "ok": r.outcome.ok, "t": r.outcome.t,
                 "steps": r.outcome.steps, "wall": r.outcome.wall, "message": r.outcome.describe()}
                for r in self._loaded()]
        return pd.DataFrame(rows, columns=("run",) + _OUTCOME_COLUMNS).set_index("run")

    @property
    def ok(self) -> bool:
        """Every run completed (no fall, no failure)."""
        return all(r.outcome.ok for r in self._loaded())

    def plot(self, *variables: str, runs=None, x: str | None = None, out: str | None = None) -> str:
        """One panel per variable, the runs overlaid, against time (default) or `x`, regions of
        ground shaded: what `hopper plot` draws. A variable is a recorded column
        ("robot.y", "terrain.F_g"), a hops column as "hops.NAME" ("hops.apex_height"), or a
        bare name when one column ends in it ("F_g"). runs: names (default: all). out: .png,
        .pdf or .svg (default: DIR/plot_<variables>.png). Returns the path written."""
        if not variables:
            raise ResultsError("plot(): name at least one variable (e.g. plot('robot.y')); figures() draws "
                               "the default figures")
        return plot_cmd.plot(self.folder, list(variables), [runs] if isinstance(runs, str) else runs, x, out)

    def figures(self) -> list[str]:
        """The figures `hopper run` draws (hops, torque, force_penetration, energy PNGs in the
        folder); returns their paths."""
        return plots.plot_runs(self._loaded(), self.folder)

    def animate(self, run: str | None = None, t_from: float | None = None, t_to: float | None = None,
                speed: float = 1.0, fps: int = 25, out: str | None = None) -> str:
        """One run (default: the first) as it hopped, what `hopper animate` draws, from t_from
        to t_to (s, default: the whole run) at `speed` simulated seconds per second of video,
        `fps` frames per second. out: FILE.gif (Pillow) or FILE.mp4 (needs an ffmpeg; default
        DIR/<run>.gif). Returns the path written."""
        return _animate.animate(self.folder, run, t_from, t_to, speed, fps, out)["path"]

    def __repr__(self) -> str:
        return "Results(%r, runs=%s)" % (self.folder, self.runs)


# --- sweeps ----------------------------------------------------------------------------------------------
def sweep(scenario, grid: dict, run: str | None = None, out: str | None = None, name: str | None = None,
          engine: str | None = None, workers: int | None = None, progress: bool | None = None) -> SweepResults:
    """Every combination of the `grid` axes applied to one run of `scenario`, on a local Dask
    cluster (what `hopper sweep` does); returns the SweepResults.

    grid: {"component.key": values}: a list of values, or {"linspace": [lo, hi], "num": n} or
    {"logspace": [lo, hi], "num": n} (end points included), for any scenario key
    ("terrain.k_g", "terrain.a", "controller.mode", "setpoints.h_des", "robot.vx0",
    "run.t_end", ...), in SI units. run: the run the sweep starts from (default: the only one,
    or the first). name: the sweep's name (default: <scenario>_sweep), out: its folder (default:
    results/<name>); runs already there are not run again. engine: "cosim" or "reference" for
    every run (default: the run's). workers: worker processes (default: one per core); they
    import the calling script, so a script calls sweep() under `if __name__ == "__main__":`."""
    if sys._getframe(1).f_globals.get("__name__") == "__mp_main__":
        # called by a script that a worker process of multiprocessing imports (no main guard)
        raise SweepError("sweep() called while a worker process imports the script: call it under "
                         "`if __name__ == \"__main__\":` (docs/api.md)")
    s = _as_scenario(scenario)
    if not isinstance(grid, dict) or not grid:
        raise SweepError("sweep(grid=%r): give a dict of axes, e.g. {'terrain.k_g': [1e5, 4e5]}" % (grid,))
    base = s.params(run if run is not None else s.runs[0])
    base.pop("name")
    name = name or "%s_sweep" % s.name
    data = {"name": name, "description": "sweep of scenario %s, run %s" % (s.name, run or s.runs[0]),
            "base": base, "grid": _plain(grid)}
    try:
        swp = parse_sweep(data, None)
    except SweepError as exc:
        if "segment = []" not in str(exc):
            raise
        raise SweepError("%s (here: scenario.with_params(terrain={'segment': None}))" % exc) from None
    out = os.fspath(out) if out is not None else os.path.join("results", name)
    if progress is None:
        progress = sys.stderr.isatty()
    try:
        report = run_sweep(swp, out, workers=workers, engine=engine, progress=progress)
    except RuntimeError as exc:
        if "failed to start" not in str(exc):
            raise
        raise SweepError("sweep(): the worker processes did not start (%s). They import the calling script: a "
                         "script calls sweep() under `if __name__ == \"__main__\":` (docs/api.md)" % exc) from None
    if report.interrupted:
        raise KeyboardInterrupt
    return SweepResults(out, report.rows)


@dataclass
class SweepResults:
    """The runs of a sweep. folder: its folder (runs.parquet, runs/<run_id>.json)."""

    folder: str
    rows: list = field(repr=False)

    @property
    def table(self) -> pd.DataFrame:
        """One row per run: run_id, the inputs (terrain.k_g, terrain.a, controller.mode,
        setpoints.*, robot.x0 ..., the sweep's axes, max_lambda = 1 + a, controller name), then
        outcome ("settled", "not_settled", "fell", "fmu_error", "exception"), hops,
        fell_at_hop, hops_to_settle, final_apex_error (m), final_speed_error (m/s),
        mean_stance_torque (N m), energy_per_hop and positive_work (J), distance (m),
        cost_of_transport, t_sim and wall (s)."""
        return pd.DataFrame(self.rows)

    def counts(self) -> dict:
        """Runs per outcome."""
        return {k: int(v) for k, v in self.table["outcome"].value_counts().items()} if self.rows else {}

    def plot(self, x: str | None = None, y: str | None = None, facet: str = "controller",
             out: str | None = None) -> str:
        """Heat maps of the outcomes and final errors over two input columns (`hopper
        plot-sweep`; default x terrain.k_g, y max_lambda or the first axes), one panel per
        `facet` value; out default DIR/sweep.png. Returns the path written."""
        try:
            return sweep_plots.plot_sweep(self.folder, x=x, y=y, facet=facet, out=out)
        except KeyError as exc:
            raise SweepError(exc.args[0]) from None


# --- the terrain alone ------------------------------------------------------------------------------
@dataclass
class TerrainAlone:
    """Ball drops onto fresh ground (the paper's Fig. 4), one impact per lambda_r.

    table: one row per lambda_r: v_in, v_out (m/s, speed at touchdown and at the end of
    restitution), y_max (m, deepest penetration), y_e (m, permanent depth left), E_damping and
    E_plastic (J, lost to terrain damping and to permanent deformation).
    curves: the contacts sample by sample: lambda_r, t (s), depth (m, penetration below the
    undeformed surface), F_g (N)."""

    table: pd.DataFrame
    curves: pd.DataFrame
    title: str
    _impacts: list = field(repr=False)

    def plot(self, out: str = os.path.join("results", "terrain_alone", "fig4.png")) -> str:
        """Force against penetration per lambda_r and the split of the losses (Fig. 4), as a
        PNG at `out`; returns the path."""
        folder = os.path.dirname(os.path.abspath(out))
        os.makedirs(folder, exist_ok=True)
        plots.plot_fig4(self._impacts, out, self.title)
        return out


def terrain_alone(lambda_r=experiments.FIG4_LAMBDAS, *, height: float = 0.5, mass: float = 1.0,
                  k_g: float = 8e4, c_a: float = 0.2, n: float = 1.5, lambda_c: float = 1.0, ye_rule: int = 0,
                  max_step: float = experiments.PLOT_STEP) -> TerrainAlone:
    """A ball of `mass` (kg) dropped from `height` (m, its bottom above the ground) onto fresh
    terrain k_g (N/m^n), c_a, n with fixed lambda_c and each lambda_r (eq. 6; ye_rule 0: the
    force-continuous y_e, 1: the paper's eq. 10), on the monolithic reference engine
    (solve_ivp, DOP853, rtol 1e-10, steps of at most max_step s). The defaults are Fig. 4's."""
    lambda_r = _plain(lambda_r)
    values = [lambda_r] if _number(lambda_r) else lambda_r if isinstance(lambda_r, list) else None
    if not values or not all(_number(v) for v in values):
        raise ScenarioError("terrain_alone(lambda_r=%r): give a number >= lambda_c or a list of them" % (lambda_r,))
    for k, v in (("height", height), ("mass", mass), ("max_step", max_step)):
        if not (_number(v) and v > 0):
            raise ScenarioError("terrain_alone(%s=%r): must be a positive number" % (k, v))
    impacts = []
    for v in values:
        try:
            impacts.append(experiments.ball_drop(float(v), height=height, mass=mass, k_g=k_g, c_a=c_a, n=n,
                                                 lambda_c=lambda_c, ye_rule=ye_rule, max_step=max_step))
        except (ValueError, TypeError, RuntimeError) as exc:   # the terrain's checks name the parameter
            raise ScenarioError("terrain_alone(lambda_r=%r): %s" % (v, exc)) from None
    table = pd.DataFrame([imp.row() for imp in impacts], columns=experiments.FIG4_COLUMNS)
    parts = []
    for imp in impacts:
        r = imp.result
        depth, F = -r.z[:, 1], r.F
        keep = (depth > 0) | (F > 0)
        parts.append(pd.DataFrame({"lambda_r": imp.lambda_r, "t": r.t[keep], "depth": depth[keep], "F_g": F[keep]}))
    title = "%g kg ball from %g m on k_g = %g, c_a = %g, n = %g (lambda_c = %g)" % (mass, height, k_g, c_a, n, lambda_c)
    return TerrainAlone(table, pd.concat(parts, ignore_index=True), title, impacts)
