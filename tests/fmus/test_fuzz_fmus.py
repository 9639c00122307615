"""Tier 3: the built FMUs fuzzed through fmpy (benchmarks/fuzz_fmus.py, CI-sized and seeded),
and one regression case for each defect the fuzzing found.

Every case runs in a worker subprocess, so a segfault is counted (as "crash") instead of
killing pytest. A case passes when it ends in correct behaviour, or in fmi2Error / fmi2Discard
with a logged reason that names the bad variable; never in fmi2Fatal, an unlogged failure, an
accepted bad value, a crash or a hang. The rules a case is judged by are written in the fuzz
script from the public interface (docs/fmus.md) and the FMI 2.0 state machine, not read from the FMUs.
"""
import importlib.util
import math
import random
from collections import Counter
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _fuzz_module():
    spec = importlib.util.spec_from_file_location("fuzz_fmus", ROOT / "benchmarks" / "fuzz_fmus.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


fz = _fuzz_module()
SEED = 20240613
CASES_PER_FMU = 150


def test_seeded_fuzz_ends_every_case_in_a_reasoned_status_or_correct_behaviour(fmu_dir):
    cases = fz.generate(CASES_PER_FMU, SEED)
    results = fz.run_cases(cases, fmu_dir)
    defects = [(c["fmu"], c["kind"], r) for c, r in zip(cases, results) if r["outcome"] in fz.BAD]
    assert not defects, "%d defects, first: %s\n%s" % (len(defects), defects[:3], fz.table(cases, results))
    counts = Counter((c["fmu"], r["outcome"]) for c, r in zip(cases, results))
    for fmu in fz.FMUS:
        # the fuzz must exercise both sides: correct runs and refused bad input
        assert counts[(fmu, "ok")] >= 10 and counts[(fmu, "error")] >= 10, fz.table(cases, results)


# --- regressions: each was a fatal, a wrong status, a hang or a segfault before the fix -------
def init(fmu, params=None):
    return fz.init_ops(dict(params or ({"mode": 2} if fmu == "controller" else {})))


def steps(fmu, n, h=1e-4, t0=0.0):
    ops = []
    for k in range(n):
        ops += [["inputs", fz.nominal_inputs(fmu, k, random.Random(k), h)],
                ["step", t0 + k * h, h, None]]
    return ops


REGRESSIONS = {
    # a state pointer the FMU never handed out (or freed) used to segfault the host
    "foreign_state": ("terrain", init("terrain") + [["foreign_state"]]),
    "double_free_state": ("robot", init("robot") + [["double_free"]]),
    # an unknown value reference or a wrong type was fmi2Fatal (pythonfmu's exception)
    "bad_value_reference": ("controller", init("controller") + [["bad_vr"], ["wrong_type"]]),
    "set_output": ("terrain", init("terrain") + [["set_output"]]),
    # calls out of the FMI order were accepted: doStep after terminate, a second initialization
    "step_after_terminate": ("robot", init("robot") + [["terminate"], ["step", 0.0, 1e-4, ["not allowed"]]]),
    "enter_twice": ("terrain", init("terrain") + [["enter"]]),
    "parameter_after_init": ("terrain", init("terrain") + [["set", "k_g", -1.0, "param"]]),
    # steps backwards in time, and steps that end at a non-finite time, were accepted
    "backwards": ("controller", init("controller") + steps("controller", 3)
                  + [["step", 0.0, 1e-4, ["backwards"]]]),
    "first_step_before_start": ("terrain", init("terrain") + [["step", -1.0, 1e-4, ["backwards"]]]),
    "time_overflow": ("terrain", init("terrain") + [["step", 1e308, 1e308, ["current_time"]]]),
    # a robot step of 1e300 s looped for ever
    "huge_robot_step": ("robot", init("robot") + [["step", 0.0, 1e300, ["step_size"]]]),
    # terrain inputs of 1e300 overflowed the force law into fmi2Fatal
    "terrain_overflow": ("terrain", init("terrain") + [
        ["inputs", {"foot_x": 0.0, "foot_y": 1e-3, "foot_vy": -1.0}], ["step", 0.0, 1e-4, None],
        ["inputs", {"foot_x": 0.0, "foot_y": -1e300, "foot_vy": -1e300}], ["step", 1e-4, 1e-4, ["foot_y"]]]),
    # controller sensors of 1e300 overflowed the planner into fmi2Fatal
    "controller_overflow": ("controller", init("controller", {"mode": 1}) + [
        ["inputs", dict(fz.nominal_inputs("controller", 0, random.Random(1), 1e-4), vx=1e300,
                        vy=1e300, y=1e300)], ["step", 0.0, 1e-4, "any"], ["get"]]),
    # a nominal stiffness of 1e300 N/m made the controller's stance prediction hang
    "controller_absurd_stiffness": ("controller", init("controller", {"mode": 0, "k": 1e300})
                                    + steps("controller", 2)),
    # malformed serialized states were fmi2Fatal (JSON errors), or set arbitrary attributes
    **{"state_%s" % blob: ("terrain" if i % 3 == 0 else "robot" if i % 3 == 1 else "controller",
                           None) for i, blob in enumerate(fz.STATE_BLOBS) if blob != "good"},
    # a profile nested 100000 deep raised RecursionError: fmi2Fatal
    "profile_deep_nesting": ("terrain", None),
}


def _ops(name, fmu, ops):
    if name.startswith("state_"):
        return init(fmu) + steps(fmu, 3) + [["deserialize", name[len("state_"):]]]
    if name == "profile_deep_nesting":
        ops = init(fmu)
        return ops[:2] + [["profile", "deep_nesting"]] + ops[2:-1] + [["exit", ["profile", "PROFILE_PATH"]]]
    return ops


@pytest.fixture(scope="module")
def regression_results(fmu_dir):
    names = list(REGRESSIONS)
    cases = [{"fmu": REGRESSIONS[n][0], "kind": "regression", "ops": _ops(n, *REGRESSIONS[n])} for n in names]
    return dict(zip(names, fz.run_cases(cases, fmu_dir, timeout=60.0)))


RUN_ON = {"controller_absurd_stiffness"}
"""Cases that must now run (the planner gives up on an impossible prediction in bounded time)."""


@pytest.mark.parametrize("name", list(REGRESSIONS))
def test_regression_ends_in_a_reasoned_error(regression_results, name):
    res = regression_results[name]
    if name in RUN_ON:
        assert res["outcome"] == "ok", res
        return
    assert res["outcome"] == "error", res
    assert res["why"], "an error must come with its reason"


def test_the_fuzz_rules_flag_a_fatal_an_unlogged_status_and_an_accepted_bad_value():
    """The judge itself: each defect class is recognised (a fuzz that cannot fail proves nothing)."""
    class M:
        def __init__(self, status, text):
            self.status, self.text = status, text

    v = fz.Verdict()
    v.saw("doStep", 4, [M(4, "boom")], None, None)
    assert v.result()["outcome"] == "fatal"
    v = fz.Verdict()
    v.saw("doStep", 3, [], None, None)
    assert v.result()["outcome"] == "unlogged"
    v = fz.Verdict()
    v.saw("doStep", 0, [], "error", ["step_size"])
    assert v.result()["outcome"] == "wrong"
    v = fz.Verdict()
    v.saw("exit", 3, [M(3, "robot parameter M = -1.0: must be positive")], "error", ["k"])
    assert v.result()["outcome"] == "wrong"          # the reason names another variable
    v = fz.Verdict()
    v.saw("exit", 3, [M(3, "robot parameter k = -1.0: must be positive")], "error", ["k"])
    assert v.result()["outcome"] == "error"


def test_the_parameter_rules_follow_interfaces_md():
    assert fz.invalid_params("terrain", {"k_g": 0.0, "c_a": 0.0, "n": math.nan}) == ["k_g", "n"]
    assert fz.invalid_params("terrain", {"ye_rule": 1, "n": 0.5}) == ["n"]
    assert fz.invalid_params("terrain", {"lambda_c_fixed": 2.0, "lambda_r_fixed": 1.5}) == ["lambda_r_fixed"]
    assert fz.invalid_params("robot", {"gamma_fall": math.pi / 2, "b": 0.0, "g": 0.0}) == ["gamma_fall"]
    assert fz.invalid_params("controller", {"mode": 3, "kd": 0.0, "gamma_max": 1e-9}) == ["mode"]
