"""Advance the robot over one communication step (the robot FMU's do_step kernel).

Inside a step of length h the robot integrates eqs. (11)-(15) with classical RK4 substeps.
The ground force comes from the terrain at the start of the step, either held constant (zero-
order hold) or linearised through the terrain's interface Jacobian:
    F(y_ft, vy_ft) = max(0, F_g + dF_dy (y_ft - y_ft0) + dF_dvy (vy_ft - vy_ft0)),
which integrates the contact implicitly across the step. The hip torque likewise is held, or
follows the controller's law through its Jacobian (the flight PD is linear in gamma, gamma_dot):
    tau(gamma, gamma_dot) = sat(tau_0 + dtau_dgamma (gamma - gamma_0) + dtau_dgamma_dot (...)).
Static friction holds the foot while the force is at least F_stick (decided per substep); a hold
starting stops the foot horizontally and books its kinetic energy as E_impact.

Or the terrain hands over its force law for the step (GroundInput.law > 0): the spring of the
impact instance open at the start of the step, F = (K + B d_dot) d^n (Hunt-Crossley form) or
F = K d^n + B d_dot (Kelvin-Voigt), d = y_ref - y_ft the penetration below the spring's unloaded
level, clamped at zero; and the spring it hands over to at the next maximum compression (the
foot turning from moving down to moving up; in restitution, that of the instance a
recompression starts): stiffness K_r, unloaded level y_ref' = y_turn + (y_ref - y_turn) ratio,
where y_turn is the lowest foot height (force continuity, eq. 9; ratio = 1 and K_r = K: no
hand-over). The robot
then integrates the nonlinear force itself, locating each turn of the foot from moving down to
moving up below the spring's unloaded level between substeps: the first takes the hand-over
above, the 2nd to HANDOVERS-th those of GroundInput.law_later (each after a recompression, which
starts with the same spring), and their heights are reported in RobotState.turns for the
terrain to take as its maximum compressions (without law_later one hand-over a step: the master
keeps steps on plastic ground short enough for that); the terrain samples the foot at the end of
the step as always. With the foot clear of the ground the terrain hands the law of the
instance a touchdown would open (`armed`): the robot then integrates a touchdown inside its step.

Substeps are at most max_substep long, or max_substep_flight when the ground force is zero over
the whole step (F_g and both partials zero, no law: the foot is in the air, where the stiffest
motion is the foot on the leg spring, omega = sqrt(k / m)). With an armed law the step starts in
max_substep_flight substeps and, from the first that would end with the foot below the law's
unloaded level (it is undone), goes on in max_substep ones.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from . import ckernel
from . import dynamics as rd
from .dynamics import I
from .params import RobotParams

LAW_NONE, LAW_HUNT_CROSSLEY, LAW_KELVIN_VOIGT = 0, 1, 2
HANDOVERS = 6
"""Most maximum compressions a step applies the terrain's hand-overs at (GroundInput.law_later
holds the second and later ones; robot inputs law_stiffness_r2, law_ratio2, ...)."""
"""GroundInput.law: F_g and its partials only; the terrain's spring in Hunt-Crossley form; in
Kelvin-Voigt form."""


@dataclass(frozen=True)
class GroundInput:
    """Terrain outputs at the start of the step: F_g (N) and its partials with respect to the
    foot height (N/m) and vertical velocity (N s/m); zero partials mean zero-order hold.

    With law > 0, the terrain's force law for the step instead (module docstring): law_y_ref (m,
    the foot height at which the spring is unloaded), law_stiffness (N/m^n), law_b_g
    (N s/m^(n+1), N s/m in Kelvin-Voigt form), law_n, and the hand-over at the next maximum
    compression, law_stiffness_r (N/m^n) and law_ratio (in [0, 1])."""

    F_g: float
    dF_dy: float = 0.0
    dF_dvy: float = 0.0
    law: int = LAW_NONE
    law_y_ref: float = 0.0
    law_stiffness: float = 0.0
    law_b_g: float = 0.0
    law_n: float = 1.5
    law_stiffness_r: float = 0.0
    law_ratio: float = 1.0
    law_later: tuple = ()
    """(stiffness_r, ratio) of the 2nd, 3rd, ... maximum compressions of the step (each after a
    recompression); with none, the robot applies one hand-over a step."""

    def handovers(self) -> tuple:
        """The hand-overs of the step's maximum compressions, in order: (stiffness_r, ratio)."""
        return ((self.law_stiffness_r, self.law_ratio),) + tuple(self.law_later)

    @property
    def hands_over(self) -> bool:
        """The law changes at the next maximum compression (plastic ground: it leaves a
        permanent depth or a stiffer spring)."""
        return self.law != LAW_NONE and (self.law_ratio != 1.0 or self.law_stiffness_r != self.law_stiffness)


