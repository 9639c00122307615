"""Parameter sweeps: a sweep file (TOML) -> validated runs, stable run ids, one result row per run.

Format (SI units, as in scenario files)::

    name = "stability"                        # default: the file name
    description = "..."

    [base]                                    # the scenario every run starts from
    scenario = "../scenarios/fig8.toml"       # a scenario file (relative to this file, or a name
                                              #  in scenarios/); without it [base] is the scenario
    from_run = "xmp"                          # which of its [[runs]] (default: the first)
    [base.run]                                # then these tables of a scenario file replace its
    max_hops = 25                             #  values key by key: run, robot, terrain,
    [base.terrain]                            #  controller, setpoints
    segment = []                              # [] (or profile = "") drops the regions: uniform

    [grid]                                    # every combination of these axes, in file order
    "terrain.k_g" = { logspace = [5e4, 1e6], num = 6 }    # end points included
    "terrain.a" = [0.0, 1.0, 2.0, 3.0]                    # or explicit values
    "setpoints.h_des" = { linspace = [0.30, 0.34], num = 3 }

    [random]                                  # `samples` draws of these axes (numpy
    samples = 10                              #  default_rng(seed)), the same draws combined
    seed = 0                                  #  with every grid point
    "robot.vx0" = { uniform = [0.5, 1.2] }
    "terrain.c_a" = { loguniform = [0.05, 0.5] }
    "controller.mode" = { choice = [0, 1] }

An axis names any scenario key as "component.key": robot.*, terrain.*, controller.* (the FMU
parameters of scenario.py, initial state robot.x0, y0, vx0, gamma0 included), setpoints.h_des,
setpoints.vx_des, run.* (step, t_end, max_hops, engine, ...; not record). Generated numbers are
rounded to 12 significant digits so that run ids do not depend on the last bit of numpy's
arithmetic. Every run is validated before anything runs: by scenario.parse_scenario (the code
`hopper run` uses) and by the parameter classes of the three wings (ranges). Errors raise
SweepError naming the file, the table and the key.

A run's id is a hash of everything that defines it (the resolved RunSpec without its name), so
a result on disk belongs to exactly one run: resume skips what is done and nothing else. Two
points that resolve to the same run are one run.
"""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
from dataclasses import asdict, dataclass

import numpy as np

from controller.params import ControllerParams
from robot_fmu.params import InitialState, RobotParams
from terrain_fmu.params import TerrainParams

from .. import paths
from ..runs import metrics as report
from ..runs.engines import ENGINES
from ..runs.spec import (
    CONTROLLER_KEYS,
    MAX_FILE_BYTES,
    ROBOT_KEYS,
    RUN_KEYS,
    TERRAIN_KEYS,
    RunSpec,
    ScenarioError,
    no_unknown,
    parse_scenario,
    tomllib,
    typed,
)
from ..runs.wiring import terrain_profile

SCENARIOS_DIR = paths.SCENARIOS
AXIS_KEYS = {
    "robot": set(ROBOT_KEYS),
    "terrain": set(TERRAIN_KEYS) - {"segment"},
    "controller": set(CONTROLLER_KEYS),
    "setpoints": {"h_des", "vx_des"},
    "run": set(RUN_KEYS) - {"record"},
}
BASE_TABLES = ("run", "robot", "terrain", "controller", "setpoints")
SWEEP_ENGINES = tuple(name for name, engine in ENGINES.items() if engine.sweeps)
MATERIAL_KEYS = ("k_g", "c_a", "n", "a", "beta")
MAX_RUNS = 100_000
INITIAL_STATE = vars(InitialState())
"""The robot's initial apex state when a scenario leaves it out (the public interface (docs/fmus.md) defaults)."""
CONTROLLER_NAMES = {0: "MP", 1: "x-MP", 2: "fixed"}


class SweepError(ValueError):
    """A sweep file that cannot run; the message names the file, the table and the key."""


