"""FMU shell of the hopping controller (model identifier `controller`), built with pythonfmu.

do_step(t, h) takes the sensor inputs as the sample at t + h (in the default Gauss-Seidel
order the robot and terrain have already stepped), lets the gait controller detect touchdown,
liftoff and apex, and writes the torque command for the next step. Modes: 0 (MP), 1 (x-MP),
2 (open loop).
"""
import importlib
import math
import operator

KERNELS = "controller"
"""Package holding the kernels; the build bundles them under a name unique to this FMU."""
COMMON = "fmu_common"
"""Package holding the shell base; bundled the same way."""

params_mod = importlib.import_module(KERNELS + ".params")
xmp = importlib.import_module(KERNELS + ".xmp")
shell = importlib.import_module(COMMON + ".shell")
native = importlib.import_module(COMMON + ".native")
ckernel = importlib.import_module(KERNELS + ".ckernel")
REQUIREMENTS = {"python": (3, 10), "modules": {}}
"""Host needs (fmu_common.host): the standard library only (the touchdown-angle search is our
own bracketing and Brent, controller.roots; the stance predictions run in Python or in the
compiled kernel the FMU ships, loaded with ctypes)."""

STATUS_OK, STATUS_DISCARD, STATUS_ERROR = shell.STATUS_OK, shell.STATUS_DISCARD, shell.STATUS_ERROR
_P = params_mod.ControllerParams()
SENSORS = ("y", "vx", "vy", "gamma", "gamma_dot", "l", "l_dot", "foot_y", "foot_vx", "foot_vy", "F_g")
_SENSOR_UNITS = ("m", "m/s", "m/s", "rad", "rad/s", "m", "m/s", "m", "m/s", "m/s", "N")
_METERS = ("E_act", "W_ground", "L2", "E_impact")
_CHECKED = SENSORS + ("h_des", "vx_des")
_READ_SENSORS = operator.attrgetter(*SENSORS)
_CHECKED_METERED = _CHECKED + _METERS
_READERS = {names: operator.attrgetter(*names) for names in (_CHECKED, _CHECKED_METERED)}
"""The inputs checked at every step (one C-level read; the culprit is named on the slow path)."""
_PARAM_NAMES = ("mode", "gamma_td_fixed", "tau_s_fixed", "kp", "kd", "F_contact", "gamma_max", "tau_max",
                "M", "m", "L", "k", "b", "g", "ident", "meters", "servo_loss", "apex_target", "apex_correction",
                "td_friction")

