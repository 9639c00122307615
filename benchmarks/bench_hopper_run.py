"""Wall time of `hopper run` with no argument (the Fig. 7 comparison: two co-simulated runs in
parallel processes, CSVs, plots and summary), as a user runs it, in a fresh process each time;
the FMUs are built first. Median of repeats, with the CPU time (user and system) of the command
and every process it started.

With --cores, beside each repeat, the same CPU-bound loop of pure Python run alone and then as
two processes at once: what two busy processes get of this machine's two cores at that moment
(2.0 when each gets a whole core, 1.0 when they share one), and the loop's time alone: the
speed of one core then, to read passes of other hours and sessions by (about 1 s in session 11,
1.44 s in session 14). On a virtual machine the CPU time is the guest's own account, and it
moves with the machine's load as the wall time does (on the 2-core development machine, 3.1 to
4.2 s of user time for the same commit's `hopper run` within an hour, its kernel reporting no
steal time).

With --phases, one more `hopper run` whose phases are stamped as they begin and end (the
command's own functions wrapped, in the process and in its forked workers): where its wall time
goes (start-up, the workers' FMU set-up, the runs, the plots, the interpreter's exit).

With --env NAME=VALUE (repeatable; NAME= unsets NAME), the same code run in alternating pairs
as it is and with that environment: the medians of each, the median of the pairs' ratios and
the CPU times. E.g. `--env OPENBLAS_NUM_THREADS=1`, or on a machine that sets
PYTHONDONTWRITEBYTECODE, the command with the bytecode of every module it imports, as Python's
default gives it from the second run on: `--env PYTHONDONTWRITEBYTECODE= --env
PYTHONPYCACHEPREFIX=/tmp/hopper-pyc` (a folder of its own: bytecode written beside the sources
would be read by the other side too).

    python benchmarks/bench_hopper_run.py [--repeat 3] [--phases] [--cores] [--env NAME=VALUE ...]
"""
import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

from orchestrator.packaging import build

PHASES = r'''
import os, sys, time
T0 = float(sys.argv[1])
def stamp(what):
    print("%.3f %d %s" % (time.time() - T0, os.getpid(), what), file=sys.stderr, flush=True)
stamp("interpreter up")
from orchestrator.app import cli
from orchestrator.engine import master
from orchestrator.runs import execute
stamp("command imported")
def wrapped(owner, name):
    inner = getattr(owner, name)
    def outer(*a, **k):
        stamp("> " + name)
        try:
            return inner(*a, **k)
        finally:
            stamp("< " + name)
    setattr(owner, name, outer)
for owner, name in ((execute, "run_tasks"), (cli, "_import_plots"), (cli, "_finish"), (master.Master, "run"),
                    (cli, "leave")):
    wrapped(owner, name)
sys.argv = ["hopper", "run", "--quiet", "--out", sys.argv[2]]
sys.exit(cli.console())   # the hopper command's own entry point (which ends the process in leave)
'''


def phases(out):
    t0 = time.time()
    res = subprocess.run([sys.executable, "-c", PHASES, repr(t0), out], capture_output=True, text=True)
    wall = time.time() - t0
    if res.returncode != 0:
        sys.exit("hopper run failed (%d): %s" % (res.returncode, res.stderr[-2000:]))
    main_pid = None
    print("hopper run, phases (s since the command was started; w = a worker process):")
    for line in res.stderr.splitlines():
        parts = line.split(" ", 2)
        if len(parts) != 3 or not parts[1].isdigit():
            continue   # a warning of the plotting library
        main_pid = main_pid or parts[1]
        print("  %6s %s %s" % (parts[0], " " if parts[1] == main_pid else "w", parts[2]))
    print("  %6.3f   process ended" % wall)