@dataclass(frozen=True)
class TorqueInput:
    """Controller outputs at the start of the step: the torque command tau (N m) and its
    partials with respect to the leg angle (N m/rad) and rate (N m s/rad); zero partials hold
    the command over the step."""

    tau: float
    dtau_dgamma: float = 0.0
    dtau_dgamma_dot: float = 0.0


@dataclass
class RobotState:
    """Everything the robot carries from step to step: plant state z (8 numbers in the order of
    dynamics.I; advance returns a list), the hold flag and the
    cumulative energies (J): leg damping, actuator work, touchdown loss, work of the ground;
    and the integral of l_dot^2 (m^2/s, the leg encoder's meter)."""

    z: list
    held: bool = False
    E_damp: float = 0.0
    E_act: float = 0.0
    E_impact: float = 0.0
    W_ground: float = 0.0
    fallen: str | None = None
    L2: float = 0.0
    F_end: float = 0.0
    """N, the ground force model at the end of the last step (what the foot force sensor
    reads); not part of the FMU state: the next step recomputes it."""
    turns: list = None
    """m, the foot heights at the maximum compressions of the last step with the terrain's law
    (turns from moving down to moving up below the unloaded level), in order; not part of the
    FMU state either."""
    leg: rd.Leg | None = None
    """rd.leg(z) at the end of the last step where advance computed it (for the outputs); not
    part of the FMU state."""
    spring: tuple | None = None
    """With the terrain's law: (y_ref, stiffness) of the spring active at the end of the last
    step (after its hand-overs); not part of the FMU state."""
    E_law_damping: float = 0.0
    """J, cumulative: the energy the terrain's law dissipates in its damping (law_dissipation)
    along the substeps integrated with it; it does not move in steps without the law."""

    def copy(self) -> RobotState:
        return RobotState(list(self.z), self.held, self.E_damp, self.E_act, self.E_impact,
                          self.W_ground, self.fallen, self.L2, self.F_end, E_law_damping=self.E_law_damping)


def _meters(s: RobotState) -> tuple:
    """The state's cumulative meters in the order _substeps carries them."""
    return s.E_impact, s.E_damp, s.E_act, s.W_ground, s.L2, s.E_law_damping


def _set_meters(s: RobotState, meters: tuple) -> None:
    s.E_impact, s.E_damp, s.E_act, s.W_ground, s.L2, s.E_law_damping = meters


def linear_force(yf: float, vyf: float, yf0: float, vyf0: float, g: GroundInput) -> float:
    """The ground force model over the step at foot height yf and velocity vyf, N, clamped at
    zero; (yf0, vyf0) is the foot state the terrain's outputs belong to."""
    F = g.F_g + g.dF_dy * (yf - yf0) + g.dF_dvy * (vyf - vyf0)
    return F if F > 0.0 else 0.0


def law_force(yf: float, vyf: float, y_ref: float, stiffness: float, g: GroundInput) -> float:
    """The terrain's force law at foot height yf (m) and vertical velocity vyf (m/s), N, for
    the spring unloaded at foot height y_ref with the given stiffness (g.law, g.law_b_g,
    g.law_n the rest); zero above y_ref and wherever the law would pull."""
    d = y_ref - yf
    if not d > 0.0:
        return 0.0
    if g.law == LAW_KELVIN_VOIGT:
        F = stiffness * d ** g.law_n - g.law_b_g * vyf
    else:
        bracket = stiffness - g.law_b_g * vyf
        F = bracket * d ** g.law_n if bracket > 0.0 else 0.0
    return F if F > 0.0 else 0.0


def law_dissipation(yf: float, vyf: float, y_ref: float, stiffness: float, g: GroundInput) -> float:
    """The power the terrain's law dissipates in its damping, W, never negative (the terrain's
    law.dissipation_rate in foot coordinates: depth y_ref - yf, rate -vyf): b_g vyf^2 d^n
    (Hunt-Crossley; b_g vyf^2 Kelvin-Voigt) where the force is positive; where the law is
    clamped (a restitution faster than the material) the elastic power stiffness d^n vyf the
    spring gives up against its own damper; zero above y_ref."""
    d = y_ref - yf
    if not d > 0.0:
        return 0.0
    dn = d ** g.law_n
    if g.law == LAW_KELVIN_VOIGT:
        if stiffness * dn - g.law_b_g * vyf <= 0.0:
            return stiffness * dn * vyf
        return g.law_b_g * vyf * vyf
    if stiffness - g.law_b_g * vyf <= 0.0:
        return stiffness * dn * vyf
    return g.law_b_g * vyf * vyf * dn


