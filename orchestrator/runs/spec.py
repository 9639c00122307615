"""Scenario files (TOML): what to simulate, validated before anything runs.

Format (all values SI; every key is optional unless marked)::

    name = "fig5"                         # default: the file name
    description = "..."

    [run]
    engine = "cosim"                      # "cosim" (FMUs through our master), "reference" (the
                                          #  monolithic engine), "ecos" or "fmpy-ssp" (the exported
                                          #  SSP in ecos or in fmpy's simulate_ssp)
    step = 1e-4                           # communication step, s (the base step, in contact)
    step_flight = 2e-3                    # optional: the step while the foot is clear of the
                                          #  ground (a whole multiple of step; default: step)
    step_stance = 1e-3                    # optional: the step inside a contact, while the ground
                                          #  force exceeds 10 N (a multiple of step; default: step)
    step_handover = 2e-3                  # optional, coupling "law": while the terrain's law
                                          #  changes at the next maximum compression (plastic
                                          #  ground), the longest stance step for each hand-over
                                          #  the law carries while the body descends, and the
                                          #  longest once it rises (default: step)
    algorithm = "gauss-seidel"            # or "jacobi"
    coupling = "jacobian"                 # "jacobian": the robot integrates the contact with the
                                          #  terrain's dF_dy, dF_dvy and the torque law with the
                                          #  controller's dtau_dgamma, dtau_dgamma_dot; "law": as
                                          #  "jacobian", and the robot integrates the terrain's
                                          #  force law itself (law_*: a touchdown and several
                                          #  maximum compressions inside a step too); "zoh": F_g
                                          #  and tau held over the step; "extrapolation": held, at
                                          #  the value extrapolated linearly to mid-step
    t_end = 5.0                           # stop time, s
    max_hops = 10                         # stop at the apex after this many liftoffs (0: no limit)
    record = ["robot.y", "terrain.F_g"]   # extra variables to record (component.variable)
    decimation = 10                       # record every n-th step
    flight_lookahead = true               # coupling "law" with step_flight: true (default) ends
                                          #  a flight step at the last tick before, a stance step
                                          #  at the first tick past, the force crossing the
                                          #  controller's threshold as the robot's own look-ahead
                                          #  predicts it (its lookahead_t), while the body rises
                                          #  at the first tick past the apex it predicts if sooner
                                          #  (lookahead_apex; not with the foot in its crater or
                                          #  within 1 mm above it): 40 to 45 % fewer steps
                                          #  (README, Performance); false: where a
                                          #  bound on the foot's acceleration and the force's
                                          #  extrapolation allow

    [robot]        # robot FMU parameters by their the public interface (docs/fmus.md) names (M, m, L, ..., y0, vx0);
                   # sensor_* (robot_fmu/sensors.py): any of them makes the controller read the
                   # robot's sensor outputs (noise, resolution) instead of the true signals
    [terrain]      # terrain FMU parameters (k_g, c_a, n, a, beta, ye_rule, footprint, profile,
                   # model: 0 viscoplastic, 1 Hunt-Crossley, 2 Kelvin-Voigt);
                   # `profile` is a path relative to the scenario file, or [[terrain.segment]]
                   # tables inline (the format of terrain_fmu/profile.py)
    [controller]   # controller FMU parameters (mode, gamma_td_fixed, tau_s_fixed, kp, ...); the
                   # x-MP's switches ident, meters, servo_loss, apex_target, apex_correction,
                   # td_friction (0 or 1; controller/params.py says what each changes)

    [setpoints]
    h_des = 0.32
    vx_des = 0.8
    [[setpoints.change]]                  # set-point schedule: from this hop (or time t, or body
    hop = 10                              #  position x in m, as the body passes it) on
    h_des = 0.33

    [[runs]]                              # several runs of the scenario, run in parallel
    name = "xmp"                          # each may override [robot], [terrain], [controller]
    controller = { mode = 1 }

Unknown keys, wrong types and out-of-range values raise ScenarioError naming the key.
"""
from __future__ import annotations

import copy
import math
import os
import re
from dataclasses import dataclass, field

from controller.params import ControllerParameterError, ControllerParams
from fmu_common.checks import finite_number as _finite_number
from robot_fmu.params import InitialState, RobotParameterError, RobotParams
from robot_fmu.sensors import SensorParameterError, SensorParams
from terrain_fmu.params import TerrainParameterError, TerrainParams
from terrain_fmu.profile import load_profile, parse_profile

from .engines import ENGINES

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

