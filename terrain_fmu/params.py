"""Validated, frozen parameters of the viscoplastic terrain (paper eqs. 4-8).

Units are SI. With the default exponent n = 1.5 the stiffness k_g is in N/m^1.5 (the paper
writes N/m); in general k_g is in N/m^n. c_a is the Hunt-Crossley damping factor of eq. (5);
physically it carries s/m so that b_g * y_dot is commensurate with k_g.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass, fields, replace

from fmu_common.checks import finite_number as _finite_number

YE_RULE_EXACT = 0
"""y_e from force continuity at maximum compression, valid for any n (docs/physics.md erratum)."""
YE_RULE_PAPER = 1
"""y_e from the paper's eq. (10): exact only for n = 2; the force jumps at y_max otherwise."""

MODEL_VISCOPLASTIC = 0
"""The paper's viscoplastic law (eqs. 4-10): Hunt-Crossley base, permanent deformation y_e and
hardening lambda per impact instance. The default."""
MODEL_HUNT_CROSSLEY = 1
"""Plain Hunt-Crossley, eq. (4): F = (k_g + b_g y_dot) y^n; no permanent deformation
(lambda_c = lambda_r = 1, y_e = 0 always). a, beta, ye_rule and fixed lambdas have no effect."""
MODEL_KELVIN_VOIGT = 2
"""Kelvin-Voigt: linear spring and damper F = k_g y + b_g y_dot with b_g = 1.5 c_a k_g, clamped
at zero; no permanent deformation. Needs n = 1: k_g is then in N/m (it is in N/m^n for every
model), and 1.5 c_a = b_g / k_g is the element's relaxation time in s (c_a carries s/m in
the other two models)."""
MODELS = {MODEL_VISCOPLASTIC: "viscoplastic", MODEL_HUNT_CROSSLEY: "Hunt-Crossley", MODEL_KELVIN_VOIGT: "Kelvin-Voigt"}


class TerrainParameterError(ValueError):
    """An invalid terrain parameter; the message names the parameter and its value."""


