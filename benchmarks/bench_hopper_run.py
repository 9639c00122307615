"""Wall time of `hopper run` with no argument (the Fig. 7 comparison: two co-simulated runs in
parallel processes, CSVs, plots and summary), as a user runs it, in a fresh process each time;
the FMUs are built first. Median of repeats (target: under 20 s on a 2-core machine).

    python benchmarks/bench_hopper_run.py [--repeat 3]
"""
import argparse
import statistics
import subprocess
import sys
import tempfile
import time

from orchestrator.packaging import build


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    build.ensure_built()
    walls = []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            res = subprocess.run([sys.executable, "-m", "orchestrator.app.cli", "run", "--quiet", "--out", out],
                                 capture_output=True, text=True)
            walls.append(time.perf_counter() - t0)
            if res.returncode != 0:
                sys.exit("hopper run failed (%d): %s" % (res.returncode, res.stderr[-2000:]))
    print("hopper run (Fig. 7, plots included): median %.2f s over %d runs (min %.2f, max %.2f); target < 20 s"
          % (statistics.median(walls), len(walls), min(walls), max(walls)))


if __name__ == "__main__":
    main()
