"""Execute the runs of a scenario (co-simulation or reference engine), in parallel processes
when there are several, and write what they produced: DIR/<run>.csv, DIR/hops.csv, plots and a
summary. A failed run still writes what it had, with the reason in DIR/<run>.outcome.txt."""
from __future__ import annotations

import csv
import math
import os
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor, wait

import numpy as np

from controller.params import ControllerParams
from controller.xmp import make_controller
from robot_fmu import dynamics as rd
from robot_fmu.params import RobotParams
from robot_fmu.sensors import SensorParams

from . import interrupt
from .master import Outcome
from .observers import HOPS_COLUMNS, add_residuals, hop_row
from .plants import RobotPlant
from .reference import ReferenceEngine, stop_after_hops
from .scenario import RunSpec, Scenario, setpoints_at

EXIT_CODES = {"t_end": 0, "stop": 0, "fall": 3, "fmu_error": 4, "exception": 4, "interrupted": 130}
ROBOT_PHYSICAL = ("M", "m", "L", "k", "b", "g", "tau_max", "F_stick", "y_fall", "gamma_fall")


def run_reference(spec: RunSpec, work_dir: str, progress: bool = True):
    """The same run on the monolithic reference engine, recorded like a co-simulation."""
    from .cosim import RunResult, terrain_profile

    p = RobotParams(**{k: v for k, v in spec.robot.items() if k in ROBOT_PHYSICAL})
    profile, _ = terrain_profile(spec)
    engine = None

    def setpoints(hop, t):
        x = engine.current[1][rd.I.X] if engine is not None else -math.inf
        sp = setpoints_at(spec, hop, t, x)
        return sp["h_des"], sp["vx_des"]

    ctrl = make_controller(ControllerParams(**spec.controller), setpoints=setpoints)
    sensors = SensorParams(**{k[len("sensor_"):]: v for k, v in spec.robot.items() if k.startswith("sensor_")})
    engine = ReferenceEngine(RobotPlant(p, sensors), profile, ctrl)
    z0 = rd.apex_state(spec.robot.get("x0", 0.0), spec.robot.get("y0", 0.32), spec.robot.get("vx0", 1.0),
                       spec.robot.get("gamma0", 0.0), p)
    stop = stop_after_hops(spec.max_hops) if spec.max_hops else None
    wall = time.perf_counter()
    r = engine.run(z0, spec.t_end, stop=stop)
    wall = time.perf_counter() - wall
    I = rd.I
    header = ["time", "robot.x", "robot.y", "robot.vx", "robot.vy", "robot.foot_x", "robot.foot_y",
              "robot.foot_vx", "robot.foot_vy", "robot.E_mech", "robot.E_act", "robot.E_damp", "robot.E_impact",
              "robot.tau_applied", "terrain.F_g", "terrain.E_damping", "terrain.E_plastic", "controller.tau"]
    E = np.array([rd.mechanical_energy(z, p) for z in r.z])
    samples = np.column_stack([r.t, r.z[:, [I.X, I.Y, I.VX, I.VY, I.XF, I.YF, I.VXF, I.VYF]], E,
                               r.extra("E_act"), r.extra("E_damp"), r.E_impact, r.tau, r.F,
                               r.extra("D_terrain"), r.E_plastic, r.tau])
    rows = [_hop_row(spec, profile, {"hop": 0, "t": 0.0, "x": z0[I.X], "y": z0[I.Y], "vx": z0[I.VX],
                                     "gamma_td": ctrl.p.gamma_td_fixed, "tau_s": ctrl.p.tau_s_fixed,
                                     "E_act": 0.0, "E_damp": 0.0, "E_impact": 0.0, "E_terrain_damping": 0.0,
                                     "E_terrain_plastic": 0.0, "E_mech": E[0]}, math.nan, ctrl)]
    touch = [e for e in r.events if e.name == "controller_touchdown"]
    lifts = [e for e in r.events if e.name == "controller_liftoff"]
    for ap in r.apexes:
        last_td = [e for e in touch if e.t < ap["t"]]
        x_td = r.z[np.searchsorted(r.t, last_td[-1].t), I.XF] if last_td else math.nan
        last_lo = [e for e in lifts if e.t < ap["t"]]
        lo = (last_lo[-1].t, r.z[np.searchsorted(r.t, last_lo[-1].t), I.X]) if last_lo else (0.0, z0[I.X])
        rows.append(_hop_row(spec, profile, ap, x_td, ctrl, lo))
    if r.fall_reason and r.stopped_by in ("fall", "solver"):
        outcome = Outcome("fall" if r.stopped_by == "fall" else "exception", float(r.t[-1]), len(r.t),
                          who="reference engine", message=r.fall_reason)
    else:
        outcome = Outcome("stop" if r.stopped_by == "apex" else "t_end", float(r.t[-1]), len(r.t))
    outcome.wall = wall
    return RunResult(spec.name, outcome, header, samples, rows)