def turn_height(yf0: float, vyf0: float, yf1: float, vyf1: float, dt: float) -> float:
    """The lowest foot height in a substep of dt (s) from (yf0, vyf0 <= 0) to (yf1, vyf1 > 0),
    m: the foot's velocity taken as linear across the substep."""
    if not vyf0 < 0.0:
        return yf0
    s = -vyf0 * dt / (vyf1 - vyf0)
    return min(yf0 + 0.5 * vyf0 * s, yf0, yf1)


def handed_over(y_turn: float, y_ref: float, g: GroundInput) -> float:
    """The unloaded level of the restitution spring after maximum compression at foot height
    y_turn, m: y_turn + (y_ref - y_turn) ratio (eq. 9's y_e^i in foot heights)."""
    return y_turn + (y_ref - y_turn) * g.law_ratio


def ground_force(z, z0, g: GroundInput) -> float:
    """linear_force for state vectors z (now) and z0 (at the start of the step)."""
    return linear_force(z[I.YF], z[I.VYF], z0[I.YF], z0[I.VYF], g)


def linear_torque(gamma: float, gamma_dot: float, gamma0: float, gamma_dot0: float, t: TorqueInput,
                  tau_max: float) -> float:
    """The torque law over the step at leg angle gamma and rate gamma_dot, N m, saturated at
    +-tau_max; (gamma0, gamma_dot0) is the leg state the controller's outputs belong to."""
    tau = t.tau + t.dtau_dgamma * (gamma - gamma0) + t.dtau_dgamma_dot * (gamma_dot - gamma_dot0)
    return min(max(tau, -tau_max), tau_max)


def _rates(z, torque, leg0, yf0, vyf0, ground, held, p, spring=None):
    """dz/dt of eqs. (11)-(15) on plain floats, plus the rates of the meters: leg damping
    b l_dot^2, actuator tau gamma_dot, ground work F vy_ft, l_dot^2, the law's damping
    (law_dissipation; zero without the law). `torque` is a number (held) or a TorqueInput
    linearised about leg0 = (gamma0, gamma_dot0); `spring` (y_ref, stiffness) with the
    terrain's law, else the force is linearised about (yf0, vyf0)."""
    x, y, vx, vy, xf, yf, vxf, vyf = z
    dx, dy, dvx, dvy = xf - x, yf - y, vxf - vx, vyf - vy
    l2 = dx * dx + dy * dy
    l = math.sqrt(l2)
    s, c = dx / l, -dy / l
    l_dot = (dx * dvx + dy * dvy) / l
    gamma_dot = (-dy * dvx + dx * dvy) / l2
    tau = torque if leg0 is None else linear_torque(math.atan2(dx, -dy), gamma_dot, leg0[0], leg0[1], torque,
                                                    p.tau_max)
    F_s = p.k * (p.L - l) - p.b * l_dot
    t_l = tau / l
    fx = F_s * s + t_l * c          # leg force on the foot, horizontal
    fy = -F_s * c + t_l * s
    F = linear_force(yf, vyf, yf0, vyf0, ground) if spring is None else law_force(yf, vyf, *spring, ground)
    if held:
        dxf, axf = 0.0, 0.0
    else:
        dxf, axf = vxf, fx / p.m
    rates = (vx, vy, -fx / p.M, -fy / p.M - p.g, dxf, vyf, axf, (fy + F) / p.m - p.g)
    D = 0.0 if spring is None else law_dissipation(yf, vyf, *spring, ground)
    return rates, p.b * l_dot * l_dot, tau * gamma_dot, F * vyf, l_dot * l_dot, D


def _axpy(z, a, k):
    return [zi + a * ki for zi, ki in zip(z, k)]


def airborne(ground: GroundInput) -> bool:
    """The ground force is zero over the whole step (no contact at its start, no law)."""
    return ground.F_g <= 0.0 and ground.dF_dy == 0.0 and ground.dF_dvy == 0.0 and ground.law == LAW_NONE


def armed(z, ground: GroundInput) -> bool:
    """The terrain's law is that of a touchdown still to come: no force now, the foot at or
    above the law's unloaded level (the terrain hands the law of the instance a touchdown here
    would open while the foot is clear of the ground)."""
    return ground.law != LAW_NONE and ground.F_g <= 0.0 and z[I.YF] >= ground.law_y_ref


