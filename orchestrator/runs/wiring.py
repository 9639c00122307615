"""One scenario run through the three FMUs: wiring, set-point events, stop rules, recording.

The data flow of one step (Gauss-Seidel, order robot -> terrain -> controller): the robot steps
with the torque and ground force of the previous step; the terrain gets the new foot state and
returns the force (and, with coupling "jacobian", its partial derivatives, which the robot uses
to integrate the contact implicitly over its next step; with "law", also the force law of the
impact instance open, which the robot integrates exactly); the controller gets the new sensor
signals and the robot's energy meters, and returns the torque for the next step (with
"jacobian", also the torque law's partials, so that the robot applies the flight servo
continuously over its step). With step_flight, steps are longer while the foot is clear of
the ground (orchestrator.stepping).
"""
from __future__ import annotations

import math
import os
import sys

from terrain_fmu.params import TerrainParams
from terrain_fmu.profile import load_profile, parse_profile, uniform

from .. import files
from ..engine.fmu import extracted
from ..engine.master import Connection, Master
from ..engine.observers import Recorder
from ..engine.progress import ProgressObserver
from ..engine.stepping import ContactAdaptiveStep
from ..packaging import build
from .hops import READS as HOPS_READS
from .hops import HopsObserver
from .results import RunResult
from .spec import COMPONENTS, JACOBIAN_COUPLINGS, RunSpec, changes_due, setpoints_at

ORDER = COMPONENTS
"""The components in Gauss-Seidel order (robot, terrain, controller)."""
SENSORS = ("y", "vx", "vy", "gamma", "gamma_dot", "l", "l_dot", "foot_y", "foot_vx", "foot_vy")
HANDOVERS = 6
"""Maximum compressions a law step carries (the terrain's and the robot's HANDOVERS; tested)."""
LAW = ("law", "law_y_ref", "law_stiffness", "law_b_g", "law_n", "law_stiffness_r", "law_ratio", "law_handovers") + \
    tuple("law_%s%d" % (v, j) for j in range(2, HANDOVERS + 1) for v in ("stiffness_r", "ratio"))
"""The terrain's force law for the step (coupling "law"): the robot integrates it itself."""
TURNS = ("turns",) + tuple("turn_y%d" % j for j in range(1, HANDOVERS + 1)) + ("law_damping",)
"""The robot's maximum compressions of the step and the law's damping loss over it (coupling
"law"): the terrain takes them."""
METERS = ("E_act", "W_ground", "L2", "E_impact")
"""The robot's energy meters the controller reads (its gait integrals, exact at any step)."""

WATCH = {"robot": {"x": "Real", "y": "Real", "vx": "Real", "vy": "Real", "foot_x": "Real", "foot_y": "Real",
                   "foot_vy": "Real"},
         "terrain": {"F_g": "Real", "surface_y": "Real"},
         "controller": {"phase": "Integer", "hop": "Integer"}}
"""Outputs read after every step: what the set-point events, the hops observer, the step
policy and the progress line look at (run_cosim reads the recorded outputs with them)."""

DEFAULT_RECORD = {
    "robot": {"x": "Real", "y": "Real", "vx": "Real", "vy": "Real", "foot_x": "Real", "foot_y": "Real",
              "foot_vx": "Real", "foot_vy": "Real", "gamma": "Real", "l": "Real", "stance": "Boolean",
              "F_friction": "Real", "E_mech": "Real", "E_act": "Real", "E_damp": "Real", "E_impact": "Real",
              "W_ground": "Real", "tau_applied": "Real"},
    "terrain": {"F_g": "Real", "depth": "Real", "surface_y": "Real", "impact_index": "Integer", "phase": "Integer",
                "E_damping": "Real", "E_plastic": "Real", "E_stored": "Real"},
    "controller": {"tau": "Real", "phase": "Integer", "hop": "Integer", "gamma_td": "Real", "tau_s": "Real",
                   "k_est": "Real", "b_est": "Real", "E_gdis": "Real", "E_dampgait": "Real",
                   "apex_height": "Real", "apex_vx": "Real"},
}


SENSED = ("gamma", "vx", "vy", "foot_vx", "foot_vy", "F_g")
"""Controller inputs that a run with the robot's sensor model reads from robot.<name>_sensor."""


def uses_sensor_model(spec: RunSpec) -> bool:
    """A run whose [robot] table sets any sensor_* parameter reads the robot's sensor outputs
    (robot_fmu/sensors.py), even where every noise is zero: the force sensor then reads the
    ground force the robot integrated over its step, not the terrain's output after it."""
    return any(k.startswith("sensor_") for k in spec.robot)


