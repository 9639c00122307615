"""The robot's RK4 substeps compiled (kernel.c), loaded with ctypes (standard library) where
the build shipped them for this platform; `stepper._substeps` runs them through `substeps`
below, and runs its own Python when no kernel is loaded or the kernel cannot give the Python's
result (a result that is not finite, where Python arithmetic may raise instead; more turns
than TURNS). The kernel computes the same operations in the same order as the Python, so it
gives the same numbers (tests compare them bit for bit)."""
from __future__ import annotations

import ctypes

from fmu_common import native

TURNS = 64
"""Turn heights the kernel records in one call (a step with more runs in Python)."""
STEM = "robot_kernel"
"""The kernel's file name, without the platform's suffix (fmu_common.native.SUFFIX)."""

_fn = None
_io = (ctypes.c_double * 20)()
_par = (ctypes.c_double * 26)()
_table = (ctypes.c_double * 64)()
_turns = (ctypes.c_double * TURNS)()
_n_turns = ctypes.c_int(0)
_n_turns_ref = ctypes.byref(_n_turns)


def load(path) -> str | None:
    """Use the kernel at `path` (None: stop using one); returns why it cannot be used, or None."""
    global _fn
    if path is None:
        _fn = None
        return None
    dp = ctypes.POINTER(ctypes.c_double)
    fn, problem = native.load(path, "robot_substeps", ctypes.c_int,
                              [dp, dp, dp, ctypes.c_int, ctypes.c_double, ctypes.c_int, dp, ctypes.c_int,
                               ctypes.POINTER(ctypes.c_int)])
    if fn is not None:
        _fn = fn
    return problem


def loaded() -> bool:
    return _fn is not None


def substeps(z, held, meters, law, leg0, ground, dt, n_sub, p, stop_below, turns, stop_force=None, apex=None):
    """stepper._substeps in the kernel: the same result, or None where the Python must run it."""
    if _fn is None:
        return None
    kind = ground.law
    table = ground.handovers() if kind != 0 else ()
    if 2 * len(table) > len(_table) or (turns is not None and len(turns)):
        return None   # (the kernel counts turns from the step's start)
    io = _io
    io[0:8] = z
    io[8] = 1.0 if held else 0.0
    io[9:14] = meters[:5]
    io[16] = meters[5]
    io[14], io[15] = ground.law_y_ref, ground.law_stiffness
    if leg0 is not None:
        torque = (1.0, law.tau, law.dtau_dgamma, law.dtau_dgamma_dot, leg0[0], leg0[1])
    else:
        torque = (0.0, law, 0.0, 0.0, 0.0, 0.0)
    _par[:] = (p.M, p.m, p.L, p.k, p.b, p.g, p.tau_max, p.F_stick, ground.F_g, ground.dF_dy, ground.dF_dvy,
               z[5], z[7], float(kind), ground.law_b_g, ground.law_n) + torque + (
        2.0 if stop_force is not None else 0.0 if stop_below is None else 1.0,
        stop_force if stop_force is not None else 0.0 if stop_below is None else stop_below,
        0.0 if turns is None else 1.0, 0.0 if apex is None else 1.0)
    if table:
        _table[0:2 * len(table)] = [v for pair in table for v in pair]
    _n_turns.value = 0
    done = _fn(io, _par, _table, len(table), dt, n_sub, _turns, TURNS, _n_turns_ref)
    if done < 0:
        return None
    n = _n_turns.value
    if turns is not None:
        if n > TURNS:
            return None
        turns.extend(_turns[:n])
    out = io[:]
    if apex is not None and out[17] >= 0.0:
        apex.append((int(out[17]), out[18], out[19]))
    return out[0:8], out[8] != 0.0, (*out[9:14], out[16]), None if kind == 0 else (out[14], out[15]), done