def _flight_first(z, ground, h, max_substep, max_substep_flight):
    """With an armed law: the number of airborne substeps to try before the foot may reach the
    ground (0: none, the whole step in contact-sized substeps)."""
    if max_substep_flight is None or not max_substep_flight > max_substep or not armed(z, ground):
        return 0
    return max(1, int(math.ceil(h / max_substep_flight - 1e-9)))


def _step_setup(s, torque, ground, h, p, max_substep, max_substep_flight):
    """What both steppers start from: the state as plain floats (numpy scalars would slow every
    operation), the torque held (saturated) or the law linearised about the leg state now, and
    the number of equal RK4 substeps (max_substep_flight while airborne, if larger)."""
    z = [float(v) for v in s.z]
    if isinstance(torque, TorqueInput) and (torque.dtau_dgamma != 0.0 or torque.dtau_dgamma_dot != 0.0):
        lg = rd.leg(z)
        law, leg0 = torque, (lg.gamma, lg.gamma_dot)
    else:
        law, leg0 = float(rd.saturate(torque.tau if isinstance(torque, TorqueInput) else torque, p)), None
    if max_substep_flight is not None and max_substep_flight > max_substep and airborne(ground):
        max_substep = max_substep_flight
    return z, law, leg0, max(1, int(math.ceil(h / max_substep - 1e-9)))


def advance(state: RobotState, torque, ground: GroundInput, h: float,
            p: RobotParams, max_substep: float = 2e-5, max_substep_flight: float | None = None,
            compiled: bool = True) -> RobotState:
    """Return the state after one communication step of h seconds.

    torque: a command in N m held over the step, or a TorqueInput (the law linearised about the
    leg state at the start of the step); either is saturated to +-tau_max. The step is divided
    into ceil(h / max_substep) equal RK4 substeps (max_substep_flight, if given and larger,
    while airborne; with an armed law, airborne ones until the foot would reach the ground,
    then the rest of the step in max_substep ones). A fall is judged at the end of the step and
    sets `fallen`.

    The substeps run in `_substeps`, the RK4 of `_rates` written out on local floats (the same
    operations in the same order, so the same numbers: tested against `advance_generic`), or
    with `compiled` in the kernel ckernel has loaded, if any (the same numbers again).
    """
    s = state.copy()
    if s.fallen:
        return s
    z, law, leg0, n_sub = _step_setup(s, torque, ground, h, p, max_substep, max_substep_flight)
    yf0, vyf0 = z[5], z[7]
    held, meters, rest = s.held, _meters(s), h
    n_flight = _flight_first(z, ground, h, max_substep, max_substep_flight)
    if n_flight:   # airborne substeps until the foot would reach the ground, the rest in contact-sized ones
        z, held, meters, spring, done = _substeps(z, held, meters, law, leg0, ground, h / n_flight, n_flight, p,
                                                  stop_below=ground.law_y_ref, compiled=compiled)
        rest = h - done * (h / n_flight)
        n_sub = max(1, int(math.ceil(rest / max_substep - 1e-9))) if done < n_flight else 0
    s.turns = []
    if n_sub:
        z, held, meters, spring, _ = _substeps(z, held, meters, law, leg0, ground, rest / n_sub, n_sub, p,
                                               turns=s.turns, compiled=compiled)
    _set_meters(s, meters)
    s.leg = rd.leg(z) if all(map(math.isfinite, z)) and z[1] >= p.y_fall else None
    s.fallen = rd.fall_reason(z, p, lg=s.leg)
    s.z, s.held, s.spring = z, held, spring     # a list of floats: no numpy in the per-step path
    s.F_end = linear_force(z[5], z[7], yf0, vyf0, ground) if spring is None else \
        law_force(z[5], z[7], spring[0], spring[1], ground)
    return s