SPIN = "x = 0\nfor i in range(%d): x += i * i" % 8_000_000
"""About 1 s of one core."""


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def capacity(rounds: int = 3) -> tuple:
    """(2 x (the loop's wall time alone) / (the wall time of two at once, until both end), the
    loop's wall time alone): medians of `rounds` of each, alternating. The second is the speed of
    one core at that moment, to compare passes of other sessions by."""
    alone, pair = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", SPIN], check=True)
        alone.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        both = [subprocess.Popen([sys.executable, "-c", SPIN]) for _ in range(2)]
        for p in both:
            p.wait()
        pair.append(time.perf_counter() - t0)
    return 2.0 * statistics.median(alone) / statistics.median(pair), statistics.median(alone)


def _one(out, env=None):
    """(wall, CPU) of one `hopper run` into `out` (its entry point, in a fresh process)."""
    cpu0, t0 = _children_cpu(), time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "orchestrator.app.cli", "run", "--quiet", "--overwrite", "--out", out],
                         capture_output=True, text=True, env=env)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    if res.returncode != 0:
        sys.exit("hopper run failed (%d): %s" % (res.returncode, res.stderr[-2000:]))
    return wall, cpu


def changed_env(settings) -> dict:
    """os.environ with each NAME=VALUE of `settings` set (NAME= removes NAME)."""
    env = dict(os.environ)
    for item in settings:
        name, sep, value = item.partition("=")
        if not sep or not name:
            sys.exit("--env %r: give NAME=VALUE (NAME= to unset NAME)" % item)
        if value:
            env[name] = value
        else:
            env.pop(name, None)
    return env


def compare_env(settings, repeat) -> None:
    """Alternating pairs of `hopper run` as it is and with `settings` (after one of each to warm up)."""
    env = changed_env(settings)
    rows = {"as is": [], "with": []}
    with tempfile.TemporaryDirectory() as out:
        _one(os.path.join(out, "a"))
        _one(os.path.join(out, "b"), env)
        for i in range(repeat):
            order = (("as is", None, "a"), ("with", env, "b"))
            for side, side_env, sub in (order if i % 2 == 0 else order[::-1]):
                rows[side].append(_one(os.path.join(out, sub), side_env))
    print("hopper run as it is against with %s, %d alternating pairs:" % (" ".join(settings), repeat))
    for side, got in rows.items():
        print("  %-6s median %.3f s (min %.3f), CPU %.3f s" % (side, statistics.median(w for w, _ in got),
                                                             min(w for w, _ in got), statistics.median(c for _, c in got)))
    print("  paired: the median of with / as is %.3f (wall), %.3f (CPU)"
          % (statistics.median(b[0] / a[0] for a, b in zip(rows["as is"], rows["with"])),
             statistics.median(b[1] / a[1] for a, b in zip(rows["as is"], rows["with"]))))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--phases", action="store_true", help="also one run with its phases stamped")
    ap.add_argument("--cores", action="store_true", help="beside each run, what two processes get of the cores")
    ap.add_argument("--env", action="append", default=[], metavar="NAME=VALUE",
                    help="compare with this environment instead (NAME= unsets NAME; repeatable)")
    args = ap.parse_args()
    build.ensure_built()
    if args.env:
        compare_env(args.env, args.repeat)
        return
    walls, cpus, caps = [], [], []
    for _ in range(args.repeat):
        if args.cores:
            caps.append(capacity())
        with tempfile.TemporaryDirectory() as out:
            wall, cpu = _one(out)
            walls.append(wall)
            cpus.append(cpu)
    print("hopper run (Fig. 7, plots included): median %.2f s over %d runs (min %.2f, max %.2f); CPU %.2f s "
          "(median; CPU/wall %.2f)" % (statistics.median(walls), len(walls), min(walls), max(walls),
                                       statistics.median(cpus), statistics.median([c / w for c, w in zip(cpus, walls)])))
    if caps:
        cores = [c for c, _ in caps]
        print("two busy processes got %.2f cores of 2 (median, min %.2f, max %.2f); the loop alone took %.2f s "
              "(median)" % (statistics.median(cores), min(cores), max(cores), statistics.median(a for _, a in caps)))
    if args.phases:
        with tempfile.TemporaryDirectory() as out:
            phases(out)


if __name__ == "__main__":
    main()
