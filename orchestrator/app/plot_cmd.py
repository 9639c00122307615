"""`hopper plot`: recorded variables of a results folder, one panel per variable, the runs
overlaid, against time or another variable, with the regions of ground shaded.

Names: a column of DIR/<run>.csv (`time`, `robot.y`, `terrain.F_g`, ...), a column of
DIR/hops.csv as `hops.NAME` (one value per apex: `hops.apex_height`, `hops.tau_s`, ...), or a
bare NAME when only one of them ends in it (`F_g` is terrain.F_g; `phase` is ambiguous).
Per-hop values are drawn at their apexes: against time (the apex time) or against another
hops column (default `hops.hop` when every variable is per hop).
"""
from __future__ import annotations

import math
import os
import re

import numpy as np

from . import plots
from . import results as rs

HOPS_UNITS = {"hop": "", "t": "s", "x": "m", "apex_height": "m", "apex_vx": "m/s", "h_des": "m", "vx_des": "m/s",
              "gamma_td": "rad", "tau_s": "N m", "k_est": "N/m", "b_est": "N s/m", "k_g": "N/m^1.5", "a": ""}
SPATIAL = ("robot.x", "robot.foot_x", "hops.x")


class PlotError(rs.ResultsError):
    pass


def units(header) -> dict:
    """Units of the recorded FMU variables (component.variable -> unit), from the built FMUs'
    model descriptions when they are there; empty otherwise."""
    out = {"time": "s"}
    try:
        from fmpy import read_model_description

        from ..packaging.build import FMU_DIR
    except Exception:
        return out
    for comp in sorted({h.split(".")[0] for h in header if "." in h}):
        path = os.path.join(FMU_DIR, "%s.fmu" % comp)
        if not os.path.exists(path):
            continue
        try:
            md = read_model_description(path)
        except Exception:
            continue
        for v in md.modelVariables:
            out["%s.%s" % (comp, v.name)] = v.unit or (v.declaredType.unit if v.declaredType else "") or ""
    return out


def resolve(name: str, header: list, hops_cols: list) -> str:
    """The full name of variable `name` ('hops.COL' for a hops.csv column), or None if unknown.
    Raises PlotError if a bare name matches several recorded variables."""
    if name in header:
        return name
    if name.startswith("hops.") and name[5:] in hops_cols:
        return name
    matches = [h for h in header if h.split(".", 1)[-1] == name]
    if len(matches) > 1:
        raise PlotError("variable %r is ambiguous: %s" % (name, ", ".join(matches)))
    if matches:
        return matches[0]
    if name in hops_cols:
        return "hops." + name
    return None


def hops_columns(run: rs.Run) -> list:
    return [k for k in run.hops[0] if k != "run"] if run.hops else []


def _series(run: rs.Run, name: str, x: str):
    """(x values, y values, per_hop) of variable `name` of `run` against `x`."""
    if name.startswith("hops."):
        col = name[5:]
        xcol = "t" if x == "time" else x[5:] if x.startswith("hops.") else None
        if xcol is None:
            raise PlotError("%s is one value per hop: draw it against time or a hops column (--x time, "
                            "--x hops.hop), not --x %s" % (name, x))
        rows = [r for r in run.hops if not isinstance(r.get(col), str)]
        return np.array([r[xcol] for r in rows], float), np.array([r[col] for r in rows], float), True
    if x.startswith("hops."):
        raise PlotError("%s is recorded at every sample: draw it against time or another recorded variable, "
                        "not the per-hop --x %s" % (name, x))
    return run.col(x), run.col(name), False


def _is_discrete(y) -> bool:
    y = y[np.isfinite(y)]
    return len(y) > 0 and np.all(y == np.round(y)) and len(np.unique(y)) <= 8


def _spans(runs, x, lim):
    """[(x0, x1, region index)] of the regions of ground along the x axis `x` within `lim`
    (the first run's, when x is time), or [] when x is no axis regions live on."""
    first = runs[0]
    if len(first.regions) < 2 and not all(math.isfinite(v) for v in (first.regions[0].k_g, first.regions[0].a)):
        return []
    if x == "time":
        spans = first.region_times()
    elif x in SPATIAL:
        spans = [(g.x0, g.x1, k) for k, g in enumerate(first.regions)]
    elif x == "hops.hop":
        spans = []
        for h, k in zip(first.hops, first.region_index([h["x"] for h in first.hops])):
            regs = first.regions   # the ground of an apex is the one of its touchdown, before it
            if k > 0 and (regs[k].k_g, regs[k].a) != (h["k_g"], h["a"]) and (regs[k - 1].k_g, regs[k - 1].a) \
                    == (h["k_g"], h["a"]):
                k -= 1
            if spans and spans[-1][2] == k:
                spans[-1] = (spans[-1][0], h["hop"] + 0.5, k)
            else:
                spans.append((h["hop"] - 0.5, h["hop"] + 0.5, int(k)))
    else:
        return []
    lo, hi = lim
    return [(max(a, lo), min(b, hi), int(k)) for a, b, k in spans if b > lo and a < hi]