COMPONENTS = ("robot", "terrain", "controller")
RUN_KEYS = {"engine": str, "step": float, "step_flight": float, "step_stance": float, "step_handover": float,
            "algorithm": str, "coupling": str,
            "t_end": float, "max_hops": int, "record": list, "decimation": int, "flight_lookahead": bool}
ROBOT_KEYS = ("M", "m", "L", "k", "b", "g", "tau_max", "F_stick", "y_fall", "gamma_fall", "x0", "y0", "vx0",
              "gamma0", "max_substep", "max_substep_flight", "sensor_seed", "sensor_period", "sensor_noise_F",
              "sensor_quant_F", "sensor_noise_gamma", "sensor_quant_gamma", "sensor_noise_v", "sensor_level")
TERRAIN_KEYS = ("k_g", "c_a", "n", "a", "beta", "ye_rule", "footprint", "profile", "segment", "lambda_c_fixed",
                "lambda_r_fixed", "memory_capacity", "model")
CONTROLLER_KEYS = ("mode", "gamma_td_fixed", "tau_s_fixed", "kp", "kd", "F_contact", "gamma_max", "tau_max",
                   "M", "m", "L", "k", "b", "g", "ident", "meters", "servo_loss", "apex_target", "apex_correction",
                   "td_friction")
INTEGER_PARAMS = {"ye_rule", "memory_capacity", "sensor_seed", "mode", "ident", "meters", "servo_loss", "apex_target",
                  "apex_correction", "td_friction", "model"}
COUPLINGS = ("jacobian", "law", "zoh", "extrapolation")
JACOBIAN_COUPLINGS = ("jacobian", "law")
"""Couplings in which the robot applies the controller's torque law (and its limit) itself."""
MAX_FILE_BYTES = 1_000_000
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
"""Scenario and run names become file names (DIR/<run>.csv): no separators, no '..'."""


class ScenarioError(ValueError):
    """A scenario file that cannot run; the message names the file and the key."""


@dataclass(frozen=True)
class SetpointChange:
    """From hop `hop` (or time `t` in s, or body position `x` in m) on, these set points apply."""

    hop: int | None
    t: float | None
    values: dict
    x: float | None = None


@dataclass
class RunSpec:
    """One run: parameters per component, set points, schedule and run options."""

    name: str
    robot: dict
    terrain: dict
    controller: dict
    setpoints: dict
    schedule: list
    engine: str = "cosim"
    step: float = 1e-4
    step_flight: float | None = None
    step_stance: float | None = None
    step_handover: float | None = None
    algorithm: str = "gauss-seidel"
    coupling: str = "jacobian"
    t_end: float = 5.0
    max_hops: int = 0
    record: list = field(default_factory=list)
    decimation: int = 10
    flight_lookahead: bool = True

    # the components' frozen parameter classes, defaults from the kernels (never literals here);
    # the dicts above hold what the scenario gave, which is what the FMUs are told
    @property
    def robot_params(self) -> RobotParams:
        return RobotParams(**{k: v for k, v in self.robot.items() if k in RobotParams.__dataclass_fields__})

    @property
    def initial_state(self) -> InitialState:
        return InitialState(**{k: v for k, v in self.robot.items() if k in InitialState.__dataclass_fields__})

    @property
    def controller_params(self) -> ControllerParams:
        return ControllerParams(**{k: v for k, v in self.controller.items()
                                   if k in ControllerParams.__dataclass_fields__})


@dataclass
class Scenario:
    name: str
    description: str
    path: str | None
    runs: list


def load_scenario(path: str) -> Scenario:
    if not os.path.isfile(path):
        raise ScenarioError("scenario %r: no such file" % path)
    if os.path.getsize(path) > MAX_FILE_BYTES:
        raise ScenarioError("scenario %r: larger than %d bytes" % (path, MAX_FILE_BYTES))
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError("scenario %r: malformed TOML: %s" % (path, exc)) from None
    return parse_scenario(data, path)


