"""Fuzz the three FMUs through fmpy: random and adversarial parameters, inputs, step sizes and
times, FMI call orders, profile files and serialized FMU states. Prints the count of each
outcome per FMU.

    python benchmarks/fuzz_fmus.py [--cases 3000] [--seed 1] [--fmus DIR]

Outcomes of a case (a sequence of FMI calls on one fresh instance):
  ok       every call succeeded and the outputs are right (finite; F_g >= 0, depth >= 0)
  error    a call returned fmi2Error with a logged reason, and the reason names the bad
           variable where the case fed one (a parameter, an input, step_size, current_time)
  discard  a call returned fmi2Discard with a logged reason (the robot fell)
and the defects, which must all stay at zero:
  fatal    a call returned fmi2Fatal
  unlogged a call returned discard or error without logging why
  wrong    a bad value was accepted, the reason did not name it, or an output was wrong
  crash    the host process died (a segfault): each case runs in a worker subprocess
  hang     the worker did not answer within the time limit

The expected outcome of each case comes from the rules written here from INTERFACES.md and
the FMI 2.0 co-simulation state machine, not from the FMUs' own code.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import select
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FMUS = ("terrain", "robot", "controller")
GOOD = ("ok", "error", "discard")
BAD = ("fatal", "unlogged", "wrong", "crash", "hang")
OUTCOMES = GOOD + BAD
KINDS = ("params", "inputs", "steps", "order", "state", "profile")

NAN, INF = float("nan"), float("inf")
ADVERSARIAL_REALS = (NAN, INF, -INF, 1e300, -1e300, 0.0, -0.0, -1.0, -1e-300, 5e-324, 1e30, -1e30)
ADVERSARIAL_INTS = (-1, 0, 2, 3, 7, -2 ** 31, 2 ** 31 - 1)
PI_2 = math.pi / 2


def finite(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


# --- the parameters of each FMU: a valid draw and the rule that makes a value valid ----------------
# Rules from INTERFACES.md and the parameter docstrings: units SI, ranges as documented.
def _pos(v):
    return finite(v) and v > 0


def _nonneg(v):
    return finite(v) and v >= 0


def _angle(v):
    return finite(v) and 0 < v < PI_2


PARAMS = {
    "terrain": {
        "k_g": ("Real", _pos, lambda r: 10 ** r.uniform(2, 8)),
        "c_a": ("Real", _nonneg, lambda r: r.uniform(0, 1)),
        "n": ("Real", _pos, lambda r: r.uniform(1.0, 2.5)),
        "a": ("Real", _nonneg, lambda r: r.uniform(0, 3)),
        "beta": ("Real", _nonneg, lambda r: r.uniform(0, 3)),
        "ye_rule": ("Integer", lambda v: v in (0, 1), lambda r: r.choice((0, 1))),
        "footprint": ("Real", _pos, lambda r: 10 ** r.uniform(-4, -1)),
        "memory_capacity": ("Integer", lambda v: v >= 1, lambda r: r.randint(1, 2000)),
    },
    "robot": {
        "M": ("Real", _pos, lambda r: r.uniform(0.5, 20)),
        "m": ("Real", _pos, lambda r: r.uniform(0.01, 1)),
        "L": ("Real", _pos, lambda r: r.uniform(0.2, 0.5)),
        "k": ("Real", _pos, lambda r: 10 ** r.uniform(3, 5)),
        "b": ("Real", _nonneg, lambda r: r.uniform(0, 10)),
        "g": ("Real", _nonneg, lambda r: r.uniform(0, 20)),
        "tau_max": ("Real", _pos, lambda r: r.uniform(1, 50)),
        "F_stick": ("Real", _pos, lambda r: r.uniform(0.5, 20)),
        "gamma_fall": ("Real", _angle, lambda r: r.uniform(0.5, 1.5)),
        "x0": ("Real", finite, lambda r: r.uniform(-10, 10)),
        "vx0": ("Real", finite, lambda r: r.uniform(-2, 2)),
        "gamma0": ("Real", finite, lambda r: r.uniform(-0.2, 0.2)),
        "max_substep": ("Real", _pos, lambda r: 10 ** r.uniform(-6, -4)),
    },
    "controller": {
        "mode": ("Integer", lambda v: v in (0, 1, 2), lambda r: r.choice((0, 1, 2))),
        "ident": ("Integer", lambda v: v in (0, 1), lambda r: r.choice((0, 1))),
        "gamma_td_fixed": ("Real", finite, lambda r: r.uniform(-0.3, 0.3)),
        "tau_s_fixed": ("Real", finite, lambda r: r.uniform(-3, 3)),
        "kp": ("Real", _pos, lambda r: r.uniform(10, 500)),
        "kd": ("Real", _nonneg, lambda r: r.uniform(0, 10)),
        "F_contact": ("Real", _pos, lambda r: r.uniform(1, 20)),
        "gamma_max": ("Real", _angle, lambda r: r.uniform(0.1, 0.5)),
        "tau_max": ("Real", _pos, lambda r: r.uniform(1, 20)),
        "M": ("Real", _pos, lambda r: r.uniform(1, 10)),
        "m": ("Real", _pos, lambda r: r.uniform(0.01, 1)),
        "L": ("Real", _pos, lambda r: r.uniform(0.2, 0.5)),
        "k": ("Real", _pos, lambda r: 10 ** r.uniform(3, 5)),
        "b": ("Real", _nonneg, lambda r: r.uniform(0, 10)),
        "g": ("Real", _nonneg, lambda r: r.uniform(0, 20)),
    },
}

INPUTS = {
    "terrain": ("foot_x", "foot_y", "foot_vy"),
    "robot": ("tau", "F_g", "dF_dy", "dF_dvy"),
    "controller": ("y", "vx", "vy", "gamma", "gamma_dot", "l", "l_dot", "foot_y", "foot_vx", "foot_vy", "F_g",
                   "h_des", "vx_des"),
}


def invalid_params(fmu, values):
    """Names of the parameters in `values` that break a documented rule (cross rules too)."""
    bad = [k for k, v in values.items() if k in PARAMS[fmu] and not PARAMS[fmu][k][1](v)]
    if fmu == "terrain":
        if values.get("ye_rule") == 1 and finite(values.get("n", 1.5)) and values.get("n", 1.5) < 1:
            bad.append("n")      # the paper's rule with n < 1 creates energy (PHYSICS.md)
        lc, lr = values.get("lambda_c_fixed", 0.0), values.get("lambda_r_fixed", 0.0)
        if (lc, lr) != (0.0, 0.0) and not (finite(lc) and finite(lr) and 1 <= lc <= lr):
            bad.append("lambda_c_fixed" if not (finite(lc) and lc >= 1) else "lambda_r_fixed")
    return bad


def valid_params(fmu, r):
    values = {k: gen(r) for k, (_, _, gen) in PARAMS[fmu].items() if r.random() < 0.5}
    if fmu == "robot":
        L = values.get("L", 0.30)
        values["y_fall"] = r.uniform(0.0, 0.1)
        values["y0"] = values["y_fall"] + L + r.uniform(0.02, 0.3)
    if fmu == "terrain" and r.random() < 0.2:
        lc = r.uniform(1, 2)
        values.update(lambda_c_fixed=lc, lambda_r_fixed=lc + r.uniform(0, 2))
    return values


def adversarial_value(vtype, r):
    return r.choice(ADVERSARIAL_INTS) if vtype == "Integer" else r.choice(ADVERSARIAL_REALS)


# --- case generators: a case is plain data (JSON) -----------------------------------------------
def nominal_inputs(fmu, k, r, h):
    """Finite inputs of step k: a terrain foot going into the ground and out, a robot with small
    torque and force, a controller with plausible sensors."""
    t = k * h
    if fmu == "terrain":
        return {"foot_x": r.uniform(-1, 1) * 1e-3, "foot_y": 0.002 - 2.0 * t + 0.5 * math.sin(40 * t) * t,
                "foot_vy": -2.0 + 20 * math.cos(40 * t) * t}
    if fmu == "robot":
        return {"tau": r.uniform(-12, 12), "F_g": max(0.0, r.gauss(20, 40)), "dF_dy": -abs(r.gauss(0, 1e4)),
                "dF_dvy": -abs(r.gauss(0, 100))}
    return {"y": r.uniform(0.25, 0.4), "vx": r.uniform(0, 1.5), "vy": r.uniform(-1, 1), "gamma": r.uniform(-0.3, 0.3),
            "gamma_dot": r.uniform(-5, 5), "l": r.uniform(0.2, 0.3), "l_dot": r.uniform(-1, 1),
            "foot_y": r.uniform(-0.01, 0.1), "foot_vx": r.uniform(-2, 2), "foot_vy": r.uniform(-2, 2),
            "F_g": max(0.0, r.gauss(10, 50)), "h_des": r.uniform(0.3, 0.35), "vx_des": r.uniform(0.5, 1.0)}


def init_ops(params):
    return [["setup"], ["enter"]] + [["set", k, v, "param"] for k, v in params.items()] + [["exit", None]]


def case_params(fmu, r):
    values = valid_params(fmu, r)
    names = list(PARAMS[fmu]) + (["y0", "y_fall"] if fmu == "robot" else [])
    for _ in range(r.choice((0, 1, 1, 2, 3))):
        name = r.choice(names)
        vtype = PARAMS[fmu][name][0] if name in PARAMS[fmu] else "Real"
        values[name] = adversarial_value(vtype, r)
    bad = invalid_params(fmu, values)
    if fmu == "robot" and not all(finite(values.get(k, 0.3)) for k in ("y0", "y_fall")):
        bad += [k for k in ("y0", "y_fall") if not finite(values.get(k, 0.3))]
    ops = init_ops(values)
    # the robot's initial apex state may be invalid for valid single values (body below y_fall,
    # leg too short): then the reason must name the initial state
    ops[-1] = ["exit", bad or None, "initial state" if fmu == "robot" else None]
    h = 1e-4
    for k in range(r.randint(1, 10)):
        ops += [["inputs", nominal_inputs(fmu, k, r, h)], ["step", k * h, h, None], ["get"]]
    return ops


def case_inputs(fmu, r):
    h = 1e-4
    ops = init_ops({"mode": 2} if fmu == "controller" and r.random() < 0.3 else {})
    for k in range(r.randint(5, 40)):
        values = nominal_inputs(fmu, k, r, h)
        for _ in range(r.choice((0, 0, 0, 1, 2))):
            values[r.choice(INPUTS[fmu])] = r.choice(ADVERSARIAL_REALS)
        bad = [n for n, v in values.items() if not finite(v)]
        ops += [["inputs", values], ["step", k * h, h, bad or None], ["get"]]
    return ops


STEP_SIZES = (0.0, -0.0, -1e-3, NAN, INF, -INF, 1e300, 1e-300, 5e-324, 1e3, 30.0, 1.0, 1e-4)


def case_steps(fmu, r):
    ops = init_ops({"mode": 2} if fmu == "controller" else {})
    t = 0.0
    for _ in range(r.randint(1, 8)):
        h = r.choice(STEP_SIZES) if r.random() < 0.6 else 1e-4
        when = r.random()
        t_step = t
        if when < 0.15:
            t_step = r.choice((NAN, INF, -INF))
        elif when < 0.3:
            t_step = t - r.choice((1.0, 1e-3, 1e300))            # backwards in time
        elif when < 0.4:
            t_step = t + r.choice((1.0, 1e6))                    # a jump forward is allowed
        bad = []      # every rule the step breaks: the reason must name one of them
        if not (finite(h) and h > 0):
            bad.append("step_size")
        elif fmu == "robot" and h > 20.0:                         # more than 1e6 substeps of 2e-5 s
            bad.append("step_size")
        if not (finite(t_step) and finite(t_step + h)):
            bad.append("current_time")
        elif t_step < t - 1e-9 * max(1.0, abs(t)):
            bad.append("backwards")
        bad = bad or None
        ops += [["inputs", nominal_inputs(fmu, 0, r, 1e-4)], ["step", t_step, h, bad], ["get"]]
        if bad is None:
            t = t_step + h
    return ops


ORDER_OPS = ("setup", "enter", "exit", "step", "set_input", "set_param", "get", "terminate", "reset",
             "getstate", "setstate", "freestate", "roundtrip", "bad_vr", "wrong_type", "set_output",
             "foreign_state", "double_free")


def case_order(fmu, r):
    ops, t = [], 0.0
    if r.random() < 0.5:    # often start from a proper initialization, then go astray
        ops = init_ops({"mode": 2} if fmu == "controller" else {})
    for _ in range(r.randint(3, 14)):
        op = r.choice(ORDER_OPS + (("null_string",) if fmu == "terrain" else ()))
        if op == "step":
            h = 1e-4
            ops += [["inputs", nominal_inputs(fmu, 0, r, h)], ["step", t, h, "any"]]
            t += h
        elif op == "set_input":
            ops.append(["set", r.choice(INPUTS[fmu]), r.uniform(-0.01, 0.01), "input"])
        elif op == "set_param":
            name = r.choice(list(PARAMS[fmu]))
            ops.append(["set", name, PARAMS[fmu][name][2](r), "param"])
        elif op == "exit":
            ops.append(["exit", "any"])
        elif op == "reset":
            ops.append(["reset"])
            t = 0.0
        else:
            ops.append([op])
    return ops


STATE_BLOBS = ("good", "garbage", "empty", "json_list", "unknown_key", "wrong_type", "truncated", "deep",
               "bad_memory")


def case_state(fmu, r):
    ops = init_ops({"mode": 2} if fmu == "controller" else {})
    h = 1e-4
    for k in range(r.randint(1, 20)):
        ops += [["inputs", nominal_inputs(fmu, k, r, h)], ["step", k * h, h, "any"]]
    ops += [["deserialize", r.choice(STATE_BLOBS)], ["get"]]
    return ops


PROFILES = ("valid", "missing", "directory", "empty", "malformed", "binary", "latin1", "too_big",
            "too_many_segments", "deep_nesting", "unknown_key", "wrong_type", "negative_k_g", "long_path",
            "dev_zero", "relative_missing", "symlink_valid", "fifo")


def case_profile(fmu, r):
    kind = r.choice(PROFILES)
    ops = init_ops({})
    ops.insert(2, ["profile", kind])
    ops[-1] = ["exit", None if kind in ("valid", "symlink_valid") else ["profile", "PROFILE_PATH"]]
    for k in range(r.randint(1, 5)):
        ops += [["inputs", nominal_inputs(fmu, k, r, 1e-4)], ["step", k * 1e-4, 1e-4, None], ["get"]]
    return ops


GENERATORS = {"params": case_params, "inputs": case_inputs, "steps": case_steps, "order": case_order,
              "state": case_state, "profile": case_profile}


def generate(n_per_fmu: int, seed: int):
    """n_per_fmu cases for each FMU, deterministic in seed."""
    r = random.Random(seed)
    cases = []
    for fmu in FMUS:
        kinds = [k for k in KINDS if k != "profile" or fmu == "terrain"]
        for i in range(n_per_fmu):
            kind = kinds[i % len(kinds)]
            cases.append({"fmu": fmu, "kind": kind, "ops": GENERATORS[kind](fmu, r)})
    return cases


# --- the worker: runs cases in its own process -------------------------------------------------
class Files:
    """Profile files of every kind, made once per worker."""

    def __init__(self, folder):
        d = Path(folder)
        (d / "valid.toml").write_text('[[segment]]\nx_end = 0.0\nk_g = 2e5\n[[segment]]\nk_g = 8e4\na = 1.0\n')
        (d / "empty.toml").write_text("")
        (d / "malformed.toml").write_text("[[segment]\nk_g = ")
        (d / "binary.toml").write_bytes(bytes(range(256)) * 8)
        (d / "latin1.toml").write_bytes('[[segment]]\nname = "h\xe4rt"\n'.encode("latin-1"))
        (d / "too_big.toml").write_text("[[segment]]\n" + "# padding\n" * 110_000)
        (d / "too_many.toml").write_text("".join("[[segment]]\nx_end = %d.0\n" % i for i in range(10_001))
                                         + "[[segment]]\n")
        (d / "deep.toml").write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
        (d / "unknown.toml").write_text("[[segment]]\nstiffness = 1e5\n")
        (d / "wrong_type.toml").write_text('[[segment]]\nk_g = "stiff"\n')
        (d / "negative.toml").write_text("[[segment]]\nk_g = -8e4\n")
        (d / "dir").mkdir()
        os.symlink(d / "valid.toml", d / "link.toml")
        os.mkfifo(d / "fifo.toml")
        self.paths = {
            "valid": d / "valid.toml", "missing": d / "nope.toml", "directory": d / "dir", "empty": d / "empty.toml",
            "malformed": d / "malformed.toml", "binary": d / "binary.toml", "latin1": d / "latin1.toml",
            "too_big": d / "too_big.toml", "too_many_segments": d / "too_many.toml", "deep_nesting": d / "deep.toml",
            "unknown_key": d / "unknown.toml", "wrong_type": d / "wrong_type.toml", "negative_k_g": d / "negative.toml",
            "long_path": d / ("x" * 5000), "dev_zero": Path("/dev/zero"), "relative_missing": Path("no/such/p.toml"),
            "symlink_valid": d / "link.toml", "fifo": d / "fifo.toml",
        }


def state_blob(kind, good: bytes) -> bytes:
    if kind == "good":
        return good
    if kind == "garbage":
        return b"\x00\xff garbage \x13" * 10
    if kind == "empty":
        return b""
    if kind == "json_list":
        return b"[1, 2, 3]"
    if kind == "truncated":
        return good[: len(good) // 2]
    if kind == "deep":
        return b"[" * 200_000 + b"]" * 200_000
    data = json.loads(good)
    if kind == "unknown_key":
        data["__class__"] = "os.system"
    elif kind == "wrong_type":
        data[sorted(k for k in data if not k.startswith("_"))[-1]] = {"not": "a value"}
    elif kind == "bad_memory":
        for key in [k for k in data if k.startswith("_") and k != "_t_next"]:
            data[key] = "not the memory"
    return json.dumps(data).encode()


class Runner:
    """Executes one case on a fresh instance and judges it."""

    def __init__(self, fmu_dir, folder):
        from orchestrator.engine.fmu import Fmu
        self.fmus = {name: Fmu(os.path.join(fmu_dir, "%s.fmu" % name)) for name in FMUS}
        self.files = Files(folder)
        self.count = 0

    def run(self, case):
        from fmpy.fmi1 import FMICallException
        fmu = self.fmus[case["fmu"]]
        self.count += 1
        s = fmu.instance("fuzz%d" % self.count)
        raw = s.slave
        variables = fmu.variables
        verdict = Verdict()
        states, serialized, profile_path = [], None, None
        outputs = [v for v in fmu.md.modelVariables if v.causality == "output"]

        def call(label, fn, *args, expect=None, names=None):
            """Run one FMI call; expect 'error' (with `names` in the reason) or None (any)."""
            before = len(s.messages)
            try:
                result, status = fn(*args), 0
            except FMICallException as exc:
                result, status = None, exc.status
            new = [m for m in s.messages[before:] if m.status >= 2]
            verdict.saw(label, status, new, expect, names)
            return result, status

        try:
            for op in case["ops"]:
                kind = op[0]
                if kind == "setup":
                    call("setupExperiment", raw.setupExperiment, None, 0.0)
                elif kind == "enter":
                    call("enterInitializationMode", raw.enterInitializationMode)
                elif kind == "exit":
                    bad = op[1]
                    also = op[2] if len(op) > 2 else None
                    if bad == "any":
                        call("exitInitializationMode", raw.exitInitializationMode)
                    elif bad:
                        names = [profile_path if n == "PROFILE_PATH" else n for n in bad]
                        call("exitInitializationMode", raw.exitInitializationMode, expect="error", names=names)
                    else:
                        _, st = call("exitInitializationMode", raw.exitInitializationMode,
                                     expect="ok_or_named", names=[also] if also else None)
                        if st >= 2 and not also:
                            verdict.wrong("valid parameters refused: %s" % verdict.last_text)
                elif kind == "set":
                    _, name, value, _role = op
                    v = variables[name]
                    setter = {"Real": raw.setReal, "Integer": raw.setInteger}[v.type]
                    call("set %s" % name, setter, [v.valueReference], [value])
                elif kind == "profile":
                    profile_path = str(self.files.paths[op[1]])
                    call("set profile", raw.setString, [variables["profile"].valueReference], [profile_path])
                elif kind == "inputs":
                    vrs = [variables[n].valueReference for n in op[1]]
                    call("set inputs", raw.setReal, vrs, list(op[1].values()))
                elif kind == "step":
                    _, t, h, bad = op
                    if bad == "any":
                        call("doStep", raw.doStep, t, h)
                    elif bad:
                        call("doStep(%r, %r)" % (t, h), raw.doStep, t, h, expect="error", names=bad)
                    else:
                        call("doStep(%r, %r)" % (t, h), raw.doStep, t, h, expect="ok_or_named")
                elif kind == "get":
                    # outputs must be right after a successful call; after a discard or an
                    # error FMI 2.0 makes no promise about them
                    if verdict.statuses and verdict.statuses[-1] == 0:
                        self.check_outputs(case["fmu"], raw, outputs, verdict, call)
                elif kind == "terminate":
                    call("terminate", raw.terminate)
                elif kind == "reset":
                    call("reset", raw.reset)
                elif kind == "getstate":
                    st, status = call("getFMUstate", raw.getFMUstate)
                    if status == 0:
                        states.append(st)
                elif kind == "setstate" and states:
                    call("setFMUstate", raw.setFMUstate, states[-1])
                elif kind == "freestate" and states:
                    # the same state twice: the second free must be refused, not crash
                    call("freeFMUstate", raw.freeFMUstate, states[-1])
                elif kind == "roundtrip":
                    st, status = call("getFMUstate", raw.getFMUstate)
                    if status == 0:
                        blob, status = call("serializeFMUstate", raw.serializeFMUstate, st)
                        if status == 0:
                            back, status = call("deSerializeFMUstate", raw.deSerializeFMUstate, blob)
                            if status == 0:
                                call("setFMUstate", raw.setFMUstate, back)
                elif kind == "deserialize":
                    st, status = call("getFMUstate", raw.getFMUstate)
                    if status != 0:
                        continue
                    serialized, _ = call("serializeFMUstate", raw.serializeFMUstate, st)
                    blob = state_blob(op[1], bytes(serialized))
                    back, status = call("deSerializeFMUstate", raw.deSerializeFMUstate, blob,
                                        expect=None if op[1] == "good" else "error_here_or_at_set")
                    if status == 0:
                        call("setFMUstate", raw.setFMUstate, back,
                             expect="ok_or_named" if op[1] == "good" else "error", names=["FMU state"] if
                             op[1] != "good" else None)
                elif kind == "foreign_state":
                    import ctypes
                    call("setFMUstate(foreign)", raw.setFMUstate, ctypes.c_void_p(0x3039), expect="error",
                         names=["not created by this instance", "refused"])
                elif kind == "double_free":
                    st, status = call("getFMUstate", raw.getFMUstate)
                    if status == 0:
                        call("freeFMUstate", raw.freeFMUstate, st)
                        call("freeFMUstate(again)", raw.freeFMUstate, st, expect="error", names=["freed"])
                        call("setFMUstate(freed)", raw.setFMUstate, st, expect="error", names=["freed"])
                elif kind == "bad_vr":
                    call("setReal(vr 99999)", raw.setReal, [99999], [1.0], expect="error", names=["99999", "refused"])
                    call("getReal(vr 99999)", raw.getReal, [99999], expect="error", names=["99999", "refused"])
                elif kind == "wrong_type":
                    call("setReal(status)", raw.setReal, [0], [1.0], expect="error",
                         names=["value reference 0", "refused"])
                elif kind == "set_output":
                    out = outputs[0]
                    setter = {"Real": raw.setReal, "Integer": raw.setInteger, "Boolean": raw.setBoolean}[out.type]
                    value = 1.0 if out.type == "Real" else 1
                    call("set output %s" % out.name, setter, [out.valueReference], [value], expect="error",
                         names=[str(out.valueReference), "refused"])
                elif kind == "null_string":
                    import ctypes
                    vr = (ctypes.c_uint * 1)(variables["profile"].valueReference)
                    values = (ctypes.c_char_p * 1)(None)
                    call("setString(NULL)", lambda: raw.fmi2SetString(raw.component, vr, 1, values),
                         expect="error", names=["null", "cannot be set", "refused"])
                if verdict.fatal or (verdict.errored and case["kind"] != "order"):
                    break       # an instance in error refuses everything but getters, reset and free
        finally:
            try:
                raw.freeInstance()
            except Exception:
                pass
            from orchestrator.engine import fmu as fmu_mod
            fmu_mod._SINKS.pop(s.name, None)
        return verdict.result()

    @staticmethod
    def check_outputs(fmu, raw, outputs, verdict, call):
        reals = [v for v in outputs if v.type == "Real"]
        values, status = call("getReal(outputs)", raw.getReal, [v.valueReference for v in reals])
        if status != 0:
            return
        got = dict(zip((v.name for v in reals), values))
        bad = [n for n, v in got.items() if not math.isfinite(v)]
        if bad:
            verdict.wrong("output %s = %r is not finite" % (bad[0], got[bad[0]]))
        if fmu == "terrain" and not (got["F_g"] >= 0 and got["depth"] >= 0):
            verdict.wrong("terrain F_g = %r, depth = %r: must be >= 0" % (got["F_g"], got["depth"]))


class Verdict:
    """Collects the calls of one case and judges them (see the module docstring)."""

    def __init__(self):
        self.defects = []
        self.statuses = []
        self.fatal = False
        self.errored = False     # the instance returned fmi2Error: later calls may be refused
        self.last_text = ""

    def wrong(self, why):
        self.defects.append(("wrong", why))

    def saw(self, label, status, messages, expect, names):
        self.statuses.append(status)
        text = " | ".join(m.text for m in messages)
        self.last_text = text
        if status == 4:
            self.fatal = True
            self.defects.append(("fatal", "%s: %s" % (label, text)))
            return
        if status not in (0, 1, 2, 3):
            self.defects.append(("wrong", "%s returned status %r" % (label, status)))
            return
        if status >= 2 and not messages:
            self.defects.append(("unlogged", "%s returned %d with no message" % (label, status)))
            return
        if expect == "error" and status < 2:
            self.defects.append(("wrong", "%s accepted a bad value (%s)" % (label, names)))
        elif expect in ("error", "ok_or_named") and status >= 2 and names and not self.errored \
                and not any(n.lower() in text.lower() for n in names):
            self.defects.append(("wrong", "%s: the reason does not name %s: %s" % (label, names, text)))
        if status == 3:
            self.errored = True
        elif status == 0 and label in ("reset", "setFMUstate"):
            self.errored = False

    def result(self):
        if self.defects:
            order = {k: i for i, k in enumerate(BAD)}
            kind, why = min(self.defects, key=lambda d: order[d[0]])
            return {"outcome": kind, "why": why}
        if 3 in self.statuses:
            return {"outcome": "error", "why": self.last_text}
        if 2 in self.statuses:
            return {"outcome": "discard", "why": self.last_text}
        return {"outcome": "ok", "why": ""}


def worker_main(fmu_dir):
    """Read one JSON case per line on stdin, answer one JSON result per line on stdout."""
    import warnings
    warnings.simplefilter("ignore")       # overflow warnings of numpy on 1e300 inputs
    out = os.fdopen(os.dup(1), "w")
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)   # the FMUs' own prints must not garble answers
    with tempfile.TemporaryDirectory(prefix="hopper_fuzz_") as folder:
        runner = Runner(fmu_dir, folder)
        for line in sys.stdin:
            case = json.loads(line)
            try:
                res = runner.run(case)
            except Exception as exc:          # a defect of the host side or of this script
                res = {"outcome": "wrong", "why": "host exception %s: %s" % (type(exc).__name__, exc)}
            out.write(json.dumps(res) + "\n")
            out.flush()


# --- the parent: runs the cases in workers, restarts a worker that died ------------------------
class Worker:
    def __init__(self, fmu_dir):
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.p = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker", str(fmu_dir)],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                  text=True, env=env, cwd=str(ROOT))

    def ask(self, case, timeout):
        try:
            self.p.stdin.write(json.dumps(case) + "\n")
            self.p.stdin.flush()
        except BrokenPipeError:
            return {"outcome": "crash", "why": "worker exited with %r" % self.p.poll()}
        ready, _, _ = select.select([self.p.stdout], [], [], timeout)
        if not ready:
            self.close()
            return {"outcome": "hang", "why": "no answer in %g s" % timeout}
        line = self.p.stdout.readline()
        if not line:
            code = self.p.wait()
            return {"outcome": "crash", "why": "worker died with exit code %r" % code}
        return json.loads(line)

    def close(self):
        if self.p.poll() is None:
            self.p.kill()
        self.p.wait()


def run_cases(cases, fmu_dir, timeout=30.0):
    """Results of the cases, in order; each in a worker process (restarted after a crash)."""
    results = []
    worker = Worker(fmu_dir)
    try:
        for case in cases:
            res = worker.ask(case, timeout)
            if res["outcome"] in ("crash", "hang"):
                worker.close()
                worker = Worker(fmu_dir)
            results.append(res)
    finally:
        if worker.p.stdin:
            worker.p.stdin.close()
        worker.close()
    return results


def table(cases, results) -> str:
    counts = {fmu: Counter() for fmu in FMUS}
    for case, res in zip(cases, results):
        counts[case["fmu"]][res["outcome"]] += 1
    lines = ["%-11s %6s " % ("fmu", "cases") + " ".join("%8s" % o for o in OUTCOMES)]
    for fmu in FMUS:
        c = counts[fmu]
        lines.append("%-11s %6d " % (fmu, sum(c.values())) + " ".join("%8d" % c[o] for o in OUTCOMES))
    total = sum(counts.values(), Counter())
    lines.append("%-11s %6d " % ("all", sum(total.values())) + " ".join("%8d" % total[o] for o in OUTCOMES))
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=3000, help="cases per FMU (default 3000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--fmus", default=None, help="folder with the built FMUs (default: build into a temp dir)")
    ap.add_argument("--dump", default=None, help="write the defective cases to this JSON file")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker_main(args.worker)
    with tempfile.TemporaryDirectory(prefix="hopper_fuzz_fmus_") as tmp:
        fmu_dir = args.fmus
        if fmu_dir is None:
            sys.path.insert(0, str(ROOT))
            from orchestrator.packaging import build
            build.build_all(tmp)
            fmu_dir = tmp
        cases = generate(args.cases, args.seed)
        t0 = time.perf_counter()
        results = run_cases(cases, fmu_dir)
        wall = time.perf_counter() - t0
    print(table(cases, results))
    by_kind = Counter((c["fmu"], c["kind"], r["outcome"]) for c, r in zip(cases, results))
    print("\nper kind: " + ", ".join("%s/%s %s: %d" % (f, k, o, n) for (f, k, o), n in sorted(by_kind.items())))
    defects = [(c, r) for c, r in zip(cases, results) if r["outcome"] in BAD]
    if args.dump:
        with open(args.dump, "w") as f:
            json.dump([dict(c, result=r) for c, r in defects], f, indent=1)
    for c, r in defects[:20]:
        print("DEFECT %s %s %s: %s" % (c["fmu"], c["kind"], r["outcome"], r["why"][:300]))
    print("\n%d cases in %.1f s, seed %d; defects (fatal, unlogged, wrong, crash, hang): %d"
          % (len(cases), wall, args.seed, len(defects)))
    return 1 if defects else 0


if __name__ == "__main__":
    sys.exit(main())
