"""The compiled kernels against the Python, bit for bit. The robot's substeps (robot_fmu/kernel.c
through robot_fmu.ckernel): the four random-step comparisons of advance with advance_generic
run again with the kernel loaded (and are seen to run in it), and the cases the kernel leaves to
the Python (a result that is not finite, where Python raises; more turns than it records). The
controller's stance prediction (controller/kernel.c through controller.ckernel): random
touchdowns, models and torques, with and without a liftoff."""
import math
import sys

import pytest

from fmu_common import native
from orchestrator.packaging import build
from robot_fmu import ckernel
from robot_fmu import dynamics as rd
from robot_fmu.params import RobotParams
from robot_fmu.stepper import GroundInput, RobotState, TorqueInput, advance, advance_generic

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the kernel ships for linux64")


@pytest.fixture(scope="module")
def kernel(tmp_path_factory):
    """The kernel compiled as the build compiles it, loaded for this module's tests, and the
    number of calls it answered (not handed back to the Python)."""
    path = build.compile_kernel("robot", tmp_path_factory.mktemp("kernel") / (ckernel.STEM + native.SUFFIX))
    assert ckernel.load(path) is None
    answered = {"n": 0}
    real = ckernel.substeps

    def counted(*args):
        out = real(*args)
        answered["n"] += out is not None
        return out

    ckernel.substeps = counted
    yield answered
    ckernel.substeps = real
    ckernel.load(None)


def _run(test, kernel):
    before = kernel["n"]
    test()
    return kernel["n"] - before


def test_the_kernel_gives_the_numbers_of_the_generic_rk4(kernel):
    """Random flight and contact steps with linearised contact and torque; the law in both
    forms, pending hand-overs, armed touchdowns; hand-over tables with several turns a step:
    every one bit for bit the generic RK4's (the tests of the Python's written-out substeps,
    now answered by the kernel)."""
    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    import test_ground_law
    import test_stepper
    for test, steps in ((test_stepper.test_the_written_out_substeps_give_the_numbers_of_the_generic_rk4, 1500),
                        (test_ground_law.test_the_written_out_law_substeps_give_the_numbers_of_the_generic_rk4, 600),
                        (test_ground_law.test_the_written_out_armed_substeps_give_the_numbers_of_the_generic_rk4, 400),
                        (test_ground_law.test_the_written_out_hand_over_tables_give_the_numbers_of_the_generic_rk4,
                         150)):
        assert _run(test, kernel) >= steps, test.__name__   # each step ran in the kernel


def test_the_look_aheads_in_the_kernel_give_the_numbers_of_the_python(kernel):
    """The robot's look-aheads (lookahead_t) run their substeps in the kernel, its stops (the
    foot reaching the law's level in the air; the force falling below a level after the
    substep's hand-over, undone with it; the body's vy falling to zero: lookahead_apex)
    included: the same times, bit for bit, as with the Python's substeps, on random armed
    flights, rising bodies and pressed feet, elastic and plastic ground."""
    import random
    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    from test_ground_law import pressed_foot

    from robot_fmu.stepper import time_to_force, time_to_release
    p, rng = RobotParams(), random.Random(5)
    before, cases = kernel["n"], 0
    for _ in range(200):
        form, k_g = rng.choice([1, 2]), 10 ** rng.uniform(4.3, 5.7)
        ratio = rng.choice([1.0, rng.uniform(0.2, 0.9)])
        g = GroundInput(0.0, 0.0, 0.0, form, rng.uniform(-0.01, 0.0), k_g, 0.2 * k_g ** 0.5 if form == 1 else 50.0,
                        1.5, k_g * rng.uniform(1.0, 3.0) if ratio < 1.0 else k_g, ratio)
        torque = TorqueInput(rng.uniform(-2.0, 2.0), -rng.uniform(10.0, 40.0), -rng.uniform(0.5, 2.0))
        z = rd.apex_state(0.0, p.L + rng.uniform(0.001, 0.03), rng.uniform(0.3, 1.0), rng.uniform(-0.2, 0.2), p)
        z[3] = z[7] = -rng.uniform(0.2, 1.2)
        air = [time_to_force(RobotState(list(z)), torque, g, 5.0, 0.05, p, 4e-4, 1e-3, compiled=c) for c in (True, False)]
        pressed = pressed_foot(p, rng, k_g)
        contact = GroundInput(10.0, 0.0, 0.0, form, 0.0, k_g, g.law_b_g, 1.5, g.law_stiffness_r, ratio)
        held = [time_to_release(RobotState(list(pressed), held=True), TorqueInput(torque.tau), contact, 5.0, 0.05, p,
                                4e-4, compiled=c) for c in (True, False)]
        rising, apex = list(z), ([], [])
        rising[3] = rng.uniform(0.05, 0.5)
        rising[7] = rng.uniform(-1.0, 0.5)
        rose = [time_to_force(RobotState(list(rising)), torque, g, 5.0, 0.05, p, 4e-4, 1e-3, compiled=c, apex=a)
                for c, a in zip((True, False), apex)]
        assert air[0] == air[1] and held[0] == held[1] and rose[0] == rose[1] and apex[0] == apex[1]
        cases += len(apex[0]) == 1 and apex[0][0] < 0.05
        cases += air[0] is not None and air[0] < 0.05
        cases += held[0] is not None and held[0] < 0.05
    assert cases > 250 and kernel["n"] - before >= 600   # crossings found, and the kernel ran the substeps