def parse_scenario(data: dict, path: str | None = None, source: str | None = None) -> Scenario:
    """The validated Scenario of a scenario file's tables; `path` is the file (names the
    scenario by default, relative profile paths start from its folder); `source` names the
    tables in error messages (default: the path)."""
    src = source or path or "scenario"
    allowed = {"name", "description", "run", "setpoints", "runs"} | set(COMPONENTS)
    _no_unknown(data, allowed, src)
    name = _typed(data, "name", str, src, default=os.path.splitext(os.path.basename(path))[0] if path else "run")
    _safe_name(name, src, "name")
    description = _typed(data, "description", str, src, default="")
    base_dir = os.path.dirname(os.path.abspath(path)) if path else os.getcwd()
    base = {c: _component(data.get(c, {}), c, "%s: [%s]" % (src, c), base_dir) for c in COMPONENTS}
    run_opts = _run_options(data.get("run", {}), "%s: [run]" % src)
    setpoints, schedule = _setpoints(data.get("setpoints", {}), "%s: [setpoints]" % src)
    runs_data = data.get("runs", [{}])
    if not isinstance(runs_data, list) or not runs_data:
        raise ScenarioError("%s: runs must be a non-empty array of tables [[runs]]" % src)
    runs, names = [], set()
    for k, rd in enumerate(runs_data):
        where = "%s: runs[%d]" % (src, k) if "runs" in data else src   # no [[runs]]: the file's one run
        if not isinstance(rd, dict):
            raise ScenarioError("%s: expected a table" % where)
        _no_unknown(rd, {"name", "run"} | set(COMPONENTS), where)
        rname = _typed(rd, "name", str, where, default=name if len(runs_data) == 1 else "run%d" % k)
        _safe_name(rname, where, "name")
        if rname in names:
            raise ScenarioError("%s: name = %r is used twice" % (where, rname))
        names.add(rname)
        comps = {}
        for c in COMPONENTS:
            merged = copy.deepcopy(base[c])
            merged.update(_component(rd.get(c, {}), c, "%s.%s" % (where, c), base_dir))
            comps[c] = merged
        opts = dict(run_opts)
        opts.update(_run_options(rd.get("run", {}), "%s.run" % where))
        _check_steps(opts, "%s: [run]" % where)
        _check_torque_limits(opts, comps, where)
        if opts.get("step", 1e-4) > opts.get("t_end", 5.0):
            raise ScenarioError("%s: [run] step = %r: must not exceed t_end = %r s"
                                % (where, opts.get("step", 1e-4), opts.get("t_end", 5.0)))
        _check_parameters(comps, where)
        runs.append(RunSpec(rname, comps["robot"], comps["terrain"], comps["controller"], setpoints, schedule, **opts))
    return Scenario(name, description, path, runs)


def _safe_name(name, where, key):
    if not SAFE_NAME.match(name) or ".." in name:
        raise ScenarioError("%s: %s = %r: must be 1-100 letters, digits, '_', '-' or '.', starting with a letter "
                            "or digit (it names the output files)" % (where, key, name))


def _check_parameters(comps, where):
    """Each component's parameters through the kernels' own validation (ranges, cross rules),
    so a bad value stops the scenario before anything runs; messages name the key."""
    robot = comps["robot"]
    try:
        RobotParams(**{k: v for k, v in robot.items() if k in RobotParams.__dataclass_fields__})
    except RobotParameterError as exc:
        raise ScenarioError("%s: [robot] %s" % (where, exc)) from None
    try:
        SensorParams(**{k[len("sensor_"):]: v for k, v in robot.items() if k.startswith("sensor_")})
    except SensorParameterError as exc:
        raise ScenarioError("%s: [robot] %s" % (where, exc)) from None
    if "max_substep" in robot and not robot["max_substep"] > 0:
        raise ScenarioError("%s: [robot] max_substep = %r: must be positive" % (where, robot["max_substep"]))
    try:
        ControllerParams(**comps["controller"])
    except ControllerParameterError as exc:
        raise ScenarioError("%s: [controller] %s" % (where, exc)) from None
    terrain = comps["terrain"]
    if "memory_capacity" in terrain and not terrain["memory_capacity"] >= 1:
        raise ScenarioError("%s: [terrain] memory_capacity = %r: must be >= 1" % (where, terrain["memory_capacity"]))
    fields = {k: v for k, v in terrain.items() if k in TerrainParams.__dataclass_fields__}
    for k in ("lambda_c_fixed", "lambda_r_fixed"):   # 0 means "not fixed", as in the FMU
        if fields.get(k) == 0:
            fields[k] = None
    try:
        base = TerrainParams(**fields)
        if "segment" in terrain:
            parse_profile({"segment": terrain["segment"]}, base, source="[[terrain.segment]]")
        elif terrain.get("profile"):
            load_profile(terrain["profile"], base)
    except TerrainParameterError as exc:
        raise ScenarioError("%s: [terrain] %s" % (where, exc)) from None


KIND_WORDS = {float: "a finite number", int: "an integer", str: "a string", bool: "a boolean", list: "a list"}


def no_unknown(table, allowed, where, error=None):
    """A TOML table with only `allowed` keys, or `error` (ScenarioError) naming the first other."""
    error = error or ScenarioError
    if not isinstance(table, dict):
        raise error("%s: expected a table, got %r" % (where, table))
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise error("%s: unknown key %r (allowed: %s)" % (where, unknown[0], ", ".join(sorted(allowed))))


