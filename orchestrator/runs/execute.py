"""Execute the runs of a scenario on their engines (runs.engines), in parallel processes when
there are several, and write what they produced: DIR/<run>.csv, DIR/hops.csv and the outcome
files. A failed run still writes what it had, with the reason in DIR/<run>.outcome.txt."""
from __future__ import annotations

import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor, wait

from ..engine import interrupt
from ..packaging import build
from . import checkpoint, engines, folder
from .results import RunResult, failed, write_results, write_run
from .spec import Scenario
from .wiring import run_cosim

EXIT_CODES = {"t_end": 0, "stop": 0, "fall": 3, "fmu_error": 4, "exception": 4, "interrupted": 130}
"""Exit code of `hopper run` by run outcome (the largest over the runs)."""
EXIT_BAD_INPUT = 2
"""A scenario, sweep, checkpoint or option the user gave is wrong (the message names it)."""
EXIT_FILES = 5
"""A file or folder cannot be read, written or used: missing, not a folder, no permission, full
or read-only file system, in use by another hopper, holding another study's results."""
EXIT_INTERRUPTED = EXIT_CODES["interrupted"]
"""Ctrl-C, SIGTERM or SIGHUP."""


def run_reference(spec, out_dir, progress=True, plan=None):
    """runs.reference_run.run_reference, imported when a run uses it (scipy's integrators
    cost half a second of start-up that `hopper run` on co-simulation does not need)."""
    from .reference_run import run_reference as run
    return run(spec, out_dir, progress=progress, plan=plan)


engines.bind("cosim", run_cosim)
engines.bind("reference", run_reference)


def _execute(args):
    with interrupt.armed():
        return _execute_run(args)


def _execute_and_write(args):
    """A pool worker's task: _execute, then the run's own files (results.write_run) while the
    other runs go on, so they are not left for the end. The handler is disarmed by then: a
    signal does not cut the write (the parent, interrupted too, keeps this result). A file that
    cannot be written is left to the parent's write_results, which says so."""
    result = _execute(args)
    if isinstance(result, RunResult):
        try:
            write_run(result, args[1])
        except OSError:   # files.FileProblem among them
            pass
    return result


def _execute_run(args):
    spec, out_dir, engine, progress, plan = (tuple(args) + (None,))[:5]   # plan: optional
    try:
        return engines.runner(engine)(spec, out_dir, progress=progress, plan=plan)
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # setup failures: report them as the run's outcome
        return failed(spec.name, "exception", "%s: %s" % (type(exc).__name__, exc))


def run_scenario(scenario: Scenario, out_dir: str, engine: str | None = None, jobs: int | None = None,
                 progress: bool = True, checkpoint_every: int = 0, overwrite: bool = False,
                 meanwhile=None) -> list:
    """Run every run of the scenario (several in parallel processes); write results; return them.
    With checkpoint_every = N > 0, each run keeps a checkpoint in out_dir/checkpoint/ (written
    every N communication steps) that `hopper resume` continues from (orchestrator.checkpoint);
    checkpoints of an earlier run in out_dir are removed either way. out_dir is locked for the
    run and must hold this scenario's results or none (runs.folder; `overwrite`: replace another
    scenario's); a file that cannot be written raises files.FileProblem. `meanwhile`: a
    callable run here while the runs execute in worker processes (`hopper run` imports its
    plotting library then), else before they start."""
    for spec in scenario.runs:   # every engine known and available, and able to run it, before anything runs
        engines.runner(engine or spec.engine)
        why = engines.schedule_refusal(spec, engine or spec.engine)
        if why:
            raise ValueError(why)
    if checkpoint_every:
        plain = [spec.name for spec in scenario.runs if not engines.ENGINES[engine or spec.engine].checkpoints]
        if plain:
            raise ValueError("--checkpoint-every: run %s does not use the cosim engine (only co-simulation "
                             "runs are checkpointed)" % ", ".join(plain))
    if jobs is not None and jobs < 1:
        raise ValueError("jobs = %r: must be >= 1 (parallel processes)" % (jobs,))
    names = [spec.name for spec in scenario.runs]
    with folder.claim(out_dir, "run", scenario.name, names, overwrite=overwrite):
        return _run_scenario(scenario, out_dir, engine, jobs, progress, checkpoint_every, meanwhile)