def time_to_force(state: RobotState, torque, ground: GroundInput, F: float, horizon: float, p: RobotParams,
                  max_substep: float = 2e-5, max_substep_flight: float | None = None,
                  compiled: bool = True, apex: list | None = None) -> float | None:
    """How long (s) from `state`, with the step's inputs held (the torque law, the law the
    terrain armed), until the armed law's force on the foot first reaches F newtons: the time a
    step may last before the touchdown it integrates is strong enough to be seen (the
    controller's contact threshold); `horizon` if not within it; None when no law is armed (the
    foot on the ground, or no law handed over) or the robot has fallen.

    With `apex` (a list) and the body rising, the same airborne substeps look for the body's
    apex (its vy falling to zero, placed linearly between the two substeps around it): its time
    is appended, or `horizon` if it lies beyond; nothing when the foot reaches the law's level
    before it (the touchdown comes first) or nothing is predicted.

    The look-ahead is the step's own integration: airborne substeps (max_substep_flight, if
    larger) until the one that would end with the foot below the law's unloaded level (undone),
    then contact substeps (max_substep) one at a time, the force checked after each and its
    crossing of F placed linearly between the two substeps around it (a force rising as d^n,
    n >= 1, crosses no earlier than that), or at the start of the substep the foot reaches the
    ground in (a force that may jump there)."""
    if state.fallen or not armed(state.z, ground) or not (F > 0.0 and horizon > 0.0):
        return None
    z, law, leg0, _ = _step_setup(state, torque, ground, horizon, p, max_substep, max_substep_flight)
    held, meters = state.held, _meters(state)
    dt = max_substep_flight if max_substep_flight is not None and max_substep_flight > max_substep else max_substep
    n = max(1, int(math.ceil(horizon / dt - 1e-9)))
    dt = horizon / n
    marks = [] if apex is not None and z[I.VY] > 0.0 else None
    z, held, meters, spring, done = _substeps(z, held, meters, law, leg0, ground, dt, n, p,
                                              stop_below=ground.law_y_ref, compiled=compiled, apex=marks)
    t = done * dt
    if marks:
        i, vy_before, vy_after = marks[0]
        apex.append(min((i + vy_before / (vy_before - vy_after)) * dt, horizon))
    elif marks is not None and done == n:
        apex.append(horizon)    # still rising at the horizon
    if done == n:
        return horizon          # the foot stays above the unloaded level over the whole horizon
    y_ref, stiffness = ground.law_y_ref, ground.law_stiffness
    F_before = law_force(z[I.YF], z[I.VYF], y_ref, stiffness, ground)
    while t < horizon:
        dt = min(max_substep, horizon - t)
        z, held, meters, spring, _ = _substeps(z, held, meters, law, leg0, ground, dt, 1, p, compiled=compiled)
        y_ref, stiffness = spring
        F_now = law_force(z[I.YF], z[I.VYF], y_ref, stiffness, ground)
        if F_now >= F:
            if not F_before > 0.0:
                return t     # the foot reaches the ground in this substep: a force that jumps there (a
                             # damper, Kelvin-Voigt) may pass F at once; the substep's start is never late
            return min(t + dt * (F - F_before) / (F_now - F_before), horizon)
        if not all(map(math.isfinite, z)):
            return None
        t, F_before = t + dt, F_now
    return horizon


def ground_after(state: RobotState, ground: GroundInput) -> GroundInput:
    """The terrain's law as it stands at the end of a step the robot took with `ground`: the
    spring active then (handed over at the step's maximum compressions, state.turns) and the
    hand-overs the law still carries for the maximum compressions to come (none left: the spring
    kept)."""
    spring = state.spring if state.spring is not None else (ground.law_y_ref, ground.law_stiffness)
    return _law_left(ground, spring, len(state.turns or ()), state.F_end)


def _law_left(ground: GroundInput, spring: tuple, used: int, F_g: float) -> GroundInput:
    """`ground`'s law with the spring (y_ref, stiffness) active now and the hand-overs left
    after the first `used` (none left: the spring kept), the force now F_g."""
    table = ground.handovers()[used:]
    first = table[0] if table else (spring[1], 1.0)
    return GroundInput(F_g, 0.0, 0.0, ground.law, spring[0], spring[1], ground.law_b_g, ground.law_n,
                       first[0], first[1], tuple(table[1:]))


def time_to_release(state: RobotState, torque, ground: GroundInput, F: float, horizon: float, p: RobotParams,
                    max_substep: float = 2e-5, compiled: bool = True) -> float | None:
    """In a contact with the terrain's law (`ground` as it stands now: ground_after), how long
    (s) until the force falls below F newtons with the foot rising (the controller's liftoff),
    the inputs held (the stance torque); `horizon` if not within it; None when the foot is not
    in such a contact (no law, the force at or below F) or the robot has fallen.

    The look-ahead is the step's own integration in contact substeps (max_substep), the force
    checked after each; its crossing is placed linearly between the two substeps around it."""
    if state.fallen or ground.law == LAW_NONE or not (F > 0.0 and horizon > 0.0):
        return None
    z = [float(v) for v in state.z]
    if not law_force(z[I.YF], z[I.VYF], ground.law_y_ref, ground.law_stiffness, ground) > F:
        return None
    _, law, leg0, _ = _step_setup(state, torque, ground, horizon, p, max_substep, None)
    held, meters = state.held, _meters(state)
    n = max(1, int(math.ceil(horizon / max_substep - 1e-9)))
    dt = horizon / n
    turns = []
    z, held, meters, spring, done = _substeps(z, held, meters, law, leg0, ground, dt, n, p, turns=turns,
                                              compiled=compiled, stop_force=F)
    if done == n:
        return horizon
    F_before = law_force(z[I.YF], z[I.VYF], spring[0], spring[1], ground)
    last = _law_left(ground, spring, len(turns), ground.F_g)
    z, _, _, spring, _ = _substeps(z, held, meters, law, leg0, last, dt, 1, p, compiled=compiled)
    F_after = law_force(z[I.YF], z[I.VYF], spring[0], spring[1], ground)
    frac = (F_before - F) / (F_before - F_after) if F_before > F_after else 1.0
    return min(done * dt + dt * min(max(frac, 0.0), 1.0), horizon)