@dataclass(frozen=True)
class Axis:
    """One swept key. Grid axes have `values`; random axes a distribution `dist` (uniform,
    loguniform, choice) with its `args`."""

    key: str
    values: tuple = ()
    dist: str | None = None
    args: tuple = ()


@dataclass
class Sweep:
    """A validated sweep: its axes and, per point, the values of the axes and the RunSpec."""

    name: str
    description: str
    path: str | None
    grid: list
    random: list
    samples: int
    seed: int
    points: list        # dicts axis key -> value, one per run (duplicates removed)
    specs: list         # RunSpec per point; spec.name is the run id

    @property
    def axes(self) -> list[str]:
        return [a.key for a in self.grid + self.random]


# --- reading and validating ------------------------------------------------------------------
def load_sweep(path: str) -> Sweep:
    return parse_sweep(_read_toml(path, "sweep"), path)


def _read_toml(path, what):
    if not os.path.isfile(path):
        raise SweepError("%s %r: no such file" % (what, path))
    if os.path.getsize(path) > MAX_FILE_BYTES:
        raise SweepError("%s %r: larger than %d bytes" % (what, path, MAX_FILE_BYTES))
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SweepError("%s %r: malformed TOML: %s" % (what, path, exc)) from None


def parse_sweep(data: dict, path: str | None = None) -> Sweep:
    """Validate a sweep file's tables and resolve every run (nothing runs)."""
    src = path or "sweep"
    _no_unknown(data, {"name", "description", "base", "grid", "random"}, src)
    name = _typed(data, "name", str, src, os.path.splitext(os.path.basename(path))[0] if path else "sweep")
    description = _typed(data, "description", str, src, "")
    base_raw, base_path = _base(data.get("base", {}), path, "%s: [base]" % src)
    grid = _grid(data.get("grid", {}), "%s: [grid]" % src)
    samples, seed, rand = _random(data.get("random", {}), "%s: [random]" % src)
    both = sorted({a.key for a in grid} & {a.key for a in rand})
    if both:
        raise SweepError("%s: axis %r is in both [grid] and [random]" % (src, both[0]))
    n_runs = math.prod(len(a.values) for a in grid) * (samples if rand else 1)
    if n_runs > MAX_RUNS:
        raise SweepError("%s: %d runs: more than %d" % (src, n_runs, MAX_RUNS))
    for a in grid:   # each value alone first, so that an error names its axis and value
        for v in a.values:
            _resolve(base_raw, base_path, {a.key: v}, "%s: [grid] %r = %r" % (src, a.key, v))
    draws = _draws(rand, samples, seed)
    points, specs, seen = [], [], set()
    for combo in itertools.product(*[[(a.key, v) for v in a.values] for a in grid]):
        for draw in draws:
            point = dict(combo)
            point.update(draw)
            where = "%s: run (%s)" % (src, ", ".join("%s = %r" % kv for kv in point.items()) or "base")
            spec = _resolve(base_raw, base_path, point, where)
            if spec.name in seen:
                continue
            seen.add(spec.name)
            points.append(point)
            specs.append(spec)
    return Sweep(name, description, path, grid, rand, samples if rand else 1, seed, points, specs)