def connections(coupling: str, meters: bool = True, sensors: bool = False) -> list[Connection]:
    """The wiring of the three FMUs for a coupling scheme ("jacobian", "law", "zoh",
    "extrapolation"); "jacobian" also passes the controller's torque law and its partials, "law"
    besides the terrain's force law for the step. With `sensors`, the
    controller reads gamma, the velocities and the foot force from the robot's sensor outputs."""
    out = [Connection("robot", v, "terrain", v) for v in ("foot_x", "foot_y", "foot_vy")]
    out.append(Connection("terrain", "F_g", "robot", "F_g"))
    if coupling in JACOBIAN_COUPLINGS:
        out += [Connection("terrain", v, "robot", v) for v in ("dF_dy", "dF_dvy")]
    if coupling == "law":
        out += [Connection("terrain", v, "robot", v) for v in LAW]
        out += [Connection("robot", v, "terrain", v) for v in TURNS]
    out += [Connection("robot", v + "_sensor" if sensors and v in SENSED else v, "controller", v) for v in SENSORS]
    if meters:
        out += [Connection("robot", v, "controller", v) for v in METERS]
    out.append(Connection("robot", "F_g_sensor", "controller", "F_g") if sensors
               else Connection("terrain", "F_g", "controller", "F_g"))
    if coupling in JACOBIAN_COUPLINGS:   # the torque law itself: the robot applies it over its step, then the limit
        out.append(Connection("controller", "tau_law", "robot", "tau"))
        out += [Connection("controller", v, "robot", v) for v in ("dtau_dgamma", "dtau_dgamma_dot")]
    else:
        out.append(Connection("controller", "tau", "robot", "tau"))
    return out


def step_policy(spec: RunSpec):
    """The step policy of a run: fixed, or contact-adaptive with step_flight / step_stance."""
    k_flight = int(round(spec.step_flight / spec.step)) if spec.step_flight else 1
    k_stance = int(round(spec.step_stance / spec.step)) if spec.step_stance else 1
    if k_flight == 1 and k_stance == 1:
        return None
    law = spec.coupling == "law"
    k_handover = int(round((spec.step_handover or spec.step) / spec.step)) if law else None
    # no k_rise (2 ms stance steps while the body rises) for the paper's identification either:
    # with the robot's look-ahead the Fig. 8 x-MP as published gives the same apexes without it
    # (to 6e-10 m and 1.1e-8 m/s over its 110 hops; with the bounds within 0.0062 mm and
    # 0.0001 m/s of them, as far from the reference engine: 0.107 against 0.104 mm), in a
    # third fewer steps
    return ContactAdaptiveStep(k_flight, k_stance, g=spec.robot_params.g, anticipate_edge=law, k_handover=k_handover,
                               F_switch=min(spec.controller_params.F_contact, 10.0))


def flight_lookahead(spec: RunSpec, policy) -> dict:
    """The robot parameters of its look-ahead (lookahead_F, lookahead_horizon) for a run whose
    step policy ends flight and stance steps where it says (coupling "law", contact-adaptive
    steps, `flight_lookahead` on): the controller's contact threshold and the longest step; {}
    for the others (the robot then predicts nothing)."""
    if not (spec.flight_lookahead and isinstance(policy, ContactAdaptiveStep) and policy.anticipate_edge):
        return {}
    return {"lookahead_F": policy.F_switch, "lookahead_horizon": max(policy.k_max, policy.k_stance) * spec.step}


def terrain_profile(spec: RunSpec):
    """The terrain profile a run uses (for the tables and plots), and the FMU parameters."""
    params = {k: v for k, v in spec.terrain.items() if k != "segment"}
    base = TerrainParams(**{k: v for k, v in params.items() if k in ("k_g", "c_a", "n", "a", "beta", "ye_rule",
                                                                     "footprint", "model")})
    if "segment" in spec.terrain:
        return parse_profile({"segment": spec.terrain["segment"]}, base, source="scenario [[terrain.segment]]"), params
    if params.get("profile"):
        return load_profile(params["profile"], base), params
    return uniform(base), params


def write_inline_profile(segments, path):
    """[[terrain.segment]] tables of a scenario as a profile file the terrain FMU can read."""
    lines = []
    for seg in segments:
        lines.append("[[segment]]")
        for k, v in seg.items():
            lines.append('%s = %s' % (k, ('"%s"' % v) if isinstance(v, str) else repr(float(v))))
        lines.append("")
    files.write_text(path, "\n".join(lines))


class SetpointEvents:
    """Applies the set-point schedule (by hop or time) to the controller's inputs."""

    def __init__(self, spec: RunSpec):
        self.spec = spec
        self._due = None    # which changes were due at the last step

    def before_step(self, master, n, t):
        hop = int(master.values["controller"].get("hop", 0))
        x = master.values["robot"].get("x", -math.inf)
        due = changes_due(self.spec, hop, t, x)
        if due == self._due:   # the set points only change when a change falls due
            return
        self._due = due
        for var, value in setpoints_at(self.spec, hop, t, x).items():
            if master.external["controller"][var] != value:
                master.set_external("controller", var, value)


