"""Gait bookkeeping and control laws of the hopping controller (paper Sections II and IV).

The controller sees only sensor signals (`Sensors`). It is in stance while the foot force
sensor reads F_g > F_contact (the paper's 5 N threshold); gait timing t_td, t_lo comes from
these crossings. Each gait j runs apex -> flight -> touchdown -> stance -> liftoff -> apex;
`hop` counts liftoffs.

Two ways to drive it, both ending in the same transition methods:
- an event-driven engine (the monolithic reference) calls on_touchdown / on_liftoff / on_apex
  at the located crossings and torque() in between;
- a sampled host (the controller FMU) calls sample(t, sensors) once per step, which detects the
  crossings from consecutive samples.

Modes: MODE_FIXED (open loop: fixed touchdown angle servoed by the flight PD, constant stance
torque) now; MP and x-MP plan gamma_td and tau_s in the same hooks (plan_flight, plan_stance).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fmu_common import hermite

from .params import MODE_FIXED, MODE_XMP, ControllerParams
from .roots import brent_minimize, brentq
from .stance_model import BodyState, NominalModel, Prediction, predict_apex

FLIGHT = 0
STANCE = 1


@dataclass(frozen=True)
class Sensors:
    """Sensor signals, SI units, in the robot's conventions: body height y and velocity
    (vx, vy); leg angle gamma and rate; leg length l and rate; foot height, velocity; the foot
    force sensor F_g (N)."""

    y: float
    vx: float
    vy: float
    gamma: float
    gamma_dot: float
    l: float
    l_dot: float
    foot_y: float
    foot_vx: float
    foot_vy: float
    F_g: float


def flight_pd_torque(gamma_td: float, gamma: float, gamma_dot: float, kp: float, kd: float) -> float:
    """Flight servo of the leg angle, eq. (2): tau_f = kp (gamma_td - gamma) - kd gamma_dot, N m."""
    return kp * (gamma_td - gamma) - kd * gamma_dot


def apex_height(s: Sensors, g: float) -> float:
    """Body apex height from a flight sample near it, m: y + vy^2 / (2 g), ballistic."""
    return s.y + s.vy * s.vy / (2.0 * g)


def apex_between(s0: Sensors, s1: Sensors, h: float, g: float) -> tuple[float, float]:
    """(apex height m, vx there m/s) between a rising flight sample s0 and the sample s1 h
    seconds later that is not rising: the peak of the cubic Hermite curve through their heights
    and vertical velocities, vx interpolated linearly to it; the ballistic refinement of s1 if
    the curve has no peak between them."""
    m0, m1 = h * s0.vy, h * s1.vy
    u = hermite.first_stationary_point(s0.y, m0, s1.y, m1)
    if u is None:
        return apex_height(s1, g), s1.vx
    return hermite.value(u, s0.y, m0, s1.y, m1), s0.vx + u * (s1.vx - s0.vx)


def lowest_between(y0: float, v0: float, y1: float, v1: float, h: float) -> float:
    """The lowest point of the cubic Hermite curve through (y0, slope v0) and (y1, slope v1)
    h seconds apart, m: the body's lowest height between two samples (where v0 <= 0 < v1 its
    bottom lies inside; fourth-order accurate in h), never above the lower sample."""
    best = min(y0, y1)
    if not (h > 0.0 and v0 <= 0.0 < v1):
        return best
    m0, m1 = h * v0, h * v1
    for u in hermite.stationary_points(y0, m0, y1, m1):
        if 0.0 <= u <= 1.0:
            best = min(best, hermite.value(u, y0, m0, y1, m1))
    return best


def clamp(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)


def solve_touchdown_angle(miss, gmax: float, ref: float, fallback: float, cells: int = 8) -> float:
    """The root of miss(gamma) (predicted minus aimed apex height, m) in [-gmax, gmax] nearest
    to ref (ties: the larger angle), from sign changes on a grid of `cells` cells refined by
    Brent; without a sign change, the minimum of |miss| near the best grid point; `fallback`
    when nothing is predictable. Grid cells are searched outward from ref and the search stops
    once no farther cell can hold a nearer root, so a typical plan costs a few predictions."""
    grid = [-gmax + 2 * gmax * k / cells for k in range(cells + 1)]
    vals: dict = {}

    def val(i):
        if i not in vals:
            vals[i] = miss(grid[i])
        return vals[i]

    def distance(c):
        return 0.0 if grid[c] <= ref <= grid[c + 1] else min(abs(grid[c] - ref), abs(grid[c + 1] - ref))

    best = None
    for c in sorted(range(cells), key=distance):
        if best is not None and distance(c) > abs(best - ref):
            break
        v0, v1 = val(c), val(c + 1)
        if math.isfinite(v0) and math.isfinite(v1) and v0 * v1 <= 0:
            root = brentq(miss, grid[c], grid[c + 1], xtol=1e-12, rtol=1e-12, fa=v0, fb=v1) if v0 != v1 else grid[c]
            if best is None or (abs(root - ref), -root) < (abs(best - ref), -best):
                best = root
    if best is not None:
        return best
    finite = [(abs(val(i)), grid[i]) for i in range(cells + 1) if math.isfinite(val(i))]
    if not finite:
        return fallback
    g_best = min(finite)[1]
    return brent_minimize(lambda g: abs(miss(g)), max(-gmax, g_best - gmax / 4), min(gmax, g_best + gmax / 4),
                          xatol=1e-10)


class GaitController:
    """Phase machine and torque law shared by every mode; the open-loop policy by default."""

    def __init__(self, params: ControllerParams | None = None):
        self.p = params or ControllerParams(mode=MODE_FIXED)
        self.reset()

    def reset(self) -> None:
        self.phase = FLIGHT
        self.hop = 0
        self.t_td = math.nan
        self.t_lo = math.nan
        self.apex_height = math.nan
        self.apex_vx = math.nan
        self.n_apex = 0
        self.prev_vy = math.nan
        self.prev_sensors = None
        self.prev_t = math.nan
        self.gamma_td = clamp(self.p.gamma_td_fixed, self.p.gamma_max)
        self.tau_s = clamp(self.p.tau_s_fixed, self.p.tau_max)

    # --- control law -------------------------------------------------------------------
    def torque(self, s: Sensors) -> float:
        """Hip torque command, N m: the law, limited to +-tau_max."""
        return clamp(self.torque_law(s), self.p.tau_max)

    def torque_law(self, s: Sensors) -> float:
        """The torque law before the command limit, N m: the flight PD in flight, constant
        tau_s in stance."""
        if self.phase == STANCE:
            return self.tau_s
        return flight_pd_torque(self.gamma_td, s.gamma, s.gamma_dot, self.p.kp, self.p.kd)

    def torque_jacobian(self, s: Sensors) -> tuple[float, float]:
        """Partial derivatives of torque_law(s) with respect to gamma (N m/rad) and gamma_dot
        (N m s/rad): the flight PD's -kp, -kd; zero in stance. A host that integrates the
        plant between samples can apply the law continuously, limiting it itself:
        sat(torque_law + dtau_dgamma (gamma - gamma_0) + dtau_dgamma_dot (...))."""
        if self.phase == STANCE:
            return 0.0, 0.0
        return -self.p.kp, -self.p.kd

    def in_contact(self, s: Sensors) -> bool:
        """Foot force sensor reads a contact."""
        return s.F_g > self.p.F_contact

    def liftoff_confirmed(self, s: Sensors) -> bool:
        """A lost contact ends the stance only while the body rises: on stiff ground the foot
        chatters at touchdown (the force dips below F_contact while the body still descends),
        and such a dip is not a gait."""
        return s.vy > 0.0

    # --- transitions (called at located crossings, or by sample) -------------------------
    def start(self, t: float, s: Sensors) -> None:
        """Called once with the initial state, before the first step."""

    def on_touchdown(self, t: float, s: Sensors, foot_vx_before: float | None = None) -> None:
        self.phase = STANCE
        self.t_td = t
        self.plan_stance(t, s)

    def on_liftoff(self, t: float, s: Sensors) -> None:
        self.phase = FLIGHT
        self.t_lo = t
        self.hop += 1
        self.plan_flight(t, s)

    def on_apex(self, t: float, s: Sensors, before: tuple | None = None) -> None:
        """At the apex, or at the first sample past it: the height is refined ballistically,
        y + vy^2 / (2 g) (exact at the apex itself, where vy = 0); with the sample `before` it
        (t, Sensors; rising), on the cubic Hermite curve between the two (apex_between: a long
        step in flight may end well past the apex)."""
        if before is None:
            self.apex_height, self.apex_vx = apex_height(s, self.p.g), s.vx
        else:
            self.apex_height, self.apex_vx = apex_between(before[1], s, t - before[0], self.p.g)
        self.n_apex += 1

    # --- policy hooks (open loop: fixed values) -----------------------------------------
    def plan_flight(self, t: float, s: Sensors) -> None:
        """At liftoff: choose gamma_td for the coming touchdown (eq. 1)."""
        self.gamma_td = clamp(self.p.gamma_td_fixed, self.p.gamma_max)

    def plan_stance(self, t: float, s: Sensors) -> None:
        """At touchdown: fix tau_s for this stance (eq. 3)."""
        self.tau_s = clamp(self.p.tau_s_fixed, self.p.tau_max)

    # --- memory as plain data (FMU states) ------------------------------------------------
    def to_data(self) -> dict:
        """Everything the controller remembers, as JSON-safe data."""
        # parameters are not memory: `ident` is the identification form chosen at construction
        return {k: _encode(v) for k, v in vars(self).items() if k not in ("p", "setpoints", "ident")}

    def load_data(self, data: dict) -> None:
        for k, v in data.items():
            setattr(self, k, _decode(v))

    # --- sampled host --------------------------------------------------------------------
    def sample(self, t: float, s: Sensors) -> float:
        """Detect touchdown, liftoff and apex from this sample and the previous one, then
        return the torque command for the coming step. The foot's horizontal velocity before
        touchdown is taken from the previous sample (the robot may have stopped it already)."""
        self.integrate(t, s)
        prev = self.prev_sensors
        contact = self.in_contact(s)
        if self.phase == FLIGHT and contact:
            self.on_touchdown(t, s, foot_vx_before=prev.foot_vx if prev is not None else s.foot_vx)
        elif self.phase == STANCE and not contact and self.liftoff_confirmed(s):
            self.on_liftoff(t, s)
        elif self.phase == FLIGHT and self.prev_vy > 0.0 >= s.vy:
            self.on_apex(t, s, before=(self.prev_t, prev) if prev is not None and t > self.prev_t else None)
        self.prev_vy = s.vy
        self.prev_sensors, self.prev_t = s, t
        return self.torque(s)

    def integrate(self, t: float, s: Sensors) -> None:
        """Sampled hosts: update gait integrals from this sample (nothing to sum in open loop)."""


# --- MP and x-MP (docs/physics.md, section 4) --------------------------------------------------------

IDENT_CONSISTENT = 0
"""k' <- k' (T_pred / dt_s)^2, b' = (E_gdis + E_damp) / I_pred: eqs. (16), (20) applied to the
controller's own stance model (exact on the nominal plant)."""
IDENT_PAPER = 1
"""The paper's closed forms: k' = (pi / dt_s)^2 M (16), b' from the harmonic leg length (19)-(20)."""