def _base(table, path, where):
    """The base scenario as raw TOML tables (one run, no [[runs]]), and the path its relative
    file names are resolved against."""
    _no_unknown(table, {"scenario", "from_run"} | set(BASE_TABLES), where)
    here = os.path.dirname(os.path.abspath(path)) if path else os.getcwd()
    raw, base_path = {}, path
    scen = _typed(table, "scenario", str, where)
    if scen is not None:
        base_path = _find_scenario(scen, here, where)
        data = _read_toml(base_path, "%s: scenario" % where)
        try:   # the base file on its own, as `hopper run` would read it
            scenario = parse_scenario(data, base_path)
        except ScenarioError as exc:
            raise SweepError("%s: %s" % (where, exc)) from None
        names = [r.name for r in scenario.runs]
        pick = _typed(table, "from_run", str, where, names[0])
        if pick not in names:
            raise SweepError("%s: from_run = %r: the scenario has runs %s" % (where, pick, ", ".join(names)))
        entry = data.get("runs", [{}])[names.index(pick)]
        for t in BASE_TABLES:
            raw[t] = copy.deepcopy(data.get(t, {}))
            if t != "setpoints":
                raw[t].update(copy.deepcopy(entry.get(t, {})))
    elif "from_run" in table:
        raise SweepError("%s: from_run needs scenario" % where)
    for t in BASE_TABLES:
        over = table.get(t, {})
        _no_unknown(over, {"run": RUN_KEYS, "robot": ROBOT_KEYS, "terrain": TERRAIN_KEYS,
                           "controller": CONTROLLER_KEYS, "setpoints": {"h_des", "vx_des", "change"}}[t],
                    "%s.%s" % (where, t))
        over = copy.deepcopy(over)
        if t == "terrain" and isinstance(over.get("profile"), str) and over["profile"] \
                and not os.path.isabs(over["profile"]):
            over["profile"] = os.path.normpath(os.path.join(here, over["profile"]))
        raw.setdefault(t, {}).update(over)
    terrain = raw["terrain"]
    if terrain.get("segment") == [] or terrain.get("profile") == "":
        terrain.pop("segment", None)
        terrain.pop("profile", None)
    elif "profile" in table.get("terrain", {}):
        terrain.pop("segment", None)        # the sweep's profile replaces the base's regions
    elif "segment" in table.get("terrain", {}):
        terrain.pop("profile", None)
    return raw, base_path


def _find_scenario(name, here, where):
    for cand in (os.path.join(here, name), SCENARIOS_DIR / name, SCENARIOS_DIR / (name + ".toml")):
        if os.path.isfile(cand):
            return str(cand)
    raise SweepError("%s: scenario = %r: no such file (relative to the sweep file, or in %s)"
                     % (where, name, SCENARIOS_DIR))


def _axis_key(key, where):
    comp, _, var = key.partition(".")
    if comp not in AXIS_KEYS or var not in AXIS_KEYS[comp]:
        allowed = ", ".join(sorted(AXIS_KEYS.get(comp, ()))) if comp in AXIS_KEYS else \
            "component.key with component one of %s" % ", ".join(AXIS_KEYS)
        raise SweepError("%s: unknown key %r: not a scenario key (allowed: %s)" % (where, key, allowed))
    return key


def _grid(table, where):
    _no_table(table, where)
    axes = []
    for key, spec in table.items():
        _axis_key(key, where)
        w = "%s %r" % (where, key)
        if isinstance(spec, list):
            values = spec
        elif isinstance(spec, dict):
            _no_unknown(spec, {"linspace", "logspace", "num"}, w)
            kinds = [k for k in ("linspace", "logspace") if k in spec]
            if len(kinds) != 1:
                raise SweepError("%s: give a list of values, or one of linspace, logspace with num" % w)
            lo, hi = _pair(spec[kinds[0]], w, kinds[0])
            num = _typed(spec, "num", int, w)
            if num is None or num < 1:
                raise SweepError("%s: num = %r: must be an integer >= 1" % (w, spec.get("num")))
            if kinds[0] == "logspace":
                if lo <= 0 or hi <= 0:
                    raise SweepError("%s: logspace = [%r, %r]: both ends must be positive" % (w, lo, hi))
                values = np.logspace(math.log10(lo), math.log10(hi), num) if num > 1 else [lo]
            else:
                values = np.linspace(lo, hi, num)
            values = [_round(v) for v in values]
        else:
            raise SweepError("%s: must be a list of values or a table {linspace|logspace = [lo, hi], num = n}" % w)
        if not values:
            raise SweepError("%s: no values" % w)
        if len(set(map(repr, values))) != len(values):
            raise SweepError("%s: a value is given twice" % w)
        axes.append(Axis(key, tuple(values)))
    return axes


