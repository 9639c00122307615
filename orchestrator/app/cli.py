"""The `hopper` command line."""
from __future__ import annotations

import argparse
import os
import sys
import time

from .. import __version__, files, paths
from ..engine import interrupt
from ..runs.engines import ENGINES


def _reference(args) -> int:
    from ..reference import experiments as ex
    from .plots import plot_fig4, plot_fig5

    files.make_folder(args.out)
    which = ("fig4", "fig5") if args.experiment == "all" else (args.experiment,)
    for name in which:
        t0 = time.perf_counter()
        if name == "fig4":
            impacts = ex.fig4()
            rows = [imp.row() for imp in impacts]
            ex.write_csv(os.path.join(args.out, "fig4.csv"), ex.FIG4_COLUMNS, rows)
            plot_fig4(impacts, os.path.join(args.out, "fig4.png"))
            columns = ex.FIG4_COLUMNS
        else:
            result = ex.robot_drop()
            rows = ex.fig5_rows(result)
            ex.write_csv(os.path.join(args.out, "fig5.csv"), ex.FIG5_COLUMNS, rows)
            plot_fig5(result, os.path.join(args.out, "fig5.png"))
            columns = ex.FIG5_COLUMNS
        print("%s: %d rows -> %s/%s.csv, %s.png (%.1f s)"
              % (name, len(rows), args.out, name, name, time.perf_counter() - t0))
        print(_table(columns, rows))
    return 0


DEFAULT_SCENARIO = "fig7.toml"
"""The default of `hopper run`: the paper's Fig. 7 comparison, runs `mp` and `xmp`."""


def _scenario_path(name):
    """The scenario file of a path or shipped name; ScenarioError listing the shipped names on a miss."""
    if name is None:
        return str(paths.SCENARIOS / DEFAULT_SCENARIO)
    from .shipped import scenario_path
    return scenario_path(name)


def _load(name):
    """The scenario by file or name, or None after printing why it cannot run."""
    from ..runs.spec import ScenarioError, load_scenario

    try:
        return load_scenario(_scenario_path(name))
    except (ScenarioError, ValueError) as exc:
        print("error: %s" % exc, file=sys.stderr)
        return None


def _bind_engines(names) -> None:
    """Import the package that implements each engine named (interop for the foreign ones)."""
    if any(ENGINES[name].provider == "orchestrator.interop" for name in names if name in ENGINES):
        from .. import interop  # noqa: F401  (binds the foreign engines)


def _run(args) -> int:
    from ..runs.execute import run_scenario

    scenario = _load(args.scenario)
    if scenario is None:
        return 2
    _bind_engines([args.engine] if args.engine else [spec.engine for spec in scenario.runs])
    out = args.out or os.path.join("results", scenario.name)
    if args.checkpoint_every < 0:
        print("error: --checkpoint-every = %d: must be >= 0 (communication steps)" % args.checkpoint_every,
              file=sys.stderr)
        return 2
    if not _positive(args.jobs, "--jobs", "parallel processes"):
        return 2
    t0 = time.perf_counter()
    try:
        results = run_scenario(scenario, out, engine=args.engine, jobs=args.jobs, progress=not args.quiet,
                               checkpoint_every=args.checkpoint_every, overwrite=args.overwrite,
                               meanwhile=_import_plots)
    except ValueError as exc:
        print("error: %s" % exc, file=sys.stderr)
        return 2
    return _finish(results, out, t0)


def _import_plots() -> None:
    """Import the plotting library (a third of a second) while the runs execute in workers."""
    from . import plots  # noqa: F401


def _positive(value, option, what) -> bool:
    """An optional count option is None or >= 1; else say so (False)."""
    if value is not None and value < 1:
        print("error: %s = %d: must be >= 1 (%s)" % (option, value, what), file=sys.stderr)
        return False
    return True


def _finish(results, out, t0) -> int:
    from ..runs.execute import exit_code
    from .plots import plot_runs
    from .summary import summary_table

    plots = plot_runs(results, out)
    print(summary_table(results))
    print("wrote %s: %s, hops.csv, %s (%.1f s)" % (out, ", ".join("%s.csv" % r.name for r in results),
                                                   ", ".join(os.path.basename(p) for p in plots),
                                                   time.perf_counter() - t0))
    return exit_code(results)


