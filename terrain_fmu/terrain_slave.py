"""FMU shell of the viscoplastic terrain (model identifier `terrain`), built with pythonfmu.

do_step reads the foot inputs, calls the contact kernel once at the end of the step, writes the
outputs. Expected failures never raise: they set `status` (read by the FMU's status shim, which
turns it into fmi2Error) and log a message naming the variable and value. Outputs read after
doStep(t, h) belong to t + h.
"""
import importlib
import json
import math
from dataclasses import asdict

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

KERNELS = "terrain_fmu"
"""Package holding the kernels; the build bundles them under a name unique to this FMU."""

params_mod = importlib.import_module(KERNELS + ".params")
profile_mod = importlib.import_module(KERNELS + ".profile")
contact_mod = importlib.import_module(KERNELS + ".contact")

STATUS_OK, STATUS_DISCARD, STATUS_ERROR = 0, 2, 3

# name, causality, type, unit, description, (min, max): the build writes units and ranges.
# "status" comes first: value reference 0 is what the status shim reads.
VARIABLES = (
    ("status", "local", "Integer", "", "0 ok, 2 discard, 3 error: the last call's outcome (read by the status shim)", None),
    ("foot_x", "input", "Real", "m", "horizontal foot position", None),
    ("foot_y", "input", "Real", "m", "foot height above the undeformed surface (negative = below)", None),
    ("foot_vy", "input", "Real", "m/s", "foot vertical velocity", None),
    ("F_g", "output", "Real", "N", "vertical ground force on the foot, >= 0", None),
    ("depth", "output", "Real", "m", "penetration below the undeformed surface, max(0, -foot_y)", None),
    ("surface_y", "output", "Real", "m", "surface height at the foot now (-y_e of the contact point)", None),
    ("impact_index", "output", "Integer", "", "impact instance i at the current contact point (0 before any)", None),
    ("in_contact", "output", "Boolean", "", "F_g > 0", None),
    ("E_damping", "output", "Real", "J", "cumulative energy dissipated by terrain damping", None),
    ("E_plastic", "output", "Real", "J", "cumulative energy dissipated by permanent deformation", None),
    ("E_stored", "output", "Real", "J", "elastic energy held by the terrain spring now", None),
    ("dF_dy", "output", "Real", "N/m", "partial derivative of F_g with respect to foot_y, now", None),
    ("dF_dvy", "output", "Real", "N.s/m", "partial derivative of F_g with respect to foot_vy, now", None),
    ("phase", "output", "Integer", "", "-1 no contact, 0 compression, 1 restitution", None),
    ("k_g", "parameter", "Real", "N/m^1.5", "terrain stiffness k_g of eq. (4), N/m^n", (0.0, None)),
    ("c_a", "parameter", "Real", "1", "damping factor, b_g = 1.5 c_a k_g, eq. (5) (physically s/m)", (0.0, None)),
    ("n", "parameter", "Real", "1", "force exponent of eq. (4)", (0.0, None)),
    ("a", "parameter", "Real", "1", "max lambda_r - 1, eq. (8)", (0.0, None)),
    ("beta", "parameter", "Real", "1", "lambda growth rate, eq. (8)", (0.0, None)),
    ("ye_rule", "parameter", "Integer", "", "0 = force-continuous rule (default), 1 = the paper's eq. (10)", (0, 1)),
    ("footprint", "parameter", "Real", "m", "touchdowns closer than this reuse a contact point", (0.0, None)),
    ("profile", "parameter", "String", "", "path of a terrain profile file (segments along x); empty = uniform", None),
    ("lambda_c_fixed", "parameter", "Real", "1", "fixed lambda_c of every impact instance, as in Fig. 4 (0 = eqs. 7-8)", (0.0, None)),
    ("lambda_r_fixed", "parameter", "Real", "1", "fixed lambda_r of every impact instance, as in Fig. 4 (0 = eqs. 7-8)", (0.0, None)),
    ("memory_capacity", "parameter", "Integer", "", "most contact points remembered (least recently used are forgotten)", (1, None)),
    ("model", "parameter", "Integer", "", "contact law: 0 = viscoplastic, eqs. 4-10 (default); 1 = Hunt-Crossley, eq. 4 "
     "(no permanent deformation); 2 = Kelvin-Voigt F = k_g y + b_g y_dot (needs n = 1, k_g then in N/m)", (0, 2)),
)
_DEFAULTS = params_mod.TerrainParams()


