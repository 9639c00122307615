"""FMU shell of the viscoplastic terrain (model identifier `terrain`), built with pythonfmu.

do_step reads the foot inputs, calls the contact kernel once at the end of the step, writes the
outputs. Expected failures never raise: they set `status` (read by the FMU's status shim, which
turns it into fmi2Error) and log a message naming the variable and value. Outputs read after
doStep(t, h) belong to t + h.
"""
import importlib
import json
import math
import operator
import os
from dataclasses import asdict

from pythonfmu.enums import Fmi2Status

KERNELS = "terrain_fmu"
"""Package holding the kernels; the build bundles them under a name unique to this FMU."""
COMMON = "fmu_common"
"""Package holding the shell base; bundled the same way."""

params_mod = importlib.import_module(KERNELS + ".params")
profile_mod = importlib.import_module(KERNELS + ".profile")
contact_mod = importlib.import_module(KERNELS + ".contact")
shell = importlib.import_module(COMMON + ".shell")
REQUIREMENTS = {"python": (3, 10), "modules": {},
                "only_when": {"tomli": "on Python 3.10, to read a terrain profile (the String parameter profile); "
                                       "Python 3.11 and newer read it with the standard library"}}
"""Host needs (fmu_common.host): the standard library only; tomli is imported when a profile is
read on Python 3.10 and its absence is reported there."""

STATUS_OK, STATUS_DISCARD, STATUS_ERROR = shell.STATUS_OK, shell.STATUS_DISCARD, shell.STATUS_ERROR

# name, causality, type, unit, description, (min, max): the build writes units and ranges.
# "status" comes first: value reference 0 is what the status shim reads.
_TURN_HEIGHTS = operator.attrgetter(*("turn_y%d" % j for j in range(1, contact_mod.HANDOVERS + 1)))

