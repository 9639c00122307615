"""Time to accuracy (performance target 2): each engine at the largest fixed communication step
at which the Fig. 7 x-MP run stays within 0.5 mm and 0.005 m/s of the reference engine at
every apex, against our default scheme (contact-adaptive steps, Gauss-Seidel, the scenario's
coupling: the terrain's force law and the torque law) at the same accuracy; wall times side by
side, medians of repeats. The peers run the SSP exported from the scenario, with its coupling's
connections (the law's too).

    python benchmarks/bench_time_to_accuracy.py [--engines ours-jacobi ...] [--steps 5e-4 2e-4 1e-4]
                                                [--repeat 3] [--hops N]

Engines (ENGINES; add a peer by its runs.engines name, e.g. "ecos", "libcosim", "fmpy-ssp",
which run the SSP exported from the scenario once orchestrator.interop is importable):
- ours-jacobi: our master, Jacobi, inputs held over the step (the robot's Jacobian inputs
  dF_dy, dF_dvy, dtau_* left at 0), the scenario's robot substeps (4e-4 s, 5e-4 s airborne),
  the same FMUs;
- ours-jacobi-jacobian: our master, Jacobi, the Jacobian inputs connected: how the exported SSP
  wires the FMUs, so ecos and libcosim compute this run (bit for bit at the same step:
  tests/integration/test_ssp.py);
- ours-gauss-seidel: our master, Gauss-Seidel with the interface Jacobians, fixed steps;
- ecos-jacobian, libcosim-jacobian: the peer on the SSP exported with coupling "jacobian" (no
  force-law connections: ecos is faster on it, 7 connections fewer a step).
For each engine the steps are tried from the largest down; the first that meets the target
is timed (`--repeat` runs, median wall, FMU instantiation included, as a user runs it).
Each run is compared apex by apex with the monolithic reference engine (DOP853, rtol 1e-10),
computed once.
"""
from __future__ import annotations

import argparse
import copy
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orchestrator.packaging import build  # noqa: E402
from orchestrator.runs import (
    engines,  # noqa: E402
    execute,  # noqa: E402,F401  (binds cosim and reference)
)
from orchestrator.runs.spec import load_scenario  # noqa: E402

TOL_H, TOL_V = 5e-4, 5e-3
"""The accuracy target: every apex within 0.5 mm in height and 0.005 m/s in speed."""
STEPS = (1e-3, 5e-4, 4e-4, 3e-4, 2e-4, 1.5e-4, 1e-4, 5e-5)
"""Fixed steps tried, largest first, s."""
ENGINES = {
    "ours-jacobi": ("our master, Jacobi, inputs held", "cosim", {"algorithm": "jacobi", "coupling": "zoh"}),
    "ours-jacobi-jacobian": ("our master, Jacobi, Jacobians (as the SSP)", "cosim",
                             {"algorithm": "jacobi", "coupling": "jacobian"}),
    "ours-gauss-seidel": ("our master, Gauss-Seidel, Jacobians", "cosim",
                          {"algorithm": "gauss-seidel", "coupling": "jacobian"}),
    "ecos": ("ecos on the exported SSP", "ecos", {}),
    "ecos-jacobian": ("ecos on the SSP exported with coupling jacobian", "ecos", {"coupling": "jacobian"}),
    "libcosim-jacobian": ("libcosim on the SSP exported with coupling jacobian", "libcosim", {"coupling": "jacobian"}),
    "libcosim": ("libcosim on the exported SSP", "libcosim", {}),
    "fmpy-ssp": ("fmpy simulate_ssp on the exported SSP", "fmpy-ssp", {}),
}


def shipped_spec(hops: int | None, held: bool = False):
    """The shipped Fig. 7 x-MP run; held: without its set-point changes (h_des 0.32 m throughout),
    the experiment an exported SSP carries (the SSP engines refuse the changes)."""
    spec = copy.deepcopy(next(r for r in load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs
                              if r.name == "xmp"))
    if hops:
        spec.max_hops = hops
    if held:
        spec.schedule = []
    return spec


def fixed(spec, h: float, overrides: dict):
    """The run at a fixed step h: no contact-adaptive steps, a sample every 1 ms."""
    s = copy.deepcopy(spec)
    s.step, s.step_stance, s.step_flight = h, None, None
    s.decimation = max(1, int(round(1e-3 / h)))
    for k, v in overrides.items():
        setattr(s, k, v)
    return s