def _hop_row(spec, profile, ap, x_td, ctrl, liftoff=None):
    """A hops.csv row from a reference-engine apex; the set points are those in force at the
    liftoff (t, x) that planned it."""
    mat = profile.params_at(x_td if math.isfinite(x_td) else ap["x"])
    t_lo, x_lo = liftoff if liftoff is not None else (ap["t"], ap["x"])
    sp = setpoints_at(spec, ap["hop"] - 1 if liftoff is not None else ap["hop"], t_lo, x_lo)
    controller = dict(ap)
    controller.setdefault("k_est", ctrl.p.k)
    controller.setdefault("b_est", ctrl.p.b)
    return hop_row(spec.name, ap["hop"], ap["t"], ap["x"], ap["y"], ap["vx"], sp, controller, mat, ap)


def _execute(args):
    with interrupt.armed():
        return _execute_run(args)


def _execute_run(args):
    spec, out_dir, engine, progress, plan = (tuple(args) + (None,))[:5]   # plan: optional
    from .cosim import run_cosim
    try:
        if engine == "reference":
            return run_reference(spec, out_dir, progress)
        if engine in ("ecos", "fmpy-ssp"):
            from .ssp import run_ecos, run_fmpy_ssp
            return (run_ecos if engine == "ecos" else run_fmpy_ssp)(spec, out_dir)
        return run_cosim(spec, out_dir, progress=progress, plan=plan)
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # setup failures: report them as the run's outcome
        from .cosim import RunResult
        return RunResult(spec.name, Outcome("exception", 0.0, 0, message="%s: %s" % (type(exc).__name__, exc)),
                         ["time"], np.zeros((0, 1)), [])


def run_scenario(scenario: Scenario, out_dir: str, engine: str | None = None, jobs: int | None = None,
                 progress: bool = True, checkpoint_every: int = 0) -> list:
    """Run every run of the scenario (several in parallel processes); write results; return them.
    With checkpoint_every = N > 0, each run keeps a checkpoint in out_dir/checkpoint/ (written
    every N communication steps) that `hopper resume` continues from (orchestrator.checkpoint);
    checkpoints of an earlier run in out_dir are removed either way."""
    from . import checkpoint

    if checkpoint_every:
        plain = [spec.name for spec in scenario.runs if (engine or spec.engine) != "cosim"]
        if plain:
            raise ValueError("--checkpoint-every: run %s does not use the cosim engine (only co-simulation "
                             "runs are checkpointed)" % ", ".join(plain))
    os.makedirs(out_dir, exist_ok=True)
    checkpoint.clear(out_dir)
    if any((engine or spec.engine) != "reference" for spec in scenario.runs):
        from . import build
        build.ensure_built(log=lambda msg: print(msg, file=sys.stderr))   # once, before any worker starts
    show = (progress if len(scenario.runs) == 1 else "lines") if progress else False
    names = [spec.name for spec in scenario.runs]
    tasks = [(spec, out_dir, engine or spec.engine, show,
              checkpoint.Plan(checkpoint.path_for(out_dir, spec.name), checkpoint_every, scenario.name, names)
              if checkpoint_every else None) for spec in scenario.runs]
    results = run_tasks(tasks, jobs)
    write_results(results, out_dir)
    return results


def run_tasks(tasks, jobs: int | None = None) -> list:
    """_execute each (spec, out_dir, engine, progress[, plan]), in parallel processes if several;
    after a Ctrl-C, the runs that did not start or finish their setup count as interrupted."""
    if len(tasks) > 1 and (jobs or os.cpu_count() or 1) > 1:
        return _run_parallel(tasks, min(len(tasks), jobs or os.cpu_count() or 1))
    results = []
    with interrupt.delivered_outside_fmus():
        for task in tasks:
            try:
                results.append(_execute(task))
            except KeyboardInterrupt:   # during a run's setup, before its master caught it
                results.append(_interrupted(task[0], "during its setup"))
            if results[-1].outcome.reason == "interrupted":
                break
    return results + [_interrupted(t[0], "before it started") for t in tasks[len(results):]]