def test_the_kernel_is_used_only_when_asked(kernel):
    p = RobotParams()
    s = RobotState(list(rd.apex_state(0.0, 0.3, 1.0, 0.1, p)))
    before = kernel["n"]
    a = advance(s, TorqueInput(1.0, -30.0, -1.0), GroundInput(0.0), 0.02, p, 4e-4, 1e-3, compiled=False)
    assert kernel["n"] == before
    b = advance(s, TorqueInput(1.0, -30.0, -1.0), GroundInput(0.0), 0.02, p, 4e-4, 1e-3)
    assert kernel["n"] == before + 1 and a.z == b.z


def test_where_python_raises_the_python_runs(kernel):
    """A foot at the hip (leg length 0) divides by zero: the kernel's result is not finite, the
    Python runs the step and raises as it always did (the robot FMU reports it as an error)."""
    p = RobotParams()
    z = [0.0, 0.3, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0]
    with pytest.raises(ZeroDivisionError):
        advance(RobotState(z), TorqueInput(0.0), GroundInput(0.0), 2e-3, p, 4e-4)
    huge = list(rd.apex_state(0.0, 0.3, 0.0, 0.0, p))
    huge[6] = 1e200     # 1/2 m vx_ft^2 overflows when the hold starts
    with pytest.raises(OverflowError):
        advance(RobotState(huge), TorqueInput(0.0), GroundInput(100.0), 2e-3, p, 4e-4)


def test_more_turns_than_the_kernel_records_run_in_python(kernel, monkeypatch):
    """A step with more turns than ckernel.TURNS is run again in Python: the same turns."""
    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    from test_ground_law import instance_law, start_instance, vertical_drop

    from terrain_fmu import law
    from terrain_fmu.params import TerrainParams
    p = RobotParams()
    tp = TerrainParams(k_g=1e6, c_a=0.2, a=4.0)
    inst = start_instance(1, 0.0, 1.0, tp)
    w = instance_law(inst, 0.0)
    z = vertical_drop(p, 0.001, -1.0)
    g = GroundInput(law.force(-z[5], -z[7], inst.spring), 0.0, 0.0, w.form, w.y_ref, w.stiffness, w.b_g, w.n,
                    w.stiffness_r, w.ratio, w.later)
    ref = advance_generic(RobotState(z, True), TorqueInput(0.0), g, 0.02, p, 4e-4, 1e-3)
    assert len(ref.turns) >= 2
    monkeypatch.setattr(ckernel, "TURNS", 1)
    before = kernel["n"]
    got = advance(RobotState(z, True), TorqueInput(0.0), g, 0.02, p, 4e-4, 1e-3)
    assert kernel["n"] == before and got.turns == ref.turns and got.z == ref.z
    assert all(math.isfinite(v) for v in got.z)


def test_a_missing_or_broken_kernel_is_reported(tmp_path):
    assert "cannot be loaded" in ckernel.load(tmp_path / "nothing.so")
    (tmp_path / "bad.so").write_bytes(b"not a library")
    assert "cannot be loaded" in ckernel.load(tmp_path / "bad.so")


@pytest.fixture()
def stance_kernel(tmp_path):
    from controller import ckernel as cck
    path = build.compile_kernel("controller", tmp_path / (cck.STEM + native.SUFFIX))
    assert cck.load(path) is None
    yield cck
    cck.load(None)


def test_the_stance_kernel_gives_the_numbers_of_the_python(stance_kernel):
    import random

    from controller import stance_model as sm
    rng = random.Random(3)
    lifted = collapsed = 0
    for _ in range(2000):
        m = sm.NominalModel(rng.uniform(2, 6), rng.uniform(0.2, 0.4), rng.uniform(3e3, 3e4), rng.uniform(0, 10), 9.81)
        td = sm.BodyState(0.0, rng.uniform(-1.5, 2.0), rng.uniform(-2.5, -0.1))
        gamma, tau = rng.uniform(-0.4, 0.4), rng.uniform(-10, 10)
        a = sm.simulate_stance(td, gamma, tau, m)
        b = sm.simulate_stance(td, gamma, tau, m, compiled=False)
        assert a[0] == b[0] and a[4] == b[4]
        assert all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a[1:4], b[1:4]))
        lifted += a[0]
        collapsed += not a[0]
    assert lifted > 1500 and collapsed > 10
    # and it ran in the kernel: the Python is not called
    calls = []
    real = sm._stepper
    sm._stepper = lambda *args: calls.append(1) or real(*args)
    try:
        sm.simulate_stance(sm.BodyState(0.0, 1.0, -0.6), 0.1, -0.5, sm.NominalModel(4.0, 0.3, 1.2e4, 3.0, 9.81))
        assert not calls
        sm.simulate_stance(sm.BodyState(0.0, 1.0, -0.6), 0.1, -0.5, sm.NominalModel(4.0, 0.3, 1.2e4, 3.0, 9.81),
                           compiled=False)
        assert calls
    finally:
        sm._stepper = real


def test_where_the_stance_python_raises_the_python_runs(stance_kernel):
    """A leg of zero length divides by zero: the kernel hands the prediction to the Python,
    which raises as it always did."""
    from controller import stance_model as sm
    with pytest.raises(ZeroDivisionError):
        sm.simulate_stance(sm.BodyState(0.0, 0.0, 0.0), 0.0, 0.0, sm.NominalModel(4.0, 0.0, 1.2e4, 3.0, 9.81))
