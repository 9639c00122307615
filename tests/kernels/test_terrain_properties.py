"""Property-based tests of the viscoplastic terrain kernel (docs/physics.md, section 2, eqs. 4-10).

Every test asserts a physical property derived here by hand (sign of a force, continuity,
an energy balance, a closed-form ratio, a finite-difference derivative), never a number read
back from the code path under test. Parameter space, as in the brief:
k_g in [1e3, 1e8] (log-uniform), c_a in [0, 1], n in [1, 2.5], a in [0, 4], beta in [0, 3],
both ye_rule values where the rule matters.

Run: cd /work/main && PYTHONPATH=. python -m pytest tests/test_terrain_properties.py -q
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from hypothesis import HealthCheck, assume, given, note, settings
from hypothesis import strategies as st

from terrain_fmu import law
from terrain_fmu.contact import (
    COMPRESSION,
    RESTITUTION,
    ContactMemory,
    ContactPoint,
    Terrain,
    reach_max_compression,
    start_instance,
)
from terrain_fmu.params import YE_RULE_EXACT, YE_RULE_PAPER, TerrainParams

# --- hypothesis profiles ------------------------------------------------------------------
# database=None: no example database is kept (failures are not replayed from disk, runs are
# independent); hypothesis still writes its gitignored .hypothesis/ cache.
FAST = settings(max_examples=200, deadline=None, database=None)
SLOW = settings(max_examples=30, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

# --- strategies ---------------------------------------------------------------------------
K_G = st.floats(3.0, 8.0).map(lambda e: 10.0 ** e)          # N/m^n, log-uniform in [1e3, 1e8]
C_A = st.floats(0.0, 1.0, allow_subnormal=False)       # a subnormal c_a is no material
N_EXP = st.floats(1.0, 2.5)
A_MAX = st.floats(0.0, 4.0)
BETA = st.floats(0.0, 3.0)
RULE = st.sampled_from([YE_RULE_EXACT, YE_RULE_PAPER])


@st.composite
def terrain_params(draw, rule=RULE):
    return TerrainParams(k_g=draw(K_G), c_a=draw(C_A), n=draw(N_EXP), a=draw(A_MAX),
                         beta=draw(BETA), ye_rule=draw(rule))


@st.composite
def springs(draw):
    """A spring of eq. (6): lambda in [1, 5] (the recursion never exceeds 1 + a <= 5)."""
    k_g, c_a, n = draw(K_G), draw(C_A), draw(N_EXP)
    lam = draw(st.floats(1.0, 5.0))
    y_ref = draw(st.floats(0.0, 0.05))
    return law.Spring(y_ref, lam * k_g, 1.5 * c_a * k_g, n)


def recursion_lambda_r(i_last: int, p: TerrainParams) -> float:
    """lambda_r^{i_last} by walking the recursion (7)-(8) from i = 1 (1.0 for i_last = 0)."""
    lr = 1.0
    for i in range(1, i_last + 1):
        _, lr = law.instance_lambdas(i, lr, p)
    return lr


@st.composite
def compressions(draw, rule=RULE):
    """(params, instance in compression, y_max): either the lambda recursion at a random
    impact index i in 1..30, or a fixed lambda pair 1 <= lambda_c <= lambda_r <= 5."""
    p = draw(terrain_params(rule))
    if draw(st.booleans()):
        lc = draw(st.floats(1.0, 5.0))
        lr = lc + draw(st.floats(0.0, 1.0)) * (5.0 - lc)
        p = p.replaced(lambda_c_fixed=lc, lambda_r_fixed=lr)
    i = draw(st.integers(1, 30))
    y_start = draw(st.floats(0.0, 0.05))                     # y_e^{i-1}, m
    depth = draw(st.floats(1e-4, 0.05))                      # y_max - y_e^{i-1}, m
    inst = start_instance(i, y_start, recursion_lambda_r(i - 1, p), p)
    return p, inst, y_start + depth


# --- 1. the force law: sign, clamp, partials -----------------------------------------------

@FAST
@given(springs(), st.floats(-0.1, 0.15), st.floats(-200.0, 200.0))
def test_force_is_never_negative_and_partials_vanish_where_it_is_zero(s, y, y_dot):
    F = law.force(y, y_dot, s)
    dFdy, dFdv = law.partials(y, y_dot, s)
    assert F >= 0.0
    # The ground pushes only where it is compressed (y > y_ref) and the bracket is positive.
    pushes = y > s.y_ref and s.stiffness + s.b_g * y_dot > 0.0
    if F > 0.0:
        assert pushes
    elif pushes:
        assert (y - s.y_ref) ** s.n == 0.0                  # only an underflow of d^n
    if not pushes:
        # clamped (d <= 0 or bracket <= 0): F is identically zero nearby, so are its partials
        assert F == 0.0 and (dFdy, dFdv) == (0.0, 0.0)


@FAST
@given(springs(), st.floats(1e-5, 0.05), st.floats(-200.0, 200.0))
def test_partials_match_central_finite_differences_where_smooth(s, d, y_dot):
    bracket = s.stiffness + s.b_g * y_dot
    assume(bracket > 1e-3 * s.stiffness)                     # away from the clamp
    y = s.y_ref + d                                          # away from d = 0
    dFdy, dFdv = law.partials(y, y_dot, s)
    # Depth: step 1e-4 d keeps y - y_ref > 0; truncation (1e-4)^2 n^3/6 < 3e-8, rounding ~1e-12.
    hy = 1e-4 * d
    fd_y = (law.force(y + hy, y_dot, s) - law.force(y - hy, y_dot, s)) / (2 * hy)
    assert math.isclose(dFdy, fd_y, rel_tol=1e-6)
    assert dFdy > 0.0                                        # deeper is always stiffer
    # Rate: F is linear in y_dot; a step that changes the bracket by 0.1% stays unclamped.
    if s.b_g > 0.0:
        hv = min(1e-3 * bracket / s.b_g, 1.0)
        fd_v = (law.force(y, y_dot + hv, s) - law.force(y, y_dot - hv, s)) / (2 * hv)
        # rounding of the two forces, ~ a few eps F, divided by the 2 hv of the difference
        rounding = 1e-15 * law.force(y, y_dot, s) / hv
        assert math.isclose(dFdv, fd_v, rel_tol=1e-8, abs_tol=rounding)
    else:
        assert dFdv == 0.0


# --- 2. maximum compression: continuity, eq. (10) erratum, plastic loss, y_e bounds --------

def static_force(lam_k, d, n):
    """lambda k_g d^n: the force of eq. (6) at rest (y_dot = 0), computed here by hand."""
    return lam_k * d ** n if d > 0 else 0.0


@FAST
@given(compressions(rule=st.just(YE_RULE_EXACT)))
def test_exact_rule_force_is_continuous_at_maximum_compression(case):
    p, inst, y_max = case
    rest, _ = reach_max_compression(inst, y_max)
    F_c = law.force(y_max, 0.0, inst.spring)
    F_r = law.force(y_max, 0.0, rest.spring)
    assert F_c > 0.0
    assert math.isclose(F_r, F_c, rel_tol=1e-9)
    # And the same by hand: lambda_c k (y_max - y_e^{i-1})^n == lambda_r k (y_max - y_e^i)^n.
    assert math.isclose(static_force(rest.lambda_r * p.k_g, y_max - rest.y_end, p.n),
                        static_force(inst.lambda_c * p.k_g, y_max - inst.y_start, p.n), rel_tol=1e-9)


@FAST
@given(compressions(rule=st.just(YE_RULE_PAPER)))
def test_paper_rule_force_jumps_by_the_derived_ratio(case):
    """Paper eq. (10): y_max - y_e^i = (y_max - y_e^{i-1}) sqrt(lc/lr), hence
    F_r/F_c = (lr/lc) (lc/lr)^(n/2) = (lr/lc)^(1 - n/2): a jump unless n = 2 or lr = lc."""
    p, inst, y_max = case
    rest, _ = reach_max_compression(inst, y_max)
    lc, lr = inst.lambda_c, inst.lambda_r
    assert math.isclose(y_max - rest.y_end, (y_max - inst.y_start) * math.sqrt(lc / lr),
                        rel_tol=1e-9, abs_tol=1e-15)
    F_c = law.force(y_max, 0.0, inst.spring)
    F_r = law.force(y_max, 0.0, rest.spring)
    assert math.isclose(F_r / F_c, (lr / lc) ** (1.0 - p.n / 2.0), rel_tol=1e-9)


@FAST
@given(compressions())
def test_plastic_loss_is_peak_force_times_set_over_n_plus_one_and_never_negative(case):
    p, inst, y_max = case
    rest, loss = reach_max_compression(inst, y_max)
    comp = inst.spring
    E_c = inst.lambda_c * p.k_g * (y_max - inst.y_start) ** (p.n + 1) / (p.n + 1)
    assert math.isclose(law.plastic_loss(comp, rest.spring, y_max), loss, rel_tol=1e-12, abs_tol=0.0)
    # loss = E_c - E_r is a difference of two energies: allow cancellation of ~1e-13 E_c.
    assert loss >= -1e-13 * E_c
    if p.ye_rule == YE_RULE_EXACT:
        # lc d_c^n = lr d_r^n = F_peak/k  =>  E_c - E_r = F_peak (d_c - d_r)/(n + 1).
        F_peak = static_force(inst.lambda_c * p.k_g, y_max - inst.y_start, p.n)
        expected = F_peak * (rest.y_end - inst.y_start) / (p.n + 1)
        assert math.isclose(loss, expected, rel_tol=1e-9, abs_tol=1e-12 * E_c)
    else:
        # d_r = d_c sqrt(lc/lr)  =>  E_c - E_r = E_c (1 - (lr/lc)^((1-n)/2)) >= 0 for n >= 1.
        expected = E_c * (1.0 - (inst.lambda_r / inst.lambda_c) ** ((1.0 - p.n) / 2.0))
        assert math.isclose(loss, expected, rel_tol=1e-9, abs_tol=1e-12 * E_c)


@FAST
@given(compressions())
def test_permanent_depth_lies_between_previous_surface_and_maximum_compression(case):
    p, inst, y_max = case
    rest, _ = reach_max_compression(inst, y_max)
    assert inst.y_start <= rest.y_end <= y_max
    # The restitution spring is at least as stiff as the compression one (lambda_r >= lambda_c):
    # it needs a smaller (or equal) deflection for the same force, so y_e cannot fall back.
    assert rest.lambda_r >= inst.lambda_c


# --- 3. lambda recursion (7)-(8) and the plain Hunt-Crossley limit (4)-(5) ----------------

@FAST
@given(terrain_params())
def test_lambda_recursion_is_ordered_monotone_and_bounded(p):
    lr_prev = None
    for i in range(1, 31):
        lc, lr = law.instance_lambdas(i, 1.0 if lr_prev is None else lr_prev, p)
        assert lr >= lc >= 1.0
        assert lr <= 1.0 + p.a + 1e-12
        if lr_prev is None:
            assert lc == 1.0                                   # lambda_c^1 = 1, eq. (7)
        else:
            assert lc == lr_prev                               # lambda_c^i = lambda_r^{i-1}
            assert lr >= lr_prev                               # never softer than before
        # eq. (8), by hand
        assert math.isclose(lr, 1.0 + p.a * (1.0 - math.exp(-i * p.beta)), rel_tol=1e-12)
        lr_prev = lr


@FAST
@given(K_G, C_A, N_EXP, st.one_of(st.tuples(st.just(0.0), BETA), st.tuples(A_MAX, st.just(0.0))),
       RULE, st.integers(1, 30), st.floats(0.0, 0.05), st.floats(1e-4, 0.05),
       st.floats(0.0, 0.1), st.floats(-50.0, 50.0))
def test_no_hardening_is_plain_hunt_crossley(k_g, c_a, n, a_beta, rule, i, y_start, depth, frac, y_dot):
    a, beta = a_beta
    p = TerrainParams(k_g=k_g, c_a=c_a, n=n, a=a, beta=beta, ye_rule=rule)
    assert recursion_lambda_r(30, p) == 1.0
    inst = start_instance(i, y_start, recursion_lambda_r(i - 1, p), p)
    assert (inst.lambda_c, inst.lambda_r) == (1.0, 1.0)
    y = y_start + frac * depth
    b_g = 1.5 * c_a * k_g                                        # eq. (5)
    y_rel = y - y_start
    hunt_crossley = max(0.0, k_g * y_rel ** n + b_g * y_dot * y_rel ** n)   # eq. (4), clamped
    # the bracket k + b y_dot may cancel: compare to 1e-12 of the spring term k y^n
    tol = 1e-12 * k_g * y_rel ** n
    assert abs(law.force(y, y_dot, inst.spring) - hunt_crossley) <= tol
    # No hardening: no permanent set and no plastic loss; restitution is the same spring.
    rest, loss = reach_max_compression(inst, y_start + depth)
    assert math.isclose(rest.y_end, y_start, rel_tol=0.0, abs_tol=1e-15)
    assert abs(loss) <= 1e-12 * k_g * depth ** (n + 1)
    assert abs(law.force(y, y_dot, rest.spring) - hunt_crossley) <= tol + 1e-12 * k_g * depth ** n


# --- 4. dissipation and the power identity ------------------------------------------------

@FAST
@given(springs(), st.floats(-0.1, 0.15), st.floats(-200.0, 200.0))
def test_dissipation_rate_is_never_negative(s, y, y_dot):
    assert law.dissipation_rate(y, y_dot, s) >= 0.0


@st.composite
def linear_paths(draw):
    """(spring, y0, v): y(t) = y0 + v t with y0 - y_ref in [1e-4, 0.05]; one in three paths is
    a clamped fast restitution (v below -stiffness/b_g: the foot outruns the material)."""
    s = draw(springs())
    y0 = s.y_ref + draw(st.floats(1e-4, 0.05))
    if s.b_g > 1e-3 * s.stiffness and draw(st.integers(0, 2)) == 0:   # threshold <= 1 km/s
        v = -(s.stiffness / s.b_g) * (1.0 + draw(st.floats(1e-3, 10.0)))
    else:
        v = draw(st.floats(-100.0, 100.0, allow_subnormal=False))
    return s, y0, v


@FAST
@given(linear_paths())
def test_power_in_equals_stored_rate_plus_dissipation(path):
    s, y0, v = path
    assume(abs(v) >= 1e-9)                                   # at rest every term is 0
    d0 = y0 - s.y_ref
    dt = 1e-4 * d0 / abs(v)                                  # the path moves 1e-4 d0 each way
    E = lambda t: law.stored_energy(y0 + v * t, s)            # noqa: E731
    dE_dt = (E(dt) - E(-dt)) / (2 * dt)                      # truncation ~1e-8 rel
    F = law.force(y0, v, s)
    D = law.dissipation_rate(y0, v, s)
    scale = abs(F * v) + abs(dE_dt) + D
    assert D >= 0.0
    assert abs(F * v - (dE_dt + D)) <= 1e-6 * scale
    if s.stiffness + s.b_g * v <= 0.0:
        # Clamped: the foot gets nothing, the spring's whole release is lost to its damper.
        assert F == 0.0 and math.isclose(D, -dE_dt, rel_tol=1e-6)


# --- 5. the sampled Terrain along random smooth foot trajectories --------------------------

@dataclass(frozen=True)
class Trajectory:
    """foot_y(t) = y0 - v_d t + sum_k A_k (sin(w_k t + phi_k) - sin(phi_k)): starts y0 above
    the ground, descends at v_d and wobbles. Derivative bounds M2 >= |y''|, M4 >= |y''''|
    (the descent is linear, so only the sinusoids count)."""

    y0: float
    v_d: float
    waves: tuple

    def foot(self, t):
        y, vy = self.y0 - self.v_d * t, -self.v_d
        for A, w, phi in self.waves:
            y += A * (math.sin(w * t + phi) - math.sin(phi))
            vy += A * w * math.cos(w * t + phi)
        return y, vy

    @property
    def w_max(self):
        return max(w for _, w, _ in self.waves)

    @property
    def M2(self):
        return sum(A * w * w for A, w, _ in self.waves)

    @property
    def M4(self):
        return sum(A * w ** 4 for A, w, _ in self.waves)


WAVE = st.tuples(st.floats(1e-3, 5e-3), st.floats(5.0, 60.0).map(lambda f: 2 * math.pi * f),
                 st.floats(0.0, 2 * math.pi))
TRAJECTORIES = st.builds(Trajectory, st.floats(5e-4, 5e-3), st.floats(0.05, 0.4),
                         st.lists(WAVE, min_size=1, max_size=3).map(tuple))
DURATION = 0.1              # s
H = 2e-5                    # s, the coarser of the two steps; the finer one is H / 2
SITES = (0.0, 0.05, 0.10)   # m, contact sites, 5 footprints apart (default footprint 1 cm)


@dataclass
class Run:
    work: float              # trapezoid of integral F dy over the samples, J
    work_abs: float          # same with |dy|: the scale of the energy flow, J
    last: object             # the final ContactResult
    terrain: Terrain
    max_depth: float         # deepest y of the foot, m


def drive(p: TerrainParams, traj: Trajectory, h: float, hop_sites: bool) -> Run:
    """Sample the terrain along traj at step h and check the per-sample properties.

    hop_sites: after each sample where the foot is above the undeformed ground (foot_y > 0,
    where no contact can exist since every crater has y_e >= 0) it moves on to the next site
    of SITES, cycling, so craters are revisited. Otherwise it stays at x = 0."""
    terrain = Terrain(p)
    n_steps = int(round(DURATION / h))
    site, prev_above, moved = 0, False, False
    deepest = {x: -math.inf for x in SITES}                 # deepest y reached at each site
    last_ye = {}                                             # y_e of each site, last seen
    last_index = {}                                          # impact index of each site
    prev_F = prev_y = None
    prev_phase, prev_index = -1, 0
    prev_Ed = prev_Ep = 0.0
    work = work_abs = 0.0
    max_depth = -math.inf
    # a sampled maximum misses the true one by at most M2 (h/2)^2 / 2; the Hermite curve the
    # terrain uses for y_max overshoots it by at most h^4 M4 / 384.
    ye_slack = traj.M2 * h * h / 8 + h ** 4 * traj.M4 / 384 + 1e-15
    for k in range(n_steps + 1):
        t = k * h
        foot_y, foot_vy = traj.foot(t)
        if hop_sites and prev_above and not moved:
            site, moved = (site + 1) % len(SITES), True
        if foot_y <= 0.0:
            moved = False
        x = SITES[site] if hop_sites else 0.0
        y, y_dot = -foot_y, -foot_vy
        surface_before = last_ye.get(x, 0.0)
        r = terrain.sample(t, x, foot_y, foot_vy)
        deepest[x] = max(deepest[x], y)
        max_depth = max(max_depth, y)
        where = (t, x, y, y_dot, r)

        # force and energies
        assert r.F >= 0.0, where
        if y < 0.0:
            assert r.F == 0.0 and r.phase == -1, where      # above the undeformed ground
        assert r.E_damping >= prev_Ed, where
        # A plastic loss is a difference of two stored energies: it may round to -1e-16 of
        # them where it should be exactly 0 (paper rule with n = 1, see the report).
        assert r.E_plastic >= prev_Ep - 1e-13 * (r.E_stored + abs(r.E_plastic)), where
        assert r.E_stored >= 0.0, where
        prev_Ed, prev_Ep = r.E_damping, r.E_plastic

        # phases and impact instances (eqs. 6-7, docs/physics.md, section 2)
        if r.phase != -1:
            # eq. (6): compression while y_dot >= 0, restitution while y_dot < 0
            assert r.phase == (COMPRESSION if y_dot >= 0.0 else RESTITUTION), where
        if prev_phase == -1 and r.phase != -1:
            # touchdown: only moving into the ground across the surface at this spot
            assert y_dot > 0.0 and prev_y <= surface_before < y, (where, prev_y, surface_before)
            assert r.impact_index == last_index.get(x, 0) + 1, (where, last_index)
        elif prev_phase == RESTITUTION and r.phase == COMPRESSION:
            assert r.impact_index == prev_index + 1, where  # recompression: a new instance
        elif prev_phase != -1 and r.phase != -1:
            assert r.impact_index == prev_index, where
        if prev_phase != -1 and r.phase == -1:
            # lift-off: the crater floor is where the foot left the ground
            point = terrain.memory.nearest(x)
            assert point is not None and y <= point.y_e, (where, point)
            if prev_phase == RESTITUTION:
                assert point.y_e < prev_y, (where, point, prev_y)
        if r.phase != -1:
            last_index[x] = r.impact_index
        prev_phase, prev_index = r.phase, r.impact_index

        # craters: deepen only, never below the deepest point the foot reached there
        for point in terrain.memory.points():
            assert point.y_e >= last_ye.get(point.x, 0.0), (t, point)
            assert point.y_e <= deepest[point.x] + ye_slack, (t, point, deepest[point.x])
            last_ye[point.x] = point.y_e

        if prev_F is not None:
            work += 0.5 * (prev_F + r.F) * (y - prev_y)
            work_abs += 0.5 * (prev_F + r.F) * abs(y - prev_y)
        prev_F, prev_y = r.F, y
        prev_above = foot_y > 0.0
    return Run(work, work_abs, r, terrain, max_depth)


def energy_error(run: Run) -> float:
    return run.work - (run.last.E_damping + run.last.E_plastic + run.last.E_stored)


@SLOW
@given(terrain_params(), TRAJECTORIES)
def test_sampled_terrain_energy_bookkeeping_closes_and_converges(p, traj):
    """integral F dy == E_damping + E_plastic + E_stored (eq. 21 with the stored energy).

    Both sides are trapezoid sums over the samples; the error per smooth stretch is
    (h^2/12) integral |f''| ~ (w h)^2 times the energy flowing, and each touchdown, lift-off,
    clamp or phase switch adds O(h^(n+1)) <= O(h^2) more. So the tolerance is
    K (w_max h)^2 work_abs, asserted at h and at h/2, where it is 4x smaller. K = 30: the worst
    of ~300 random cases measured 0.74 of K = 1 x 10, but a slow trajectory on a stiff n = 2
    contact (k_g = 1e4, w = 31 rad/s) measured 1.05 x 10: there the per-touchdown term, which
    does not scale with (w h)^2 work, dominates; the error still fell 4x at h/2."""
    runs = [drive(p, traj, h, hop_sites=True) for h in (H, H / 2)]
    assume(runs[1].max_depth >= 1e-3)                       # a real contact, not a graze
    e1, e2 = energy_error(runs[0]), energy_error(runs[1])
    tol = lambda h, run: 30.0 * (traj.w_max * h) ** 2 * run.work_abs + 1e-12   # noqa: E731
    note("errors %.3g at h, %.3g at h/2; work_abs %.3g J" % (e1, e2, runs[1].work_abs))
    assert abs(e1) <= tol(H, runs[0])
    floor = tol(H / 2, runs[1])
    assert abs(e2) < abs(e1) or abs(e2) <= floor
    assert abs(e2) <= floor
    # The terrain never gives energy back it was not given: total losses <= work in + 0.
    assert runs[1].last.E_damping + runs[1].last.E_plastic <= runs[1].work + abs(e2) + 1e-12


@SLOW
@given(terrain_params(), TRAJECTORIES)
def test_sampled_terrain_permanent_depth_does_not_depend_on_the_step(p, traj):
    """y_e at step h and h/2 at one contact site.

    y_e^i depends on the samples only through y_max (the maximum of the cubic Hermite curve
    through two samples), whose error is at most h^4 max|y''''| / 384; eq. (10) and its
    erratum make y_e^i a convex combination of y_max^i and y_e^{i-1}, so the error does not
    grow along the instances. Tolerance: both runs' errors, plus 1e-14 m of rounding
    (~1e4 ulp of a centimetre). Both runs must see the same events: an event shorter than the
    step (a dip or bump of the path between two sign changes of y_dot closer than 4 h) is
    unresolvable and the example is skipped."""
    runs = [drive(p, traj, h, hop_sites=False) for h in (H, H / 2)]
    assume(runs[1].max_depth > 1e-4)
    signs, t_prev_change = None, -math.inf
    for k in range(int(round(DURATION / (H / 2))) + 1):
        s = traj.foot(k * H / 2)[1] > 0.0
        if signs is not None and s != signs:
            assume(k * H / 2 - t_prev_change > 4 * H)
            t_prev_change = k * H / 2
        signs = s
    assume(runs[0].terrain.n_instances == runs[1].terrain.n_instances)
    pts = [r.terrain.memory.points() for r in runs]
    assert [q.x for q in pts[0]] == [q.x for q in pts[1]]
    assert [q.i for q in pts[0]] == [q.i for q in pts[1]]
    tol = 2 * H ** 4 * traj.M4 / 384 + 1e-14
    for a, b in zip(*pts):
        assert abs(a.y_e - b.y_e) <= tol, (a, b, tol)


# --- 6. contact memory ---------------------------------------------------------------------

def hop(terrain, t, x, depth, duration=0.02, lift=0.002, h=1e-4):
    """One half-sine hop at x from `lift` above the ground to `depth` below it and back."""
    amp = lift + depth
    for k in range(int(round(duration / h)) + 1):
        s = k * h
        phase = math.pi * s / duration
        terrain.sample(t + s, x, lift - amp * math.sin(phase), -amp * math.pi / duration * math.cos(phase))
    return t + duration + h


@settings(max_examples=15, deadline=None, database=None)
@given(st.integers(1, 8), st.floats(1e-3, 0.03), st.integers(0, 10 ** 6))
def test_contact_memory_stays_bounded_by_its_capacity(capacity, footprint, seed):
    p = TerrainParams(k_g=8e4, a=1.0, footprint=footprint)
    terrain = Terrain(p, capacity=capacity)
    t, n_hops = 0.0, 40
    xs = [(k * 2.5 + (seed % 7) * 0.1) * footprint for k in range(n_hops)]   # all > fp apart
    for x in xs:
        t = hop(terrain, t, x, depth=0.003)
        assert len(terrain.memory) <= capacity
    assert len(terrain.memory) == min(capacity, n_hops)
    # The least recently used are the ones forgotten: the last `capacity` sites remain.
    assert sorted(q.x for q in terrain.memory.points()) == sorted(xs[-capacity:])

    memory = ContactMemory(footprint, capacity)
    for k in range(200):
        memory.store(ContactPoint(3.0 * footprint * k, 0.0, 1, 1.0, p))
        assert len(memory) <= capacity


@settings(max_examples=25, deadline=None, database=None)
@given(st.floats(1e-3, 0.05), st.floats(-0.99, 0.99), st.floats(1.01, 3.0), st.floats(-5.0, 5.0))
def test_touchdowns_closer_than_the_footprint_reuse_the_contact_point(footprint, near, far, x0):
    p = TerrainParams(k_g=8e4, a=1.0, beta=1.0, footprint=footprint)
    terrain = Terrain(p)
    t = hop(terrain, 0.0, x0, depth=0.003)
    first = terrain.memory.points()
    assert len(first) == 1 and first[0].i == 1 and first[0].y_e > 0.0
    t = hop(terrain, t, x0 + near * footprint, depth=0.004)
    again = terrain.memory.points()
    assert len(again) == 1                                   # the same spot of ground
    assert again[0].x == first[0].x
    assert again[0].i == 2                                   # its second impact instance
    assert again[0].y_e >= first[0].y_e
    hop(terrain, t, x0 + far * footprint, depth=0.003)
    assert len(terrain.memory) == 2                          # beyond the footprint: fresh ground
    fresh = terrain.memory.nearest(x0 + far * footprint)
    assert fresh.i == 1 and fresh.x == x0 + far * footprint


# --- 7. step splitting and the switch at maximum compression, along sampled paths ------------

@st.composite
def splits(draw):
    """Sample times over [0, DURATION]: steps drawn from [H/4, H], as a host with a variable
    communication step (or a master that cuts steps at events) would sample the terrain."""
    fractions = draw(st.lists(st.floats(0.25, 1.0), min_size=64, max_size=64))
    ts, k = [0.0], 0
    while ts[-1] < DURATION:
        ts.append(min(DURATION, ts[-1] + fractions[k % len(fractions)] * H))
        k += 1
    return ts


def drive_at(p: TerrainParams, traj: Trajectory, ts):
    """Sample the terrain at the times ts at x = 0; check the per-sample invariants (F >= 0,
    losses never decrease, the crater only deepens and stays above the deepest foot position
    plus the Hermite overshoot); return the terrain, the last result, the deepest depth, the
    largest step and the energy that flowed (trapezoid of F |dy|, J)."""
    terrain, deepest, last_ye, prev, prev_y, work_abs = Terrain(p), -math.inf, 0.0, None, None, 0.0
    h_max = max(b - a for a, b in zip(ts, ts[1:]))
    slack = traj.M2 * h_max ** 2 / 8 + h_max ** 4 * traj.M4 / 384 + 1e-15
    for t in ts:
        foot_y, foot_vy = traj.foot(t)
        r = terrain.sample(t, 0.0, foot_y, foot_vy)
        deepest = max(deepest, -foot_y)
        assert r.F >= 0.0 and r.E_stored >= 0.0, (t, r)
        if prev is not None:
            assert r.E_damping >= prev.E_damping and r.E_plastic >= prev.E_plastic - 1e-13 * (r.E_stored + 1e-30)
        point = terrain.memory.nearest(0.0)
        if point is not None:
            assert last_ye <= point.y_e <= deepest + slack, (t, point, deepest)
            last_ye = point.y_e
        if prev is not None:
            work_abs += 0.5 * (prev.F + r.F) * abs(-foot_y - prev_y)
        prev, prev_y = r, -foot_y
    return terrain, r, deepest, h_max, work_abs


@SLOW
@given(terrain_params(), TRAJECTORIES, splits())
def test_results_do_not_depend_on_how_the_path_is_split_into_steps(p, traj, ts):
    """A random non-uniform split against a uniform split 8 times finer: the crater depths agree
    within both runs' y_max errors (h^4 max|y''''| / 384 each, see the test above), and the
    total losses E_damping + E_plastic + E_stored (= the work done on the terrain) within the
    trapezoid error K (w h)^2 of the energy that flowed, K = 30 as above."""
    fine = [k * H / 8 for k in range(int(round(DURATION / (H / 8))) + 1)]
    t_coarse, r_coarse, deep, h_max, _ = drive_at(p, traj, ts)
    t_fine, r_fine, _, _, work_abs = drive_at(p, traj, fine)
    assume(deep > 1e-4)
    assume(t_coarse.n_instances == t_fine.n_instances)     # events shorter than a step: skipped
    signs, t_prev = None, -math.inf
    for t in fine:                                         # as above: resolvable events only
        s = traj.foot(t)[1] > 0.0
        if signs is not None and s != signs:
            assume(t - t_prev > 4 * H)
            t_prev = t
        signs = s
    a, b = t_coarse.memory.points(), t_fine.memory.points()
    assert [q.i for q in a] == [q.i for q in b]
    tol_ye = (h_max ** 4 + (H / 8) ** 4) * traj.M4 / 384 + 1e-14
    for qa, qb in zip(a, b):
        assert abs(qa.y_e - qb.y_e) <= tol_ye, (qa, qb, tol_ye)
    total = lambda r: r.E_damping + r.E_plastic + r.E_stored          # noqa: E731
    tol_E = 30.0 * (traj.w_max * h_max) ** 2 * work_abs + 1e-12
    note("losses %.6g J (split) vs %.6g J (fine), tol %.3g" % (total(r_coarse), total(r_fine), tol_E))
    assert abs(total(r_coarse) - total(r_fine)) <= tol_E


@SLOW
@given(terrain_params(rule=st.just(YE_RULE_EXACT)), TRAJECTORIES)
def test_sampled_force_does_not_jump_where_restitution_takes_over(p, traj):
    """Exact rule: at each sample where compression hands over to restitution, the two springs
    agree at y_max (lambda_c k (y_max - y_e^{i-1})^n = lambda_r k (y_max - y_e^i)^n), and at the
    sample itself, a depth delta = y_max - y below the peak, the restitution force differs from
    the compression force by at most F_peak n delta / (y_max - y_e^i) (the difference of the two
    slopes at y_max; both forces are convex in y, so the first-order bound holds) plus the
    damping term, which both springs share up to (y - y_ref)^n."""
    terrain, switches = Terrain(p), 0
    n_steps = int(round(DURATION / H))
    for k in range(n_steps + 1):
        t = k * H
        foot_y, foot_vy = traj.foot(t)
        before = terrain.instance
        r = terrain.sample(t, 0.0, foot_y, foot_vy)
        inst = terrain.instance
        if before is not None and inst is not None and before.phase == COMPRESSION and r.phase == RESTITUTION \
                and inst.i == before.i:
            switches += 1
            y, y_dot = -foot_y, -foot_vy
            y_max, a, e = inst.y_max, inst.y_start, inst.y_end
            F_peak_c = inst.lambda_c * p.k_g * (y_max - a) ** p.n
            F_peak_r = inst.lambda_r * p.k_g * (y_max - e) ** p.n
            assert math.isclose(F_peak_c, F_peak_r, rel_tol=1e-9)
            delta = y_max - y
            assert delta >= -1e-15
            bracket_c = inst.lambda_c * p.k_g + p.b_g * y_dot
            bracket_r = inst.lambda_r * p.k_g + p.b_g * y_dot
            F_c = max(0.0, bracket_c) * max(0.0, y - a) ** p.n
            F_r = max(0.0, bracket_r) * max(0.0, y - e) ** p.n
            assert math.isclose(r.F, F_r, rel_tol=1e-12, abs_tol=1e-300)
            damping = abs(p.b_g * y_dot) * abs(max(0.0, y - a) ** p.n - max(0.0, y - e) ** p.n)
            bound = F_peak_c * p.n * delta / max(y_max - e, 1e-300) + damping + 1e-12 * F_peak_c
            assert abs(F_r - F_c) <= bound, (F_r, F_c, bound, delta)
    note("%d switches" % switches)