def _substeps(z, held, meters, law, leg0, ground, dt, n_sub, p, stop_below=None, turns=None, compiled=True,
              stop_force=None, apex=None):
    """n_sub RK4 substeps of dt from z: (state, held, meters, spring, done), the meters
    (E_impact, E_damp, E_act, W_ground, L2, E_law_damping) cumulative, each substep added to them as in
    advance_generic; spring is None, or with the terrain's law the (y_ref, stiffness) active at
    the end. With `stop_below` (m), the substeps stop before the first one that ends with the
    foot below that height (it is undone): `done` substeps were taken (n_sub if none did); with
    `stop_force` (N, the terrain's law), before the first that ends with the foot rising and the
    law's force below it (after that substep's hand-over, undone with it), likewise.
    With `apex` (a list), the first substep kept that ends with the body's vy at or below 0
    from above is appended to it as (its index, vy before, vy after): the body's apex.
    With the law, each maximum compression (the foot turning from moving down to moving up
    below the unloaded level) takes the next of ground.handovers() and its height is appended
    to `turns` (a list, if given; the hand-overs run out after the last: the spring is kept).
    With `compiled` and the compiled kernel loaded (ckernel), it runs these substeps, with the
    same result."""
    if compiled and ckernel._fn is not None:
        done = ckernel.substeps(z, held, meters, law, leg0, ground, dt, n_sub, p, stop_below, turns, stop_force,
                                apex)
        if done is not None:
            return done
    M, m, L, k, b, g, tau_max, F_stick = p.M, p.m, p.L, p.k, p.b, p.g, p.tau_max, p.F_stick
    F0, dF_dy, dF_dvy = ground.F_g, ground.dF_dy, ground.dF_dvy
    yf0, vyf0 = z[5], z[7]
    kind = ground.law
    y_ref, K, B, n_law = ground.law_y_ref, ground.law_stiffness, ground.law_b_g, ground.law_n
    table = ground.handovers() if kind != 0 else ()
    n_turns = 0 if turns is None else len(turns)
    linear = leg0 is not None
    if linear:
        tau0, dtau_dgamma, dtau_dgamma_dot = law.tau, law.dtau_dgamma, law.dtau_dgamma_dot
        gamma0, gamma_dot0 = leg0
    else:
        tau_held = law
    sqrt, atan2 = math.sqrt, math.atan2

    def rates(x, y, vx, vy, xf, yf, vxf, vyf):
        # _rates on locals: the same expressions, in the same order
        dx, dy, dvx, dvy = xf - x, yf - y, vxf - vx, vyf - vy
        l2 = dx * dx + dy * dy
        l = sqrt(l2)
        s, c = dx / l, -dy / l
        l_dot = (dx * dvx + dy * dvy) / l
        gamma_dot = (-dy * dvx + dx * dvy) / l2
        if linear:
            tau = tau0 + dtau_dgamma * (atan2(dx, -dy) - gamma0) + dtau_dgamma_dot * (gamma_dot - gamma_dot0)
            if tau < -tau_max:       # min(max(tau, -tau_max), tau_max)
                tau = -tau_max
            elif tau > tau_max:
                tau = tau_max
        else:
            tau = tau_held
        F_s = k * (L - l) - b * l_dot
        t_l = tau / l
        fx = F_s * s + t_l * c
        fy = -F_s * c + t_l * s
        D = 0.0
        if kind == 0:
            F = F0 + dF_dy * (yf - yf0) + dF_dvy * (vyf - vyf0)
        elif yf < y_ref:    # law_force and law_dissipation, written out on one d^n
            dn = (y_ref - yf) ** n_law
            if kind == 2:
                F = K * dn - B * vyf
                D = K * dn * vyf if F <= 0.0 else B * vyf * vyf
            else:
                bracket = K - B * vyf
                F = bracket * dn if bracket > 0.0 else 0.0
                D = K * dn * vyf if bracket <= 0.0 else B * vyf * vyf * dn
        else:
            F = 0.0
        if not F > 0.0:
            F = 0.0
        if held:
            dxf, axf = 0.0, 0.0
        else:
            dxf, axf = vxf, fx / m
        return (vx, vy, -fx / M, -fy / M - g, dxf, vyf, axf, (fy + F) / m - g,
                b * l_dot * l_dot, tau * gamma_dot, F * vyf, l_dot * l_dot, D)

    E_impact, E_damp, E_act, W_ground, L2, E_law = meters
    x, y, vx, vy, xf, yf, vxf, vyf = z
    h2 = 0.5 * dt
    w = dt / 6.0
    stop = stop_below is not None or stop_force is not None
    mark = apex is not None
    done = n_sub
    for i in range(n_sub):
        if stop:
            before = (x, y, vx, vy, xf, yf, vxf, vyf, held, E_impact, E_damp, E_act, W_ground, L2, E_law, y_ref, K,
                      n_turns)
        if kind == 0:
            F = F0 + dF_dy * (yf - yf0) + dF_dvy * (vyf - vyf0)     # rd.update_hold with linear_force
        else:
            F = law_force(yf, vyf, y_ref, K, ground)
        if not F > 0.0:
            F = 0.0
        if not held and F >= F_stick:
            E_impact += 0.5 * m * vxf ** 2
            vxf = 0.0
            held = True
        else:
            held = held and F >= F_stick
        yf_s, vyf_s, vy_s = yf, vyf, vy
        a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12 = rates(x, y, vx, vy, xf, yf, vxf, vyf)
        b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11, b12 = rates(
            x + h2 * a0, y + h2 * a1, vx + h2 * a2, vy + h2 * a3, xf + h2 * a4, yf + h2 * a5, vxf + h2 * a6,
            vyf + h2 * a7)
        c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12 = rates(
            x + h2 * b0, y + h2 * b1, vx + h2 * b2, vy + h2 * b3, xf + h2 * b4, yf + h2 * b5, vxf + h2 * b6,
            vyf + h2 * b7)
        d0, d1, d2, d3, d4, d5, d6, d7, d8, d9, d10, d11, d12 = rates(
            x + dt * c0, y + dt * c1, vx + dt * c2, vy + dt * c3, xf + dt * c4, yf + dt * c5, vxf + dt * c6,
            vyf + dt * c7)
        x += w * (a0 + 2.0 * (b0 + c0) + d0)
        y += w * (a1 + 2.0 * (b1 + c1) + d1)
        vx += w * (a2 + 2.0 * (b2 + c2) + d2)
        vy += w * (a3 + 2.0 * (b3 + c3) + d3)
        xf += w * (a4 + 2.0 * (b4 + c4) + d4)
        yf += w * (a5 + 2.0 * (b5 + c5) + d5)
        vxf += w * (a6 + 2.0 * (b6 + c6) + d6)
        vyf += w * (a7 + 2.0 * (b7 + c7) + d7)
        E_damp += w * (a8 + 2.0 * (b8 + c8) + d8)
        E_act += w * (a9 + 2.0 * (b9 + c9) + d9)
        W_ground += w * (a10 + 2.0 * (b10 + c10) + d10)
        L2 += w * (a11 + 2.0 * (b11 + c11) + d11)
        E_law += w * (a12 + 2.0 * (b12 + c12) + d12)
        if table and vyf > 0.0 >= vyf_s and yf_s < y_ref:   # maximum compression in this substep: the hand-over
            y_turn = turn_height(yf_s, vyf_s, yf, vyf, dt)
            if n_turns < len(table):
                K_r, ratio = table[n_turns]
                if ratio != 1.0 or K_r != K:
                    y_ref, K = y_turn + (y_ref - y_turn) * ratio, K_r     # handed_over
            n_turns += 1
            if turns is not None:
                turns.append(y_turn)
        if mark and vy <= 0.0 < vy_s and not apex:   # the body's apex in this substep
            apex.append((i, vy_s, vy))
        if stop and ((yf < stop_below) if stop_force is None else
                     (vyf > 0.0 and law_force(yf, vyf, y_ref, K, ground) < stop_force)):
            # the foot reaches the ground in this substep (no turn can precede that: the foot was
            # above stop_below), or the force, after the substep's hand-over, falls below
            # stop_force: undo it, its hand-over too
            (x, y, vx, vy, xf, yf, vxf, vyf, held, E_impact, E_damp, E_act, W_ground, L2, E_law, y_ref, K,
             n_turns) = before
            if turns is not None:
                del turns[n_turns:]
            if mark and apex and apex[-1][0] == i:
                apex.pop()
            done = i
            break
    spring = None if kind == 0 else (y_ref, K)
    return [x, y, vx, vy, xf, yf, vxf, vyf], held, (E_impact, E_damp, E_act, W_ground, L2, E_law), spring, done