def typed(table, key, kind, where, default=None, error=None):
    """table[key] checked to be of `kind` (float: any finite number, returned as float; int: an
    integer, not a bool), `default` when absent, or `error` (ScenarioError) naming key and value."""
    error = error or ScenarioError
    if key not in table:
        return default
    value = table[key]
    if kind is float:
        if not _finite_number(value):
            raise error("%s: %s = %r: must be a finite number" % (where, key, value))
        return float(value)
    if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
        raise error("%s: %s = %r: must be %s" % (where, key, value, KIND_WORDS.get(kind, "a " + kind.__name__)))
    return value


_no_unknown, _typed = no_unknown, typed


def _component(table, comp, where, base_dir):
    keys = {"robot": ROBOT_KEYS, "terrain": TERRAIN_KEYS, "controller": CONTROLLER_KEYS}[comp]
    _no_unknown(table, keys, where)
    out = {}
    for key, value in table.items():
        if key == "profile":
            p = _typed(table, key, str, where)
            out[key] = p if not p or os.path.isabs(p) else os.path.normpath(os.path.join(base_dir, p))
            if out[key] and not os.path.isfile(out[key]):
                raise ScenarioError("%s: profile = %r: no such file" % (where, value))
        elif key == "segment":
            if not isinstance(value, list):
                raise ScenarioError("%s: segment must be an array of tables [[terrain.segment]]" % where)
            out[key] = value
        elif key in INTEGER_PARAMS:
            out[key] = _typed(table, key, int, where)
        else:
            out[key] = _typed(table, key, float, where)
    if comp == "terrain" and "segment" in out and out.get("profile"):
        raise ScenarioError("%s: give either profile or [[terrain.segment]], not both" % where)
    return out


def _run_options(table, where):
    _no_unknown(table, RUN_KEYS, where)
    opts = {}
    for key, kind in RUN_KEYS.items():
        if key in table:
            opts[key] = _typed(table, key, kind, where)
    checks = {
        "engine": (lambda v: v in ENGINES, "must be one of %s" % ", ".join(ENGINES)),
        "algorithm": (lambda v: v in ("gauss-seidel", "jacobi"), "must be 'gauss-seidel' or 'jacobi'"),
        "coupling": (lambda v: v in COUPLINGS, "must be one of %s" % ", ".join(COUPLINGS)),
        "step": (lambda v: 1e-7 <= v <= 0.1, "must be in [1e-7, 0.1] s"),
        "step_flight": (lambda v: 1e-7 <= v <= 0.1, "must be in [1e-7, 0.1] s"),
        "step_stance": (lambda v: 1e-7 <= v <= 0.1, "must be in [1e-7, 0.1] s"),
        "step_handover": (lambda v: 1e-7 <= v <= 0.1, "must be in [1e-7, 0.1] s"),
        "t_end": (lambda v: 0 < v <= 1e6, "must be in (0, 1e6] s"),
        "max_hops": (lambda v: v >= 0, "must be >= 0"),
        "decimation": (lambda v: v >= 1, "must be >= 1"),
        "record": (lambda v: all(isinstance(s, str) and s.count(".") == 1 and s.split(".")[0] in COMPONENTS
                                 for s in v), "must be a list of 'component.variable' strings"),
    }
    for key, (ok, rule) in checks.items():
        if key in opts and not ok(opts[key]):
            raise ScenarioError("%s: %s = %r: %s" % (where, key, opts[key], rule))
    for item in opts.get("record", []):
        comp, var = item.split(".")
        if var not in fmu_variables(comp):
            raise ScenarioError("%s: record entry %r: the %s FMU has no variable %r" % (where, item, comp, var))
    return opts


def _check_torque_limits(opts, comps, where):
    """With coupling "jacobian" or "law" the robot limits the controller's torque law itself (at
    its own tau_max), so the controller's limit must not be the tighter one."""
    from controller.params import ControllerParams
    from robot_fmu.params import RobotParams
    ctrl = comps["controller"].get("tau_max", ControllerParams.tau_max)
    robot = comps["robot"].get("tau_max", RobotParams.tau_max)
    coupling = opts.get("coupling", RunSpec.coupling)
    if coupling in JACOBIAN_COUPLINGS and ctrl < robot:
        raise ScenarioError("%s: controller tau_max = %r is below robot tau_max = %r: with coupling '%s' the "
                            "robot applies the limit; make them equal or use coupling 'zoh'"
                            % (where, ctrl, robot, coupling))