def _resume(args) -> int:
    from ..runs.checkpoint import CheckpointError, describe
    from ..runs.resume import NothingToResume, resume_dir

    if not _positive(args.jobs, "--jobs", "parallel processes"):
        return 2
    if not os.path.isdir(args.dir):
        raise files.FileProblem(args.dir, "resume", "no such folder")
    t0 = time.perf_counter()
    try:
        print(describe(args.dir), file=sys.stderr)
        results = resume_dir(args.dir, jobs=args.jobs, progress=not args.quiet)
    except NothingToResume as exc:
        print(exc, file=sys.stderr)
        return 0
    except CheckpointError as exc:
        print("error: %s" % exc, file=sys.stderr)
        return 2
    return _finish(results, args.dir, t0)


REPORT_SCENARIOS = ("fig7", "fig8", "fig7_paper", "fig8_paper")


def _report(args) -> int:
    from ..runs.execute import run_scenario
    from ..runs.spec import load_scenario
    from .plots import plot_runs
    from .report import write_report

    if not _positive(args.jobs, "--jobs", "parallel processes"):
        return 2
    files.make_folder(args.out)
    folders = {}
    for name in REPORT_SCENARIOS:
        folder = os.path.join(args.out, name)
        scenario = load_scenario(_scenario_path(name))
        if args.rerun or not _complete(folder, scenario):
            print("running %s (%s) -> %s" % (name, args.engine or "cosim", folder), file=sys.stderr)
            results = run_scenario(scenario, folder, engine=args.engine, jobs=args.jobs, progress=False)
            plot_runs(results, folder)
        else:
            print("%s: the results in %s (--rerun runs it again)" % (name, folder), file=sys.stderr)
        folders[name] = folder
    path = write_report(args.out, folders)
    print("wrote %s (from %s)" % (path, ", ".join(folders.values())))
    return 0


def _complete(folder, scenario) -> bool:
    """A results folder `hopper report` can reuse: hops.csv and its plot, and every run of the
    scenario written (samples and an outcome that is not an interruption)."""
    if not all(os.path.exists(os.path.join(folder, f)) for f in ("hops.csv", "hops.png")):
        return False
    for spec in scenario.runs:
        outcome = os.path.join(folder, "%s.outcome.txt" % spec.name)
        if not (os.path.exists(os.path.join(folder, "%s.csv" % spec.name)) and os.path.exists(outcome)):
            return False
        with open(outcome, encoding="utf-8") as f:
            if f.read().startswith("interrupted"):
                return False
    return True


def _one_run(args):
    """The run of args.scenario named by --run (default: the first), or None after saying why."""
    scenario = _load(args.scenario)
    if scenario is None:
        return None
    runs = {r.name: r for r in scenario.runs}
    name = args.run or scenario.runs[0].name
    if name not in runs:
        print("error: --run %r: the scenario has runs %s" % (name, ", ".join(runs)), file=sys.stderr)
        return None
    return runs[name]


def _export_ssp(args) -> int:
    from ..interop.ssp import export_ssp

    spec = _one_run(args)
    if spec is None:
        return 2
    if spec.schedule:
        print("warning: run %r changes its set points %d times; the SSP carries the first (controller.h_des, "
              "controller.vx_des) and an engine running it will not change them" % (spec.name, len(spec.schedule)),
              file=sys.stderr)
    print(export_ssp(spec, args.output))
    return 0


def _export_fmu(args) -> int:
    from ..interop.container import ContainerError, export_fmu

    spec = _one_run(args)
    if spec is None:
        return 2
    name = spec.name
    if spec.schedule:
        print("warning: run %r changes its set points %d times; the FMU starts at the first and leaves the "
              "changes to its host (inputs h_des, vx_des)" % (name, len(spec.schedule)), file=sys.stderr)
    if spec.step_stance or spec.step_flight:
        print("note: the FMU steps at the base step %g s throughout (the contact-adaptive steps of the run "
              "are our master's)" % spec.step, file=sys.stderr)
    try:
        print(export_fmu(spec, args.output))
    except ContainerError as exc:
        print("error: %s" % exc, file=sys.stderr)
        return 2
    print("one FMI 2.0 co-simulation FMU, Gauss-Seidel (robot, terrain, controller) at a fixed step of %g s; the "
          "set points are its inputs h_des, vx_des (start %s); run it with: fmpy simulate %s --stop-time %g "
          "--step-size %g" % (spec.step, _initial_setpoints(spec), args.output, spec.t_end, spec.step),
          file=sys.stderr)
    return 0


