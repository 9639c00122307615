"""`hopper plot-sweep DIR`: heat maps of a sweep's runs.parquet, one panel per facet value
(MP beside x-MP), one row per figure: outcome (settled or not, fell at hop N), final apex error, final speed error, hops to
settle, cost of transport.

Cells are the distinct values of the x and y columns (at most MAX_CELLS each; a column with
more values, e.g. from random sampling, is binned into BINS quantile bins). Where several runs
share a cell (other axes), the outcome row shows the fraction that settled and the others the
median over the runs that completed. With one run per cell the outcome row colours each
outcome (settled green, not settled amber, fell red, error grey) and says "fell hN" for a run
that fell in gait N.
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from ..studies.sweep_run import read_table
from .plots import save

MAX_CELLS = 12
BINS = 8
METRICS = (  # column, title, scale to the plotted unit, diverging colour map
    ("final_apex_error", "final apex error [mm]", 1e3, True),
    ("final_speed_error", "final speed error [m/s]", 1.0, True),
    ("hops_to_settle", "hops to settle", 1.0, False),
    ("cost_of_transport", "cost of transport [1]", 1.0, False),
)
OUTCOME_CODES = {"settled": 0, "not_settled": 1, "fell": 2}
SHORT = {"fell": "fell", "fmu_error": "FMU err", "exception": "error", "not_settled": "no"}


def default_axes(rows, meta):
    axes = [a for a in meta.get("axes", []) if a != "controller.mode"]
    x = "terrain.k_g" if "terrain.k_g" in axes or not axes else axes[0]
    rest = [a for a in axes if a != x]
    y = "max_lambda" if "terrain.a" in rest or not rest else rest[0]
    return x, y


def cells(values):
    """(labels, index per value) of a column: its distinct values, or quantile bins."""
    distinct = sorted(set(values), key=lambda v: (isinstance(v, str), v))
    if len(distinct) <= MAX_CELLS or any(isinstance(v, str) for v in distinct):
        return [_fmt(v) for v in distinct], [distinct.index(v) for v in values]
    edges = np.quantile(np.asarray(values, float), np.linspace(0, 1, BINS + 1))
    idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, BINS - 1)
    return ["%s-%s" % (_fmt(edges[k]), _fmt(edges[k + 1])) for k in range(BINS)], [int(i) for i in idx]


def _fmt(v):
    if isinstance(v, str):
        return v
    if isinstance(v, float) and (abs(v) >= 1e4 or (v != 0 and abs(v) < 1e-2)):
        m, e = ("%.2e" % v).split("e")
        return "%se%d" % (m.rstrip("0").rstrip("."), int(e))
    return "%g" % v


def plot_sweep(folder: str, x=None, y=None, facet="controller", out=None) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_table(os.path.join(folder, "runs.parquet"))
    meta_path = os.path.join(folder, "sweep.json")
    meta = json.load(open(meta_path)) if os.path.exists(meta_path) else {}
    dx, dy = default_axes(rows, meta)
    x, y = x or dx, y or dy
    if facet and any(facet not in r for r in rows):
        raise KeyError("no column %r in the table" % facet)
    facets = sorted({r[facet] for r in rows}, key=str) if facet else [None]
    for col in (x, y):
        if any(col not in r for r in rows):
            raise KeyError("no column %r in the table (columns: %s)" % (col, ", ".join(sorted(rows[0]))))
    xl, yl, _ = _cells_on(rows, rows, x, y)
    fig, axes = plt.subplots(1 + len(METRICS), len(facets), figsize=(1.2 + 0.75 * len(xl) * len(facets),
                                                                     1.0 + 0.55 * len(yl) * (1 + len(METRICS))),
                             squeeze=False, constrained_layout=True)
    limits = {}
    for col, _, scale, diverging in METRICS:
        vals = [abs(r[col] * scale) if diverging else r[col] * scale for r in rows if r.get(col) is not None]
        limits[col] = (max(vals) if vals else 1.0) or 1.0
    for c, fv in enumerate(facets):
        sub = [r for r in rows if facet is None or r[facet] == fv]
        _, _, groups = _cells_on(rows, sub, x, y)
        _outcome_panel(axes[0, c], groups, xl, yl)
        axes[0, c].set_title("%s: outcome" % fv if fv is not None else "outcome")
        for k, (col, title, scale, diverging) in enumerate(METRICS, start=1):
            _metric_panel(axes[k, c], groups, xl, yl, col, scale, diverging, limits[col], fig)
            axes[k, c].set_title("%s: %s" % (fv, title) if fv is not None else title)
        for k in range(1 + len(METRICS)):
            ax = axes[k, c]
            ax.set_xticks(range(len(xl)), xl, rotation=45 if max(map(len, xl)) > 4 else 0, fontsize=8)
            ax.set_yticks(range(len(yl)), yl, fontsize=8)
            ax.set_xlabel(_label(x), fontsize=8)
            ax.set_ylabel(_label(y), fontsize=8)
    name = meta.get("name", os.path.basename(os.path.normpath(folder)))
    fig.suptitle("sweep %s: %d runs" % (name, len(rows)))
    out = out or os.path.join(folder, "sweep.png")
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    save(fig, out, dpi=110)
    plt.close(fig)
    return out


def _cells_on(all_rows, sub, x, y):
    """Cells of `sub` on the grid of all rows (so that every facet has the same axes)."""
    xl, xi = cells([r[x] for r in all_rows])
    yl, yi = cells([r[y] for r in all_rows])
    ids = {id(r) for r in sub}
    groups = {}
    for r, i, j in zip(all_rows, xi, yi):
        if id(r) in ids:
            groups.setdefault((j, i), []).append(r)
    return xl, yl, groups


def _outcome_panel(ax, groups, xl, yl):
    """One run per cell: its outcome by colour; several: the fraction that settled."""
    from matplotlib.colors import ListedColormap
    single = all(len(rs) == 1 for rs in groups.values())
    grid = np.full((len(yl), len(xl)), np.nan)
    for (j, i), rs in groups.items():
        grid[j, i] = OUTCOME_CODES.get(rs[0]["outcome"], 3) if single else \
            sum(r["outcome"] == "settled" for r in rs) / len(rs)
    if single:
        ax.imshow(grid, origin="lower", aspect="auto", vmin=-0.5, vmax=3.5,
                  cmap=ListedColormap(["#4daf4a", "#fdbf6f", "#e31a1c", "#555555"]))
    else:
        ax.imshow(grid, origin="lower", cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
    for (j, i), rs in groups.items():
        if len(rs) == 1:
            r = rs[0]
            text = "fell h%d" % r["fell_at_hop"] if r["outcome"] == "fell" else SHORT.get(r["outcome"], "yes")
        else:
            text = "%d/%d" % (sum(r["outcome"] == "settled" for r in rs), len(rs))
        ax.text(i, j, text, ha="center", va="center", fontsize=7)


def _metric_panel(ax, groups, xl, yl, col, scale, diverging, limit, fig):
    grid = np.full((len(yl), len(xl)), np.nan)
    for (j, i), rs in groups.items():
        vals = [r[col] * scale for r in rs if r.get(col) is not None]
        if vals:
            grid[j, i] = float(np.median(vals))
    cmap = "RdBu_r" if diverging else "viridis"
    im = ax.imshow(grid, origin="lower", cmap=cmap, vmin=-limit if diverging else 0, vmax=limit, aspect="auto")
    fig.colorbar(im, ax=ax, shrink=0.8)
    for (j, i), rs in groups.items():
        v = grid[j, i]
        text = ("%.2g" % v if abs(v) < 100 else "%.0f" % v) if math.isfinite(v) else \
            SHORT.get(rs[0]["outcome"], "-")
        ax.text(i, j, text, ha="center", va="center", fontsize=7)
    ax.set_facecolor("0.85")


def _label(col):
    return {"terrain.k_g": "k_g [N/m^1.5]", "max_lambda": "max lambda (1 + a)", "terrain.a": "a",
            "setpoints.h_des": "h_des [m]", "setpoints.vx_des": "vx_des [m/s]"}.get(col, col)
