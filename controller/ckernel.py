"""The controller's stance prediction compiled (kernel.c), loaded with ctypes (standard
library) where the build shipped it for this platform; `stance_model.simulate_stance` runs it
through `stance` below, and runs its own Python when no kernel is loaded or the kernel cannot
give the Python's result (a division by zero, where Python raises). The kernel computes the
same operations in the same order as the Python, so it gives the same numbers (tests compare
them bit for bit)."""
from __future__ import annotations

import ctypes

from fmu_common import native

STEM = "controller_kernel"
"""The kernel's file name, without the platform's suffix (fmu_common.native.SUFFIX)."""

_fn = None
_in = (ctypes.c_double * 11)()
_out = (ctypes.c_double * 6)()


def load(path) -> str | None:
    """Use the kernel at `path` (None: stop using one); returns why it cannot be used, or None."""
    global _fn
    if path is None:
        _fn = None
        return None
    dp = ctypes.POINTER(ctypes.c_double)
    fn, problem = native.load(path, "stance_predict", ctypes.c_int, [dp, dp])
    if fn is not None:
        _fn = fn
    return problem


def loaded() -> bool:
    return _fn is not None


def stance(s, tau, m, dt):
    """simulate_stance from the touchdown state s (px, py, vx, vy, 0) in the kernel: (False,)
    without a liftoff, (True, T, l_dot_sq, px, py, vx, vy) at the liftoff, or None where the
    Python must run it."""
    _in[:] = (s[0], s[1], s[2], s[3], tau, m.M, m.L, m.k, m.b, m.g, dt)
    code = _fn(_in, _out)
    if code < 0:
        return None
    return (False,) if code == 0 else (True,) + tuple(_out)
