"""The fine stability map (sweeps/stability_fine.toml, 100 k_g x 50 max lambda x MP, x-MP):
one cell per run, MP beside x-MP; rows: outcome (settled, not settled, fell, error), final
apex error, final speed error, hops to settle. `hopper plot-sweep` bins axes of more than 12
values; this draws every run.

    python benchmarks/plot_stability_fine.py results/stability_fine -o docs/stability_fine.png
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import statistics
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap  # noqa: E402

OUTCOMES = (("settled", "#4daf4a"), ("not_settled", "#fdb462"), ("fell", "#e41a1c"), ("error", "#999999"))
METRICS = (("final_apex_error", "final apex error [mm]", 1e3, 15.0),
           ("final_speed_error", "final speed error [m/s]", 1.0, 0.15),
           ("hops_to_settle", "hops to settle", 1.0, None))


def load_rows(folder: str) -> list[dict]:
    table = os.path.join(folder, "runs.parquet")
    if os.path.exists(table):
        import pyarrow.parquet as pq
        return pq.read_table(table).to_pylist()
    rows = []
    for path in glob.glob(os.path.join(folder, "runs", "*.json")):
        with open(path, encoding="utf-8") as f:
            rows.append(json.load(f))
    return rows


def edges(values, log=False):
    """Cell edges around sorted distinct values (midpoints; geometric on a log axis)."""
    v = np.asarray(values, float)
    if log:
        m = np.sqrt(v[1:] * v[:-1])
        return np.concatenate([[v[0] ** 2 / m[0]], m, [v[-1] ** 2 / m[-1]]])
    m = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - m[0]], m, [2 * v[-1] - m[-1]]])


def grid(rows, key, xs, ys, scale=1.0):
    z = np.full((len(ys), len(xs)), np.nan)
    ix = {x: i for i, x in enumerate(xs)}
    iy = {y: i for i, y in enumerate(ys)}
    for r in rows:
        v = r.get(key)
        if isinstance(v, str):
            v = {name: k for k, (name, _) in enumerate(OUTCOMES)}.get(v, 3)
        if v is not None:
            z[iy[r["max_lambda"]], ix[r["terrain.k_g"]]] = v * scale
    return z


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder")
    ap.add_argument("-o", "--out", default="stability_fine.png")
    args = ap.parse_args(argv)
    rows = load_rows(args.folder)
    if not rows:
        sys.exit("no runs in %s" % args.folder)
    for r in rows:
        if r["outcome"] not in ("settled", "not_settled", "fell"):
            r["outcome"] = "error"
    xs = sorted({r["terrain.k_g"] for r in rows})
    ys = sorted({r["max_lambda"] for r in rows})
    xe, ye = edges(xs, log=True), edges(ys)
    controllers = (("MP", 0), ("x-MP", 1))
    fig, axes = plt.subplots(1 + len(METRICS), 2, figsize=(12, 3.2 * (1 + len(METRICS))), constrained_layout=True)
    cmap = ListedColormap([c for _, c in OUTCOMES])
    norm = BoundaryNorm(np.arange(-0.5, len(OUTCOMES)), cmap.N)
    for col, (label, mode) in enumerate(controllers):
        sub = [r for r in rows if r["controller.mode"] == mode]
        counts = {name: sum(r["outcome"] == name for r in sub) for name, _ in OUTCOMES}
        ax = axes[0, col]
        ax.pcolormesh(xe, ye, grid(sub, "outcome", xs, ys), cmap=cmap, norm=norm)
        ax.set_title("%s: outcome (%s)" % (label, ", ".join("%s %d" % (n.replace("_", " "), c)
                                                            for n, c in counts.items() if c)))
        for row, (key, title, scale, limit) in enumerate(METRICS, start=1):
            ax = axes[row, col]
            z = grid([r for r in sub if r["outcome"] in ("settled", "not_settled")], key, xs, ys, scale)
            if limit is None:
                top = max(1.0, np.nanmax(z) if np.isfinite(z).any() else 1)
                mesh = ax.pcolormesh(xe, ye, z, cmap="viridis", vmin=0, vmax=top)
            else:
                mesh = ax.pcolormesh(xe, ye, z, cmap="RdBu_r", vmin=-limit, vmax=limit)
            ax.set_facecolor("#dddddd")
            ax.set_title("%s: %s (grey: %s)" % (label, title, "not settled or fell" if key == "hops_to_settle"
                                                             else "fell"))
            fig.colorbar(mesh, ax=ax)
    for ax in axes.flat:
        ax.set_xscale("log")
        ax.set_xlabel("k_g [N/m^1.5]")
        ax.set_ylabel("max lambda (1 + a)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for _, c in OUTCOMES]
    fig.legend(handles, [n.replace("_", " ") for n, _ in OUTCOMES], loc="upper center", ncol=4,
               bbox_to_anchor=(0.5, 1.02))
    cpu = [r["cpu"] for r in rows if r.get("cpu") is not None]
    total = len(rows)
    meta = os.path.join(args.folder, "sweep.json")
    if os.path.exists(meta):
        with open(meta, encoding="utf-8") as f:
            total = len(json.load(f).get("runs", [])) or total
    fig.suptitle("stability map: %s runs (%d k_g x %d max lambda x MP, x-MP), 25 hops each%s" % (
        "%d" % len(rows) if len(rows) >= total else "PARTIAL: %d of %d" % (len(rows), total), len(xs), len(ys),
        "; median %.2f s CPU per run" % statistics.median(cpu) if cpu else ""), y=1.05)
    fig.savefig(args.out, dpi=110, bbox_inches="tight")
    print("wrote %s (%d runs)" % (args.out, len(rows)))


if __name__ == "__main__":
    main()
