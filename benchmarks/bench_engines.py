"""Wall time of the same system in every engine, side by side, each with its parameters read
back and its apexes set beside our master at the same algorithm and step.

The Fig. 7 x-MP run on uniform stiff ground (k_g = 4e5: fmpy's simulate_ssp cannot set the
String parameter of a terrain profile), exported once as SSP; fixed step (2e-4 s):
- Jacobi (as the SSP engines couple): our master, ecos (ecospy), libcosim (libcosimpy, in a
  child process; its own wall time is measured inside the child, from loading the SSP), fmpy's
  simulate_ssp;
- Gauss-Seidel: our master, and the container FMU of `hopper export-fmu` run by fmpy's
  simulate_fmu (sequential: Gauss-Seidel in our order).
Medians over repeated runs, ratios to our master at the same algorithm; the largest apex
difference to it (hops 1 on: hop 0 is the initial state, which libcosim and fmpy sample after
the first step); our default scheme (contact-adaptive Gauss-Seidel) for scale.

    python benchmarks/bench_engines.py [--t-end 2.0] [--repeat 3] [--step 2e-4]
"""
import argparse
import copy
import os
import statistics
import tempfile
import time
from pathlib import Path

from orchestrator.interop import container, foreign, libcosim, ssp
from orchestrator.runs.spec import load_scenario
from orchestrator.runs.wiring import run_cosim

ROOT = Path(__file__).resolve().parent.parent


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-end", type=float, default=2.0)
    ap.add_argument("--step", type=float, default=2e-4)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    shipped = copy.deepcopy(next(r for r in load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs
                                 if r.name == "xmp"))
    shipped.terrain = {k: v for k, v in shipped.terrain.items() if k != "segment"}
    shipped.terrain["k_g"] = 4e5
    shipped.max_hops, shipped.t_end = 0, args.t_end
    shipped.schedule = []   # set-point changes at x = 4, 8 m (not reached in 2 s); SSP engines refuse them
    jacobi = copy.deepcopy(shipped)
    jacobi.algorithm, jacobi.step, jacobi.step_stance, jacobi.step_flight = "jacobi", args.step, None, None
    gs = copy.deepcopy(jacobi)
    gs.algorithm = "gauss-seidel"
    walls, hops, read_back = {}, {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        path = ssp.export_ssp(jacobi, os.path.join(tmp, "fig7.ssp"))
        fmu = container.export_fmu(gs, os.path.join(tmp, "hopper.fmu"))
        expected = foreign.bound_parameters(path)

        def ecos():
            rep = {}
            res = foreign.run_ecos(jacobi, tmp, ssp_path=path, report=rep)
            return res, rep

        def cosim():
            rep = {}
            res = libcosim.run_libcosim(jacobi, tmp, ssp_path=path, report=rep)
            return res, rep

        def fmpy_ssp():
            rep = {}
            res = foreign.run_fmpy_ssp(jacobi, tmp, ssp_path=path, report=rep)
            return res, rep

        engines = [("ours, Jacobi", lambda: (run_cosim(jacobi, tmp, progress=False), None)),
                   ("ecos, Jacobi", ecos), ("libcosim, Jacobi", cosim), ("fmpy simulate_ssp, Jacobi", fmpy_ssp),
                   ("ours, Gauss-Seidel", lambda: (run_cosim(gs, tmp, progress=False), None)),
                   ("container (fmpy), Gauss-Seidel", lambda: (container.simulate_container(gs, fmu), None)),
                   ("ours, default scheme", lambda: (run_cosim(shipped, tmp, progress=False), None))]
        for _ in range(args.repeat):
            for name, fn in engines:
                t0 = time.perf_counter()
                res, rep = fn()
                wall = time.perf_counter() - t0
                if not res.outcome.ok:
                    raise SystemExit("%s: %s" % (name, res.outcome.describe()))
                if name.startswith("libcosim"):   # its own time, without starting the child interpreter
                    walls.setdefault(name + " (child process)", []).append(wall)
                    wall = rep["wall"]
                walls.setdefault(name, []).append(wall)
                hops[name] = res.hops
                if rep is not None:
                    read_back[name] = foreign.parameter_mismatches(expected, rep["parameters"])
    steps = int(round(args.t_end / args.step))
    print("Fig. 7 x-MP on uniform ground (k_g 4e5), %g s simulated at step %g s (%d steps), median of %d:"
          % (args.t_end, args.step, steps, args.repeat))
    base = {"Jacobi": statistics.median(walls["ours, Jacobi"]),
            "Gauss-Seidel": statistics.median(walls["ours, Gauss-Seidel"])}
    for name, w in walls.items():
        algo = "Gauss-Seidel" if ("Gauss-Seidel" in name or "default" in name) else "Jacobi"
        ref = hops["ours, %s" % algo] if "default" not in name else hops["ours, Gauss-Seidel"]
        rows = hops[name.replace(" (child process)", "")]
        diff = max(abs(a["apex_height"] - b["apex_height"]) for a, b in zip(ref[1:], rows[1:]))
        m = statistics.median(w)
        rb = read_back.get(name.replace(" (child process)", ""))
        print("  %-42s wall %6.2f s  %7.1f us/step  ratio to ours (%s) %6.3f  max apex diff %.2e m over %d  %s"
              % (name, m, 1e6 * m / steps, algo, m / base[algo], diff, len(rows) - 1,
                 "" if rb is None else ("parameters read back: all %d applied" % sum(len(v) for v in expected.values())
                                        if not rb else "NOT APPLIED: %s" % rb)))
    print("  ours / ecos wall-time ratio (Jacobi): %.3f" % (base["Jacobi"] / statistics.median(walls["ecos, Jacobi"])))


if __name__ == "__main__":
    main()
