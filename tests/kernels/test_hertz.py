"""Hertz stiffness (orchestrator.studies.hertz) against Hertz theory's other formulas, limit
cases, and the paper's example."""
import math

import pytest

from orchestrator.studies import hertz


def test_stiffness_agrees_with_the_contact_radius_form_of_hertz_theory():
    """Johnson (1985) eq. 4.22-4.23 give a = (3 F R / (4 E*))^(1/3) and delta = a^2 / R for a
    load F: the stiffness must turn that delta back into F."""
    E1, nu1, E2, nu2, R = 210e9, 0.3, 70e9, 0.33, 0.01
    Es = 1.0 / ((1 - nu1 ** 2) / E1 + (1 - nu2 ** 2) / E2)
    for F in (1.0, 100.0, 1e4):
        a = (3 * F * R / (4 * Es)) ** (1 / 3)
        delta = a * a / R
        assert hertz.hertz_k_g(E1, nu1, E2, nu2, R) * delta ** 1.5 == pytest.approx(F, rel=1e-12)


def test_limit_cases():
    # identical steel bodies: E* = E / (2 (1 - nu^2)); equal spheres: R / 2
    assert hertz.effective_modulus(210e9, 0.3, 210e9, 0.3) == pytest.approx(210e9 / (2 * 0.91))
    assert hertz.effective_radius(0.02, 0.02) == pytest.approx(0.01)
    # rigid flat ground: only the foot deforms
    assert hertz.effective_modulus(50e6, 0.5, math.inf, 0.25) == pytest.approx(50e6 / 0.75)
    assert hertz.effective_radius(0.02) == 0.02
    # k_g grows as sqrt(R)
    assert hertz.hertz_k_g(50e6, 0.5, 50e9, 0.25, 0.04) == pytest.approx(
        2 * hertz.hertz_k_g(50e6, 0.5, 50e9, 0.25, 0.01))


def test_the_papers_327000_needs_a_micrometre_foot_under_hertz():
    rows = hertz.paper_example()
    hz = [r for r in rows if r.formula.startswith("Hertz")]
    for r in hz:   # round trip: that radius does give the paper's number
        assert hertz.hertz_k_g(50e6, r.nu_foot, 50e9, 0.25, r.size) == pytest.approx(327_000, rel=1e-12)
        assert 1e-5 < r.size < 3e-5 and not r.plausible
    assert not any(r.plausible for r in rows if r.size_name == "sphere radius")
    punch = [r.size for r in rows if r.size_name == "punch radius"]
    # nu = 0.5; granite adds (1 - 0.25^2)/50e9 to the rubber's 0.75/50e6 of compliance: +0.125 %
    assert min(punch) == pytest.approx(327_000 / (2 * 50e6 / 0.75) * (1 + 0.9375e-3 / 0.75), rel=1e-9)
    assert "not reproducible" in hertz.paper_report()


@pytest.mark.parametrize("args,needle", [((50e6, 0.7, 50e9, 0.25), "nu_foot = 0.7"),
                                         ((-1.0, 0.5, 50e9, 0.25), "E_foot = -1.0"),
                                         ((50e6, 0.5, float("nan"), 0.25), "E_ground = nan")])
def test_bad_materials_are_named(args, needle):
    with pytest.raises(hertz.HertzInputError, match=needle):
        hertz.effective_modulus(*args)
