"""A run on the monolithic reference engine (orchestrator.reference), recorded like a
co-simulation: the same CSV columns where both have them, the same hops table."""
from __future__ import annotations

import math
import time

import numpy as np

from controller.xmp import make_controller
from robot_fmu import dynamics as rd
from robot_fmu.sensors import SensorParams

from ..engine.master import Outcome
from ..engine.progress import Progress
from ..reference.engine import ReferenceEngine, stop_after_hops
from ..reference.plants import RobotPlant
from .hops import hop_row
from .results import RunResult
from .spec import RunSpec, setpoints_at
from .wiring import terrain_profile


def run_reference(spec: RunSpec, work_dir: str, progress: bool = True, plan=None):
    """The same run on the monolithic reference engine, recorded like a co-simulation."""
    p = spec.robot_params
    profile, _ = terrain_profile(spec)
    engine = None

    def setpoints(hop, t):
        x = engine.current[1][rd.I.X] if engine is not None else -math.inf
        sp = setpoints_at(spec, hop, t, x)
        return sp["h_des"], sp["vx_des"]

    ctrl = make_controller(spec.controller_params, setpoints=setpoints)
    sensors = SensorParams(**{k[len("sensor_"):]: v for k, v in spec.robot.items() if k.startswith("sensor_")})
    engine = ReferenceEngine(RobotPlant(p, sensors), profile, ctrl)
    s0 = spec.initial_state
    z0 = rd.apex_state(s0.x0, s0.y0, s0.vx0, s0.gamma0, p)
    stop = stop_after_hops(spec.max_hops) if spec.max_hops else None
    bar = Progress(spec.name, spec.t_end, lines=progress == "lines", counter=("controller", "hop")) \
        if progress else None   # t and hops on stderr as the engine goes, as a co-simulation shows them
    wall = time.perf_counter()
    r = engine.run(z0, spec.t_end, stop=stop, progress=(lambda t, eng: bar.update(t, eng.controller.hop)) if bar else None)
    wall = time.perf_counter() - wall
    if bar:
        bar.finish()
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


