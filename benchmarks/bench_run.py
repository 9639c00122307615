"""Wall time and real-time factor of a 10-hop open-loop run: co-simulation (three FMUs through
our master, default scheme) and the monolithic reference engine, side by side, medians of
repeated runs.

    python benchmarks/bench_run.py [--repeat 3]
"""
import argparse
import statistics
import tempfile
import time

from orchestrator import build
from orchestrator.cosim import run_cosim
from orchestrator.runs import run_reference
from orchestrator.scenario import parse_scenario

SCENARIO = {"run": {"t_end": 10.0, "max_hops": 10}, "robot": {"vx0": 1.0}, "terrain": {"k_g": 4e5, "a": 0.0},
            "controller": {"mode": 2, "gamma_td_fixed": 0.14, "tau_s_fixed": -1.0}}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    build.ensure_built()
    spec = parse_scenario(SCENARIO).runs[0]
    rows = {"cosim": [], "reference": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            for engine, fn in (("cosim", run_cosim), ("reference", run_reference)):
                t0 = time.perf_counter()
                res = fn(spec, tmp, progress=False)
                wall = time.perf_counter() - t0
                assert res.hops[-1]["hop"] == 10, res.outcome.describe()
                rows[engine].append((wall, res.outcome.t))
    print("10-hop open-loop run (%s, step %g s, %s coupling), median of %d:" % (spec.algorithm, spec.step,
                                                                                 spec.coupling, args.repeat))
    med = {}
    for engine, vals in rows.items():
        wall = statistics.median(v[0] for v in vals)
        sim = vals[0][1]
        med[engine] = wall
        steps = sim / spec.step
        print("  %-9s wall %6.2f s  simulated %.3f s  real-time factor %.3f  (%.1f us per communication step)"
              % (engine, wall, sim, sim / wall, 1e6 * wall / steps))
    print("  cosim / reference wall-time ratio: %.2f" % (med["cosim"] / med["reference"]))


if __name__ == "__main__":
    main()
