"""Accuracy against communication step for each coupling scheme, and error against wall time.

The Fig. 7 x-MP run (first 30 hops: stiff and moderate ground, one set-point change) is
co-simulated with Gauss-Seidel or Jacobi; holding the ground force and torque (zoh), holding
them at values extrapolated to mid-step (extrapolation), or integrating the contact and the
flight servo with the terrain's and the controller's Jacobians (jacobian); at fixed steps
(robot substeps h / 5), and with contact-adaptive steps (base 2e-4 s; the inside of a contact
and the flight at the steps given; robot substeps 4e-4 s, 5e-4 s airborne). Each run is
compared apex by apex with the monolithic reference engine (DOP853, rtol 1e-10).

    python benchmarks/bench_accuracy.py [--out accuracy.png] [--steps 1e-4 2e-4 5e-4 1e-3]
"""
import argparse
import copy
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from orchestrator.packaging import build
from orchestrator.runs.reference_run import run_reference
from orchestrator.runs.spec import load_scenario
from orchestrator.runs.wiring import run_cosim

ROOT = Path(__file__).resolve().parent.parent
SCHEMES = (("gauss-seidel", "jacobian"), ("gauss-seidel", "zoh"), ("gauss-seidel", "extrapolation"),
           ("jacobi", "jacobian"), ("jacobi", "zoh"), ("jacobi", "extrapolation"))
ADAPTIVE = ((1e-3, 5e-3), (2e-3, 1e-2), (5e-3, 2e-2))
"""(step inside a contact, step in flight) of the contact-adaptive runs; base step 2e-4 s."""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=float, nargs="+", default=[1e-4, 2e-4, 5e-4, 1e-3])
    ap.add_argument("--hops", type=int, default=30)
    ap.add_argument("--out", default="accuracy.png")
    args = ap.parse_args()
    build.ensure_built()
    base = copy.deepcopy(next(r for r in load_scenario(str(ROOT / "scenarios" / "fig7.toml")).runs if r.name == "xmp"))
    base.max_hops, base.t_end = args.hops, 10.0
    ref = run_reference(base, "/tmp")
    print("Fig. 7 x-MP, first %d hops, against the reference engine (max over apexes):" % args.hops)
    print("%-13s %-13s %-16s %12s %12s %8s %6s %7s" % ("algorithm", "coupling", "step [s]", "height [mm]",
                                                        "speed [m/s]", "wall [s]", "rtf", "steps"))
    points = {}
    runs = [(a, c, h, None) for a, c in SCHEMES for h in args.steps]
    runs += [("gauss-seidel", "jacobian", 2e-4, st) for st in ADAPTIVE]
    for algorithm, coupling, h, adaptive in runs:
        spec = copy.deepcopy(base)
        spec.step, spec.algorithm, spec.coupling = h, algorithm, coupling
        if adaptive:
            spec.step_stance, spec.step_flight = adaptive
            spec.robot["max_substep"], spec.robot["max_substep_flight"] = 4e-4, 5e-4
            label, key = "%g/%g/%g" % (h, adaptive[0], adaptive[1]), (algorithm, coupling + ", adaptive")
        else:
            spec.step_stance = spec.step_flight = None
            spec.robot["max_substep"] = spec.robot["max_substep_flight"] = h / 5
            label, key = "%g" % h, (algorithm, coupling)
        t0 = time.perf_counter()
        co = run_cosim(spec, "/tmp", progress=False)
        wall = time.perf_counter() - t0
        n = min(len(co.hops), len(ref.hops))
        if n < len(ref.hops) or not co.outcome.ok:
            print("%-13s %-13s %-16s   failed: %s" % (algorithm, coupling, label, co.outcome.describe()))
            continue
        dh = max(abs(a["apex_height"] - b["apex_height"]) for a, b in zip(co.hops, ref.hops))
        dv = max(abs(a["apex_vx"] - b["apex_vx"]) for a, b in zip(co.hops, ref.hops))
        print("%-13s %-13s %-16s %12.3f %12.4f %8.2f %6.2f %7d" % (algorithm, coupling, label, 1e3 * dh, dv, wall,
                                                                  co.outcome.t / wall, co.outcome.steps))
        points.setdefault(key, []).append((wall, 1e3 * dh, label))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for (algorithm, coupling), pts in points.items():
        ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label="%s, %s" % (algorithm, coupling))
        for wall, err, label in pts:
            ax.annotate(label, (wall, err), fontsize=6, xytext=(3, 3), textcoords="offset points")
    ax.axhline(0.5, color="k", ls="--", lw=1, label="0.5 mm")
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("max apex-height error [mm]")
    ax.set_title("co-simulation error against wall time (labels: communication step, s)", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print("plot: %s" % args.out)


if __name__ == "__main__":
    main()