VARIABLES = (
    ("status", "local", "Integer", "", "0 ok, 2 discard, 3 error: the last call's outcome (read by the status shim)", None),
    ("foot_x", "input", "Real", "m", "horizontal foot position", None),
    ("foot_y", "input", "Real", "m", "foot height above the undeformed surface (negative = below)", None),
    ("foot_vy", "input", "Real", "m/s", "foot vertical velocity", None),
    ("turns", "input", "Integer", "", "from a robot that integrated the law over the step: how many maximum compressions "
     "(turns of the foot from moving down to moving up below the unloaded level) it went through, their heights in "
     "turn_y1, turn_y2, ... (at most %d taken); -1 (default, not connected): the terrain locates them itself between "
     "samples, one a step" % contact_mod.HANDOVERS, None),
) + tuple(("turn_y%d" % j, "input", "Real", "m", "foot height at the robot's maximum compression %d of the step" % j, None)
          for j in range(1, contact_mod.HANDOVERS + 1)) + (
    ("law_damping", "input", "Real", "J", "from a robot that integrated the law over the step: the energy the law "
     "dissipated in the terrain's damping over it, added to E_damping; negative (default -1, not connected): the terrain "
     "integrates the loss itself along a cubic curve through its samples", None),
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
    ("law", "output", "Integer", "", "the force law for the next step, for a robot that integrates it itself (with no "
     "impact instance open and the foot at or above the surface, that of the instance a touchdown here would open: the "
     "robot integrates a touchdown inside its step): 0 none (the foot below the surface with no instance open: no "
     "force), 1 F_g = (law_stiffness - law_b_g foot_vy) (law_y_ref - foot_y)^law_n, 2 F_g = "
     "law_stiffness (law_y_ref - foot_y)^law_n - law_b_g foot_vy; where foot_y < law_y_ref, clamped at zero", None),
    ("law_y_ref", "output", "Real", "m", "foot height at which the active spring is unloaded (-y_e of eq. 6)", None),
    ("law_stiffness", "output", "Real", "N/m^1.5", "stiffness of the active spring, lambda k_g (N/m^n)", None),
    ("law_b_g", "output", "Real", "N.s/m^2.5", "damping of the active spring, b_g (N s/m^(n+1); N s/m with law 2)", None),
    ("law_n", "output", "Real", "1", "force exponent of the active spring", None),
    ("law_stiffness_r", "output", "Real", "N/m^1.5", "the stiffness lambda_r k_g the spring hands over to at the next "
     "maximum compression (in restitution: that of the instance a recompression starts)", None),
    ("law_ratio", "output", "Real", "1", "at the next maximum compression (lowest foot height y_turn) the unloaded level "
     "becomes y_turn + (law_y_ref - y_turn) law_ratio, eq. 9 (1 with law_stiffness_r = law_stiffness: no hand-over)",
     None),
    ("law_handovers", "output", "Integer", "", "how many maximum compressions the law describes: the next in "
     "law_stiffness_r, law_ratio, the j-th after it (each after a recompression) in law_stiffness_rj, law_ratioj", None),
) + tuple(v for j in range(2, contact_mod.HANDOVERS + 1) for v in (
    ("law_stiffness_r%d" % j, "output", "Real", "N/m^1.5", "the stiffness the spring hands over to at maximum "
     "compression %d from now" % j, None),
    ("law_ratio%d" % j, "output", "Real", "1", "the hand-over of the unloaded level at maximum compression %d from now "
     "(as law_ratio)" % j, None))) + (
    ("k_g", "parameter", "Real", "N/m^1.5", "terrain stiffness k_g of eq. (4), N/m^n", (0.0, None)),
    ("c_a", "parameter", "Real", "1", "damping factor, b_g = 1.5 c_a k_g, eq. (5) (physically s/m)", (0.0, None)),
    ("n", "parameter", "Real", "1", "force exponent of eq. (4)", (0.0, None)),
    ("a", "parameter", "Real", "1", "max lambda_r - 1, eq. (8)", (0.0, None)),
    ("beta", "parameter", "Real", "1", "lambda growth rate, eq. (8)", (0.0, None)),
    ("ye_rule", "parameter", "Integer", "", "0 = force-continuous rule (default), 1 = the paper's eq. (10)", (0, 1)),
    ("footprint", "parameter", "Real", "m", "touchdowns closer than this reuse a contact point", (0.0, None)),
    ("profile", "parameter", "String", "", "path of a terrain profile file (segments along x); empty = uniform. A relative "
                                            "path that does not exist from the working directory is looked up in the "
                                            "FMU's resources folder (a profile shipped inside the FMU)", None),
    ("lambda_c_fixed", "parameter", "Real", "1", "fixed lambda_c of every impact instance, as in Fig. 4 (0 = eqs. 7-8)", (0.0, None)),
    ("lambda_r_fixed", "parameter", "Real", "1", "fixed lambda_r of every impact instance, as in Fig. 4 (0 = eqs. 7-8)", (0.0, None)),
    ("memory_capacity", "parameter", "Integer", "", "most contact points remembered (least recently used are forgotten)", (1, None)),
    ("model", "parameter", "Integer", "", "contact law: 0 = viscoplastic, eqs. 4-10 (default); 1 = Hunt-Crossley, eq. 4 "
     "(no permanent deformation); 2 = Kelvin-Voigt F = k_g y + b_g y_dot (needs n = 1, k_g then in N/m)", (0, 2)),
)
_DEFAULTS = params_mod.TerrainParams()


