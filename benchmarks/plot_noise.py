"""Plot of the sensor-noise sweep (sweeps/noise.toml): final apex and speed errors of the MP and
the x-MP against the noise level, each seed a point, runs that fell marked at the top, the
settling band (5 mm, 0.02 m/s) drawn in; prints the tolerance of each controller.

    python -m orchestrator.app.cli sweep sweeps/noise.toml --out results/noise
    python benchmarks/plot_noise.py results/noise -o docs/noise.png
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orchestrator.runs.metrics import SETTLE_H, SETTLE_V  # noqa: E402
from orchestrator.studies.sweep_run import read_table  # noqa: E402

LEVEL = "robot.sensor_level"
COLORS = {"MP": "tab:orange", "x-MP": "tab:blue"}


def tolerance(rows, controller):
    """The largest level at and below which every seed of `controller` settled, and the lowest
    level with a fall."""
    levels = sorted({r[LEVEL] for r in rows})
    ok_upto, first_fall = None, None
    for lv in levels:
        runs = [r for r in rows if r["controller"] == controller and r[LEVEL] == lv]
        previous = levels[levels.index(lv) - 1] if levels.index(lv) else None
        if all(r["outcome"] == "settled" for r in runs) and ok_upto == previous:
            ok_upto = lv
        if first_fall is None and any(r["outcome"] == "fell" for r in runs):
            first_fall = lv
    return ok_upto, first_fall


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir")
    ap.add_argument("-o", "--output", default=None)
    args = ap.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_table(os.path.join(args.dir, "runs.parquet"))
    levels = sorted({r[LEVEL] for r in rows})
    positive = [lv for lv in levels if lv > 0]
    zero_at = positive[0] / 2.5 if positive else 1.0
    xpos = lambda lv: lv if lv > 0 else zero_at
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    panels = (("final_apex_error", 1e3, SETTLE_H * 1e3, "|final apex error| [mm]", 60.0),
              ("final_speed_error", 1.0, SETTLE_V, "|final speed error| [m/s]", 0.5))
    offsets = {"MP": 0.93, "x-MP": 1.07}
    for ax, (col, scale, band, label, top) in zip(axes, panels):
        for ctrl, color in COLORS.items():
            sub = [r for r in rows if r["controller"] == ctrl]
            pts = [(xpos(r[LEVEL]) * offsets[ctrl], abs(r[col]) * scale) for r in sub
                   if r["outcome"] != "fell" and r[col] is not None and math.isfinite(r[col])]
            ax.scatter([p[0] for p in pts], [max(p[1], top * 1e-4) for p in pts], s=22, color=color,
                       label="%s (each seed)" % ctrl, alpha=0.8)
            med = []
            for lv in levels:
                vals = sorted(abs(r[col]) * scale for r in sub if r[LEVEL] == lv and r["outcome"] != "fell"
                              and r[col] is not None)
                if vals:
                    med.append((xpos(lv) * offsets[ctrl], max(vals[len(vals) // 2], top * 1e-4)))
            ax.plot([m[0] for m in med], [m[1] for m in med], color=color, lw=1)
            falls = [xpos(r[LEVEL]) * offsets[ctrl] for r in sub if r["outcome"] == "fell"]
            ax.scatter(falls, [top * 0.8] * len(falls), marker="x", s=40, color=color,
                       label="%s fell" % ctrl if falls else None)
        ax.axhline(band, color="k", ls="--", lw=0.8)
        ax.text(positive[-1] if positive else 1.0, band * 1.15, "settling band", fontsize=8, ha="right")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(top * 1e-4 * 0.7, top)
        ax.set_xticks([xpos(lv) for lv in levels])
        ax.set_xticklabels(["0"] + ["%g" % lv for lv in positive] if levels[0] == 0 else ["%g" % lv for lv in levels],
                           fontsize=8)
        ax.minorticks_off()
        ax.set_xlabel("sensor noise level (1 = force 1 N, encoder 1e-3 rad, velocity 0.01 m/s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="center left")
    fig.suptitle("Sensor noise: MP and x-MP on stiff ground (k_g = 4e5), last 5 of 25 hops, 3 seeds per level "
                 "(lines: medians of the runs that did not fall)", fontsize=10)
    fig.tight_layout()
    out = args.output or os.path.join(args.dir, "noise.png")
    fig.savefig(out, dpi=110)
    for ctrl in COLORS:
        ok, fall = tolerance(rows, ctrl)
        print("%s: every seed settled up to level %s; first fall at level %s" % (ctrl, ok, fall))
    print(out)


if __name__ == "__main__":
    main()