class TerrainSlave(Fmi2Slave):
    author = "deformable-hopper"
    description = "Viscoplastic terrain (Hunt-Crossley base, permanent deformation and compaction, eqs. 4-10)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = "terrain"
        self.foot_x = 0.0
        self.foot_y = 0.0
        self.foot_vy = 0.0
        self.F_g = 0.0
        self.depth = 0.0
        self.surface_y = 0.0
        self.impact_index = 0
        self.in_contact = False
        self.E_damping = 0.0
        self.E_plastic = 0.0
        self.E_stored = 0.0
        self.dF_dy = 0.0
        self.dF_dvy = 0.0
        self.phase = -1
        self.k_g = _DEFAULTS.k_g
        self.c_a = _DEFAULTS.c_a
        self.n = _DEFAULTS.n
        self.a = _DEFAULTS.a
        self.beta = _DEFAULTS.beta
        self.ye_rule = _DEFAULTS.ye_rule
        self.footprint = _DEFAULTS.footprint
        self.profile = ""
        self.lambda_c_fixed = 0.0
        self.lambda_r_fixed = 0.0
        self.memory_capacity = 1024
        self.model = _DEFAULTS.model
        self.status = STATUS_OK
        self.terrain = None
        self._t_start = None  # start time of setupExperiment, s
        self._t_next = None   # end time of the last step, s (None before the first)
        for name, causality, vtype, _unit, description, _range in VARIABLES:
            kind = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}[vtype]
            cz = getattr(Fmi2Causality, causality)
            if causality == "parameter":
                var = Fmi2Variability.fixed
            elif vtype == "Real":
                var = Fmi2Variability.continuous
            else:
                var = Fmi2Variability.discrete
            self.register_variable(kind(name, causality=cz, variability=var, description=description))
        self._names_by_type = {kind.__name__: {vr: v.local_name for vr, v in self.vars.items() if isinstance(v, kind)}
                               for kind in (Real, Integer)}

    # --- lifecycle ------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._t_start = start_time if isinstance(start_time, (int, float)) and math.isfinite(start_time) else None

    def exit_initialization_mode(self):
        try:
            base = params_mod.TerrainParams(
                k_g=self.k_g, c_a=self.c_a, n=self.n, a=self.a, beta=self.beta,
                ye_rule=self.ye_rule, footprint=self.footprint,
                lambda_c_fixed=self.lambda_c_fixed or None, lambda_r_fixed=self.lambda_r_fixed or None,
                model=self.model)
            prof = profile_mod.load_profile(self.profile, base) if self.profile else profile_mod.uniform(base)
            if not (isinstance(self.memory_capacity, int) and self.memory_capacity >= 1):
                raise params_mod.TerrainParameterError(
                    "terrain parameter memory_capacity = %r: must be >= 1" % (self.memory_capacity,))
        except params_mod.TerrainParameterError as exc:
            return self._fail(str(exc))
        self.terrain = contact_mod.Terrain(prof, capacity=self.memory_capacity)
        self.status = STATUS_OK
        self._t_next = self._t_start
        self._sample(0.0)

    def do_step(self, current_time, step_size):
        if self.terrain is None:
            return self._fail("doStep called before a successful initialization")
        if self.status == STATUS_ERROR:
            return self._fail("doStep called after an error")
        try:
            inputs_ok = all(map(math.isfinite, (self.foot_x, self.foot_y, self.foot_vy)))
        except TypeError:
            inputs_ok = False
        for name in () if inputs_ok else ("foot_x", "foot_y", "foot_vy"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                return self._fail("terrain input %s = %r at t = %r: must be finite" % (name, value, current_time))
        if not (math.isfinite(step_size) and step_size > 0):
            return self._fail("terrain doStep step_size = %r: must be positive and finite" % (step_size,))
        reason = _step_problem(current_time, step_size, self._t_next)
        if reason:
            return self._fail("terrain doStep: " + reason)
        try:
            sampled = self._sample(current_time + step_size)
        except ArithmeticError as exc:   # 1e300-sized inputs overflow the force law
            sampled = False
            self.log("terrain kernel: %s: %s" % (type(exc).__name__, exc), Fmi2Status.error)
        if not sampled:
            return self._fail("terrain outputs are not finite at t = %r for foot_x = %r, foot_y = %r, foot_vy = %r"
                              % (current_time + step_size, self.foot_x, self.foot_y, self.foot_vy))
        self._t_next = current_time + step_size
        return True

    def _sample(self, t):
        """Sample the kernel at t (s) and write the outputs; False (outputs kept) if any result
        is not finite (inputs of ~1e300 overflow the force law)."""
        r = self.terrain.sample(t, self.foot_x, self.foot_y, self.foot_vy)
        if not all(map(math.isfinite, (r.F, r.depth, r.surface_y, r.E_damping, r.E_plastic, r.E_stored,
                                       r.dF_dy, r.dF_dvy))):
            return False
        self.F_g, self.depth, self.surface_y = r.F, r.depth, r.surface_y
        self.impact_index, self.in_contact, self.phase = r.impact_index, r.in_contact, r.phase
        self.E_damping, self.E_plastic, self.E_stored = r.E_damping, r.E_plastic, r.E_stored
        self.dF_dy, self.dF_dvy = r.dF_dy, r.dF_dvy
        return True

    # --- value access: registered variables read and written as plain attributes (pythonfmu's
    # generic loop goes through a closure and a type check per variable; the status shim has
    # checked references and types already). A reference of another type falls back to it.
    def get_real(self, vrs):
        names = self._names_by_type["Real"]
        try:
            return [float(getattr(self, names[vr])) for vr in vrs]
        except KeyError:
            return super().get_real(vrs)

    def set_real(self, vrs, values):
        names = self._names_by_type["Real"]
        if all(vr in names for vr in vrs):
            for vr, value in zip(vrs, values):
                setattr(self, names[vr], value)
        else:
            super().set_real(vrs, values)

    def get_integer(self, vrs):
        names = self._names_by_type["Integer"]
        try:
            return [int(getattr(self, names[vr])) for vr in vrs]
        except KeyError:
            return super().get_integer(vrs)

    def _fail(self, message):
        self.status = STATUS_ERROR
        self.log(message, Fmi2Status.error)
        return False

    # --- FMU state: registered variables plus the contact memory --------------------------
    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        state["_terrain"] = None if self.terrain is None else json.dumps(self.terrain.get_state())
        state["_profile_params"] = None if self.terrain is None else _profile_data(self.terrain.profile)
        state["_t_next"] = self._t_next
        return state

    _fmu_state_from_bytes = staticmethod(lambda data: _state_from_bytes(data))

    def _set_fmu_state(self, state):
        problem = _state_problem(self, state, ("_terrain", "_profile_params", "_t_next"))
        if problem:
            return self._fail(problem)
        try:
            state = dict(state)
            memory = state.pop("_terrain", None)
            prof = state.pop("_profile_params", None)
            t_next = state.pop("_t_next", None)
            super()._set_fmu_state(state)
            self._t_next = None if t_next is None else float(t_next)
            if memory is None:
                self.terrain = None
                return
            self.terrain = contact_mod.Terrain(_profile_from(prof), capacity=self.memory_capacity)
            self.terrain.set_state(json.loads(memory))
        except (ArithmeticError, LookupError, TypeError, ValueError) as exc:
            self._fail("FMU state rejected: %s: %s" % (type(exc).__name__, exc))


def _profile_data(profile):
    return [[s.name, s.x_end, asdict(s.params)] for s in profile.segments]


def _profile_from(data):
    return profile_mod.Profile(tuple(profile_mod.Segment(name, float(x_end), params_mod.TerrainParams(**p))
                                     for name, x_end, p in data))


def _step_problem(current_time, step_size, t_next):
    """Why doStep(current_time, step_size) cannot run (None if it can): a time that is not
    finite, or a step that starts before the previous one ended (steps backwards in time; an
    earlier time is reached by restoring an FMU state)."""
    if not (isinstance(current_time, (int, float)) and math.isfinite(current_time)
            and math.isfinite(current_time + step_size)):
        return "current_time = %r, step_size = %r: the step must start and end at finite times" % (
            current_time, step_size)
    if t_next is not None and current_time < t_next - 1e-9 * max(1.0, abs(t_next)):
        return "current_time = %r is before the end of the previous step, t = %r: steps backwards in time " \
               "are refused" % (current_time, t_next)
    return None


def _state_problem(slave, state, private):
    """Why a deserialized or restored FMU state cannot be set (None if it can): not a table,
    unknown keys, or values of the wrong type for the registered variables."""
    if not isinstance(state, dict):
        return "FMU state is not a table"
    if "_invalid" in state:
        return state["_invalid"]
    kinds = {v.name: type(v).__name__ for v in slave.vars.values()}
    unknown = sorted(set(state) - set(kinds) - set(private))
    if unknown:
        return "FMU state has an unknown key %r" % unknown[0]
    for name, value in state.items():
        kind = kinds.get(name)
        ok = {"Real": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
              "Integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
              "Boolean": lambda v: isinstance(v, bool), "String": lambda v: isinstance(v, str)}.get(kind)
        if ok is not None and not ok(value):
            return "FMU state: %s = %r is not a %s" % (name, value, kind)
    return None


def _state_from_bytes(data):
    """The FMU state in serialized bytes (JSON, never code); a malformed blob gives a table
    that _set_fmu_state refuses with the reason, instead of an exception (fmi2Fatal)."""
    try:
        state = json.loads(bytes(data).decode("utf-8"))
    except (ValueError, UnicodeDecodeError, TypeError, RecursionError) as exc:
        return {"_invalid": "serialized FMU state is not JSON: %s: %s" % (type(exc).__name__, exc)}
    return state if isinstance(state, dict) else {"_invalid": "serialized FMU state is not a table"}