class TerrainSlave(shell.Shell):
    FMU = "terrain"
    REQUIREMENTS = REQUIREMENTS
    PRIVATE_STATE = ("_terrain", "_profile_params")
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
        self.law = 0
        self.law_y_ref = self.law_stiffness = self.law_b_g = self.law_stiffness_r = 0.0
        self.law_n = _DEFAULTS.n
        self.law_ratio = 1.0
        self.law_handovers = 0
        for j in range(2, contact_mod.HANDOVERS + 1):
            setattr(self, "law_stiffness_r%d" % j, 0.0)
            setattr(self, "law_ratio%d" % j, 1.0)
        self._later = None
        self.turns = -1
        for j in range(1, contact_mod.HANDOVERS + 1):
            setattr(self, "turn_y%d" % j, 0.0)
        self.law_damping = -1.0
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
        self.terrain = None
        self.register(VARIABLES)

    def _profile_path(self):
        """The profile file: as given, else (relative and not found) in the FMU's resources."""
        path = self.profile
        if isinstance(path, str) and path and not os.path.isabs(path) and not os.path.exists(path) \
                and self.resources and os.path.isfile(os.path.join(self.resources, path)):
            return os.path.join(self.resources, path)
        return path

    # --- lifecycle ------------------------------------------------------------------
    def exit_initialization_mode(self):
        if self.host_problem:
            return self._fail(self.host_problem)
        try:
            base = params_mod.TerrainParams(
                k_g=self.k_g, c_a=self.c_a, n=self.n, a=self.a, beta=self.beta,
                ye_rule=self.ye_rule, footprint=self.footprint,
                lambda_c_fixed=self.lambda_c_fixed or None, lambda_r_fixed=self.lambda_r_fixed or None,
                model=self.model)
            prof = profile_mod.load_profile(self._profile_path(), base) if self.profile else profile_mod.uniform(base)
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
        if self.turns != -1:
            problem = self._turns_problem(current_time)
            if problem:
                return self._fail(problem)
        damping = self.law_damping
        if not (isinstance(damping, (int, float)) and not isinstance(damping, bool) and math.isfinite(damping)):
            return self._fail("terrain input law_damping = %r at t = %r: must be finite (negative: not given)"
                              % (damping, current_time))
        if not (math.isfinite(step_size) and step_size > 0):
            return self._fail("terrain doStep step_size = %r: must be positive and finite" % (step_size,))
        if self._check_step("terrain", current_time, step_size) is not None:
            return False
        try:
            sampled = self._sample(current_time + step_size)
        except ArithmeticError as exc:   # 1e300-sized inputs overflow the force law
            sampled = False
            self.log("terrain kernel: %s: %s" % (type(exc).__name__, exc), Fmi2Status.error)
        if not sampled:
            return self._fail("terrain outputs are not finite at t = %r for foot_x = %r, foot_y = %r, foot_vy = %r"
                              % (current_time + step_size, self.foot_x, self.foot_y, self.foot_vy))
        return True

    def _turns_problem(self, t):
        """Why the robot's turns cannot be taken (naming the input), or None."""
        n = self.turns
        if not isinstance(n, int) or isinstance(n, bool) or n < -1:
            return "terrain input turns = %r at t = %r: must be an integer >= -1" % (n, t)
        for j in range(1, min(n, contact_mod.HANDOVERS) + 1):
            value = getattr(self, "turn_y%d" % j)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)):
                return "terrain input turn_y%d = %r at t = %r: must be finite" % (j, value, t)
        return None

    def _sample(self, t):
        """Sample the kernel at t (s) and write the outputs; False (outputs kept) if any result
        is not finite (inputs of ~1e300 overflow the force law)."""
        n = self.turns
        turns = None if n < 0 else _TURN_HEIGHTS(self)[:n]
        damping = self.law_damping
        r = self.terrain.sample(t, self.foot_x, self.foot_y, self.foot_vy, turns,
                                damping if damping >= 0.0 else None)
        w = r.law
        if not all(map(math.isfinite, (r.F, r.depth, r.surface_y, r.E_damping, r.E_plastic, r.E_stored,
                                       r.dF_dy, r.dF_dvy, w.y_ref, w.stiffness, w.b_g, w.stiffness_r, w.ratio))):
            return False
        self.F_g, self.depth, self.surface_y = r.F, r.depth, r.surface_y
        self.impact_index, self.in_contact, self.phase = r.impact_index, r.in_contact, r.phase
        self.E_damping, self.E_plastic, self.E_stored = r.E_damping, r.E_plastic, r.E_stored
        self.dF_dy, self.dF_dvy = r.dF_dy, r.dF_dvy
        self.law, self.law_y_ref, self.law_stiffness, self.law_b_g = w.form, w.y_ref, w.stiffness, w.b_g
        self.law_n, self.law_stiffness_r, self.law_ratio = w.n, w.stiffness_r, w.ratio
        if w.later is not self._later:   # a new table (an instance's law changes only with it)
            self._later = w.later
            self.law_handovers = 1 + len(w.later) if w.form else 0
            for j, (stiffness, ratio) in enumerate(w.later, 2):
                setattr(self, "law_stiffness_r%d" % j, stiffness)
                setattr(self, "law_ratio%d" % j, ratio)
        return True

    # --- FMU state: the shell's registered variables plus the contact memory ---------------
    def _private_state(self):
        if self.terrain is None:
            return {"_terrain": None, "_profile_params": None}
        return {"_terrain": json.dumps(self.terrain.get_state()), "_profile_params": _profile_data(self.terrain.profile)}

    def _restore_private(self, private):
        if private["_terrain"] is None:
            self.terrain = None
            return
        self.terrain = contact_mod.Terrain(_profile_from(private["_profile_params"]), capacity=self.memory_capacity)
        self.terrain.set_state(json.loads(private["_terrain"]))


def _profile_data(profile):
    return [[s.name, s.x_end, asdict(s.params)] for s in profile.segments]


def _profile_from(data):
    return profile_mod.Profile(tuple(profile_mod.Segment(name, float(x_end), params_mod.TerrainParams(**p))
                                     for name, x_end, p in data))