def desired_energy(h_des, vx_des, gamma_td, M, m, L, g):
    """E_des^j of eq. (23), J."""
    return 0.5 * (M + m) * vx_des ** 2 + M * g * h_des + m * g * (h_des - L * math.cos(gamma_td))


def liftoff_energy(s: Sensors, M, m, L, k, g):
    """E_lo of eq. (24) from sensor signals, J."""
    return (0.5 * M * (s.vx ** 2 + s.vy ** 2) + 0.5 * m * (s.foot_vx ** 2 + s.foot_vy ** 2)
            + M * g * s.y + m * g * s.foot_y + 0.5 * k * (L - s.l) ** 2)


def stance_torque(E_m, sweep, tau_max):
    """tau_s^j = E_m^j / (gamma_lo^{j-1} - gamma_td^{j-1}), eq. (26), clamped to the limit."""
    if abs(sweep) < 1e-6:
        return 0.0
    return clamp(E_m / sweep, tau_max)


def identify_consistent(k_prev, T_pred, I_pred, dt_s, E_loss):
    """k', b' such that the model would have predicted the stance just measured (see
    IDENT_CONSISTENT). Fed a stance of the nominal model itself it returns its k and b."""
    return k_prev * (T_pred / dt_s) ** 2, E_loss / I_pred


