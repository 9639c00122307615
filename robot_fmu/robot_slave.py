"""FMU shell of the two-mass robot (model identifier `robot`), built with pythonfmu.

do_step reads tau and the ground force (with its optional Jacobian), advances the stepper
kernel over the step, writes the outputs. Invalid parameters and non-finite inputs set
`status` = 3 (fmi2Error through the status shim) with a logged message; a fall makes doStep
return a discard with the reason logged, and the robot stays fallen.
"""
import importlib
import math
import operator

KERNELS = "robot_fmu"
"""Package holding the kernels; the build bundles them under a name unique to this FMU."""
COMMON = "fmu_common"
"""Package holding the shell base; bundled the same way."""

params_mod = importlib.import_module(KERNELS + ".params")
dyn = importlib.import_module(KERNELS + ".dynamics")
stepper = importlib.import_module(KERNELS + ".stepper")
sensors = importlib.import_module(KERNELS + ".sensors")
ckernel = importlib.import_module(KERNELS + ".ckernel")
shell = importlib.import_module(COMMON + ".shell")
native = importlib.import_module(COMMON + ".native")
REQUIREMENTS = {"python": (3, 10), "modules": {}}
"""Host needs (fmu_common.host): the standard library only (the RK4 runs on plain floats, or
in the compiled kernel the FMU ships, loaded with ctypes)."""
_all_finite = importlib.import_module(COMMON + ".checks").all_finite

STATUS_OK, STATUS_DISCARD, STATUS_ERROR = shell.STATUS_OK, shell.STATUS_DISCARD, shell.STATUS_ERROR
_P = params_mod.RobotParams()
HANDOVERS = stepper.HANDOVERS

