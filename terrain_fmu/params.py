"""Validated, frozen parameters of the viscoplastic terrain (paper eqs. 4-8).

Units are SI. With the default exponent n = 1.5 the stiffness k_g is in N/m^1.5 (the paper
writes N/m); in general k_g is in N/m^n. c_a is the Hunt-Crossley damping factor of eq. (5);
physically it carries s/m so that b_g * y_dot is commensurate with k_g.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields, replace

from fmu_common.checks import finite_number as _finite_number

YE_RULE_EXACT = 0
"""y_e from force continuity at maximum compression, valid for any n (PHYSICS.md erratum)."""
YE_RULE_PAPER = 1
"""y_e from the paper's eq. (10): exact only for n = 2; the force jumps at y_max otherwise."""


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
        if self.ye_rule == YE_RULE_PAPER and self.n < 1.0:
            # the paper's square-root rule hands over to a restitution spring holding more
            # energy than the compression spring stored when n < 1: it would create energy
            raise TerrainParameterError(
                "terrain parameter n = %r with ye_rule = 1: the paper's eq. (10) creates energy at maximum "
                "compression for n < 1; use ye_rule = 0" % (self.n,))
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

    def replaced(self, **changes) -> "TerrainParams":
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