def _run_parallel(tasks, workers):
    """The runs in worker processes. On Ctrl-C every worker is interrupted once (its master
    returns what it recorded) and the results of finished runs are kept."""
    with ProcessPoolExecutor(max_workers=workers, initializer=interrupt.install) as pool:
        futures = [pool.submit(_execute, t) for t in tasks]
        try:
            wait(futures)
        except KeyboardInterrupt:
            for f in futures:
                f.cancel()
            for proc in list(getattr(pool, "_processes", {}).values()):   # also when only we got it
                try:
                    os.kill(proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
            wait(futures)
        return [_result_of(f, task) for f, task in zip(futures, tasks)]


def _result_of(future, task):
    if future.cancelled():
        return _interrupted(task[0], "before it started")
    exc = future.exception()
    if isinstance(exc, KeyboardInterrupt):
        return _interrupted(task[0], "during its setup")
    if exc is not None:
        from .cosim import RunResult
        return RunResult(task[0].name, Outcome("exception", 0.0, 0, message="%s: %s" % (type(exc).__name__, exc)),
                         ["time"], np.zeros((0, 1)), [])
    return future.result()


def _interrupted(spec, when):
    from .cosim import RunResult
    return RunResult(spec.name, Outcome("interrupted", 0.0, 0, message="interrupted by the user %s" % when),
                     ["time"], np.zeros((0, 1)), [])


def write_results(results, out_dir: str) -> None:
    for res in results:
        add_residuals(res.hops)
        with open(os.path.join(out_dir, "%s.csv" % res.name), "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(res.header)
            w.writerows([["%.10g" % v for v in row] for row in res.samples])
        with open(os.path.join(out_dir, "%s.outcome.txt" % res.name), "w") as f:
            f.write(res.outcome.describe() + "\n")
    with open(os.path.join(out_dir, "hops.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=HOPS_COLUMNS)
        w.writeheader()
        for res in results:
            for row in res.hops:
                w.writerow({k: ("%.10g" % v if isinstance(v, float) else v) for k, v in row.items()})


def read_hops(path: str) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, v in r.items():
            if k != "run":
                r[k] = int(v) if k == "hop" else float(v)
    return rows


def summary_table(results) -> str:
    lines = ["%-10s %-34s %5s %9s %9s %9s %7s %14s" % ("run", "outcome", "hops", "apex [m]", "vx [m/s]",
                                                       "t_sim [s]", "rtf", "max resid. [J]")]
    for res in results:
        last = res.hops[-1] if res.hops else None
        rtf = res.outcome.t / res.outcome.wall if res.outcome.wall > 0 else math.nan
        add_residuals(res.hops)
        resid = max((abs(r["E_residual"]) for r in res.hops), default=math.nan)
        lines.append("%-10s %-34s %5d %9.4f %9.4f %9.3f %7.2f %14.2e" % (
            res.name, (res.outcome.reason + (" (%s)" % res.outcome.who if res.outcome.who else ""))[:34],
            last["hop"] if last else 0, last["apex_height"] if last else math.nan,
            last["apex_vx"] if last else math.nan, res.outcome.t, rtf, resid))
    for res in results:
        if not res.outcome.ok:
            lines.append("%s: %s" % (res.name, res.outcome.describe()))
    return "\n".join(lines)


def exit_code(results) -> int:
    return max((EXIT_CODES.get(r.outcome.reason, 4) for r in results), default=0)


def compare(dir_a: str, dir_b: str) -> str:
    """Per-hop differences of two result folders (hops.csv), run by run."""
    a, b = read_hops(os.path.join(dir_a, "hops.csv")), read_hops(os.path.join(dir_b, "hops.csv"))
    lines = ["%-8s %4s %12s %12s %12s %12s" % ("run", "hop", "d_apex [mm]", "d_vx [m/s]", "d_t [s]", "d_x [m]")]
    worst = {"apex": 0.0, "vx": 0.0}
    for run in sorted({r["run"] for r in a} & {r["run"] for r in b}):
        ra = {r["hop"]: r for r in a if r["run"] == run}
        rb = {r["hop"]: r for r in b if r["run"] == run}
        for hop in sorted(set(ra) & set(rb)):
            da = (ra[hop]["apex_height"] - rb[hop]["apex_height"]) * 1e3
            dv = ra[hop]["apex_vx"] - rb[hop]["apex_vx"]
            worst["apex"], worst["vx"] = max(worst["apex"], abs(da)), max(worst["vx"], abs(dv))
            lines.append("%-8s %4d %12.4f %12.5f %12.5f %12.5f" % (run, hop, da, dv, ra[hop]["t"] - rb[hop]["t"],
                                                                   ra[hop]["x"] - rb[hop]["x"]))
        for hop in sorted(set(ra) ^ set(rb)):
            lines.append("%-8s %4d   only in %s" % (run, hop, dir_a if hop in ra else dir_b))
    lines.append("max |d_apex| = %.4f mm, max |d_vx| = %.5f m/s" % (worst["apex"], worst["vx"]))
    return "\n".join(lines)


def load_results(folder: str) -> list:
    """Results written by write_results, read back (for plots and reports of finished runs)."""
    from .cosim import RunResult
    hops = read_hops(os.path.join(folder, "hops.csv"))
    out = []
    for name in dict.fromkeys(r["run"] for r in hops):
        with open(os.path.join(folder, "%s.csv" % name), newline="") as f:
            reader = csv.reader(f)
            header = next(reader)
            samples = np.array([[float(v) for v in row] for row in reader]) if header else np.zeros((0, 1))
        text = open(os.path.join(folder, "%s.outcome.txt" % name)).read().strip()
        reason = text.split(":")[0] if not text.startswith("finished") else "t_end"
        out.append(RunResult(name, Outcome(reason, float(samples[-1, 0]) if len(samples) else 0.0, len(samples),
                                           message=text), header, samples, [r for r in hops if r["run"] == name]))
    return out