# name, causality, type, unit, description, (min, max); "status" first: value reference 0
VARIABLES = (
    ("status", "local", "Integer", "", "0 ok, 2 discard, 3 error: the last call's outcome (read by the status shim)", None),
    ("tau", "input", "Real", "N.m", "hip torque (saturated at tau_max)", None),
    ("F_g", "input", "Real", "N", "vertical ground force on the foot", None),
    ("dF_dy", "input", "Real", "N/m", "terrain Jacobian dF_g/dfoot_y for implicit contact over the step (0 = hold F_g)", None),
    ("dF_dvy", "input", "Real", "N.s/m", "terrain Jacobian dF_g/dfoot_vy (0 = hold F_g)", None),
    ("law", "input", "Integer", "", "the terrain's force law for the step, integrated over it instead of F_g and its "
     "Jacobian: 0 none (use F_g, dF_dy, dF_dvy), 1 Hunt-Crossley, 2 Kelvin-Voigt (the terrain's output of that name)",
     (0, 2)),
    ("law_y_ref", "input", "Real", "m", "foot height at which the terrain's spring is unloaded", None),
    ("law_stiffness", "input", "Real", "N/m^1.5", "stiffness of the terrain's spring (N/m^n)", None),
    ("law_b_g", "input", "Real", "N.s/m^2.5", "damping of the terrain's spring", None),
    ("law_n", "input", "Real", "1", "force exponent of the terrain's spring", None),
    ("law_stiffness_r", "input", "Real", "N/m^1.5", "the stiffness the spring hands over to at the next maximum compression", None),
    ("law_ratio", "input", "Real", "1", "the hand-over of the unloaded level at the next maximum compression, in [0, 1]", None),
    ("law_handovers", "input", "Integer", "", "how many maximum compressions of the step the law's hand-overs cover (the "
     "terrain's output of that name): the first in law_stiffness_r, law_ratio, the j-th in law_stiffness_rj, law_ratioj; "
     "at most %d; default 1 (one hand-over a step)" % HANDOVERS, (0, HANDOVERS)),
) + tuple(v for j in range(2, HANDOVERS + 1) for v in (
    ("law_stiffness_r%d" % j, "input", "Real", "N/m^1.5", "the stiffness the spring hands over to at maximum compression "
     "%d of the step" % j, None),
    ("law_ratio%d" % j, "input", "Real", "1", "the hand-over of the unloaded level at maximum compression %d of the step, "
     "in [0, 1]" % j, None))) + (
    ("dtau_dgamma", "input", "Real", "N.m/rad", "controller Jacobian dtau/dgamma: the torque law is applied linearised over "
                                               "the step (0 = hold tau)", None),
    ("dtau_dgamma_dot", "input", "Real", "N.m.s/rad", "controller Jacobian dtau/dgamma_dot (0 = hold tau)", None),
    ("x", "output", "Real", "m", "body horizontal position", None),
    ("y", "output", "Real", "m", "body height", None),
    ("vx", "output", "Real", "m/s", "body horizontal velocity", None),
    ("vy", "output", "Real", "m/s", "body vertical velocity", None),
    ("foot_x", "output", "Real", "m", "foot horizontal position", None),
    ("foot_y", "output", "Real", "m", "foot height", None),
    ("foot_vx", "output", "Real", "m/s", "foot horizontal velocity", None),
    ("foot_vy", "output", "Real", "m/s", "foot vertical velocity", None),
    ("gamma", "output", "Real", "rad", "leg angle from vertical (foot ahead > 0)", None),
    ("gamma_dot", "output", "Real", "rad/s", "leg angle rate", None),
    ("l", "output", "Real", "m", "leg length", None),
    ("l_dot", "output", "Real", "m/s", "leg length rate", None),
    ("stance", "output", "Boolean", "", "foot held by static friction", None),
    ("F_friction", "output", "Real", "N", "horizontal force needed to hold the foot (eq. 13)", None),
    ("E_damp", "output", "Real", "J", "cumulative energy dissipated in the leg damper", None),
    ("E_mech", "output", "Real", "J", "kinetic + gravitational + spring energy", None),
    ("E_act", "output", "Real", "J", "cumulative work done by the hip torque", None),
    ("E_impact", "output", "Real", "J", "cumulative kinetic energy lost when touchdown stops the foot horizontally", None),
    ("W_ground", "output", "Real", "J", "cumulative work done by the ground force on the foot", None),
    ("tau_applied", "output", "Real", "N.m", "hip torque after saturation at the start of the last step (held over the "
                                              "step unless the controller Jacobian is connected)", None),
    ("L2", "output", "Real", "m2/s", "leg encoder meter: cumulative integral of l_dot^2 (E_damp = b L2)", None),
    ("fallen", "output", "Boolean", "", "the robot has fallen; doStep then returns a discard with the reason logged", None),
    ("turns", "output", "Integer", "", "with the terrain's law: the maximum compressions of the last step (turns of the foot "
     "from moving down to moving up below the unloaded level), for the terrain's input of that name; their heights in "
     "turn_y1, turn_y2, ... (the first %d)" % HANDOVERS, None),
) + tuple(("turn_y%d" % j, "output", "Real", "m", "foot height at maximum compression %d of the last step (0 if fewer)" % j,
           None) for j in range(1, HANDOVERS + 1)) + (
    ("law_damping", "output", "Real", "J", "with the terrain's law: the energy the law dissipated in the terrain's damping "
     "over the last step, integrated along the robot's substeps, for the terrain's input of that name; -1 after a step "
     "without the law", None),
    ("F_g_sensor", "output", "Real", "N", "foot force sensor reading: the ground force at the end of the step (the "
                                         "force input through the terrain Jacobian), with sensor noise and resolution", None),
    ("gamma_sensor", "output", "Real", "rad", "hip encoder reading of gamma, with sensor noise and resolution", None),
    ("vx_sensor", "output", "Real", "m/s", "body velocity estimate, horizontal, with sensor noise", None),
    ("vy_sensor", "output", "Real", "m/s", "body velocity estimate, vertical, with sensor noise", None),
    ("foot_vx_sensor", "output", "Real", "m/s", "foot velocity estimate (body estimate plus leg motion), horizontal", None),
    ("foot_vy_sensor", "output", "Real", "m/s", "foot velocity estimate (body estimate plus leg motion), vertical", None),
    ("M", "parameter", "Real", "kg", "body mass", (0.0, None)),
    ("m", "parameter", "Real", "kg", "foot mass", (0.0, None)),
    ("L", "parameter", "Real", "m", "leg free length", (0.0, None)),
    ("k", "parameter", "Real", "N/m", "leg spring stiffness", (0.0, None)),
    ("b", "parameter", "Real", "N.s/m", "leg damping", (0.0, None)),
    ("g", "parameter", "Real", "m/s2", "gravitational acceleration", (0.0, None)),
    ("tau_max", "parameter", "Real", "N.m", "actuator limit", (0.0, None)),
    ("F_stick", "parameter", "Real", "N", "static friction holds the foot while F_g >= F_stick", (0.0, None)),
    ("y_fall", "parameter", "Real", "m", "the robot has fallen when the body is lower than this", None),
    ("gamma_fall", "parameter", "Real", "rad", "the robot has fallen when |gamma| exceeds this", (0.0, 1.5707963267948966)),
    ("x0", "parameter", "Real", "m", "initial apex state: body x", None),
    ("y0", "parameter", "Real", "m", "initial apex state: body height", None),
    ("vx0", "parameter", "Real", "m/s", "initial apex state: forward speed", None),
    ("gamma0", "parameter", "Real", "rad", "initial apex state: leg angle (leg at free length)", None),
    ("max_substep", "parameter", "Real", "s", "largest RK4 substep inside a communication step", (0.0, None)),
    ("max_substep_flight", "parameter", "Real", "s", "largest RK4 substep in a step without ground force (the foot in the "
                                                    "air); below max_substep it has no effect", (0.0, None)),
    ("compiled_kernel", "parameter", "Integer", "", "1 (default): the RK4 substeps run in the compiled kernel this FMU "
     "ships for the host's platform, where it has one (the same numbers as the Python, tested bit for bit); 0: in "
     "Python", (0, 1)),
    ("kernel_used", "local", "Integer", "", "1 while the compiled kernel runs the substeps, 0 while the Python does", None),
    ("lookahead_F", "parameter", "Real", "N", "with a force above 0: after each step with the terrain's law (coupling "
     "law), predict when its force on the foot crosses this level, the step's inputs held (output lookahead_t); 0 "
     "(default): no prediction", (0.0, None)),
    ("lookahead_horizon", "parameter", "Real", "s", "how far ahead lookahead_t looks (default 0.02 s)", (0.0, None)),
    ("lookahead_t", "output", "Real", "s", "with lookahead_F, from the end of the last step with that step's inputs "
     "held: in the air with the law armed, the time until its force on the foot reaches lookahead_F; in a contact "
     "pushing harder than that, the time until the force falls below it with the foot rising; lookahead_horizon if "
     "not within it; -1 when there is nothing to predict (no law, lookahead_F = 0)", None),
    ("lookahead_apex", "output", "Real", "s", "with lookahead_F, from the end of the last step with that step's "
     "inputs held: in the air with the law armed and the body rising, the time until the body's vertical velocity "
     "falls to zero (its apex); lookahead_horizon if not within it; -1 otherwise (the body not rising, no law "
     "armed, the touchdown predicted first, lookahead_F = 0)", None),
    ("sensor_seed", "parameter", "Integer", "", "seed of the sensor noise (the *_sensor outputs)", (0, None)),
    ("sensor_period", "parameter", "Real", "s", "sensor sample period: each noise draw is held over one period",
     (0.0, None)),
    ("sensor_noise_F", "parameter", "Real", "N", "foot force sensor noise, standard deviation (0 = none)", (0.0, None)),
    ("sensor_quant_F", "parameter", "Real", "N", "foot force sensor resolution (0 = continuous)", (0.0, None)),
    ("sensor_noise_gamma", "parameter", "Real", "rad", "hip encoder noise, standard deviation (0 = none)", (0.0, None)),
    ("sensor_quant_gamma", "parameter", "Real", "rad", "hip encoder resolution (0 = continuous)", (0.0, None)),
    ("sensor_noise_v", "parameter", "Real", "m/s", "body velocity estimate noise, standard deviation (0 = none)",
     (0.0, None)),
    ("sensor_level", "parameter", "Real", "1", "multiplies the three sensor noise standard deviations (default 1)",
     (0.0, None)),
)
_SENSOR_PARAMS = ("sensor_seed", "sensor_period", "sensor_noise_F", "sensor_quant_F", "sensor_noise_gamma",
                  "sensor_quant_gamma", "sensor_noise_v", "sensor_level")