def _initial_setpoints(spec) -> str:
    from ..runs.spec import setpoints_at
    return ", ".join("%s = %g" % kv for kv in sorted(setpoints_at(spec, 0, 0.0).items()))


def _compare(args) -> int:
    from ..runs.results import compare

    for folder in (args.dir_a, args.dir_b):
        if not os.path.isdir(folder):
            raise files.FileProblem(folder, "compare", "no such folder")
        if not os.path.isfile(os.path.join(folder, "hops.csv")):
            raise files.FileProblem(folder, "compare", "no hops.csv in it (not a `hopper run` result folder)")
    print(compare(args.dir_a, args.dir_b))
    return 0


def _sweep_path(name):
    """The sweep file of a path or shipped name; SweepError listing the shipped names on a miss."""
    from .shipped import sweep_path
    return sweep_path(name)


def _sweep(args) -> int:
    from ..studies.sweep import SweepError, load_sweep
    from ..studies.sweep_run import run_sweep

    try:
        sweep = load_sweep(_sweep_path(args.sweep))
    except SweepError as exc:
        print("error: %s" % exc, file=sys.stderr)
        return 2
    if not _positive(args.workers, "--workers", "worker processes"):
        return 2
    if args.scheduler and args.workers:
        print("note: --workers sizes the local cluster only; using the workers of %s" % args.scheduler,
              file=sys.stderr)
    out = args.out or os.path.join("results", sweep.name)
    try:
        rep = run_sweep(sweep, out, scheduler=args.scheduler, workers=args.workers, engine=args.engine,
                        progress=not args.quiet, overwrite=args.overwrite)
    except files.FileProblem:
        raise   # the command line's file-system error
    except OSError as exc:   # no scheduler at that address
        print("error: %s" % exc, file=sys.stderr)
        return 4
    counts = rep.counts()
    print("%s: %d runs (%d ran now, %d already in %s): %s" % (
        sweep.name, rep.total, rep.submitted, rep.skipped, out,
        ", ".join("%d %s" % (n, k) for k, n in sorted(counts.items())) or "none finished"))
    print("wrote %s (%.1f s)" % (rep.table, rep.wall))
    if rep.interrupted:
        return 130
    return 4 if counts.get("exception") else 0


def _plot_sweep(args) -> int:
    from .sweep_plots import plot_sweep

    table = os.path.join(args.dir, "runs.parquet")
    if not os.path.exists(table):
        print("error: %s: no such file (run `hopper sweep ... --out %s` first)" % (table, args.dir), file=sys.stderr)
        return 2
    try:
        path = plot_sweep(args.dir, x=args.x, y=args.y, facet=args.facet, out=args.output)
    except KeyError as exc:
        print("error: %s" % exc.args[0], file=sys.stderr)
        return 2
    print(path)
    return 0


def _build(args) -> int:
    from ..packaging.build import FMU_DIR, build_all, ensure_built

    out = args.out or FMU_DIR
    options = {"plain_binary": args.plain_binary, "platforms": args.platform}
    paths = build_all(out, **options) if args.force else ensure_built(out, **options)
    for path in paths:
        print(path)
    return 0


