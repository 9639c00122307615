"""Long runs: the x-MP asked to hop in place on soft ground with permanent deformation
(vx_des = 0, meant to reload one crater hop after hop; it settles running backwards at about
-0.27 m/s instead, see README) and running across regions of different ground (the Fig. 8
regions repeated). For each: peak resident memory at hop 100 and at
the last hop, the energy balance over the whole run relative to the actuator work, the first
NaN or infinity among the outputs the master read at any step, and the terrain's contact memory
against its capacity.

    python benchmarks/long_runs.py [--hops 1000] [--fixed] [--only inplace|regions] [--out DIR]

The default is the shipped scheme (scenarios/fig7.toml: 2e-4 s at contact edges, 2e-3 s in
contact, up to 1e-2 s in flight); --fixed runs a fixed 2e-4 s step (robot substeps 4e-5 s).

Each run goes in its own process (peak memory is per process); results go to DIR/<run>/.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

from orchestrator.packaging import build
from orchestrator.runs.hops import add_residuals
from orchestrator.runs.monitor import RunMonitor, energy_balance
from orchestrator.runs.results import write_results
from orchestrator.runs.spec import parse_scenario
from orchestrator.runs.wiring import run_cosim

FIG8_GROUND = ((4e5, 0.0), (8e4, 1.0), (8e4, 2.0), (2e5, 1.0), (2e5, 2.0))
"""(k_g in N/m^1.5, a) of the Fig. 8 regions, repeated along x every 3 m."""


SHIPPED = ({"step": 2e-4, "step_stance": 2e-3, "step_flight": 1e-2}, {"max_substep": 4e-4, "max_substep_flight": 5e-4})
FIXED = ({"step": 2e-4}, {"max_substep": 4e-5})
"""(run options, robot substeps) of the two schemes."""


def in_place(hops: int, scheme, decimation: int) -> dict:
    """The x-MP asked to hop in place (vx0 = vx_des = 0) on soft ground, k_g = 8e4, a = 1."""
    return {"name": "inplace",
            "run": dict(scheme[0], t_end=0.4 * hops + 5.0, max_hops=hops, decimation=decimation),
            "robot": dict(scheme[1], y0=0.32, vx0=0.0),
            "terrain": {"k_g": 8e4, "a": 1.0, "beta": 1.0},
            "controller": {"mode": 1}, "setpoints": {"h_des": 0.32, "vx_des": 0.0}}


def across_regions(hops: int, scheme, decimation: int, capacity: int = 256) -> dict:
    """The x-MP at 0.8 m/s over the Fig. 8 regions repeated (3 m each, about 0.17 m per hop),
    with a contact memory of `capacity` points (fewer than the footprints of the run, so the
    least recently used are forgotten)."""
    length = 0.25 * hops + 10.0
    segments = [{"name": "region %d" % k, "x_end": 3.0 * (k + 1), "k_g": FIG8_GROUND[k % 5][0],
                 "a": FIG8_GROUND[k % 5][1]} for k in range(int(length / 3.0))]
    segments.append({"name": "stiff", "k_g": 4e5, "a": 0.0})
    return {"name": "regions",
            "run": dict(scheme[0], t_end=0.4 * hops + 5.0, max_hops=hops, decimation=decimation),
            "robot": dict(scheme[1], y0=0.33, vx0=1.0),
            "terrain": {"beta": 1.0, "memory_capacity": capacity, "segment": segments},
            "controller": {"mode": 1}, "setpoints": {"h_des": 0.32, "vx_des": 0.8}}


def measure(table: dict, out_dir: str, marks) -> dict:
    """Run one scenario table with a RunMonitor; write its results; return the figures."""
    spec = parse_scenario(table).runs[0]
    os.makedirs(out_dir, exist_ok=True)
    monitor = RunMonitor(marks=tuple(marks))
    t0 = time.perf_counter()
    res = run_cosim(spec, out_dir, progress=False, plan=monitor)
    wall = time.perf_counter() - t0
    add_residuals(res.hops)
    write_results([res], out_dir)
    balance = energy_balance(res.hops)
    hop_nan = [(r["hop"], k) for r in res.hops for k, v in r.items() if isinstance(v, float) and math.isnan(v)]
    return {"run": spec.name, "outcome": res.outcome.describe(), "hops": res.hops[-1]["hop"],
            "t_sim": res.outcome.t, "wall": wall, "step": spec.step, "steps": res.outcome.steps,
            "marks": [vars(m) for m in monitor.taken], "balance": balance,
            "nan_recorded": bool(np.isnan(res.samples).any()), "nan_hops": hop_nan[:5],
            "nonfinite_first": monitor.first_nonfinite, "contact_points_max": monitor.contact_points_max,
            "contact_points": monitor.contact_points, "capacity": monitor.capacity,
            "samples": len(res.samples),
            "x_range": [min(r["x"] for r in res.hops), max(r["x"] for r in res.hops),
                        float(np.mean([r["apex_vx"] for r in res.hops[-10:]]))]}


def report(fig: dict) -> str:
    b = fig["balance"]
    lines = ["%s: %s" % (fig["run"], fig["outcome"]),
             "  %d hops, t = %.1f s simulated in %.0f s wall (%d steps, base step %g s, %d recorded samples)" % (
                 fig["hops"], fig["t_sim"], fig["wall"], fig["steps"], fig["step"], fig["samples"])]
    for m in fig["marks"]:
        lines.append("  hop %5d: peak RSS %7.1f MiB, RSS now %7.1f MiB, contact points %4d, wall %6.0f s" % (
            m["hop"], m["peak_rss"], m["rss"], m["contact_points"], m["wall"]))
    lines.append("  energy balance: residual %+.4e J over the run, actuator work %.4f J: %+.4f %% "
                 "(largest per-hop residual %.2e J)" % (b["residual"], b["E_act"], 100 * b["relative"], b["max_hop"]))
    lines.append("  non-finite outputs (every step): %s; NaN in recorded columns: %s; in hops.csv: %s" % (
        "none" if fig["nonfinite_first"] is None else "first at step %d, t = %.6f s: %s = %r" % tuple(
            fig["nonfinite_first"]), "yes" if fig["nan_recorded"] else "no", fig["nan_hops"] or "no"))
    x = fig.get("x_range")
    if x:
        lines.append("  body x from %.3f to %.3f m, mean speed over the last 10 hops %+.3f m/s" % tuple(x))
    lines.append("  contact memory: %d points at the end, at most %d, capacity %d" % (
        fig["contact_points"], fig["contact_points_max"], fig["capacity"]))
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hops", type=int, default=1000)
    ap.add_argument("--fixed", action="store_true", help="a fixed 2e-4 s step instead of the shipped scheme")
    ap.add_argument("--decimation", type=int, default=2000, help="record every n-th base step (2e-4 s)")
    ap.add_argument("--only", choices=("inplace", "regions"), default=None)
    ap.add_argument("--out", default=os.path.join("results", "long_runs"))
    args = ap.parse_args()
    build.ensure_built()
    marks = sorted({10, 100, args.hops // 2, args.hops})
    if args.only is None:   # each run in a fresh process, so that peak memory is its own
        for name in ("inplace", "regions"):
            cmd = [sys.executable, os.path.abspath(__file__), "--only", name] + \
                  ["--hops", str(args.hops), "--decimation", str(args.decimation), "--out", args.out] + \
                  (["--fixed"] if args.fixed else [])
            subprocess.run(cmd, check=False)
        return
    scheme = FIXED if args.fixed else SHIPPED
    table = (in_place if args.only == "inplace" else across_regions)(args.hops, scheme, args.decimation)
    fig = measure(table, os.path.join(args.out, args.only), marks)
    with open(os.path.join(args.out, "%s.json" % args.only), "w") as f:
        json.dump(fig, f, indent=1)
    print(report(fig), flush=True)


if __name__ == "__main__":
    main()
