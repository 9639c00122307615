"""Real-time factor of every shipped co-simulated run, side by side with the monolithic
reference engine (scipy solve_ivp, Python right-hand side) on the same run, medians of repeated
runs, with each run's accuracy against the reference.

Wall time counts the whole run as `hopper run` executes it: FMU extraction and instantiation,
initialization, stepping and recording (the FMUs are built beforehand).

    python benchmarks/bench_run.py [--repeat 3] [--runs fig7:mp fig7:xmp fig8:xmp]
"""
import argparse
import statistics
import tempfile
import time
from pathlib import Path

from orchestrator.packaging import build
from orchestrator.runs.reference_run import run_reference
from orchestrator.runs.spec import load_scenario
from orchestrator.runs.wiring import run_cosim

ROOT = Path(__file__).resolve().parent.parent
RUNS = ("fig7:mp", "fig7:xmp", "fig8:xmp", "open_loop:open_loop")


def spec_of(item):
    scenario, run = item.split(":")
    runs = load_scenario(str(ROOT / "scenarios" / ("%s.toml" % scenario))).runs
    return next(r for r in runs if r.name == run) if any(r.name == run for r in runs) else runs[0]


def timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    res = fn()
    return res, time.perf_counter() - t0, time.process_time() - c0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--runs", nargs="+", default=list(RUNS))
    args = ap.parse_args()
    build.ensure_built()
    print("%-20s %8s %9s %9s %7s %9s %9s %7s %8s %9s %9s" % (
        "run", "sim [s]", "co wall", "co cpu", "co RTF", "ref wall", "ref cpu", "ref RTF", "co/ref", "dh [mm]",
        "dv [m/s]"))
    with tempfile.TemporaryDirectory() as tmp:
        for item in args.runs:
            spec = spec_of(item)
            co_w, co_c, ref_w, ref_c = [], [], [], []
            for _ in range(args.repeat):   # alternate, so that both see the same machine load
                co, w, c = timed(lambda: run_cosim(spec, tmp, progress=False))
                co_w.append(w), co_c.append(c)
                ref, w, c = timed(lambda: run_reference(spec, tmp, progress=False))
                ref_w.append(w), ref_c.append(c)
            sim = co.outcome.t
            n = min(len(co.hops), len(ref.hops))
            dh = max(abs(a["apex_height"] - b["apex_height"]) for a, b in zip(co.hops[:n], ref.hops[:n]))
            dv = max(abs(a["apex_vx"] - b["apex_vx"]) for a, b in zip(co.hops[:n], ref.hops[:n]))
            cw, cc, rw, rc = (statistics.median(v) for v in (co_w, co_c, ref_w, ref_c))
            print("%-20s %8.2f %9.2f %9.2f %7.1f %9.2f %9.2f %7.1f %8.2f %9.3f %9.4f" % (
                item, sim, cw, cc, sim / cw, rw, rc, ref.outcome.t / rw, cw / rw, 1e3 * dh, dv))
    print("wall and cpu in s, medians of %d; RTF = simulated s per wall s" % args.repeat)


if __name__ == "__main__":
    main()
