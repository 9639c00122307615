"""Wall time of the same system in three engines, side by side: our master (fixed-step Jacobi
at the same step, as the other two couple), ecos (C++, via ecospy) and fmpy's simulate_ssp, on
the Fig. 7 x-MP run exported as SSP (the same FMUs, connections and parameters). Medians over
repeated runs; the per-hop apex agreement is printed too, and our default scheme for scale.

    python benchmarks/bench_engines.py [--t-end 2.0] [--repeat 3] [--step 2e-4]
"""
import argparse
import copy
import os
import statistics
import tempfile
import time
from pathlib import Path

from orchestrator.interop import foreign, ssp
from orchestrator.runs.wiring import run_cosim
from orchestrator.runs.spec import load_scenario

ROOT = Path(__file__).resolve().parent.parent


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--hops", type=int, default=0, help="stop after this many hops (0: at t_end)")
    ap.add_argument("--t-end", type=float, default=2.0)
    ap.add_argument("--step", type=float, default=2e-4)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    shipped = copy.deepcopy(next(r for r in load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs
                                 if r.name == "xmp"))
    shipped.max_hops, shipped.t_end = args.hops, args.t_end
    spec = copy.deepcopy(shipped)
    spec.algorithm, spec.step, spec.step_stance, spec.step_flight = "jacobi", args.step, None, None
    walls = {"ours (jacobi)": [], "ecos": [], "fmpy simulate_ssp": [], "ours, default scheme": []}
    hops = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = ssp.export_ssp(spec, os.path.join(tmp, "fig7.ssp"))
        for _ in range(args.repeat):
            for name, fn in (("ours (jacobi)", lambda: run_cosim(spec, tmp, progress=False)),
                             ("ecos", lambda: foreign.run_ecos(spec, tmp, ssp_path=path)),
                             ("fmpy simulate_ssp", lambda: foreign.run_fmpy_ssp(spec, tmp, ssp_path=path)),
                             ("ours, default scheme", lambda: run_cosim(shipped, tmp, progress=False))):
                t0 = time.perf_counter()
                res = fn()
                walls[name].append(time.perf_counter() - t0)
                hops[name] = res.hops
    steps = spec.t_end / spec.step
    print("Fig. 7 x-MP, %g s simulated at step %g s (%d steps), median of %d:" % (spec.t_end, spec.step, steps,
                                                                                 args.repeat))
    base = statistics.median(walls["ours (jacobi)"])
    for name, w in walls.items():
        m = statistics.median(w)
        print("  %-20s wall %6.2f s  %6.1f us/step  ratio to ours %.3f" % (name, m, 1e6 * m / steps, m / base))
    print("  ours / ecos wall-time ratio: %.3f (target <= 0.2)" % (base / statistics.median(walls["ecos"])))
    ref = hops["ours (jacobi)"]
    for name, rows in hops.items():
        worst = max(abs(a["apex_height"] - b["apex_height"]) for a, b in zip(ref, rows))
        print("  %-20s max apex difference to ours %.4f mm over %d apexes" % (name, 1e3 * worst, len(rows)))


if __name__ == "__main__":
    main()