def _random(table, where):
    _no_table(table, where)
    samples = _typed(table, "samples", int, where, None)
    seed = _typed(table, "seed", int, where, 0)
    axes = []
    for key, spec in table.items():
        if key in ("samples", "seed"):
            continue
        _axis_key(key, where)
        w = "%s %r" % (where, key)
        if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in ("uniform", "loguniform", "choice"):
            raise SweepError("%s: must be one of {uniform = [lo, hi]}, {loguniform = [lo, hi]}, {choice = [...]}" % w)
        dist, args = next(iter(spec.items()))
        if dist == "choice":
            if not isinstance(args, list) or not args:
                raise SweepError("%s: choice must be a non-empty list" % w)
        else:
            lo, hi = _pair(args, w, dist)
            if lo > hi or (dist == "loguniform" and lo <= 0):
                raise SweepError("%s: %s = [%r, %r]: need lo <= hi%s" % (w, dist, lo, hi,
                                                                     ", both positive" if dist == "loguniform" else ""))
            args = [lo, hi]
        axes.append(Axis(key, dist=dist, args=tuple(args)))
    if axes and (samples is None or samples < 1):
        raise SweepError("%s: samples = %r: must be an integer >= 1" % (where, samples))
    if seed < 0:
        raise SweepError("%s: seed = %r: must be >= 0" % (where, seed))
    return samples or 0, seed, axes


def _draws(axes, samples, seed) -> list[dict]:
    """`samples` draws of the random axes (one dict per draw); [{}] without random axes."""
    if not axes:
        return [{}]
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(samples):
        draw = {}
        for a in axes:
            if a.dist == "choice":
                draw[a.key] = a.args[int(rng.integers(len(a.args)))]
            elif a.dist == "uniform":
                draw[a.key] = _round(rng.uniform(a.args[0], a.args[1]))
            else:
                draw[a.key] = _round(math.exp(rng.uniform(math.log(a.args[0]), math.log(a.args[1]))))
        out.append(draw)
    return out


def _resolve(base_raw, base_path, point, where) -> RunSpec:
    """The RunSpec of one point: base tables, axis values applied, validated; named by its id."""
    raw = copy.deepcopy(base_raw)
    for key, value in point.items():
        comp, var = key.split(".")
        raw.setdefault(comp, {})[var] = value
        if comp == "terrain" and var in MATERIAL_KEYS:
            _check_material_axis(raw["terrain"], var, key, where)
    try:
        spec = parse_scenario(raw, base_path).runs[0]
        if spec.engine not in SWEEP_ENGINES:
            raise SweepError("%s: run.engine = %r: a sweep runs %s" % (where, spec.engine, " or ".join(SWEEP_ENGINES)))
        terrain_profile(spec)                                   # terrain ranges, regions included
        _ = (spec.robot_params, spec.controller_params)   # their checks
    except SweepError:
        raise
    except (ScenarioError, ValueError, TypeError) as exc:
        raise SweepError("%s: %s" % (where, exc)) from None
    spec.name = run_id(spec)
    return spec


def _check_material_axis(terrain, var, key, where):
    """An axis on a material key that every region of the base overrides would change nothing."""
    segments = terrain.get("segment")
    if terrain.get("profile") and segments is None:
        try:
            segments = _read_toml(terrain["profile"], "profile").get("segment", [])
        except SweepError:
            return   # parse_scenario reports the missing file
    if segments and all(isinstance(s, dict) and var in s for s in segments):
        raise SweepError("%s: axis %s: every terrain region of the base sets %s, so the axis would change "
                         "nothing; give [base.terrain] segment = [] for uniform ground" % (where, key, var))


