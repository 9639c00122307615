"""Sweep throughput on Dask: the same 16-run sweep on a LocalCluster of 1 worker and of 2
workers (one process each, one thread), wall time of `run_sweep` with the clusters already up
(start-up printed apart), the two measured in turn (1, 2, 1, 2, ...) so that a change in the
machine's load hits both alike; medians and best of the repeats, and their ratios (target
>= 1.8).

    python benchmarks/bench_sweep.py [--repeats 3] [--hops 30]

The runs: uniform ground, k_g in {1e5, 2e5, 4e5, 8e5} x max lambda in {1, 2} x MP, x-MP, Fig. 8
set points and start, step 2e-4 s, `--hops` hops each (all complete, so the runs are of similar
length). Each repeat writes to a fresh folder, so nothing is resumed. "cores used" is the CPU
time of the tasks over the sweep's wall time: on a machine shared with other work the two
workers get less than two cores, and the ratio shows it.
"""
from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from orchestrator.studies.sweep import parse_sweep  # noqa: E402
from orchestrator.studies.sweep_run import run_sweep  # noqa: E402


def sweep(hops: int):
    return parse_sweep({
        "name": "bench16",
        "base": {"scenario": "fig8", "from_run": "xmp", "run": {"max_hops": hops, "t_end": 10.0, "decimation": 5},
                 "terrain": {"segment": []}},
        "grid": {"terrain.k_g": [1e5, 2e5, 4e5, 8e5], "terrain.a": [0.0, 1.0], "controller.mode": [0, 1]},
    }, None)


def once(sw, client):
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as out:
        t = time.perf_counter()
        rep = run_sweep(sw, out, client=client, progress=False)
        wall = time.perf_counter() - t
    assert rep.submitted == len(sw.specs) and len(rep.rows) == len(sw.specs), rep
    bad = [r for r in rep.rows if r["outcome"] not in ("settled", "not_settled")]
    assert not bad, bad
    return wall, sum(r["cpu"] for r in rep.rows), sum(r["t_sim"] for r in rep.rows)


def main(argv=None):
    from distributed import Client, LocalCluster

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--hops", type=int, default=30)
    args = ap.parse_args(argv)
    sw = sweep(args.hops)
    print("16-run sweep, %d hops per run, %d repeats, %d cores" % (args.hops, args.repeats, os.cpu_count()))
    print("load average before: %.2f %.2f %.2f" % os.getloadavg())
    clients, clusters = {}, []
    try:
        for n in (1, 2):
            t0 = time.perf_counter()
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=logging.ERROR)
            clusters.append(cluster)
            clients[n] = Client(cluster)
            print("%d worker%s: cluster start %.1f s" % (n, "" if n == 1 else "s", time.perf_counter() - t0))
        got = {1: [], 2: []}
        for _ in range(args.repeats):
            for n in (1, 2):
                got[n].append(once(sw, clients[n]))
        for n in (1, 2):
            walls = [w for w, _, _ in got[n]]
            print("%d worker%s: sweep wall %s s (median %.2f, best %.2f); cores used %s; %.1f s simulated" % (
                n, "" if n == 1 else "s", ", ".join("%.2f" % w for w in walls), statistics.median(walls), min(walls),
                ", ".join("%.2f" % (c / w) for w, c, _ in got[n]), got[n][0][2]))
        med = {n: statistics.median(w for w, _, _ in got[n]) for n in (1, 2)}
        best = {n: min(w for w, _, _ in got[n]) for n in (1, 2)}
        print("speed-up 2 workers / 1 worker: median %.2f, best %.2f (target >= 1.8)"
              % (med[1] / med[2], best[1] / best[2]))
    finally:
        for c in clients.values():
            c.close()
        for c in clusters:
            c.close()
    print("load average after: %.2f %.2f %.2f (other users' processes share these cores)" % os.getloadavg())


if __name__ == "__main__":
    main()