def _table(columns, rows) -> str:
    cells = [list(columns)] + [["%d" % v if isinstance(v, int) else "%.6g" % v for v in row] for row in rows]
    widths = [max(len(r[k]) for r in cells) for k in range(len(columns))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in cells)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hopper", description=__doc__, epilog=EXIT_HELP,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version="hopper (deformable-hopper) %s" % __version__,
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True)
    ref = sub.add_parser("reference", help="the paper's impact experiments on the monolithic reference engine")
    ref.add_argument("experiment", choices=("fig4", "fig5", "all"),
                     help="fig4: a 1 kg ball dropped onto five lambda_r; fig5: the robot dropped onto k_g = 1e6, "
                     "a = 0.5 (recompressions); all: both")
    ref.add_argument("--out", default="results", help="output directory (default: results)")
    ref.set_defaults(func=_reference)
    run = sub.add_parser("run", help="co-simulate a scenario (TOML) and write results and plots")
    run.add_argument("scenario", nargs="?", default=None,
                     help="scenario file or name in scenarios/ (default: %s)" % DEFAULT_SCENARIO)
    run.add_argument("--out", default=None, help="output directory (default: results/<scenario name>)")
    run.add_argument("--engine", "--master", dest="engine", choices=tuple(ENGINES),
                     default=None, help="cosim: the FMUs through our master (default); reference: the monolithic "
                     "engine; ecos, fmpy-ssp: the scenario exported as SSP and run in that engine")
    run.add_argument("--jobs", type=int, default=None, help="parallel processes for several runs")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--overwrite", action="store_true", help="replace the results of another scenario in "
                     "--out (refused otherwise)")
    run.add_argument("--checkpoint-every", type=int, default=0, metavar="N",
                     help="keep a checkpoint of each run in DIR/checkpoint/<run>.json, written after "
                     "initialization and every N communication steps (0: none, the default); "
                     "`hopper resume DIR` continues from it")
    run.set_defaults(func=_run)
    res = sub.add_parser("resume", help="continue the checkpointed runs of a result folder to their end")
    res.add_argument("dir", help="the --out DIR of `hopper run --checkpoint-every N`")
    res.add_argument("--jobs", type=int, default=None, help="parallel processes for several runs")
    res.add_argument("--quiet", action="store_true", help="no progress bar")
    res.set_defaults(func=_resume)
    rep = sub.add_parser("report", help="run Figs. 7 and 8, ours and as published (those not in --out yet), and "
                         "write a Markdown report")
    rep.add_argument("--out", default="results/report", help="output directory (default: results/report); "
                     "the results of each scenario go to DIR/<scenario>, and those already there are reused")
    rep.add_argument("--engine", choices=("cosim", "reference"), default=None,
                     help="engine of the runs it makes (default: cosim); results already in DIR are reused "
                     "whatever engine wrote them, so give --rerun with it")
    rep.add_argument("--rerun", action="store_true", help="run every scenario again, even where DIR holds its results")
    rep.add_argument("--jobs", type=int, default=None, help="parallel processes for the runs of a scenario "
                     "(default: one per core)")
    rep.set_defaults(func=_report)
    exp = sub.add_parser("export-ssp", help="export one run of a scenario as an SSP 1.0 archive")
    exp.add_argument("scenario", help="scenario file or name in scenarios/")
    exp.add_argument("-o", "--output", required=True, help="the .ssp file to write")
    exp.add_argument("--run", default=None, help="which [[runs]] entry (default: the first)")
    exp.set_defaults(func=_export_ssp)
    efm = sub.add_parser("export-fmu", help="export one run of a scenario as one FMI 2.0 co-simulation FMU "
                                            "(the three FMUs in an fmu-manipulation-toolbox container)")
    efm.add_argument("scenario", help="scenario file or name of a shipped one (as for hopper run)")
    efm.add_argument("-o", "--output", required=True, help="the .fmu file to write (its stem names the model)")
    efm.add_argument("--run", default=None, help="which [[runs]] entry (default: the first)")
    efm.set_defaults(func=_export_fmu)
    cmp_ = sub.add_parser("compare", help="per-hop differences between two result folders")
    cmp_.add_argument("dir_a", help="a results folder (`hopper run --out DIR`); differences are A - B")
    cmp_.add_argument("dir_b", help="the other results folder")
    cmp_.set_defaults(func=_compare)
    swp = sub.add_parser("sweep", help="a parameter study (sweep file, TOML) on Dask: one row per run in DIR/runs.parquet")
    swp.add_argument("sweep", help="sweep file or name in sweeps/")
    swp.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (default: a local "
                     "cluster with one worker process per core)")
    swp.add_argument("--workers", type=int, default=None, help="worker processes of the local cluster")
    swp.add_argument("--out", default=None, help="output directory (default: results/<sweep name>); runs "
                     "already there are skipped")
    swp.add_argument("--engine", choices=("cosim", "reference"), default=None,
                     help="engine for every run (default: the scenario's run.engine)")
    swp.add_argument("--quiet", action="store_true", help="no progress bar")
    swp.add_argument("--overwrite", action="store_true", help="replace the results of another study in "
                     "--out (refused otherwise)")
    swp.set_defaults(func=_sweep)
    psw = sub.add_parser("plot-sweep", help="heat maps of a sweep's results (success, final errors, ...)")
    psw.add_argument("dir", help="the sweep's output directory (with runs.parquet)")
    psw.add_argument("--x", default=None, help="column on the x axis (default: terrain.k_g, or the first axis)")
    psw.add_argument("--y", default=None, help="column on the y axis (default: max_lambda, or the second axis)")
    psw.add_argument("--facet", default="controller", help="one panel per value of this column (default: controller)")
    psw.add_argument("-o", "--output", default=None, help="image to write (default: DIR/sweep.png)")
    psw.set_defaults(func=_plot_sweep)
    bld = sub.add_parser("build", help="build fmus/terrain.fmu, fmus/robot.fmu and fmus/controller.fmu")
    bld.add_argument("--out", default=None, help="output directory (default: the project's fmus/)")
    bld.add_argument("--force", action="store_true", help="rebuild even what is up to date")
    bld.add_argument("--plain-binary", action="store_true",
                     help="ship pythonfmu's own binaries instead of the status shim (exceptions become fmi2Fatal, "
                          "no state-machine or value-reference checks; another guid)")
    bld.add_argument("--platform", action="append", choices=("linux64", "win64"), default=None,
                     help="a platform to compile the status shim for (repeatable; default: linux64, and win64 "
                          "when x86_64-w64-mingw32-gcc is installed)")
    bld.set_defaults(func=_build)
    from .viz_cmds import add_commands
    add_commands(sub)
    from .terrain_cmds import add_commands as add_terrain_commands
    add_terrain_commands(sub)
    return parser