_PHYSICAL = ("M", "m", "L", "k", "b", "g", "tau_max", "F_stick", "y_fall", "gamma_fall")
_SUBSTEPS = ("max_substep", "max_substep_flight")
_INITIAL = vars(params_mod.InitialState())
_REAL_PARAM_RULES = {**{n: (lambda v: True, "finite") for n in _INITIAL},
                     **{n: (lambda v: v > 0, "positive and finite") for n in _SUBSTEPS + ("lookahead_horizon",)},
                     "lookahead_F": (lambda v: v >= 0, ">= 0 and finite")}
"""The Real parameters checked at initialization that the parameter classes do not check:
name -> (rule on a finite value, the words of the rule)."""
_REAL_OUTPUTS = tuple(v[0] for v in VARIABLES if v[1] == "output" and v[2] == "Real")
_INPUTS = ("tau", "F_g", "dF_dy", "dF_dvy", "dtau_dgamma", "dtau_dgamma_dot")
_LAW = ("law_y_ref", "law_stiffness", "law_b_g", "law_n", "law_stiffness_r", "law_ratio")
_LAW_RULES = {"law_stiffness": (lambda v: v >= 0.0, "must be >= 0"), "law_b_g": (lambda v: v >= 0.0, "must be >= 0"),
              "law_n": (lambda v: v > 0.0, "must be > 0"), "law_stiffness_r": (lambda v: v >= 0.0, "must be >= 0"),
              "law_ratio": (lambda v: 0.0 <= v <= 1.0, "must be in [0, 1]")}
