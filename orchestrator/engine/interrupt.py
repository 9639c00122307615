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

SIGTERM and SIGHUP (a supervisor stopping the job, a closed terminal) are handled as Ctrl-C is:
the run ends "interrupted" (the message names the signal) and writes what it had. Outside a
run, `as_interrupt()` (the command line's whole life) turns them into KeyboardInterrupt too,
and `deferred()` holds all three back while results are being written. A pool worker also
dies with its parent (`in_worker`: PR_SET_PDEATHSIG), so a parent killed outright (SIGKILL)
leaves no worker running or blocked on a pipe.
"""
from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading

from . import fmu

RETRY_S = 0.002
SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))
"""The signals that interrupt a run."""


def _interrupt(signum):
    """The KeyboardInterrupt of a signal: Ctrl-C plain, the others with their name."""
    if signum == signal.SIGINT:
        return KeyboardInterrupt()
    return KeyboardInterrupt(signal.Signals(signum).name)


PROTECTED: set = set()
"""Code objects an interrupt must not cut in half (an observer updating its record): the
interrupt waits until they return, as it waits for FMU code (`protect`)."""


def protect(function):
    """Mark `function` as one an interrupt waits for (returns it: usable as a decorator)."""
    PROTECTED.add(function.__code__)
    return function


def _in_fmu(frame) -> bool:
    """The frame, or one that called it, is FMU code: a slave unpacked from an FMU, or the
    pythonfmu package its slaves build on (the host's own copy once it is imported here);
    or a protected function (an observer's update)."""
    dirs = [os.path.join(d, "") for d in fmu.EXTRACTED]
    if "pythonfmu" in sys.modules and getattr(sys.modules["pythonfmu"], "__file__", None):
        dirs.append(os.path.join(os.path.dirname(os.path.abspath(sys.modules["pythonfmu"].__file__)), ""))
    dirs = tuple(dirs)
    while frame is not None:
        code = frame.f_code
        if code is fmu._log.__code__ or code in PROTECTED or (dirs and code.co_filename.startswith(dirs)):
            return True
        frame = frame.f_back
    return False


class _Once:
    """SIGINT and SIGALRM handler: raises KeyboardInterrupt once, outside FMU code, while armed."""

    def __init__(self, armed: bool):
        self.fired = False
        self.armed = armed
        self.signum = signal.SIGINT

    def __call__(self, signum, frame):
        if not self.armed:
            return                      # a worker between tasks: nothing to interrupt
        if self.fired and signum in SIGNALS:
            return                      # interrupted already: let the run write its results
        if signum in SIGNALS:
            self.signum = signum
        if _in_fmu(frame):
            self.fired = True
            signal.setitimer(signal.ITIMER_REAL, RETRY_S)
            return
        signal.setitimer(signal.ITIMER_REAL, 0)
        if signum == signal.SIGALRM and not self.fired:
            return
        self.fired = True
        raise _interrupt(self.signum)


_installed: _Once | None = None


def install(armed: bool = False) -> None:
    """Install the handler for good; in a worker process of a pool it stays disarmed except
    while a task runs (`armed()`), so an idle worker is not killed by Ctrl-C."""
    global _installed
    _installed = _Once(armed)
    for signum in SIGNALS + (signal.SIGALRM,):
        signal.signal(signum, _installed)


def in_worker() -> None:
    """Initializer of a pool's worker process: the handler, disarmed between tasks, and death
    with the parent (Linux: PR_SET_PDEATHSIG = SIGKILL; elsewhere a no-op)."""
    install(armed=False)
    die_with_parent()


def die_with_parent() -> bool:
    """Ask the kernel to kill this process when its parent dies (Linux); True if it will."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    return os.getppid() != 1   # the parent may have died before the call: then go now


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
    kinds = SIGNALS + (signal.SIGALRM,)
    old, old_installed = {s: signal.getsignal(s) for s in kinds}, _installed
    install(armed=True)
    try:
        yield
    finally:
        _installed = old_installed
        signal.setitimer(signal.ITIMER_REAL, 0)
        for signum, handler in old.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)


def _raise(signum, frame):
    raise _interrupt(signum)


@contextlib.contextmanager
def as_interrupt():
    """SIGTERM and SIGHUP raise KeyboardInterrupt, as SIGINT does by default (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.getsignal(s) for s in SIGNALS if s != signal.SIGINT}
    for signum in old:
        signal.signal(signum, _raise)
    try:
        yield
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)


@contextlib.contextmanager
def deferred(then: bool = True):
    """SIGINT, SIGTERM and SIGHUP wait until the block has ended (writing results: they are
    written whole), then interrupt as they would have; with then=False they are dropped (the
    block is an interruption already). Main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    old = {s: signal.getsignal(s) for s in SIGNALS}
    for signum in old:
        signal.signal(signum, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
    if not then:
        return
    if caught and callable(old[caught[0]]):
        old[caught[0]](caught[0], None)   # what that signal does here: raise, most often
    elif caught and old[caught[0]] == signal.SIG_DFL and caught[0] != signal.SIGINT:
        os.kill(os.getpid(), caught[0])