# name, causality, type, unit, description, (min, max); "status" first: value reference 0
VARIABLES = (
    ("status", "local", "Integer", "", "0 ok, 2 discard, 3 error: the last call's outcome (read by the status shim)", None),
) + tuple((n, "input", "Real", u, "sensor signal: %s" % n, None) for n, u in zip(SENSORS, _SENSOR_UNITS)) + (
    ("E_act", "input", "Real", "J", "energy meter (with meters = 1): cumulative work of the hip torque", None),
    ("W_ground", "input", "Real", "J", "energy meter (with meters = 1): cumulative work of the ground force on the foot", None),
    ("L2", "input", "Real", "m2/s", "energy meter (with meters = 1): cumulative integral of l_dot^2", None),
    ("E_impact", "input", "Real", "J", "energy meter (with meters = 1): cumulative kinetic energy the foot lost when "
                                       "static friction stopped it (the touchdown loss; 0 if not connected: the loss is "
                                       "then taken from the foot's sampled speed)", None),
    ("h_des", "input", "Real", "m", "set point: apex height", None),
    ("vx_des", "input", "Real", "m/s", "set point: forward speed", None),
    ("tau", "output", "Real", "N.m", "hip torque command", None),
    ("tau_law", "output", "Real", "N.m", "the torque law before the command limit tau_max (tau = tau_law limited)", None),
    ("dtau_dgamma", "output", "Real", "N.m/rad", "Jacobian of the torque law dtau_law/dgamma (-kp in flight, 0 in stance): "
                                                 "a host integrating over its step applies tau_law + dtau_dgamma (gamma - "
                                                 "gamma_0) + ..., then the limit", None),
    ("dtau_dgamma_dot", "output", "Real", "N.m.s/rad", "Jacobian of the torque law dtau_law/dgamma_dot (-kd in flight, 0 in "
                                                       "stance)", None),
    ("phase", "output", "Integer", "", "0 flight, 1 stance", None),
    ("hop", "output", "Integer", "", "number of completed gaits (liftoffs)", None),
    ("gamma_td", "output", "Real", "rad", "touchdown angle planned for the current flight", None),
    ("tau_s", "output", "Real", "N.m", "stance torque of the current or last stance", None),
    ("k_est", "output", "Real", "N/m", "k' used for this gait (nominal k in MP and open-loop modes)", None),
    ("b_est", "output", "Real", "N.s/m", "b' used for this gait (nominal b in MP and open-loop modes)", None),
    ("E_gdis", "output", "Real", "J", "ground losses measured over the last gait", None),
    ("E_dampgait", "output", "Real", "J", "leg damping losses measured over the last gait", None),
    ("apex_height", "output", "Real", "m", "body height at the last apex", None),
    ("apex_vx", "output", "Real", "m/s", "body speed at the last apex", None),
    ("mode", "parameter", "Integer", "", "0 = MP, 1 = x-MP (default), 2 = fixed (open loop)", (0, 2)),
    ("gamma_td_fixed", "parameter", "Real", "rad", "touchdown angle used in mode 2", None),
    ("tau_s_fixed", "parameter", "Real", "N.m", "stance torque used in mode 2", None),
    ("kp", "parameter", "Real", "N.m/rad", "flight PD proportional gain (eq. 2)", (0.0, None)),
    ("kd", "parameter", "Real", "N.m.s/rad", "flight PD derivative gain (eq. 2)", (0.0, None)),
    ("F_contact", "parameter", "Real", "N", "stance detection threshold on the foot force", (0.0, None)),
    ("gamma_max", "parameter", "Real", "rad", "touchdown angle command limit", (0.0, 1.5707963267948966)),
    ("tau_max", "parameter", "Real", "N.m", "torque command limit", (0.0, None)),
    ("M", "parameter", "Real", "kg", "nominal body mass", (0.0, None)),
    ("m", "parameter", "Real", "kg", "nominal foot mass", (0.0, None)),
    ("L", "parameter", "Real", "m", "nominal leg free length", (0.0, None)),
    ("k", "parameter", "Real", "N/m", "nominal leg stiffness", (0.0, None)),
    ("b", "parameter", "Real", "N.s/m", "nominal leg damping", (0.0, None)),
    ("g", "parameter", "Real", "m/s2", "gravitational acceleration", (0.0, None)),
    ("ident", "parameter", "Integer", "", "x-MP identification: 0 = consistent with the stance model, 1 = the paper's "
                                          "closed forms (eqs. 16, 18-20)", (0, 1)),
    ("meters", "parameter", "Integer", "", "gait integrals: 0 = trapezoidal sums of the sensor samples, 1 = the "
                                           "energy-meter inputs E_act, W_ground, L2, E_impact (exact at any step; default, as "
                                           "every scenario runs: connect them from the robot)", (0, 1)),
    ("servo_loss", "parameter", "Integer", "", "x-MP, eq. 25: 1 = minus the flight servo's work over the last flight "
                                               "counts as a loss of the gait (default), 0 = as published (E_gdis + E_damp)",
     (0, 1)),
    ("apex_target", "parameter", "Integer", "", "x-MP, eq. 25: 1 = the liftoff energy is aimed at E_des plus what the "
                                                "last flight lost before its apex (default), 0 = as published (E_des)",
     (0, 1)),
    ("apex_correction", "parameter", "Integer", "", "x-MP, eq. 1: 1 = the touchdown angle aims at h_des minus the last "
                                                    "gait's apex prediction error (default), 0 = as published (h_des)",
     (0, 1)),
    ("td_friction", "parameter", "Integer", "", "eq. 21: 1 = E_gdis includes the touchdown friction loss 1/2 m "
                                                "vx_ft^2 (default), 0 = as published", (0, 1)),
    ("compiled_kernel", "parameter", "Integer", "", "1 (default): the stance predictions run in the compiled kernel this "
     "FMU ships for the host's platform, where it has one (the same numbers as the Python, tested bit for bit); 0: in "
     "Python", (0, 1)),
    ("kernel_used", "local", "Integer", "", "1 while the compiled kernel runs the stance predictions, 0 while the Python "
                                            "does", None),
)


