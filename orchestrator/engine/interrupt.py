"""Ctrl-C during a run, delivered where the master catches it.

The FMUs' Python code runs in this interpreter (pythonfmu), so a KeyboardInterrupt raised by
the default SIGINT handler usually lands inside a slave's do_step, where pythonfmu turns it
into fmi2Fatal (the run then ends as an FMU failure, not as "interrupted"), or inside fmpy's
logger callback, where ctypes swallows it. While `delivered_outside_fmus()` is active, SIGINT
raises KeyboardInterrupt only outside FMU code; inside, it retries every few milliseconds
(SIGALRM) until the interpreter is back in the master. The first SIGINT counts; later ones are
ignored until the context ends, so a run is interrupted once and then writes what it had.
"FMU code" is any frame of an unpacked FMU or of the pythonfmu package. In a pool's worker
processes the handler is armed only while a run executes: an idle worker that died of Ctrl-C
would break the pool and lose the runs still going.
"""
from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading

from . import fmu

RETRY_S = 0.002


def _in_fmu(frame) -> bool:
    """The frame, or one that called it, is FMU code: a slave unpacked from an FMU, or the
    pythonfmu package its slaves build on (the host's own copy once it is imported here)."""
    dirs = [os.path.join(d, "") for d in fmu.EXTRACTED]
    if "pythonfmu" in sys.modules and getattr(sys.modules["pythonfmu"], "__file__", None):
        dirs.append(os.path.join(os.path.dirname(os.path.abspath(sys.modules["pythonfmu"].__file__)), ""))
    dirs = tuple(dirs)
    while frame is not None:
        code = frame.f_code
        if code is fmu._log.__code__ or (dirs and code.co_filename.startswith(dirs)):
            return True
        frame = frame.f_back
    return False


class _Once:
    """SIGINT and SIGALRM handler: raises KeyboardInterrupt once, outside FMU code, while armed."""

    def __init__(self, armed: bool):
        self.fired = False
        self.armed = armed

    def __call__(self, signum, frame):
        if not self.armed:
            return                      # a worker between tasks: nothing to interrupt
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


_installed: _Once | None = None


def install(armed: bool = False) -> None:
    """Install the handler for good; in a worker process of a pool it stays disarmed except
    while a task runs (`armed()`), so an idle worker is not killed by Ctrl-C."""
    global _installed
    _installed = _Once(armed)
    signal.signal(signal.SIGINT, _installed)
    signal.signal(signal.SIGALRM, _installed)


@contextlib.contextmanager
def armed():
    """Ctrl-C interrupts what runs inside (when the handler is installed)."""
    handler = _installed
    if handler is None:
        yield
        return
    before, handler.armed = handler.armed, True
    try:
        yield
    finally:
        handler.armed = before


@contextlib.contextmanager
def delivered_outside_fmus():
    """SIGINT raises KeyboardInterrupt once, outside FMU code (main thread only; else a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global _installed
    old = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGALRM), _installed
    install(armed=True)
    try:
        yield
    finally:
        _installed = old[2]
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGALRM, old[1])