def advance_generic(state: RobotState, torque, ground: GroundInput, h: float,
            p: RobotParams, max_substep: float = 2e-5, max_substep_flight: float | None = None) -> RobotState:
    """advance as first written: the readable definition `advance` is tested against.

    torque: a command in N m held over the step, or a TorqueInput (the law linearised about the
    leg state at the start of the step); either is saturated to +-tau_max. The step is divided
    into ceil(h / max_substep) equal RK4 substeps (max_substep_flight, if given and larger,
    while airborne; with an armed law, airborne ones until the foot would reach the ground,
    then the rest of the step in max_substep ones). A fall is judged at the end of the step and
    sets `fallen`.
    """
    s = state.copy()
    if s.fallen:
        return s
    z, law, leg0, n_sub = _step_setup(s, torque, ground, h, p, max_substep, max_substep_flight)
    yf0, vyf0 = z[I.YF], z[I.VYF]
    held = s.held
    spring = None if ground.law == LAW_NONE else (ground.law_y_ref, ground.law_stiffness)
    table = ground.handovers() if spring is not None else ()
    s.turns = []

    def force(z):
        if spring is None:
            return linear_force(z[I.YF], z[I.VYF], yf0, vyf0, ground)
        return law_force(z[I.YF], z[I.VYF], spring[0], spring[1], ground)

    def run(z, held, dt, n, stop_below=None):
        """n RK4 substeps of dt; with stop_below, undo the first that ends with the foot below it."""
        nonlocal spring
        for i in range(n):
            meters = _meters(s)
            z_before, held_before = z, held
            z, held, lost = rd.update_hold(z, held, force(z), p)
            s.E_impact += lost
            k1, d1, a1, w1, q1, e1 = _rates(z, law, leg0, yf0, vyf0, ground, held, p, spring)
            k2, d2, a2, w2, q2, e2 = _rates(_axpy(z, 0.5 * dt, k1), law, leg0, yf0, vyf0, ground, held, p, spring)
            k3, d3, a3, w3, q3, e3 = _rates(_axpy(z, 0.5 * dt, k2), law, leg0, yf0, vyf0, ground, held, p, spring)
            k4, d4, a4, w4, q4, e4 = _rates(_axpy(z, dt, k3), law, leg0, yf0, vyf0, ground, held, p, spring)
            w = dt / 6.0
            z_start, z = z, [zi + w * (a + 2.0 * (b + c) + d) for zi, a, b, c, d in zip(z, k1, k2, k3, k4)]
            s.E_damp += w * (d1 + 2.0 * (d2 + d3) + d4)
            s.E_act += w * (a1 + 2.0 * (a2 + a3) + a4)
            s.W_ground += w * (w1 + 2.0 * (w2 + w3) + w4)
            s.L2 += w * (q1 + 2.0 * (q2 + q3) + q4)
            s.E_law_damping += w * (e1 + 2.0 * (e2 + e3) + e4)
            if stop_below is not None and z[I.YF] < stop_below:   # the foot reaches the ground: undo
                _set_meters(s, meters)
                return z_before, held_before, i
            if table and z[I.VYF] > 0.0 >= z_start[I.VYF] and z_start[I.YF] < spring[0]:
                # maximum compression in this substep: the next hand-over, while there is one
                y_turn = turn_height(z_start[I.YF], z_start[I.VYF], z[I.YF], z[I.VYF], dt)
                if len(s.turns) < len(table):
                    stiffness_r, ratio = table[len(s.turns)]
                    if ratio != 1.0 or stiffness_r != spring[1]:
                        spring = (y_turn + (spring[0] - y_turn) * ratio, stiffness_r)
                s.turns.append(y_turn)
        return z, held, n

    rest, n_flight = h, _flight_first(z, ground, h, max_substep, max_substep_flight)
    if n_flight:   # airborne substeps until the foot would reach the ground, the rest in contact-sized ones
        z, held, done = run(z, held, h / n_flight, n_flight, stop_below=ground.law_y_ref)
        rest = h - done * (h / n_flight)
        n_sub = max(1, int(math.ceil(rest / max_substep - 1e-9))) if done < n_flight else 0
    if n_sub:
        z, held, _ = run(z, held, rest / n_sub, n_sub)
    s.fallen = rd.fall_reason(z, p)
    s.z, s.held = z, held     # a list of floats: no numpy in the per-step path
    s.F_end = force(z)
    return s