def identify_paper(M, L, dt_s, y_min, E_loss):
    """The paper's closed forms: k' = (pi/dt_s)^2 M (16); b' = E_loss / integral of l_nd_dot^2
    over the half period, pi omega dl_max^2 / 2 with dl_max = L - y_min (18)-(20)."""
    omega = math.pi / dt_s
    dl_max = L - y_min
    return omega ** 2 * M, E_loss / (math.pi * omega * dl_max ** 2 / 2)


class HoppingController(GaitController):
    """The MP (mode 0: nominal k, b and nominal losses) and the x-MP (mode 1: identified k', b'
    and the losses measured over the previous gait), planned at every liftoff:
    gamma_td^j solves predict_apex(...) = h_des within +-gamma_max (eq. 1) with the planned
    tau_s^j of eqs. (23)-(26) inside the prediction (eq. 3)."""

    compiled = True
    """The predictions run in the compiled kernel where one is loaded (controller.ckernel)."""

    def __init__(self, params: ControllerParams, ident: int | None = None, setpoints=None):
        self.ident = params.ident if ident is None else ident
        self.setpoints = setpoints          # optional callable (hop, t) -> (h_des, vx_des)
        super().__init__(params)

    def reset(self) -> None:
        super().reset()
        p = self.p
        self.h_des, self.vx_des = 0.32, 0.8
        self.k_est, self.b_est = p.k, p.b
        self.metered = False          # integrals handed by the host (set_integrals)
        self.W = 0.0                  # cumulative work of the foot on the ground, J
        self.L2 = 0.0                 # cumulative integral of l_dot^2, m^2/s
        self.A = 0.0                  # cumulative work of the hip torque (tau gamma_dot), J
        self.W_td = self.L2_lo = self.A_lo = 0.0
        self.E_servo = 0.0            # work of the flight servo over the last flight, J
        self.foot_vx_td = 0.0
        self.E_impact = 0.0           # the host's touchdown-loss meter (set_integrals), J
        self.E_impact_lo = 0.0        # its value at the last liftoff, J
        self.td_loss = 0.0            # the touchdown friction loss of this gait, J
        self.gamma_td_meas = math.nan
        self.y_min = math.inf
        self.E_gdis = self.E_dampgait = 0.0
        self.prediction = None
        self.planned_tau_s = 0.0
        self.prev_sample = None
        self.planned = False
        self.start_pending = False    # first plan waits for real sensor signals
        self.E_lo_last = math.nan     # eq. (24) at the last liftoff, J
        self.due_prediction = None    # the prediction the coming apex answers
        self.apex_bias = 0.0          # measured minus predicted apex height of the last gait, m
        self.flight_loss = 0.0        # E_lo at a liftoff minus eq. (24) at the apex after it, J
        self.plan_losses = None       # the losses of eq. (25) in the last plan, J (None: nominal)
        self.plan_offset = 0.0        # the apex-target term added to E_des in the last plan, J
        self.h_aim = math.nan         # the apex height the last plan solved eq. (1) for, m

    def model(self) -> NominalModel:
        return NominalModel(self.p.M, self.p.L, self.k_est, self.b_est, self.p.g)

    # --- measurements ------------------------------------------------------------------------
    def _integrate(self, t: float, s: Sensors) -> None:
        """Trapezoidal sums of the gait integrals from consecutive samples (sampled hosts),
        unless a host hands the exact integrals (set_integrals: metered)."""
        if self.prev_sample is not None and not self.metered:
            t0, s0 = self.prev_sample
            dt = t - t0
            if dt > 0:
                self.W += 0.5 * dt * (s0.F_g * -s0.foot_vy + s.F_g * -s.foot_vy)
                self.L2 += 0.5 * dt * (s0.l_dot ** 2 + s.l_dot ** 2)
                tau = self.torque(s0)   # the command held over [t0, t]
                self.A += 0.5 * dt * tau * (s0.gamma_dot + s.gamma_dot)
        if self.phase == STANCE:   # the bottom between samples, not only at them (long stance steps)
            low = s.y if self.prev_sample is None else lowest_between(
                self.prev_sample[1].y, self.prev_sample[1].vy, s.y, s.vy, t - self.prev_sample[0])
            self.y_min = min(self.y_min, low)
        self.prev_sample = (t, s)

    def set_integrals(self, W: float, L2: float, A: float, E_impact: float = 0.0) -> None:
        """Exact cumulative integrals (the reference engine, or a robot's energy meters): the
        work of the foot on the ground W (J, either sign), the integral of l_dot^2 L2 (m^2/s)
        and the hip torque's work A (J); optionally the kinetic energy static friction took from
        the foot E_impact (J: the touchdown loss of eq. 21 with td_friction, exact however long
        the step before the touchdown was seen). From the first call on, samples are not summed."""
        self.W, self.L2, self.A, self.E_impact = W, L2, A, E_impact
        self.metered = True

    # --- transitions -----------------------------------------------------------------------------
    def on_touchdown(self, t, s, foot_vx_before=None):
        self.foot_vx_td = s.foot_vx if foot_vx_before is None else foot_vx_before
        metered = self.E_impact - self.E_impact_lo
        # the meter, where the foot has been stopped since the liftoff; else the speed it had
        self.td_loss = metered if metered > 0.0 else 0.5 * self.p.m * self.foot_vx_td ** 2
        self.W_td = self.W
        self.E_servo = self.A - self.A_lo
        self.gamma_td_meas = s.gamma
        self.y_min = s.y
        super().on_touchdown(t, s)

    def plan_stance(self, t, s):
        self.tau_s = self.planned_tau_s

    def on_apex(self, t, s, before=None):
        super().on_apex(t, s, before)
        due = self.due_prediction
        if self.p.mode == MODE_XMP and due is not None and due.ok:
            self.apex_bias = self.apex_height - due.apex_height
        if self.p.mode == MODE_XMP and math.isfinite(self.E_lo_last):
            p = self.p
            # the apex energy in the terms of eq. (23): leg at L and angle gamma, the foot moving
            # with the body; residual leg oscillation raises neither height nor speed
            y = self.apex_height
            useful = 0.5 * (p.M + p.m) * self.apex_vx ** 2 + p.M * p.g * y + p.m * p.g * (y - p.L * math.cos(s.gamma))
            self.flight_loss = self.E_lo_last - useful

    def on_liftoff(self, t, s):
        p = self.p
        dt_s = t - self.t_td
        # eq. (21), plus (td_friction) the foot's horizontal kinetic energy that static friction
        # took at touchdown: a ground-interaction loss the integral of F_g y_ft_dot does not see
        self.E_gdis = abs(self.W - self.W_td) + (self.td_loss if p.td_friction else 0.0)
        self.E_impact_lo = self.E_impact
        self.E_dampgait = p.b * (self.L2 - self.L2_lo)
        self.L2_lo, self.A_lo = self.L2, self.A
        if p.mode == MODE_XMP and self.prediction is not None and self.prediction.ok and dt_s > 0:
            loss = self.E_gdis + self.E_dampgait
            if self.ident == IDENT_PAPER:
                k, b = identify_paper(p.M, p.L, dt_s, self.y_min, loss)
            else:
                k, b = identify_consistent(self.k_est, self.prediction.stance_time, self.prediction.l_dot_sq,
                                           dt_s, loss)
            # guard rails, not the paper's: k' within [0.1 k, 10 k] and b' within
            # [0, 100 max(b, 1)], so that one odd gait (a stance cut short by a contact dip, a
            # sensor glitch) cannot hand the planner a model it cannot solve
            self.k_est = min(max(k, 0.1 * p.k), 10.0 * p.k)
            self.b_est = min(max(b, 0.0), 100.0 * max(p.b, 1.0))
        super().on_liftoff(t, s)

    def plan_flight(self, t, s):
        """At liftoff (and at the start): choose gamma_td^j and tau_s^j for the coming gait."""
        p = self.p
        if self.setpoints is not None:
            self.h_des, self.vx_des = self.setpoints(self.hop, t)
        lo = BodyState(s.y, s.vx, s.vy)
        E_lo = liftoff_energy(s, p.M, p.m, p.L, p.k, p.g)
        first = self.hop == 0
        self.E_lo_last = math.nan if first else E_lo
        sweep = None if first else s.gamma - self.gamma_td_meas
        if p.mode == MODE_XMP and not first:
            # eq. (25)'s losses; with servo_loss, the flight servo's work (negative: it brakes
            # the swing) is lost to the gait too
            losses = self.E_gdis + self.E_dampgait - (self.E_servo if p.servo_loss else 0.0)
        elif self.prediction is not None and self.prediction.ok:
            losses = self.b_est * self.prediction.l_dot_sq   # what the nominal model predicts
        else:
            losses = None
        model = self.model()

        # x-MP: aim the liftoff energy at E_des plus what the last flight lost before its apex
        # (residual foot oscillation, the end of the contact below F_contact), so that the apex,
        # where (23) is defined, gets E_des (a departure from eq. 25, see PHYSICS notes in docs)
        offset = self.flight_loss if p.mode == MODE_XMP and p.apex_target else 0.0

        def plan(gamma):
            E_m = desired_energy(self.h_des, self.vx_des, gamma, p.M, p.m, p.L, p.g) + offset - E_lo
            if sweep is None or losses is None:
                # before the first gait: nominal losses and sweep from the model itself
                pre = predict_apex(lo, gamma, 0.0, model, compiled=self.compiled)
                if not pre.ok:
                    return None, 0.0
                loss0 = self.b_est * pre.l_dot_sq if losses is None else losses
                sw = pre.gamma_lo - gamma if sweep is None else sweep
                tau = stance_torque(E_m + loss0, sw, p.tau_max)
            else:
                tau = stance_torque(E_m + losses, sweep, p.tau_max)
            return predict_apex(lo, gamma, tau, model, compiled=self.compiled), tau

        # x-MP: the nominal model's apex prediction is biased against the two-mass plant (after
        # liftoff the body is not ballistic while the foot oscillates); aim off by the error the
        # last gait's prediction made (response feedback, like k' and b')
        h_aim = self.h_des - (self.apex_bias if p.mode == MODE_XMP and p.apex_correction else 0.0)
        self.plan_losses, self.plan_offset, self.h_aim = losses, offset, h_aim   # the terms, for tests and logs

        plans = {}   # gamma -> plan(gamma): the root is the angle of one of the predictions made

        def miss(gamma):
            if gamma not in plans:
                plans[gamma] = plan(gamma)
            pred, _ = plans[gamma]
            return math.inf if pred is None or not pred.ok else pred.apex_height - h_aim

        gamma = solve_touchdown_angle(miss, p.gamma_max, self.gamma_td if self.planned else 0.0,
                                      fallback=clamp(self.gamma_td, p.gamma_max))
        pred, tau = plans[gamma] if gamma in plans else plan(gamma)
        self.gamma_td = gamma
        self.planned_tau_s = tau
        self.due_prediction = self.prediction
        self.prediction = pred
        self.planned = True

    def start(self, t, s):
        """Plan the first flight from the initial (apex) state. A host that has not set the
        sensor inputs yet (all zero, as SSP engines start their connectors: leg length 0)
        gets the plan at the first sample with real signals instead."""
        if not s.l > 0.0:
            self.start_pending = True
            return
        self.start_pending = False
        if self.setpoints is not None:
            self.h_des, self.vx_des = self.setpoints(0, t)
        self.plan_flight(t, s)

    def integrate(self, t, s):
        if self.start_pending and s.l > 0.0 and self.phase == FLIGHT and self.hop == 0:
            self.start(t, s)
        self._integrate(t, s)


def _encode(v):
    from dataclasses import is_dataclass
    if is_dataclass(v):
        return {"__type__": type(v).__name__, "fields": {k: _encode(x) for k, x in vars(v).items()}}
    if isinstance(v, tuple):
        return {"__type__": "tuple", "items": [_encode(x) for x in v]}
    return v


def _decode(v):
    if isinstance(v, dict) and "__type__" in v:
        if v["__type__"] == "tuple":
            return tuple(_decode(x) for x in v["items"])
        cls = {"Sensors": Sensors, "Prediction": Prediction, "BodyState": BodyState}[v["__type__"]]
        return cls(**{k: _decode(x) for k, x in v["fields"].items()})
    return v


def make_controller(params: ControllerParams, ident: int | None = None, setpoints=None) -> GaitController:
    """The controller of `params.mode`: open loop, MP or x-MP."""
    if params.mode == MODE_FIXED:
        return GaitController(params)
    return HoppingController(params, ident, setpoints)