def errors(hops, ref):
    """(max |d apex height| m, max |d apex speed| m/s, same number of apexes)."""
    n = min(len(hops), len(ref))
    if n == 0:
        return float("inf"), float("inf"), False
    dh = max(abs(a["apex_height"] - b["apex_height"]) for a, b in zip(hops[:n], ref[:n]))
    dv = max(abs(a["apex_vx"] - b["apex_vx"]) for a, b in zip(hops[:n], ref[:n]))
    return dh, dv, len(hops) == len(ref)


def timed(engine: str, spec, work: str):
    t0 = time.perf_counter()
    res = engines.runner(engine)(spec, work, progress=False)
    return res, time.perf_counter() - t0


def meets(res, ref) -> tuple[bool, float, float]:
    dh, dv, same = errors(res.hops, ref)
    return res.outcome.ok and same and dh < TOL_H and dv < TOL_V, dh, dv


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engines", nargs="+", default=["ours-jacobi"], choices=sorted(ENGINES))
    ap.add_argument("--steps", type=float, nargs="+", default=list(STEPS))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--hops", type=int, default=None, help="stop after this many hops (default: the whole run)")
    args = ap.parse_args(argv)
    if any(ENGINES[e][1] not in ("cosim", "reference") for e in args.engines):
        import orchestrator.interop  # noqa: F401  (binds the foreign engines)
    build.ensure_built()
    held = any(not engines.ENGINES[ENGINES[e][1]].schedules for e in args.engines)
    spec = shipped_spec(args.hops, held)
    print("Fig. 7 x-MP%s%s; target: every apex within %.1f mm, %.3f m/s of the reference engine" % (
        "" if not args.hops else " (first %d hops)" % args.hops,
        ", set points held (h_des 0.32 m, vx_des 0.8 m/s: the SSP carries no changes), for every engine" if held
        else "", 1e3 * TOL_H, TOL_V))
    print("load average before: %.2f %.2f %.2f" % os.getloadavg())
    with tempfile.TemporaryDirectory(prefix="bench_tta_") as work:
        ref, ref_wall = timed("reference", spec, work)
        print("reference engine: %d apexes, %.1f s wall" % (len(ref.hops), ref_wall))
        rows = []
        walls = []
        for _ in range(args.repeat):
            res, w = timed("cosim", spec, work)
            walls.append(w)
        ok, dh, dv = meets(res, ref.hops)
        default = ("ours, default scheme (%s)" % spec.coupling,
                   "%g/%g/%g" % (spec.step, spec.step_stance, spec.step_flight), dh, dv, ok, statistics.median(walls),
                   res.outcome.steps)
        for name in args.engines:
            label, engine, overrides = ENGINES[name]
            found = None
            for h in sorted(args.steps, reverse=True):
                res, w = timed(engine, fixed(spec, h, overrides), work)
                ok, dh, dv = meets(res, ref.hops)
                print("  %-36s step %-8g %-6s %s, %d apexes, %.3f mm, %.4f m/s, %.1f s" % (
                    label, h, "meets" if ok else "misses", res.outcome.reason, len(res.hops), 1e3 * dh, dv, w))
                if ok:
                    found = (h, dh, dv, [w], res.outcome.steps)
                    break
            if found is None:
                rows.append((label, "none of %s" % ", ".join("%g" % h for h in args.steps), None, None, False, None, None))
                continue
            h, dh, dv, ws, steps = found
            for _ in range(args.repeat - 1):
                ws.append(timed(engine, fixed(spec, h, overrides), work)[1])
            rows.append((label, "%g" % h, dh, dv, True, statistics.median(ws), steps))
    print()
    print("| engine | step [s] | max apex error [mm] | max speed error [m/s] | wall [s] (median of %d) | steps | ours / it |"
          % args.repeat)
    print("|---|---|---|---|---|---|---|")
    for label, step, dh, dv, _ok, wall, steps in [default] + rows:
        ratio = "" if wall is None or label == default[0] else "%.3f" % (default[5] / wall)
        print("| %s | %s | %s | %s | %s | %s | %s |" % (
            label, step, "-" if dh is None else "%.3f" % (1e3 * dh), "-" if dv is None else "%.4f" % dv,
            "-" if wall is None else "%.2f" % wall, "-" if steps is None else steps, ratio))
    print("load average after: %.2f %.2f %.2f" % os.getloadavg())


if __name__ == "__main__":
    main()