def run_cosim(spec: RunSpec, work_dir: str, fmu_dir=None, progress=True, fmus=None, plan=None,
              record=None) -> RunResult:
    """Co-simulate one run; returns what it recorded even when it failed.

    `fmus`: already extracted FMUs (name -> orchestrator.fmu.Fmu, e.g. a sweep worker's cache)
    to instantiate instead of building and extracting fmu_dir's; they stay extracted (the
    caller owns them), and this run's instances are freed when it ends.
    `plan` (optional, e.g. checkpoint.Plan) has attach(master, observers, spec): it may add
    observers and returns None or the `start` of Master.run (to resume from a saved state).
    `record` (component -> {variable: type}): what to record instead of DEFAULT_RECORD (plus
    the scenario's own `record`), e.g. a sweep's one column; outputs neither recorded nor
    watched are then never read."""
    owned = fmus is None
    if owned:
        fmu_dir = fmu_dir or build.FMU_DIR
        build.ensure_built(fmu_dir, log=lambda msg: print(msg, file=sys.stderr))
    profile, terrain_params = terrain_profile(spec)
    if "segment" in spec.terrain:
        path = os.path.join(work_dir, "%s.profile.toml" % spec.name)
        write_inline_profile(spec.terrain["segment"], path)
        terrain_params["profile"] = path
    if owned:
        fmus = {name: extracted(os.path.join(fmu_dir, "%s.fmu" % name)) for name in ORDER}
    record = {c: dict((record or DEFAULT_RECORD).get(c, {})) for c in ORDER}
    outputs = {c: {**record[c], **{v: t for v, t in HOPS_READS[c].items() if v not in record[c]}} for c in ORDER}
    for item in spec.record:   # before any instance exists: a bad name leaks nothing
        comp, var = item.split(".")
        if var not in fmus[comp].variables:
            raise KeyError("record: %s has no variable %r" % (comp, var))
        record[comp][var] = outputs[comp][var] = fmus[comp].variables[var].type
    slaves = {}
    try:
        for name in ORDER:
            slaves[name] = fmus[name].instance("%s.%s" % (spec.name, name))
    except Exception:
        for s in slaves.values():
            s.free()
        raise
    try:   # until the master owns the instances (it frees them whatever happens in run)
        wires = connections(spec.coupling, sensors=uses_sensor_model(spec))
        policy = step_policy(spec)
        lookahead = flight_lookahead(spec, policy)
        watch = {**WATCH, "robot": {**WATCH["robot"], "lookahead_t": "Real", "lookahead_apex": "Real"}} \
            if lookahead else WATCH
        # every recorded output read with the watched ones after each step (one FMI call per slave
        # and type): a run records at nearly every step (decimation 5 ticks, steps of 13 ms on
        # average), and a second call for the records took 4 FMI calls a step more; what the hops
        # table reads only at an apex stays apart
        watch = {c: {**record[c], **watch.get(c, {})} for c in ORDER}
        master = Master(slaves, wires, ORDER, spec.algorithm, outputs=outputs,
                        external_inputs={"controller": setpoints_at(spec, 0, 0.0)}, watch=watch,
                        extrapolate=spec.coupling == "extrapolation", terminal={"robot": ("fallen", "fall")})
        hot = {(c, v) for c in watch for v in watch[c]} | {(w.src, w.src_var) for w in wires}
        columns = [(c, v) for c in ORDER for v in record[c]]
        recorder = Recorder(columns, spec.decimation, refresh=not set(columns) <= hot)
        hops = HopsObserver(spec.name, profile, g=spec.robot_params.g)
        observers = [recorder, hops]
        if progress:
            observers.append(ProgressObserver(spec.name, spec.t_end, lines=progress == "lines",
                                               counter=("controller", "hop")))
        n_max = int(math.floor(spec.t_end / spec.step + 1e-9))
        stop = (lambda m: hops.hops >= spec.max_hops) if spec.max_hops else None
        params = {"robot": {**spec.robot, **lookahead}, "terrain": terrain_params,
                  "controller": {"meters": 1, **spec.controller}}
        start = plan.attach(master, observers, spec) if plan is not None else None
    except Exception:
        for s in slaves.values():
            s.free()
        raise
    outcome = master.run(params, 0.0, spec.step, n_max, observers, SetpointEvents(spec), stop, policy,
                         start=start)
    return RunResult(spec.name, outcome, recorder.header, recorder.array(), hops.rows,
                     getattr(policy, "late_contacts", 0), getattr(policy, "missed_handovers", 0))