_READ_INPUTS, _READ_OUTPUTS = operator.attrgetter(*_INPUTS), operator.attrgetter(*_REAL_OUTPUTS)
_READ_LAW = operator.attrgetter(*_LAW)
_READ_STIFFNESS_R = operator.attrgetter(*("law_stiffness_r%d" % j for j in range(2, HANDOVERS + 1)))
_READ_RATIOS = operator.attrgetter(*("law_ratio%d" % j for j in range(2, HANDOVERS + 1)))

MAX_SUBSTEPS = 10 ** 6
"""Most RK4 substeps one doStep may take (20 s of simulated time at the default max_substep):
a larger step is refused instead of hanging the host."""


class RobotSlave(shell.Shell):
    FMU = "robot"
    REQUIREMENTS = REQUIREMENTS
    PRIVATE_STATE = ("_robot",)
    description = "Two-mass hopping robot with a springy leg and hip torque (eqs. 11-15)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = "robot"
        self.tau = self.F_g = self.dF_dy = self.dF_dvy = self.dtau_dgamma = self.dtau_dgamma_dot = 0.0
        self.law = 0
        self.law_y_ref = self.law_stiffness = self.law_b_g = self.law_stiffness_r = 0.0
        self.law_n, self.law_ratio = 1.5, 1.0
        self.law_handovers = 1
        for j in range(2, HANDOVERS + 1):
            setattr(self, "law_stiffness_r%d" % j, 0.0)
            setattr(self, "law_ratio%d" % j, 1.0)
        self.turns = 0
        for j in range(1, HANDOVERS + 1):
            setattr(self, "turn_y%d" % j, 0.0)
        self.law_damping = -1.0
        for name in ("x", "y", "vx", "vy", "foot_x", "foot_y", "foot_vx", "foot_vy", "gamma", "gamma_dot",
                     "l", "l_dot", "F_friction", "E_damp", "E_mech", "E_act", "E_impact", "W_ground", "tau_applied", "L2"):
            setattr(self, name, 0.0)
        self.stance = False
        self.fallen = False
        for name in _PHYSICAL:
            setattr(self, name, getattr(_P, name))
        for name, value in _INITIAL.items():
            setattr(self, name, value)
        self.max_substep = 4e-4   # as every locomotion scenario runs
        _S = sensors.SensorParams()
        for name in _SENSOR_PARAMS:
            setattr(self, name, getattr(_S, name[len("sensor_"):]))
        self.F_g_sensor = self.gamma_sensor = self.vx_sensor = self.vy_sensor = 0.0
        self.foot_vx_sensor = self.foot_vy_sensor = 0.0
        self.sensor_params = None
        self._t_now = 0.0
        self.max_substep_flight = 1e-3   # as every locomotion scenario runs
        self.state = None
        self.params = None
        self.compiled_kernel = 1
        self.kernel_used = 0
        self.lookahead_F, self.lookahead_horizon, self.lookahead_t, self.lookahead_apex = 0.0, 0.02, -1.0, -1.0
        self.register(VARIABLES)
        self._write_outputs_from(dyn.apex_state(self.x0, self.y0, self.vx0, self.gamma0, _P), _P)
        self.kernel_problem = self._load_kernel()

    def _load_kernel(self):
        """Load the compiled substeps this FMU ships for the host's platform (once per
        process); why they cannot be used, or None."""
        if ckernel.loaded():
            return None
        path, problem = native.kernel_path(self.resources, ckernel.STEM)
        return problem if path is None else ckernel.load(path)

    def exit_initialization_mode(self):
        if self.host_problem:
            return self._fail(self.host_problem)
        try:
            self.params = params_mod.RobotParams(**{n: getattr(self, n) for n in _PHYSICAL})
        except params_mod.RobotParameterError as exc:
            return self._fail(str(exc))
        for name, (ok, rule) in _REAL_PARAM_RULES.items():
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and ok(value)):
                return self._fail("robot parameter %s = %r: must be %s" % (name, value, rule))
        if self.compiled_kernel not in (0, 1) or isinstance(self.compiled_kernel, bool):
            return self._fail("robot parameter compiled_kernel = %r: must be 0 or 1" % (self.compiled_kernel,))
        self.kernel_used = 1 if self.compiled_kernel == 1 and self.kernel_problem is None else 0
        if self.compiled_kernel == 1 and self.kernel_problem is not None:
            self.log("robot substeps run in Python: %s" % self.kernel_problem, shell.Fmi2Status.ok)
        try:
            self.sensor_params = sensors.SensorParams(**{n[len("sensor_"):]: getattr(self, n) for n in _SENSOR_PARAMS})
        except sensors.SensorParameterError as exc:
            return self._fail(str(exc))
        self._t_now = self._t_start or 0.0
        z = dyn.apex_state(self.x0, self.y0, self.vx0, self.gamma0, self.params)
        reason = dyn.fall_reason(z, self.params)
        if reason:
            return self._fail("robot initial state (x0, y0, vx0, gamma0) = (%r, %r, %r, %r) is invalid: %s"
                              % (self.x0, self.y0, self.vx0, self.gamma0, reason))
        self.state = stepper.RobotState(z)
        self.status = STATUS_OK
        self._t_next = self._t_start
        self._write_outputs()

    def do_step(self, current_time, step_size):
        if self.state is None:
            return self._fail("doStep called before a successful initialization")
        if self.status == STATUS_ERROR:
            return self._fail("doStep called after an error")
        if not _all_finite(_READ_INPUTS(self)):
            for name in _INPUTS:
                value = getattr(self, name)
                if not (isinstance(value, (int, float)) and math.isfinite(value)):
                    return self._fail("robot input %s = %r at t = %r: must be finite" % (name, value, current_time))
        if not (math.isfinite(step_size) and step_size > 0):
            return self._fail("robot doStep step_size = %r: must be positive and finite" % (step_size,))
        if step_size > MAX_SUBSTEPS * self.max_substep:
            return self._fail("robot doStep step_size = %r: more than %d substeps of max_substep = %r s"
                              % (step_size, MAX_SUBSTEPS, self.max_substep))
        if self._check_step("robot", current_time, step_size) is not None:
            return False
        if self.state.fallen:
            return self._discard("robot has fallen: %s" % self.state.fallen)
        if self.law == 0:
            ground = stepper.GroundInput(max(self.F_g, 0.0), self.dF_dy, self.dF_dvy)
        else:
            law = _READ_LAW(self)
            if not (self.law in (1, 2) and _all_finite(law) and law[1] >= 0.0 and law[2] >= 0.0 and law[3] > 0.0
                    and law[4] >= 0.0 and 0.0 <= law[5] <= 1.0):
                return self._fail(self._law_problem(current_time))
            n = self.law_handovers
            later = ()
            if n != 1:
                if not (isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= HANDOVERS):
                    return self._fail("robot input law_handovers = %r at t = %r: must be an integer in [0, %d]"
                                      % (n, current_time, HANDOVERS))
                stiffnesses, ratios = _READ_STIFFNESS_R(self)[:max(n - 1, 0)], _READ_RATIOS(self)[:max(n - 1, 0)]
                later = tuple(zip(stiffnesses, ratios))
                if later and not (_all_finite(stiffnesses + ratios) and min(stiffnesses) >= 0.0
                                  and min(ratios) >= 0.0 and max(ratios) <= 1.0):
                    for j, (stiffness, ratio) in enumerate(later, 2):   # name the first bad pair
                        if not (_all_finite((stiffness, ratio)) and stiffness >= 0.0 and 0.0 <= ratio <= 1.0):
                            return self._fail("robot input law_stiffness_r%d = %r, law_ratio%d = %r at t = %r: must "
                                              "be finite, >= 0, and in [0, 1]" % (j, stiffness, j, ratio, current_time))
            ground = stepper.GroundInput(max(self.F_g, 0.0), self.dF_dy, self.dF_dvy, self.law, *law, later)
        torque = stepper.TorqueInput(self.tau, self.dtau_dgamma, self.dtau_dgamma_dot)
        damped = self.state.E_law_damping
        try:
            self.state = stepper.advance(self.state, torque, ground, step_size, self.params, self.max_substep,
                                         self.max_substep_flight, compiled=self.kernel_used == 1)
        except ArithmeticError as exc:    # inputs of ~1e300 overflow the dynamics
            return self._fail("robot step from t = %r failed with %s: %s (inputs %s)"
                              % (current_time, type(exc).__name__, exc, self._inputs_text()))
        self.tau_applied = dyn.saturate(self.tau, self.params)
        self.law_damping = self.state.E_law_damping - damped if self.law != 0 else -1.0
        self._t_now = current_time + step_size
        if self.lookahead_F > 0.0:
            apex = []
            try:
                ahead = stepper.time_to_force(self.state, torque, ground, self.lookahead_F, self.lookahead_horizon,
                                              self.params, self.max_substep, self.max_substep_flight,
                                              compiled=self.kernel_used == 1, apex=apex)
                if ahead is None and self.law != 0 and not self.state.fallen:
                    ahead = stepper.time_to_release(self.state, torque, stepper.ground_after(self.state, ground),
                                                    self.lookahead_F, self.lookahead_horizon, self.params,
                                                    self.max_substep, compiled=self.kernel_used == 1)
            except ArithmeticError:   # a state the step survived but its look-ahead overflows: no prediction
                ahead, apex = None, []
            self.lookahead_t = -1.0 if ahead is None else ahead
            self.lookahead_apex = apex[0] if apex and math.isfinite(apex[0]) else -1.0
        self._F_end = self.state.F_end
        self._write_outputs()
        bad = [] if _all_finite(_READ_OUTPUTS(self)) else [n for n in _REAL_OUTPUTS
                                                             if not math.isfinite(getattr(self, n))]
        if bad and not self.state.fallen:
            return self._fail("robot output %s = %r is not finite after the step from t = %r (inputs %s)"
                              % (bad[0], getattr(self, bad[0]), current_time, self._inputs_text()))
        if self.state.fallen:
            return self._discard("robot fell in the step from t = %r: %s" % (current_time, self.state.fallen))
        return True

    def _law_problem(self, t):
        """Why the terrain's law inputs cannot be integrated (naming the input), or None."""
        if self.law not in (1, 2) or isinstance(self.law, bool):
            return "robot input law = %r at t = %r: must be 0, 1 or 2" % (self.law, t)
        for name in _LAW:
            value = getattr(self, name)
            ok, rule = _LAW_RULES.get(name, (lambda v: True, "must be finite"))
            finite = isinstance(value, (int, float)) and math.isfinite(value)
            if not (finite and ok(value)):
                return "robot input %s = %r at t = %r: %s" % (name, value, t, rule if finite else "must be finite")
        return None

    def _inputs_text(self):
        return ", ".join("%s = %r" % (n, getattr(self, n)) for n in
                         ("tau", "F_g", "dF_dy", "dF_dvy", "dtau_dgamma", "dtau_dgamma_dot"))

    def _write_outputs(self):
        s = self.state
        lg = self._write_outputs_from(s.z, self.params, s.leg)
        self.stance = s.held
        self.F_friction = dyn.friction_force(s.z, self.tau_applied, s.held, self.params, lg)
        self.E_damp, self.E_act, self.E_impact, self.W_ground = s.E_damp, s.E_act, s.E_impact, s.W_ground
        self.L2 = s.L2
        self.fallen = bool(s.fallen)
        turns = s.turns or ()
        if turns or self.turns:
            self.turns = len(turns)
            for j in range(1, HANDOVERS + 1):
                setattr(self, "turn_y%d" % j, turns[j - 1] if j <= len(turns) else 0.0)
        if self.sensor_params is not None and _all_finite(s.z):
            (self.F_g_sensor, self.gamma_sensor, self.vx_sensor, self.vy_sensor, self.foot_vx_sensor,
             self.foot_vy_sensor) = sensors.measure(getattr(self, "_F_end", 0.0), self.gamma, self.vx, self.vy,
                                                    self.foot_vx, self.foot_vy, self._t_now, self.sensor_params)

    def _write_outputs_from(self, z, p, lg=None):
        if not _all_finite(z):
            return None   # a non-finite state is a fall (logged with a discard): outputs keep the last finite state
        # the order of dyn.I: body x, y, vx, vy, then the foot's
        (self.x, self.y, self.vx, self.vy, self.foot_x, self.foot_y, self.foot_vx, self.foot_vy) = map(float, z)
        lg = dyn.leg(z) if lg is None else lg
        self.gamma, self.gamma_dot, self.l, self.l_dot = lg.gamma, lg.gamma_dot, lg.l, lg.l_dot
        self.E_mech = dyn.mechanical_energy(z, p, lg.l)
        return lg

    # --- FMU state: the shell's registered variables plus the integrator state ------------
    def _private_state(self):
        s = self.state
        return {"_robot": None if s is None else {
            "z": [float(v) for v in s.z], "held": s.held, "E_damp": s.E_damp, "E_act": s.E_act,
            "E_impact": s.E_impact, "W_ground": s.W_ground, "fallen": s.fallen, "L2": s.L2,
            "E_law_damping": s.E_law_damping}}

    def _restore_private(self, private):
        robot = private["_robot"]
        if robot is None:
            self.state = self.params = None
            return
        self.params = params_mod.RobotParams(**{n: getattr(self, n) for n in _PHYSICAL})
        self.sensor_params = sensors.SensorParams(**{n[len("sensor_"):]: getattr(self, n) for n in _SENSOR_PARAMS})
        z = [float(v) for v in robot["z"]]
        if len(z) != 8:
            raise ValueError("robot state z has %d entries, expected 8" % len(z))
        self.state = stepper.RobotState(z, bool(robot["held"]), float(robot["E_damp"]), float(robot["E_act"]),
                                        float(robot["E_impact"]), float(robot["W_ground"]), robot["fallen"],
                                        float(robot.get("L2", 0.0)),
                                        E_law_damping=float(robot.get("E_law_damping", 0.0)))
