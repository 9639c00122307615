"""Equivalent contact stiffness from materials by Hertz theory, and the paper's example.

Hertz, sphere of radius R on a half-space (or two spheres, 1/R = 1/R1 + 1/R2), frictionless
and non-adhesive: F = (4/3) E* sqrt(R) delta^(3/2), so with the terrain's n = 1.5

    k_g = (4/3) E* sqrt(R)   [N/m^1.5],   1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2

(K. L. Johnson, Contact Mechanics, 1985, eq. 4.22 and 4.23; the same as Lankarani and
Nikravesh's K = 4/(3 (h1 + h2)) sqrt(R) with h = (1 - nu^2)/(pi E), times pi).

The paper (Section V) quotes, for a rubber foot with E = 50 MPa on granite with E = 50 GPa,
"an equivalent stiffness of k_g ~ 327,000 N/m", citing its ref. [15] for the formula; it gives no
foot radius, no Poisson ratios and no formula. `paper_example()` solves for the foot radius
the Hertz formula (and its common variants) would need: a few micrometres to a tenth of a
millimetre for every Poisson ratio of rubber, no robot foot. The number cannot be reproduced
from what the paper gives; the one physically sized reading we found is a linear flat-punch
stiffness k = 2 a E* (N/m, the unit the paper writes) with a punch radius a of 2.5 to 3.3 mm,
which the paper does not state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

PAPER_E_FOOT = 50e6
PAPER_E_GROUND = 50e9
PAPER_K_G = 327_000.0
"""The paper's Section V example: rubber foot, granite ground, the quoted k_g."""


class HertzInputError(ValueError):
    """A material input out of range; the message names it and its value."""


def _check(name, value, lo, hi=math.inf, lo_open=True):
    ok = isinstance(value, (int, float)) and math.isfinite(value) or value == math.inf and hi == math.inf
    if not ok or (value <= lo if lo_open else value < lo) or value > hi:
        raise HertzInputError("%s = %r: must be %s %g%s" % (name, value, ">" if lo_open else ">=", lo,
                                                          "" if hi == math.inf else " and <= %g" % hi))


def effective_modulus(E1: float, nu1: float, E2: float, nu2: float) -> float:
    """E* in Pa: 1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2 (Young's moduli E in Pa, Poisson
    ratios nu in [0, 0.5]); E2 = inf for a rigid counter-body."""
    _check("E_foot", E1, 0.0)
    _check("E_ground", E2, 0.0)
    _check("nu_foot", nu1, 0.0, 0.5, lo_open=False)
    _check("nu_ground", nu2, 0.0, 0.5, lo_open=False)
    return 1.0 / ((1.0 - nu1 ** 2) / E1 + ((1.0 - nu2 ** 2) / E2 if math.isfinite(E2) else 0.0))


def effective_radius(R1: float, R2: float = math.inf) -> float:
    """R in m: 1/R = 1/R1 + 1/R2; R2 = inf for a flat ground."""
    _check("radius", R1, 0.0)
    _check("radius_ground", R2, 0.0)
    return 1.0 / (1.0 / R1 + (1.0 / R2 if math.isfinite(R2) else 0.0))


def hertz_k_g(E1: float, nu1: float, E2: float, nu2: float, R1: float, R2: float = math.inf) -> float:
    """k_g in N/m^1.5 of F = k_g delta^1.5 for a sphere (radius R1, m) on a sphere or flat."""
    return 4.0 / 3.0 * effective_modulus(E1, nu1, E2, nu2) * math.sqrt(effective_radius(R1, R2))


def radius_for(k_g: float, E_star: float, factor: float = 4.0 / 3.0) -> float:
    """The sphere radius (m) for which factor * E* sqrt(R) = k_g."""
    return (k_g / (factor * E_star)) ** 2


@dataclass(frozen=True)
class Reading:
    """One way to read the paper's number: formula, Poisson ratio of the rubber, the size it
    needs (m) and whether that size is a plausible robot foot (1 mm to 10 cm)."""

    formula: str
    nu_foot: float
    size: float
    size_name: str

    @property
    def plausible(self) -> bool:
        return 1e-3 <= self.size <= 0.1


VARIANTS = (
    ("Hertz k = 4/3 E* sqrt(R)", 4.0 / 3.0, "sphere"),
    ("k = E* sqrt(R) (no 4/3)", 1.0, "sphere"),
    ("k = 4/(3 pi) E* sqrt(R) (h = (1-nu^2)/E with a stray pi)", 4.0 / (3.0 * math.pi), "sphere"),
    ("k = 4/3 pi E* sqrt(R) (h = (1-nu^2)/(pi E), pi not cancelled)", 4.0 * math.pi / 3.0, "sphere"),
    ("linear flat punch k = 2 a E* (N/m)", 2.0, "punch"),
)


def paper_example(nu_ground: float = 0.25, nus_foot=(0.0, 0.3, 0.45, 0.49, 0.5)) -> list:
    """For each formula variant and rubber Poisson ratio: the foot radius (or punch radius)
    that reproduces the paper's k_g = 327,000 from E = 50 MPa on E = 50 GPa."""
    out = []
    for formula, factor, kind in VARIANTS:
        for nu in nus_foot:
            Es = effective_modulus(PAPER_E_FOOT, nu, PAPER_E_GROUND, nu_ground)
            size = PAPER_K_G / (factor * Es) if kind == "punch" else radius_for(PAPER_K_G, Es, factor)
            out.append(Reading(formula, nu, size, "punch radius" if kind == "punch" else "sphere radius"))
    return out


def paper_report(nu_ground: float = 0.25) -> str:
    rows = paper_example(nu_ground)
    lines = ["The paper's example: rubber foot E = 50 MPa on granite E = 50 GPa (nu_ground = %g), "
             "quoted k_g ~ 327,000 N/m." % nu_ground,
             "Size each formula needs to give that number:",
             "  %-62s %7s %14s  %s" % ("formula", "nu_foot", "size", "plausible foot?")]
    for r in rows:
        lines.append("  %-62s %7.2f %11.3g m  %s" % (r.formula, r.nu_foot, r.size, "yes" if r.plausible else "no"))
    for R in (0.01, 0.02, 0.03):
        lines.append("Hertz with a %g cm rubber sphere (nu 0.5) on granite: k_g = %.3g N/m^1.5 (%.0fx the paper's)"
                     % (R * 100, hertz_k_g(PAPER_E_FOOT, 0.5, PAPER_E_GROUND, nu_ground, R),
                        hertz_k_g(PAPER_E_FOOT, 0.5, PAPER_E_GROUND, nu_ground, R) / PAPER_K_G))
    lines.append("Verdict: not reproducible from what the paper gives. Hertz theory needs a foot radius of "
                 "%.0f-%.0f micrometres; only a linear flat punch of radius %.1f-%.1f mm (k = 2 a E*, in N/m as the "
                 "paper writes) gives the number with a physical size, and the paper states neither."
                 % (min(r.size for r in rows if r.formula.startswith("Hertz")) * 1e6,
                    max(r.size for r in rows if r.formula.startswith("Hertz")) * 1e6,
                    min(r.size for r in rows if r.size_name == "punch radius") * 1e3,
                    max(r.size for r in rows if r.size_name == "punch radius") * 1e3))
    return "\n".join(lines)