class ControllerSlave(shell.Shell):
    FMU = "controller"
    REQUIREMENTS = REQUIREMENTS
    PRIVATE_STATE = ("_controller",)
    description = "Hopping controller: MP, x-MP (identified k', b' and measured losses) or open loop"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = "controller"
        for name in SENSORS:
            setattr(self, name, 0.0)
        self.E_act = self.W_ground = self.L2 = self.E_impact = 0.0
        self.tau_law = self.dtau_dgamma = self.dtau_dgamma_dot = 0.0
        self.h_des, self.vx_des = 0.32, 0.8
        self.tau = self.gamma_td = self.tau_s = self.E_gdis = self.E_dampgait = 0.0
        self.phase = self.hop = 0
        self.k_est, self.b_est = _P.k, _P.b
        self.apex_height = self.apex_vx = 0.0
        for name in _PARAM_NAMES:
            setattr(self, name, getattr(_P, name))
        self.ctl = None
        self.compiled_kernel = 1
        self.kernel_used = 0
        self.register(VARIABLES)
        self.kernel_problem = self._load_kernel()

    def _load_kernel(self):
        """Load the compiled stance prediction this FMU ships for the host's platform (once
        per process); why it cannot be used, or None."""
        if ckernel.loaded():
            return None
        path, problem = native.kernel_path(self.resources, ckernel.STEM)
        return problem if path is None else ckernel.load(path)

    def exit_initialization_mode(self):
        if self.host_problem:
            return self._fail(self.host_problem)
        try:
            p = params_mod.ControllerParams(**{n: getattr(self, n) for n in _PARAM_NAMES})
        except params_mod.ControllerParameterError as exc:
            return self._fail(str(exc))
        if not self._inputs_finite(0.0):
            return False
        if self.compiled_kernel not in (0, 1) or isinstance(self.compiled_kernel, bool):
            return self._fail("controller parameter compiled_kernel = %r: must be 0 or 1" % (self.compiled_kernel,))
        self.kernel_used = 1 if self.compiled_kernel == 1 and self.kernel_problem is None else 0
        if self.compiled_kernel == 1 and self.kernel_problem is not None:
            self.log("controller stance predictions run in Python: %s" % self.kernel_problem, shell.Fmi2Status.ok)
        self.ctl = xmp.make_controller(p)
        self.ctl.compiled = self.kernel_used == 1
        self.status = STATUS_OK
        self._t_next = self._t_start
        self.ctl.h_des, self.ctl.vx_des = self.h_des, self.vx_des
        self.ctl.start(0.0, self._sensors())
        self._control(0.0)

    def do_step(self, current_time, step_size):
        if self.ctl is None:
            return self._fail("doStep called before a successful initialization")
        if self.status == STATUS_ERROR:
            return self._fail("doStep called after an error")
        if not (math.isfinite(step_size) and step_size > 0):
            return self._fail("controller doStep step_size = %r: must be positive and finite" % (step_size,))
        if self._check_step("controller", current_time, step_size) is not None:
            return False
        if not self._inputs_finite(current_time):
            return False
        try:
            self._control(current_time + step_size)
        except ArithmeticError as exc:    # sensor values of ~1e300 overflow the planner
            return self._fail("controller step from t = %r failed with %s: %s (inputs %s)" % (
                current_time, type(exc).__name__, exc,
                ", ".join("%s = %r" % (n, getattr(self, n)) for n in SENSORS + ("h_des", "vx_des"))))
        return True

    def _inputs_finite(self, t):
        names = _CHECKED_METERED if self.meters == 1 else _CHECKED
        try:
            if all(map(math.isfinite, _READERS[names](self))):
                return True
        except TypeError:
            pass
        for name in names:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                self._fail("controller input %s = %r at t = %r: must be finite" % (name, value, t))
                return False
        return True

    def _sensors(self):
        return xmp.Sensors(*_READ_SENSORS(self))

    def _control(self, t):
        c = self.ctl
        c.h_des, c.vx_des = self.h_des, self.vx_des
        if self.meters == 1 and hasattr(c, "set_integrals"):
            c.set_integrals(self.W_ground, self.L2, self.E_act, self.E_impact)
        sensors = self._sensors()
        self.tau = c.sample(t, sensors)
        self.tau_law = c.torque_law(sensors)
        self.dtau_dgamma, self.dtau_dgamma_dot = c.torque_jacobian(sensors)
        self.phase, self.hop = c.phase, c.hop
        self.gamma_td, self.tau_s = c.gamma_td, c.tau_s
        self.k_est, self.b_est = getattr(c, "k_est", c.p.k), getattr(c, "b_est", c.p.b)
        self.E_gdis, self.E_dampgait = getattr(c, "E_gdis", 0.0), getattr(c, "E_dampgait", 0.0)
        self.apex_height = c.apex_height if math.isfinite(c.apex_height) else 0.0
        self.apex_vx = c.apex_vx if math.isfinite(c.apex_vx) else 0.0

    # --- FMU state: the shell's registered variables plus the gait controller's memory ------
    def _private_state(self):
        return {"_controller": None if self.ctl is None else self.ctl.to_data()}

    def _restore_private(self, private):
        if private["_controller"] is None:
            self.ctl = None
            return
        self.ctl = xmp.make_controller(params_mod.ControllerParams(**{n: getattr(self, n) for n in _PARAM_NAMES}))
        self.ctl.load_data(private["_controller"])
        self.ctl.compiled = self.kernel_used == 1 and ckernel.loaded()