def _check_steps(opts, where):
    """step_flight, step_stance and step_handover, where given, are whole multiples of step
    (the master steps in ticks of step)."""
    step = opts.get("step", RunSpec.step)
    for key in ("step_flight", "step_stance", "step_handover"):
        if opts.get(key) is not None:
            ratio = opts[key] / step
            if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
                raise ScenarioError("%s: %s = %r: must be a whole multiple of step = %r" % (where, key, opts[key], step))


def fmu_variables(component: str) -> tuple[str, ...]:
    """Names of the variables of one FMU (from its slave's variable table)."""
    import importlib
    module = {"robot": "robot_fmu.robot_slave", "terrain": "terrain_fmu.terrain_slave",
              "controller": "controller.controller_slave"}[component]
    return tuple(v[0] for v in importlib.import_module(module).VARIABLES)


def _setpoints(table, where):
    _no_unknown(table, {"h_des", "vx_des", "change"}, where)
    values = {"h_des": _typed(table, "h_des", float, where, default=0.32),
              "vx_des": _typed(table, "vx_des", float, where, default=0.8)}
    _positive_height(values["h_des"], where)
    changes = table.get("change", [])
    if not isinstance(changes, list):
        raise ScenarioError("%s: change must be an array of tables [[setpoints.change]]" % where)
    schedule = []
    for k, ch in enumerate(changes):
        w = "%s.change[%d]" % (where, k)
        _no_unknown(ch, {"hop", "t", "x", "h_des", "vx_des"}, w)
        hop, t, x = _typed(ch, "hop", int, w), _typed(ch, "t", float, w), _typed(ch, "x", float, w)
        if sum(v is not None for v in (hop, t, x)) != 1:
            raise ScenarioError("%s: give exactly one of hop, t and x" % w)
        if hop is not None and hop < 0:
            raise ScenarioError("%s: hop = %r: must be >= 0" % (w, hop))
        if t is not None and t < 0:
            raise ScenarioError("%s: t = %r: must be >= 0 s" % (w, t))
        vals = {k2: _typed(ch, k2, float, w) for k2 in ("h_des", "vx_des") if k2 in ch}
        if "h_des" in vals:
            _positive_height(vals["h_des"], w)
        if not vals:
            raise ScenarioError("%s: no set point (h_des or vx_des) to change" % w)
        schedule.append(SetpointChange(hop, t, vals, x))
    return values, schedule


def _positive_height(h, where):
    if not h > 0:
        raise ScenarioError("%s: h_des = %r: must be a positive apex height in m" % (where, h))


def changes_due(spec: RunSpec, hop: int, t: float, x: float = -math.inf) -> tuple:
    """For each change of the schedule, whether it is due at hop `hop`, time t (s) and body
    position x (m)."""
    return tuple((ch.hop is not None and hop >= ch.hop) or (ch.t is not None and t >= ch.t)
                 or (ch.x is not None and x >= ch.x) for ch in spec.schedule)


def setpoints_at(spec: RunSpec, hop: int, t: float, x: float = -math.inf) -> dict:
    """Set points in force at hop `hop`, time t (s) and body position x (m): the schedule
    applied in order."""
    values = dict(spec.setpoints)
    for ch, due in zip(spec.schedule, changes_due(spec, hop, t, x)):
        if due:
            values.update(ch.values)
    return values



def run_spec_data(spec: RunSpec) -> dict:
    """One run as a scenario table (plain data, JSON-safe) that parse_scenario reads back into
    an equal RunSpec: how checkpoints store what they continue, validated like a scenario file
    when read back. A `profile` path is stored as it was resolved (absolute)."""
    change = []
    for ch in spec.schedule:
        entry = {k: v for k, v in (("hop", ch.hop), ("t", ch.t), ("x", ch.x)) if v is not None}
        entry.update(ch.values)
        change.append(entry)
    return {"name": spec.name,
            "run": {k: copy.deepcopy(getattr(spec, k)) for k in RUN_KEYS if getattr(spec, k) is not None},
            "robot": copy.deepcopy(spec.robot), "terrain": copy.deepcopy(spec.terrain),
            "controller": copy.deepcopy(spec.controller),
            "setpoints": dict(spec.setpoints, change=change),
            "runs": [{"name": spec.name}]}


def run_spec_from_data(data, where: str = "run spec") -> RunSpec:
    """The RunSpec of run_spec_data's table, with the checks of a scenario file."""
    scenario = parse_scenario(data, None) if isinstance(data, dict) else None
    if scenario is None:
        raise ScenarioError("%s: expected a table, got %r" % (where, type(data).__name__))
    if len(scenario.runs) != 1:
        raise ScenarioError("%s: holds %d runs, expected one" % (where, len(scenario.runs)))
    return scenario.runs[0]