def _run_scenario(scenario, out_dir, engine, jobs, progress, checkpoint_every, meanwhile=None):
    checkpoint.clear(out_dir)
    if any(engines.ENGINES[engine or spec.engine].fmus for spec in scenario.runs):
        build.ensure_built(log=lambda msg: print(msg, file=sys.stderr))   # once, before any worker starts
    show = (progress if len(scenario.runs) == 1 else "lines") if progress else False
    names = [spec.name for spec in scenario.runs]
    tasks = [(spec, out_dir, engine or spec.engine, show,
              checkpoint.Plan(checkpoint.path_for(out_dir, spec.name), checkpoint_every, scenario.name, names)
              if checkpoint_every else None) for spec in scenario.runs]
    results = run_tasks(tasks, jobs, meanwhile)
    with interrupt.deferred():   # a signal now waits until the results are written
        write_results(results, out_dir)
    return results


def run_tasks(tasks, jobs: int | None = None, meanwhile=None) -> list:
    """_execute each (spec, out_dir, engine, progress[, plan]), in parallel processes if several;
    after a Ctrl-C, the runs that did not start or finish their setup count as interrupted.
    `meanwhile` (a callable): called once the workers are started, or before a sequential run."""
    if len(tasks) > 1 and (jobs or os.cpu_count() or 1) > 1:
        return _run_parallel(tasks, min(len(tasks), jobs or os.cpu_count() or 1), meanwhile)
    if meanwhile is not None:
        meanwhile()
    results = []
    with interrupt.delivered_outside_fmus():
        for task in tasks:
            try:
                results.append(_execute(task))
            except KeyboardInterrupt:   # during a run's setup, before its master caught it
                results.append(_interrupted(task[0], "during its setup"))
            if results[-1].outcome.reason == "interrupted":
                break
    return results + [_interrupted(t[0], "before it started") for t in tasks[len(results):]]


def _run_parallel(tasks, workers, meanwhile=None):
    """The runs in worker processes. On Ctrl-C (or SIGTERM, SIGHUP: engine.interrupt) every
    worker is interrupted once (its master returns what it recorded) and the results of
    finished runs are kept; further signals wait until the workers have returned. Workers die
    with this process if it is killed outright (interrupt.in_worker)."""
    with ProcessPoolExecutor(max_workers=workers, initializer=interrupt.in_worker) as pool:
        futures = [pool.submit(_execute_and_write, t) for t in tasks]   # the workers are forked now
        try:
            if meanwhile is not None:
                meanwhile()
            wait(futures)
        except KeyboardInterrupt as exc:
            signum = getattr(signal, exc.args[0], signal.SIGINT) if exc.args else signal.SIGINT
            with interrupt.deferred(then=False):
                for f in futures:
                    f.cancel()
                for proc in list(getattr(pool, "_processes", {}).values()):   # also when only we got it
                    try:
                        os.kill(proc.pid, signum)
                    except ProcessLookupError:
                        pass
                wait(futures)
        return [_result_of(f, task) for f, task in zip(futures, tasks)]


def _result_of(future, task):
    if future.cancelled():
        return _interrupted(task[0], "before it started")
    exc = future.exception()
    if isinstance(exc, KeyboardInterrupt):
        return _interrupted(task[0], "during its setup")
    if exc is not None:
        return failed(task[0].name, "exception", "%s: %s" % (type(exc).__name__, exc))
    return future.result()


def _interrupted(spec, when):
    return failed(spec.name, "interrupted", "interrupted by the user %s" % when)


def exit_code(results) -> int:
    return max((EXIT_CODES.get(r.outcome.reason, 4) for r in results), default=0)


