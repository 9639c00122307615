"""The viscoplastic force law (paper eqs. 4-10) and its viscoelastic relatives as pure functions.

One `Spring` covers the three contact models of TerrainParams.model: the Hunt-Crossley form
F = (stiffness + b_g y_dot) (y - y_ref)^n of eqs. (4) and (6) (viscoplastic, Hunt-Crossley), and
with `linear_damping` the Kelvin-Voigt form F = stiffness (y - y_ref)^n + b_g y_dot (n = 1).

Conventions (docs/physics.md, section 1): y is the penetration depth, positive downward
(y = -foot_y), y_dot its rate, positive when moving into the ground. The force acts upward on
the foot and is never negative: wherever the bracket of eq. (6) or its base is not positive the
force is zero (the ground never pulls).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .params import MODEL_VISCOPLASTIC, YE_RULE_EXACT, YE_RULE_PAPER, TerrainParams


@dataclass(frozen=True)
class Spring:
    """The spring active in one phase of one impact instance, eq. (6).

    F = (stiffness + b_g * y_dot) * (y - y_ref)^n, clamped at zero (Hunt-Crossley damping), or
    with linear_damping F = stiffness * (y - y_ref)^n + b_g * y_dot for y > y_ref, clamped at
    zero (Kelvin-Voigt; the force jumps to b_g y_dot where the contact starts).
    y_ref:     m, the depth the spring is unloaded at (y_e^{i-1} in compression, y_e^i in
               restitution).
    stiffness: lambda * k_g, N/m^n.
    b_g:       N s/m^(n+1), eq. (5); N s/m with linear_damping.
    n:         force exponent.
    """

    y_ref: float
    stiffness: float
    b_g: float
    n: float
    linear_damping: bool = False


def clamp_margin(y: float, y_dot: float, s: Spring) -> float:
    """A quantity with the sign of the unclamped force where y > y_ref: the bracket
    stiffness + b_g y_dot of eq. (6), or stiffness (y - y_ref)^n + b_g y_dot (Kelvin-Voigt)."""
    if s.linear_damping:
        return s.stiffness * max(y - s.y_ref, 0.0) ** s.n + s.b_g * y_dot
    return s.stiffness + s.b_g * y_dot


def force(y: float, y_dot: float, s: Spring) -> float:
    """Ground force on the foot, N, eq. (6), clamped so it never pulls."""
    d = y - s.y_ref
    if d <= 0.0:
        return 0.0
    if s.linear_damping:
        F = s.stiffness * d ** s.n + s.b_g * y_dot
        return F if F > 0.0 else 0.0
    bracket = s.stiffness + s.b_g * y_dot
    if bracket <= 0.0:
        return 0.0
    return bracket * d ** s.n


def partials(y: float, y_dot: float, s: Spring) -> tuple[float, float]:
    """(dF/dy in N/m, dF/dy_dot in N s/m) of eq. (6) with respect to depth and its rate.

    Zero where the force is clamped. The terrain FMU reports them with respect to foot_y and
    foot_vy, which are the negatives of y and y_dot.
    """
    d = y - s.y_ref
    if d <= 0.0:
        return 0.0, 0.0
    if s.linear_damping:
        if s.stiffness * d ** s.n + s.b_g * y_dot <= 0.0:
            return 0.0, 0.0
        return s.n * s.stiffness * d ** (s.n - 1.0), s.b_g
    bracket = s.stiffness + s.b_g * y_dot
    if bracket <= 0.0:
        return 0.0, 0.0
    return s.n * bracket * d ** (s.n - 1.0), s.b_g * d ** s.n


def stored_energy(y: float, s: Spring) -> float:
    """Elastic energy held in the active spring, J: stiffness (y - y_ref)^(n+1) / (n + 1)."""
    d = y - s.y_ref
    if d <= 0.0:
        return 0.0
    return s.stiffness * d ** (s.n + 1.0) / (s.n + 1.0)


def dissipation_rate(y: float, y_dot: float, s: Spring) -> float:
    """Power dissipated by the terrain's damping, W, never negative.

    Where the force is positive this is b_g y_dot^2 (y - y_ref)^n (b_g y_dot^2 with
    linear_damping). Where the force is clamped (a fast restitution outruns the material) the
    foot gets no force and the spring relaxes against its own damper: the elastic power
    -stiffness (y - y_ref)^n y_dot is lost. With this, power into the terrain
    F y_dot = d(stored_energy)/dt + dissipation_rate exactly, for every model.
    """
    d = y - s.y_ref
    if d <= 0.0:
        return 0.0
    dn = d ** s.n
    if s.linear_damping:
        if s.stiffness * dn + s.b_g * y_dot <= 0.0:
            return -s.stiffness * dn * y_dot
        return s.b_g * y_dot * y_dot
    if s.stiffness + s.b_g * y_dot <= 0.0:
        return -s.stiffness * dn * y_dot
    return s.b_g * y_dot * y_dot * dn


def lambda_r(i: int, a: float, beta: float) -> float:
    """Coefficient of permanent terrain deformation in restitution, eq. (8)."""
    return 1.0 + a * (1.0 - math.exp(-i * beta))


def instance_lambdas(i: int, lambda_r_prev: float, p: TerrainParams) -> tuple[float, float]:
    """(lambda_c^i, lambda_r^i) of impact instance i >= 1, eqs. (7)-(8).

    lambda_c^1 = 1 and lambda_c^i = lambda_r^{i-1}; fixed values override both when set. The
    viscoelastic models (Hunt-Crossley, Kelvin-Voigt) have lambda_c = lambda_r = 1, so that
    y_e^i = y_e^{i-1} = 0 under either y_e rule: no permanent deformation.
    """
    if p.model != MODEL_VISCOPLASTIC:
        return 1.0, 1.0
    if p.lambda_c_fixed is not None:
        return p.lambda_c_fixed, p.lambda_r_fixed
    lc = 1.0 if i <= 1 else lambda_r_prev
    return lc, max(lc, lambda_r(i, p.a, p.beta))


def y_e_exact(y_max: float, y_e_prev: float, lam_c: float, lam_r: float, n: float) -> float:
    """Permanent depth after instance i, m, from force continuity (9) for any n.

    y_e^i = y_max - (y_max - y_e^{i-1}) (lambda_c / lambda_r)^(1/n)  (erratum of eq. 10).
    """
    return y_max - (y_max - y_e_prev) * (lam_c / lam_r) ** (1.0 / n)


def y_e_paper(y_max: float, y_e_prev: float, lam_c: float, lam_r: float) -> float:
    """Permanent depth after instance i, m, as the paper's eq. (10) writes it (exact for n = 2)."""
    r = math.sqrt(lam_c / lam_r)
    return y_max * (1.0 - r) + y_e_prev * r