@dataclass(frozen=True)
class TerrainParams:
    """Material of one terrain region.

    k_g:       stiffness of the Hunt-Crossley spring, N/m^n, positive and finite (eq. 4).
    c_a:       damping factor, b_g = 1.5 c_a k_g (eq. 5), s/m, non-negative.
    n:         force exponent, positive (1.5 for Hertzian contact).
    a:         max lambda_r - 1 of eq. (8), non-negative; a = 0 is plain Hunt-Crossley.
    beta:      growth rate of lambda_r with the impact index, eq. (8), non-negative.
    ye_rule:   YE_RULE_EXACT (default) or YE_RULE_PAPER, how y_e^i is found at y_max.
    footprint: touchdowns closer than this (m) reuse a contact point, positive.
    lambda_c_fixed, lambda_r_fixed: if both set (>= 1, lambda_r >= lambda_c), every impact
               instance uses these instead of the recursion (7)-(8), as in the paper's Fig. 4.
    model:     the contact law: MODEL_VISCOPLASTIC (0, default), MODEL_HUNT_CROSSLEY (1) or
               MODEL_KELVIN_VOIGT (2, needs n = 1). The two viscoelastic models have no
               permanent deformation, so a > 0 or fixed lambdas are refused with them (they
               would be silently ignored); beta and ye_rule are then irrelevant.

    How the parameters map per model (F in N, y depth in m, y_dot in m/s, clamped at F >= 0):
      0: F = (lambda k_g + b_g y_dot) (y - y_e)^n      k_g in N/m^n, c_a in s/m
      1: F = (k_g + b_g y_dot) y^n                     k_g in N/m^n, c_a in s/m
      2: F = k_g y + b_g y_dot   (n = 1)               k_g in N/m,   c_a in s (1.5 c_a = b_g/k_g)
    with b_g = 1.5 c_a k_g (eq. 5) in all three.
    """

    k_g: float = 4e5
    c_a: float = 0.2
    n: float = 1.5
    a: float = 0.0
    beta: float = 1.0
    ye_rule: int = YE_RULE_EXACT
    footprint: float = 0.01
    lambda_c_fixed: float | None = None
    lambda_r_fixed: float | None = None
    model: int = MODEL_VISCOPLASTIC

    def __post_init__(self):
        _require(self, "k_g", lambda v: v > 0, "must be positive and finite")
        _require(self, "c_a", lambda v: v >= 0, "must be non-negative and finite")
        _require(self, "n", lambda v: v > 0, "must be positive and finite")
        _require(self, "a", lambda v: v >= 0, "must be non-negative and finite")
        _require(self, "beta", lambda v: v >= 0, "must be non-negative and finite")
        _require(self, "footprint", lambda v: v > 0, "must be positive and finite")
        if not isinstance(self.ye_rule, numbers.Integral) or isinstance(self.ye_rule, bool) \
                or type(self.ye_rule).__name__ == "bool_" or self.ye_rule not in (YE_RULE_EXACT, YE_RULE_PAPER):
            raise TerrainParameterError(
                "terrain parameter ye_rule = %r: must be 0 (exact) or 1 (paper eq. 10)" % (self.ye_rule,))
        if self.ye_rule == YE_RULE_PAPER and self.n < 1.0 and self.model == MODEL_VISCOPLASTIC:
            # the paper's square-root rule hands over to a restitution spring holding more
            # energy than the compression spring stored when n < 1: it would create energy
            raise TerrainParameterError(
                "terrain parameter n = %r with ye_rule = 1: the paper's eq. (10) creates energy at maximum "
                "compression for n < 1; use ye_rule = 0" % (self.n,))
        if not isinstance(self.model, numbers.Integral) or isinstance(self.model, bool) \
                or type(self.model).__name__ == "bool_" or self.model not in MODELS:
            raise TerrainParameterError(
                "terrain parameter model = %r: must be 0 (viscoplastic), 1 (Hunt-Crossley) or 2 (Kelvin-Voigt)"
                % (self.model,))
        if self.model != MODEL_VISCOPLASTIC:
            name = "model = %d (%s)" % (self.model, MODELS[self.model])
            if self.a != 0.0:
                raise TerrainParameterError(
                    "terrain parameter a = %r with %s: this model has no permanent deformation; "
                    "set a = 0 or model = 0" % (self.a, name))
            if self.lambda_c_fixed is not None or self.lambda_r_fixed is not None:
                raise TerrainParameterError(
                    "terrain parameters lambda_c_fixed = %r, lambda_r_fixed = %r with %s: this model has no "
                    "lambda; leave them unset (0 in the FMU) or use model = 0"
                    % (self.lambda_c_fixed, self.lambda_r_fixed, name))
        if self.model == MODEL_KELVIN_VOIGT and self.n != 1.0:
            raise TerrainParameterError(
                "terrain parameter n = %r with model = 2 (Kelvin-Voigt): its spring is linear, set n = 1 "
                "(k_g is then in N/m)" % (self.n,))
        fixed = (self.lambda_c_fixed, self.lambda_r_fixed)
        if (fixed[0] is None) != (fixed[1] is None):
            raise TerrainParameterError(
                "terrain parameters lambda_c_fixed = %r, lambda_r_fixed = %r: set both or neither" % fixed)
        if fixed[0] is not None:
            _require(self, "lambda_c_fixed", lambda v: v >= 1, "must be >= 1 and finite")
            _require(self, "lambda_r_fixed", lambda v: v >= self.lambda_c_fixed,
                     "must be >= lambda_c_fixed and finite")

    @property
    def b_g(self) -> float:
        """Damping coefficient of eq. (5), N s/m^(n+1)."""
        return 1.5 * self.c_a * self.k_g

    @property
    def linear_damping(self) -> bool:
        """True for Kelvin-Voigt: the damping force b_g y_dot is not multiplied by y^n."""
        return self.model == MODEL_KELVIN_VOIGT

    def replaced(self, **changes) -> TerrainParams:
        """A copy with some fields changed, validated again."""
        return replace(self, **changes)


MATERIAL_KEYS = ("k_g", "c_a", "n", "a", "beta")
"""The fields a terrain profile segment may override."""


def _require(params, name, predicate, rule):
    value = getattr(params, name)
    if not (_finite_number(value) and predicate(value)):
        raise TerrainParameterError("terrain parameter %s = %r: %s" % (name, value, rule))


def field_names() -> tuple[str, ...]:
    return tuple(f.name for f in fields(TerrainParams))