EXIT_HELP = """exit codes:
  0    done (every run ended at t_end or its stop rule; or nothing left to resume)
  2    bad input: a scenario, sweep, checkpoint or option value (the message names it)
  3    a run fell
  4    an FMU error (or a run that raised)
  5    a file or folder cannot be read, written or used (missing, not a folder, no permission,
       full or read-only file system, in use by another hopper, holding another study's results)
  130  interrupted: Ctrl-C, SIGTERM or SIGHUP (what was done is written)"""


def main(argv=None) -> int:
    """Run one command; file-system problems and interruptions end it with one line and their
    exit code (EXIT_HELP), never a traceback."""
    from ..runs.execute import EXIT_FILES, EXIT_INTERRUPTED

    args = build_parser().parse_args(argv)
    with interrupt.as_interrupt():
        try:
            return args.func(args)
        except KeyboardInterrupt as exc:
            print("interrupted%s" % (" by %s" % exc.args[0] if exc.args else ""), file=sys.stderr)
            return EXIT_INTERRUPTED
        except files.FileProblem as exc:
            print("error: %s" % exc, file=sys.stderr)
            return EXIT_FILES
        except OSError as exc:   # a file or folder the command could not use
            if exc.filename is None:
                raise
            print("error: %s: %s" % (exc.filename, exc.strerror or exc), file=sys.stderr)
            return EXIT_FILES
        except RuntimeError as exc:   # the FMUs cannot be built (e.g. the status shim does not compile)
            from ..packaging.build import BuildError
            if not isinstance(exc, BuildError):
                raise
            print("error: %s" % exc, file=sys.stderr)
            return 2


def console() -> int:
    """The `hopper` command: main(), then out (`leave`). Not in main(), which tests call
    again and again in one process. Before main(): matplotlib, when a command imports it,
    without its artists' generated set() docs (artist_docs: 40 % of importing it)."""
    from . import artist_docs

    artist_docs.install()
    return leave(main())


def leave(code: int) -> int:
    """End the hopper process with `code` once its command is done: the exit handlers run
    (atexit: logging, multiprocessing, the FMUs' extraction folders, ...) and the standard
    streams are flushed, then the process ends without the interpreter's teardown, which
    takes apart every module and object one by one (23 ms of `hopper run`'s exit, 34 -> 11
    ms). While another thread runs, the interpreter's own exit waits for it: then this
    returns `code` for sys.exit, after gc.freeze() (else its collections go over every object
    the plotting library made, 0.12 s once)."""
    import atexit
    import gc
    import threading

    gc.freeze()
    if threading.active_count() > 1 or not hasattr(atexit, "_run_exitfuncs") or not isinstance(code, int):
        return code
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):   # a closed pipe (hopper run | head): as the interpreter's exit says it
            code = code or 120
    _flush_c_streams()
    os._exit(code)


def _flush_c_streams() -> None:
    """fflush(NULL): what compiled code in the process (an engine run in-process, an FMU's
    binary) wrote through C's buffered streams, which exit() would flush and _exit does not."""
    try:
        import ctypes
        libc = ctypes.CDLL(None)
        libc.fflush(None)
    except (OSError, AttributeError):   # no C library to ask (Windows): nothing buffered there to lose
        pass


if __name__ == "__main__":
    sys.exit(console())
