"""Old beside new: the performance figures of this checkout and of an earlier commit, measured
side by side in one run (processes alternate old, new, old, new, ... so that a change in the
machine's load hits both alike), medians of the repeats, with the load average.

    python benchmarks/bench_versions.py [--old edc7c41] [--repeat 3] [--what runs hopper-run sweep-runs]

- runs: real-time factor of the shipped Fig. 7 (MP, x-MP) and Fig. 8 runs: run_cosim in one
  process, wall time per run with FMU instantiation, after one warm-up run; steps per run;
- hopper-run: wall time of `hopper run` (Fig. 7, two runs in parallel, plots) in a fresh process,
  and its CPU time (user and system, with every process it started);
- sweep-runs: CPU per run of the first 24 runs of sweeps/stability.toml (25 hops each) in one
  process, as a sweep worker runs them (on reused instances and the sweep's record where the
  version has them).
The old commit is exported with `git archive` into a temporary folder and its FMUs are built
there; the default, edc7c41, is main before the issue-19 work.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

RUNS_CODE = r'''
import json, os, statistics, sys, tempfile, time
sys.path.insert(0, os.getcwd())
from orchestrator.packaging import build
from orchestrator.runs.spec import load_scenario
from orchestrator.runs.wiring import run_cosim
build.ensure_built(log=lambda m: None)
out = {}
for item in ("fig7:mp", "fig7:xmp", "fig8:xmp"):
    scen, run = item.split(":")
    spec = next(r for r in load_scenario("scenarios/%s.toml" % scen).runs if r.name == run)
    tmp = tempfile.mkdtemp()
    run_cosim(spec, tmp, progress=False)
    t0 = time.perf_counter()
    res = run_cosim(spec, tmp, progress=False)
    out[item] = {"wall": time.perf_counter() - t0, "t": res.outcome.t, "steps": res.outcome.steps}
print(json.dumps(out))
'''

SWEEP_CODE = r'''
import json, os, sys, tempfile, time
sys.path.insert(0, os.getcwd())
from orchestrator.engine.fmu import Fmu
from orchestrator.packaging import build
from orchestrator.runs.wiring import ORDER, run_cosim
from orchestrator.studies import sweep_run
from orchestrator.studies.sweep import load_sweep, run_row
paths = {p.stem: str(p) for p in build.ensure_built(log=lambda m: None)}
specs = list(load_sweep("sweeps/stability.toml").specs)[:24]
fmus = {n: Fmu(paths[n]) for n in ORDER}
if hasattr(sweep_run, "ReusedFmu"):
    fmus = {n: sweep_run.ReusedFmu(f) for n, f in fmus.items()}
kw = {"record": sweep_run.RECORD} if hasattr(sweep_run, "RECORD") else {}
run_cosim(specs[0], tempfile.mkdtemp(), progress=False, fmus=fmus, **kw)
c0 = time.process_time()
for s in specs:
    with tempfile.TemporaryDirectory() as work:
        r = run_cosim(s, work, progress=False, fmus=fmus, **kw)
        run_row(s, r.outcome, r.hops, r.header, r.samples)
print(json.dumps({"cpu_per_run": (time.process_time() - c0) / len(specs)}))
'''


def child(tree: Path, code: str) -> dict:
    res = subprocess.run([sys.executable, "-c", code], cwd=tree, capture_output=True, text=True)
    if res.returncode != 0:
        sys.exit("%s failed: %s" % (tree, res.stderr[-2000:]))
    return json.loads(res.stdout.strip().splitlines()[-1])


def hopper_run(tree: Path) -> dict:
    """Wall time, and CPU time (user and system, the command and every process it started)."""
    import resource

    with tempfile.TemporaryDirectory() as out:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, "-m", "orchestrator.app.cli", "run", "--quiet", "--out", out], cwd=tree,
                             capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        sys.exit("hopper run in %s failed: %s" % (tree, res.stderr[-2000:]))
    return {"wall": wall, "cpu": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)}


def export(rev: str, folder: Path) -> Path:
    tree = folder / rev
    tree.mkdir(parents=True)
    archive = subprocess.run(["git", "archive", rev], cwd=ROOT, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    subprocess.run([sys.executable, "-c", "from orchestrator.packaging import build; build.ensure_built(log=lambda m: None)"],
                   cwd=tree, check=True)
    return tree


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", default="edc7c41")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--what", nargs="+", default=["runs", "hopper-run", "sweep-runs"],
                    choices=["runs", "hopper-run", "sweep-runs"])
    args = ap.parse_args(argv)
    subprocess.run([sys.executable, "-c", "from orchestrator.packaging import build; build.ensure_built(log=lambda m: None)"],
                   cwd=ROOT, check=True)
    with tempfile.TemporaryDirectory(prefix="bench_versions_") as tmp:
        trees = {"old (%s)" % args.old: export(args.old, Path(tmp)), "new": ROOT}
        print("load average before: %.2f %.2f %.2f" % os.getloadavg())
        for what in args.what:
            got = {k: [] for k in trees}
            for _ in range(args.repeat):
                for label, tree in trees.items():
                    got[label].append(child(tree, RUNS_CODE) if what == "runs" else hopper_run(tree) if what == "hopper-run"
                                      else child(tree, SWEEP_CODE))
            print("\n%s (medians of %d)" % (what, args.repeat))
            if what == "runs":
                for item in got["new"][0]:
                    cells = []
                    for label in trees:
                        wall = statistics.median(r[item]["wall"] for r in got[label])
                        first = got[label][0][item]
                        cells.append("%s: %.2f s, RTF %.1f, %d steps" % (label, wall, first["t"] / wall, first["steps"]))
                    print("  %-9s %s" % (item, " | ".join(cells)))
            else:
                key = "wall" if what == "hopper-run" else "cpu_per_run"
                meds = [statistics.median(r[key] for r in got[label]) for label in trees]
                print("  " + " | ".join("%s: %.3f s" % (label, m) for label, m in zip(trees, meds))
                      + " | new / old %.2f" % (meds[1] / meds[0]))
                old_rows, new_rows = got[list(trees)[0]], got["new"]
                paired = statistics.median(n[key] / o[key] for o, n in zip(old_rows, new_rows))
                print("  paired: the median of new / old over the %d alternating pairs %.3f" % (args.repeat, paired))
                if what == "hopper-run":
                    cpus = [statistics.median(r["cpu"] for r in got[label]) for label in trees]
                    print("  CPU (user and system): " + " | ".join("%s: %.2f s" % (label, c) for label, c in zip(trees, cpus))
                          + " | new / old %.2f" % (cpus[1] / cpus[0]))
        print("\nload average after: %.2f %.2f %.2f" % os.getloadavg())


if __name__ == "__main__":
    main()