def plot(folder: str, names: list, runs=None, x=None, out=None) -> str:
    """Draw `names` of the runs `runs` (default all) of `folder` against `x` (default time, or
    hops.hop when every name is per hop); returns the path of the figure written (default
    DIR/plot_<names>.png)."""
    if out is not None and os.path.splitext(out)[1].lower() not in (".png", ".pdf", ".svg"):
        raise PlotError("-o %s: write a .png, .pdf or .svg" % out)
    loaded = rs.load(folder, runs)
    first = loaded[0]
    hcols = hops_columns(first)
    resolved, unknown, ambiguous = [], [], []

    def look_up(n, label):
        try:
            r = resolve(n, first.header, hcols)
        except PlotError as exc:
            ambiguous.append(str(exc))
            return None
        if r is None:
            unknown.append(label)
        return r

    resolved = [look_up(n, n) for n in names]
    xr = look_up(x, "--x " + x) if x is not None else None
    if ambiguous and not unknown:
        raise PlotError("; ".join(ambiguous))
    if x is None:
        xr = "hops.hop" if all(r and r.startswith("hops.") for r in resolved) else "time"
    if unknown:
        raise PlotError("unknown variable%s %s in %s; recorded (run %s): %s; per hop: %s%s" % (
            "s" if len(unknown) > 1 else "", ", ".join(unknown), folder, first.name, ", ".join(first.header),
            ", ".join("hops." + c for c in hcols) or "none (no hops.csv)",
            "".join("; " + a for a in ambiguous)))
    for name in resolved:   # mixing per-sample and per-hop: checked before drawing anything
        _series(first, name, xr)
    unit = units(first.header)
    for c in hcols:
        unit["hops." + c] = HOPS_UNITS.get(c, "J" if c.startswith("E_") else "")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(len(resolved), 1, figsize=(10, 1.3 + 2.2 * len(resolved)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    skipped = []
    for ax, name in zip(axes, resolved):
        for k, run in enumerate(loaded):
            if not name.startswith("hops.") and not (run.has(name) and run.has(xr)):
                skipped.append("%s (run %s)" % (name, run.name))
                continue
            xs, ys, per_hop = _series(run, name, xr)
            style = dict(color=colors[k % len(colors)], label=run.name)
            if per_hop:
                ax.plot(xs, ys, "o-", ms=3, lw=1, **style)
            elif _is_discrete(ys) and xr == "time":
                ax.plot(xs, ys, drawstyle="steps-post", lw=1, **style)
            else:
                ax.plot(xs, ys, lw=0.9, **style)
        u = unit.get(name, "")
        ax.set_ylabel("%s [%s]" % (name, u) if u else name, fontsize=9)
        ax.grid(alpha=0.3)
    lim = axes[0].get_xlim()
    spans = _spans(loaded, xr, lim)
    for ax in axes:
        for a, b, j in spans:
            ax.axvspan(a, b, color=plots.region_color(j), lw=0, zorder=0)
    for a, b, j in spans:
        axes[0].text(0.5 * (a + b), 1.01, first.regions[j].label, transform=axes[0].get_xaxis_transform(),
                     ha="center", va="bottom", fontsize=8)
    axes[0].set_xlim(lim)
    axes[0].legend(fontsize=8, loc="upper right")
    ux = unit.get(xr, "")
    axes[-1].set_xlabel("%s [%s]" % (xr, ux) if ux else xr)
    if spans and xr == "time" and len(loaded) > 1:
        axes[-1].annotate("regions: when run %s was over them" % first.name, (1.0, -0.25),
                          xycoords="axes fraction", ha="right", va="top", fontsize=7, color="0.4")
    fig.tight_layout()
    if out is None:
        stem = re.sub(r"[^A-Za-z0-9_.]+", "_", "_".join(resolved))[:80]
        out = os.path.join(folder, "plot_%s.png" % stem)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    if skipped:
        import sys
        print("note: not recorded, left out: %s" % ", ".join(skipped), file=sys.stderr)
    return out
