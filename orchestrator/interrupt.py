"""Ctrl-C during a run, delivered where the master catches it.

The FMUs' Python code runs in this interpreter (pythonfmu), so a KeyboardInterrupt raised by
the default SIGINT handler usually lands inside a slave's do_step, where pythonfmu turns it
into fmi2Fatal (the run then ends as an FMU failure, not as "interrupted"), or inside fmpy's
logger callback, where ctypes swallows it. While `delivered_outside_fmus()` is active, SIGINT
raises KeyboardInterrupt only outside FMU code; inside, it retries every few milliseconds
(SIGALRM) until the interpreter is back in the master. The first SIGINT counts; later ones are
ignored until the context ends, so a run is interrupted once and then writes what it had.
"""
from __future__ import annotations

import contextlib
import os
import signal
import threading

RETRY_S = 0.002


def _in_fmu(frame) -> bool:
    from . import fmu
    dirs = tuple(os.path.join(d, "") for d in fmu.EXTRACTED)
    while frame is not None:
        code = frame.f_code
        if code is fmu._log.__code__ or (dirs and code.co_filename.startswith(dirs)):
            return True
        frame = frame.f_back
    return False


class _Once:
    def __init__(self):
        self.fired = False

    def __call__(self, signum, frame):
        if self.fired and signum == signal.SIGINT:
            return                      # interrupted already: let the run write its results
        if _in_fmu(frame):
            self.fired = True
            signal.setitimer(signal.ITIMER_REAL, RETRY_S)
            return
        signal.setitimer(signal.ITIMER_REAL, 0)
        if signum == signal.SIGALRM and not self.fired:
            return
        self.fired = True
        raise KeyboardInterrupt


def install() -> None:
    """Install the handler for good (in a worker process that runs one task after another)."""
    handler = _Once()
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGALRM, handler)


@contextlib.contextmanager
def delivered_outside_fmus():
    """SIGINT raises KeyboardInterrupt once, outside FMU code (main thread only; else a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGALRM)
    install()
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGALRM, old[1])