def y_e(rule: int, y_max: float, y_e_prev: float, lam_c: float, lam_r: float, n: float) -> float:
    """y_e^i by the chosen rule (YE_RULE_EXACT or YE_RULE_PAPER)."""
    if rule == YE_RULE_EXACT:
        return y_e_exact(y_max, y_e_prev, lam_c, lam_r, n)
    if rule == YE_RULE_PAPER:
        return y_e_paper(y_max, y_e_prev, lam_c, lam_r)
    raise ValueError("ye_rule = %r: must be 0 or 1" % (rule,))


def handover_ratio(rule: int, lam_c: float, lam_r: float, n: float) -> float:
    """r of y_e^i = y_max - (y_max - y_e^{i-1}) r, in [0, 1]: (lambda_c / lambda_r)^(1/n) by the
    exact rule, sqrt(lambda_c / lambda_r) by the paper's; 1 (no permanent depth) where
    lambda_c >= lambda_r, as reach_max_compression clamps y_e^i to y_e^{i-1}."""
    if rule == YE_RULE_EXACT:
        r = (lam_c / lam_r) ** (1.0 / n)
    elif rule == YE_RULE_PAPER:
        r = math.sqrt(lam_c / lam_r)
    else:
        raise ValueError("ye_rule = %r: must be 0 or 1" % (rule,))
    return min(r, 1.0)


def plastic_loss(compression: Spring, restitution: Spring, y_max: float) -> float:
    """Energy lost to permanent deformation at maximum compression, J.

    The compression spring holds stored_energy(y_max) and hands over to a stiffer restitution
    spring that holds less; the difference is lost. Under the exact y_e rule this equals
    F_peak (y_e^i - y_e^{i-1}) / (n + 1).
    """
    # never negative for the admitted rules (exact, or the paper's with n >= 1); clamp rounding
    return max(0.0, stored_energy(y_max, compression) - stored_energy(y_max, restitution))