def _no_unknown(table, allowed, where):
    no_unknown(table, allowed, where, error=SweepError)


def _no_table(table, where):
    if not isinstance(table, dict):
        raise SweepError("%s: expected a table, got %r" % (where, table))


def _typed(table, key, kind, where, default=None):
    return typed(table, key, kind, where, default, error=SweepError)


def _pair(value, where, what):
    if not (isinstance(value, list) and len(value) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise SweepError("%s: %s = %r: must be [lo, hi], two finite numbers" % (where, what, value))
    return float(value[0]), float(value[1])


def _round(v) -> float:
    return float("%.12g" % float(v))


# --- run ids ------------------------------------------------------------------------------------
def run_id(spec: RunSpec) -> str:
    """16 hex digits of the SHA-256 of the run's canonical JSON (every RunSpec field but the
    name): equal inputs, equal id, on any machine and in any order of the sweep."""
    fields = asdict(spec)
    fields.pop("name")
    text = json.dumps(fields, sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# --- one run's row -----------------------------------------------------------------------------
OUTCOMES = ("settled", "not_settled", "fell", "fmu_error", "exception")
"""settled: the run completed and, as in report.py, every hop from some hop on (of the last
region) stays within 5 mm and 0.02 m/s of the set points, and at least report.LAST (5) hops
confirm it (a run that entered the band only in its last hops is not settled yet, though its
hops_to_settle is given); not_settled: completed otherwise;
fell: the robot fell (fell_at_hop says in which gait); fmu_error: an FMU reported an error;
exception: the task raised (a bug, or a worker that died)."""

STANDARD_INPUTS = ("terrain.k_g", "terrain.a", "terrain.beta", "terrain.c_a", "controller.mode",
                   "setpoints.h_des", "setpoints.vx_des", "robot.x0", "robot.y0", "robot.vx0", "robot.gamma0",
                   "run.engine", "run.step", "run.t_end", "run.max_hops")
RESULT_COLUMNS = ("outcome", "reason", "sim_outcome", "t_sim", "wall", "cpu", "hops", "fell_at_hop", "hops_to_settle",
                  "final_apex_error", "final_speed_error", "mean_stance_torque", "energy_per_hop",
                  "positive_work", "distance", "cost_of_transport")
"""Units: t_sim (simulated), wall (the run's wall time), cpu (CPU time of the task's thread) in s;
final_apex_error in m, final_speed_error in m/s (mean of the last report.LAST hops minus the set
point); mean_stance_torque in N m; energy_per_hop, positive_work in J; distance in m;
cost_of_transport dimensionless. See run_row."""


def input_value(spec: RunSpec, key: str):
    """The value a run uses for `key` ("component.key"), defaults filled in."""
    comp, var = key.split(".")
    if comp == "run":
        return getattr(spec, var)
    if comp == "setpoints":
        return spec.setpoints[var]
    table = getattr(spec, comp)
    if var in table:
        return table[var]
    if comp == "robot" and var in INITIAL_STATE:
        return INITIAL_STATE[var]
    cls = {"robot": RobotParams, "terrain": TerrainParams, "controller": ControllerParams}[comp]
    return getattr(cls(), var, None)


def inputs_of(spec: RunSpec, axes) -> dict:
    """The input columns of a run: STANDARD_INPUTS, then the sweep's axes, then max_lambda
    (1 + a, the limit of lambda_r in eq. 8 for beta > 0; 1 for beta = 0) and the controller
    name (MP, x-MP, fixed)."""
    out = {k: input_value(spec, k) for k in list(STANDARD_INPUTS) + [a for a in axes if a not in STANDARD_INPUTS]}
    out["max_lambda"] = 1.0 + out["terrain.a"] if out["terrain.beta"] > 0 else 1.0
    out["controller"] = CONTROLLER_NAMES.get(out["controller.mode"], str(out["controller.mode"]))
    return out


def run_row(spec: RunSpec, outcome, hops: list, header: list, samples) -> dict:
    """The result columns of one run (RESULT_COLUMNS) from what it recorded.

    Final errors and hops to settle are report.region_stats of the last terrain region (final
    error: mean of the last report.LAST hops minus the set point; hops to settle: the first hop
    index from which every hop stays within report.SETTLE_H, SETTLE_V); outcome "settled" needs
    at least report.LAST hops from there to the end (see OUTCOMES). They are left empty for a
    run that did not complete. fell_at_hop is the gait (1 = the first from the
    start) in which the robot fell: one more than the last apex it reached.

    Energy figures are over the last report.LAST gaits: from the apex LAST hops before the last
    one to the last apex. energy_per_hop: net actuator work per gait (robot.E_act at the apexes),
    J. positive_work: the sum of the positive increments of robot.E_act between consecutive
    recorded samples in that window (every `decimation` communication steps), J; this is the
    integral of max(0, tau * hip rate) exactly while the power keeps its sign between samples,
    otherwise a lower bound. cost_of_transport = positive_work / ((M + m) g distance), with
    distance the body's horizontal travel between the two apexes, m. mean_stance_torque: mean
    tau_s of those gaits, N m.
    """
    row = dict.fromkeys(RESULT_COLUMNS)
    row.update(sim_outcome=outcome.reason, t_sim=outcome.t, wall=outcome.wall, reason=outcome.describe())
    apexes = [r for r in hops if r["hop"] > 0]
    row["hops"] = apexes[-1]["hop"] if apexes else 0
    if outcome.reason == "fall":
        row["outcome"], row["fell_at_hop"] = "fell", row["hops"] + 1
    elif outcome.reason in ("fmu_error", "exception"):
        row["outcome"] = outcome.reason
    elif outcome.reason == "interrupted":
        row["outcome"] = "interrupted"
    if not outcome.ok:
        return row
    groups = report.regions(hops)
    stats = report.region_stats(groups[-1][3]) if groups else None
    confirmed = stats is not None and stats["settle"] is not None and stats["n"] - stats["settle"] >= report.LAST
    row["outcome"] = "settled" if confirmed else "not_settled"
    if stats:
        row.update(hops_to_settle=stats["settle"], final_apex_error=stats["dh"], final_speed_error=stats["dv"])
    if len(hops) >= 2:
        a, b = hops[-min(report.LAST, len(hops) - 1) - 1], hops[-1]
        gaits = hops[hops.index(a) + 1:]
        row["energy_per_hop"] = (b["E_act"] - a["E_act"]) / (b["hop"] - a["hop"])
        taus = [r["tau_s"] for r in gaits if math.isfinite(r["tau_s"])]
        row["mean_stance_torque"] = sum(taus) / len(taus) if taus else None
        row["positive_work"] = positive_work(header, samples, a["t"], b["t"])
        row["distance"] = b["x"] - a["x"]
        p = spec.robot
        weight = (p.get("M", RobotParams.M) + p.get("m", RobotParams.m)) * p.get("g", RobotParams.g)
        if row["distance"] > 0 and weight > 0:
            row["cost_of_transport"] = row["positive_work"] / (weight * row["distance"])
    return row


def positive_work(header: list, samples, t0: float, t1: float) -> float:
    """Sum of the positive increments of robot.E_act over the recorded samples with t0 <= t <= t1, J."""
    samples = np.asarray(samples)
    t = samples[:, header.index("time")]
    e = samples[:, header.index("robot.E_act")]
    keep = (t >= t0) & (t <= t1)
    return float(np.clip(np.diff(e[keep]), 0.0, None).sum())


def failure_row(reason: str, message: str) -> dict:
    """The row of a run that produced nothing (outcome `reason`, e.g. "exception")."""
    row = dict.fromkeys(RESULT_COLUMNS)
    row.update(outcome=reason, sim_outcome=reason, reason=message)
    return row
