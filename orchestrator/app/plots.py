"""Plots of results people look at (PNG, matplotlib without a display)."""
from __future__ import annotations

import io
import math
import os

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .. import files  # noqa: E402

DPI = 120
"""The figures' resolution, and the one they are made at: `tight_layout` then measures the
text at the size it is drawn, and the draw reuses those measurements (made at matplotlib's
default of 100 and saved at 120, the four took 11 % more time)."""

PNG_COMPRESSION = 1
"""zlib level of the PNGs: 1, the fastest (savefig's default is 6): the same pixels, files
about 15 % larger than savefig's (`hopper run`'s four: 476 against 415 KB)."""


def subplots(nrows: int = 1, ncols: int = 1, figsize=None, dpi=DPI, **kw):
    """pyplot.subplots without pyplot: a figure on an Agg canvas of its own, and its axes
    (Figure.subplots: sharex, squeeze, gridspec_kw, ...). pyplot's registry of open figures
    is not needed here, and importing pyplot was 7 % of importing the plotting library; the
    figure is freed with its last reference (nothing to close)."""
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kw)


def save(fig, path, dpi) -> None:
    """The figure in the format its file name says (PNG by default), written atomically (a
    failed write leaves the old image). A PNG is rendered by savefig (every savefig setting
    applies) and encoded by `png.encode`, except where savefig must write it itself (`_png`)."""
    from matplotlib.layout_engine import PlaceHolderLayoutEngine

    fmt = os.path.splitext(str(path))[1][1:].lower() or "png"
    if isinstance(fig.get_layout_engine(), PlaceHolderLayoutEngine):
        # tight_layout() leaves this placeholder engine behind, and savefig then draws the
        # figure twice (a dry draw for a layout that no longer runs): the same pixels in one
        # draw without it, a fifth less time per figure
        fig.set_layout_engine(None)
    data = _png(fig, dpi) if fmt == "png" else None
    with files.writing(path, "wb") as f:
        if data is not None:
            f.write(data)
        else:
            extra = {"pil_kwargs": {"compress_level": PNG_COMPRESSION}} if fmt == "png" else {}
            fig.savefig(f, format=fmt, dpi=dpi, **extra)


def _png(fig, dpi):
    """The figure's PNG file through png.encode, or None where savefig's own is needed: a
    figure saved at another resolution than it was made at, or a savefig.bbox that crops it
    (the image's size is then savefig's to know)."""
    from . import png

    if dpi != fig.dpi or matplotlib.rcParams["savefig.bbox"] is not None:
        return None
    width, height = fig.canvas.get_width_height(physical=True)   # the size of the image savefig renders
    raw = io.BytesIO()
    fig.savefig(raw, format="rgba", dpi=dpi)
    if len(raw.getbuffer()) != 4 * width * height:
        return None
    pixels = np.frombuffer(raw.getbuffer(), np.uint8).reshape(height, width, 4)
    return png.encode(pixels, dpi=dpi, level=PNG_COMPRESSION,
                      text={"Software": "Matplotlib version%s, https://matplotlib.org/" % matplotlib.__version__})


def bars(ax, x, heights, width, bottom, **style):
    """Bars of `heights` on `bottom` centred at `x` as one PolyCollection (ax.bar draws a
    patch per bar, ten times slower for a run's hops); `style`: its colour, label, zorder."""
    from matplotlib.collections import PolyCollection

    x, top, base = (np.asarray(v, float) for v in np.broadcast_arrays(x, np.asarray(bottom) + heights, bottom))
    left, right = x - 0.5 * width, x + 0.5 * width
    verts = np.stack([np.c_[left, base], np.c_[left, top], np.c_[right, top], np.c_[right, base]], axis=1)
    color = style.pop("color", None)
    art = PolyCollection(verts, facecolors=color, edgecolors="none", **style)
    ax.add_collection(art)
    if len(x):
        ax.update_datalim(np.r_[verts.reshape(-1, 2)])
        ax.autoscale_view()
    return art


def _contact_curve(result):
    """(depth in mm, force in N) over the samples with a positive force."""
    depth = -result.z[:, 1] if result.plant_name == "ball" else -result.z[:, 5]
    return depth * 1e3, result.F


def plot_fig4(impacts, path: str, title: str = "1 kg ball from 0.5 m on k_g = 8e4 (lambda_c = 1)") -> None:
    """Force against penetration for each lambda_r, and the split of the dissipated energy."""
    fig, (ax, bx) = subplots(1, 2, figsize=(11, 4.5), gridspec_kw={"width_ratios": [2, 1]}, dpi=DPI)
    for imp in impacts:
        d, F = _contact_curve(imp.result)
        mask = (d > 0) | (F > 0)
        ax.plot(d[mask], F[mask], label="lambda_r = %g" % imp.lambda_r)
        ax.plot(imp.y_e * 1e3, 0.0, "k|", markersize=10)
    ax.set_xlabel("penetration y_g [mm]")
    ax.set_ylabel("ground force F_g [N]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    labels = ["%g" % imp.lambda_r for imp in impacts]
    damp = [imp.E_damping for imp in impacts]
    plast = [imp.E_plastic for imp in impacts]
    bx.bar(labels, damp, label="damping")
    bx.bar(labels, plast, bottom=damp, label="plastic")
    bx.set_xlabel("lambda_r")
    bx.set_ylabel("dissipated energy [J]")
    bx.set_title("energy split")
    bx.legend()
    fig.tight_layout()
    save(fig, path, dpi=DPI)


def plot_fig5(result, path: str) -> None:
    """Force against penetration of the robot's drop, one colour per impact instance, with the
    recompressions (instance starts) and maximum compressions marked; force and heights in time."""
    fig, (ax, bx) = subplots(1, 2, figsize=(12, 4.5), dpi=DPI)
    d, F = _contact_curve(result)
    t = result.t
    cmap = matplotlib.colormaps["viridis"].resampled(max(len(result.impacts), 1))
    for k, imp in enumerate(result.impacts):
        end = imp.t_end if np.isfinite(imp.t_end) else t[-1]
        sel = (t >= imp.t_start) & (t <= end)
        ax.plot(d[sel], F[sel], color=cmap(k), label="i = %d" % imp.i)
        ax.plot(np.interp(imp.t_start, t, d), np.interp(imp.t_start, t, F), "o", color=cmap(k), mfc="none")
        if np.isfinite(imp.y_max):
            ax.plot(imp.y_max * 1e3, imp.F_peak, "v", color=cmap(k))
    ax.set_xlabel("penetration y_g [mm]")
    ax.set_ylabel("ground force F_g [N]")
    ax.set_title("robot drop on k_g = 1e6, a = 0.5: %d impact instances\n(o instance start / recompression, v max compression)"
                 % len(result.impacts), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    contact = [(imp.t_start, imp.t_end) for imp in result.impacts]
    t0 = contact[0][0] - 0.01 if contact else t[0]
    t1 = contact[-1][1] + 0.01 if contact else t[-1]
    sel = (t >= t0) & (t <= t1)
    bx.plot(t[sel], F[sel], label="F_g [N]")
    bx.set_xlabel("time [s]")
    bx.set_ylabel("F_g [N]")
    for ts, _ in contact:
        bx.axvline(ts, color="grey", lw=0.5, ls=":")
    b2 = bx.twinx()
    b2.plot(t[sel], -result.z[sel, 5] * 1e3, color="tab:red", label="depth [mm]")
    b2.set_ylabel("foot depth [mm]", color="tab:red")
    bx.set_title("force and foot depth in time (dotted: instance starts)", fontsize=10)
    fig.tight_layout()
    save(fig, path, dpi=DPI)


# --- co-simulation runs -------------------------------------------------------------------
SHADES = ("#f2f2f2", "#dde8f5", "#f7e6d5", "#e3f2e1", "#efe0f3", "#f5f0d0")
STRONG = ("#b9b9b9", "#9dbbe0", "#e6b98f", "#a9d6a3", "#cfa8dc", "#ddd08a")
"""Region colours, by region index: SHADES behind curves, STRONG where the ground is drawn."""


def region_color(k: int, strong: bool = False) -> str:
    return (STRONG if strong else SHADES)[k % len(SHADES)]


def _num(v: float) -> str:
    """4e5 for 400000, 8e4, 1.5e5, 12 (no '+0')."""
    if not math.isfinite(v):
        return "?"
    text = "%.3g" % v
    if "e" in text:
        mantissa, exponent = text.split("e")
        return "%se%d" % (mantissa, int(exponent))
    return text


def region_label(k_g: float, a: float) -> str:
    """The label of a region of ground everywhere (figures, animation): stiffness and max
    lambda = 1 + a (eq. 8), as the report's tables give them."""
    return "k_g = %s, max λ = %s" % (_num(k_g), _num(1.0 + a) if math.isfinite(a) else "?")


def _regions(rows):
    """Spans of consecutive hops on the same terrain (k_g, a): [(hop0, hop1, label)]."""
    spans = []
    for r in rows:
        key = (r["k_g"], r["a"])
        if spans and spans[-1][2] == key:
            spans[-1][1] = r["hop"]
        else:
            spans.append([r["hop"], r["hop"], key])
    return [(a, b, region_label(*key)) for a, b, key in spans]


def shade_hop_regions(axes, rows, label_ax=None) -> None:
    """Shade the regions of ground (consecutive hops with the same k_g, a) of hops rows on
    every axis of `axes`, labelled above `label_ax` (default the first)."""
    label_ax = label_ax or axes[0]
    spans = _regions([r for r in rows if r["hop"] >= 1])
    total = (spans[-1][1] - spans[0][0] + 1) if spans else 1
    for k, (a, b, label) in enumerate(spans):
        for axis in axes:
            axis.axvspan(a - 0.5, b + 0.5, color=region_color(k), zorder=0, lw=0)
        if (b - a + 1) / total < 0.25:   # a narrow region: the label on two lines
            label = label.replace(", ", "\n")
        label_ax.text((a + b) / 2, 1.01, label, transform=label_ax.get_xaxis_transform(), ha="center",
                      va="bottom", fontsize=8, linespacing=1.1)


def plot_hops(results, path: str) -> None:
    """Apex height, forward speed and stance torque per hop against the set points, terrain
    regions (of the first run) shaded."""
    fig, (ax, bx, cx) = subplots(3, 1, figsize=(9, 8.5), sharex=True,
                                 gridspec_kw={"height_ratios": [3, 3, 2]}, dpi=DPI)
    first = results[0].hops if results and results[0].hops else []
    shade_hop_regions((ax, bx, cx), first)
    for res in results:
        hops = [r["hop"] for r in res.hops]
        ax.plot(hops, [r["apex_height"] for r in res.hops], "o-", ms=3, label=res.name)
        bx.plot(hops, [r["apex_vx"] for r in res.hops], "o-", ms=3, label=res.name)
        cx.plot(hops[1:], [r["tau_s"] for r in res.hops[1:]], "o-", ms=3, label=res.name)
    if first:
        hops = [r["hop"] for r in first]
        ax.step(hops, [r["h_des"] for r in first], "k--", where="mid", lw=1, label="h_des")
        bx.step(hops, [r["vx_des"] for r in first], "k--", where="mid", lw=1, label="vx_des")
    ax.set_ylabel("apex height [m]")
    bx.set_ylabel("forward speed at apex [m/s]")
    cx.set_ylabel("stance torque [N m]")
    cx.set_xlabel("hop")
    for axis in (ax, bx, cx):
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)
    fig.tight_layout()
    save(fig, path, dpi=DPI)


def _col(res, name):
    return res.samples[:, res.header.index(name)] if name in res.header else None


def _hop_index(res):
    """Hop of every sample: k for the samples after apex k-1 up to apex k (hops.csv's apexes;
    the stance of hop k is the one its row's tau_s, k_g and a belong to); 0 before any."""
    apex_t = np.array([r["t"] for r in res.hops if r["hop"] >= 1])
    hop_no = np.array([r["hop"] for r in res.hops if r["hop"] >= 1])
    out = np.full(len(res.samples), -1)
    j = np.searchsorted(apex_t, res.samples[:, 0], side="left")
    inside = j < len(hop_no)
    out[inside] = hop_no[j[inside]]
    return out


def _stance(res):
    """Samples in stance: the controller's phase where recorded, else F_g >= 5 N."""
    phase = _col(res, "controller.phase")
    if phase is not None:
        return phase == 1
    F = _col(res, "terrain.F_g")
    return F >= 5.0 if F is not None else np.zeros(len(res.samples), bool)


def plot_torque(results, path: str) -> None:
    """Hip torque per hop: the stance torque (the controller's tau_s, constant over a stance)
    and, below, the band the flight servo's torque spans in each hop (min to max, saturating
    at tau_max), regions shaded."""
    fig, (ax, bx) = subplots(2, 1, figsize=(9, 6), sharex=True, gridspec_kw={"height_ratios": [3, 2]}, dpi=DPI)
    first = results[0].hops if results and results[0].hops else []
    shade_hop_regions((ax, bx), first)
    for k, res in enumerate(results):
        color = "C%d" % k
        rows = [r for r in res.hops if r["hop"] >= 1]
        ax.plot([r["hop"] for r in rows], [r["tau_s"] for r in rows], "o-", ms=3, color=color, label=res.name)
        tau = _col(res, "robot.tau_applied")
        if tau is None or not len(tau) or not rows:
            continue
        hop, flight = _hop_index(res), ~_stance(res)
        hops, lo, hi = [], [], []
        for r in rows:
            sel = flight & (hop == r["hop"])
            if sel.any():
                hops.append(r["hop"])
                lo.append(tau[sel].min())
                hi.append(tau[sel].max())
        bx.fill_between(hops, lo, hi, step="mid", color=color, alpha=0.1, lw=0)
        bx.step(hops, lo, where="mid", color=color, lw=1.2, label=res.name)
        bx.step(hops, hi, where="mid", color=color, lw=1.2)
    ax.axhline(0.0, color="0.3", lw=0.6)
    ax.set_ylabel("stance torque tau_s [N m]")
    ax.set_title("hip torque per hop", fontsize=10, pad=16)
    bx.set_ylabel("flight torque [N m]\n(min to max per hop)")
    bx.set_xlabel("hop")
    for axis in (ax, bx):
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    save(fig, path, dpi=DPI)


LINES = ("tab:gray", "tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:olive")
"""Line colours of the regions, by region index (the saturated SHADES)."""


def plot_force_penetration(results, path: str) -> None:
    """Force against penetration (from the undeformed surface) of one contact per region of
    ground: the last contact landed there (the settled gait), labelled with the ground and hop."""
    fig, axes = subplots(1, len(results), figsize=(5.5 * len(results), 4.5), squeeze=False, dpi=DPI)
    for ax, res in zip(axes[0], results):
        F, yf = _col(res, "terrain.F_g"), _col(res, "robot.foot_y")
        ax.set_title(res.name)
        if F is None or yf is None or not len(F) or not res.hops:
            continue
        t = res.samples[:, 0]
        on = F > 0
        starts = np.flatnonzero(on & ~np.r_[False, on[:-1]])
        ends = np.flatnonzero(on & ~np.r_[on[1:], False])
        rows = [r for r in res.hops if r["hop"] >= 1]
        apex_t = np.array([r["t"] for r in rows])
        spans = _regions(rows)
        last = {}   # region index -> (contact, hop): the last contact of each region
        for _k, (i0, i1) in enumerate(zip(starts, ends)):
            j = int(np.searchsorted(apex_t, t[i0]))
            if j >= len(rows):
                continue           # no apex after it: the run ended in this contact's gait
            hop = rows[j]["hop"]
            region = next(n for n, (a, b, _) in enumerate(spans) if a <= hop <= b)
            last[region] = (i0, i1, hop)
        for region, (i0, i1, hop) in sorted(last.items()):
            sl = slice(i0, i1 + 1)
            ax.plot(-yf[sl] * 1e3, F[sl], color=LINES[region % len(LINES)], lw=1.5,
                    label="%s (hop %d)" % (spans[region][2], hop))
        ax.set_xlabel("penetration below the undeformed surface [mm]")
        ax.set_ylabel("ground force F_g [N]")
        ax.grid(alpha=0.3)
        if last:   # (a run that fell before an apex after its first contact has none to show)
            ax.legend(fontsize=8, title="last contact on each ground", title_fontsize=8)
    fig.tight_layout()
    save(fig, path, dpi=DPI)


ENERGY_FLOWS = (("E_act", "actuator work"), ("E_damp", "leg damping"), ("E_impact", "touchdown loss"),
                ("E_terrain_damping", "terrain damping"), ("E_terrain_plastic", "terrain plastic"))
LOSS_COLORS = ("tab:orange", "tab:green", "tab:red", "tab:brown")


def plot_energy(results, path: str) -> None:
    """Energy flows per hop (differences of the cumulative values between apexes): the losses
    stacked, the actuator's work as a line over them (in a steady gait it covers them). The
    scale is set by hops 2 on: the first hop (which brakes or lifts the body from its initial
    height) and any other value beyond it is clipped and written beside its hop."""
    fig, axes = subplots(len(results), 1, figsize=(9, 3.4 * len(results) + 0.6), squeeze=False, dpi=DPI)
    for ax, res in zip(axes[:, 0], results):
        rows = res.hops
        ax.set_title(res.name, fontsize=9, loc="left")
        if len(rows) < 2:
            continue
        shade_hop_regions((ax,), rows)
        hops = np.array([r["hop"] for r in rows[1:]])
        flows = {key: np.array([b[key] - a[key] for a, b in zip(rows, rows[1:])]) for key, _ in ENERGY_FLOWS}
        bottom = np.zeros(len(hops))
        for (key, label), color in zip(ENERGY_FLOWS[1:], LOSS_COLORS):
            bars(ax, hops, flows[key], 0.85, bottom, color=color, label=label, zorder=2)
            bottom = bottom + flows[key]
        ax.plot(hops, flows["E_act"], "k.-", lw=1, ms=4, label="actuator work (in)", zorder=3)
        later = hops >= 2
        ref = np.r_[flows["E_act"][later], bottom[later], 0.0] if later.any() else np.r_[flows["E_act"], bottom, 0.0]
        lo, hi = float(np.min(ref)), float(np.max(ref))
        pad = 0.12 * (hi - lo or 1.0)
        lo, hi = lo - pad, hi + pad
        ax.set_ylim(lo, hi)
        for h, v in zip(hops, flows["E_act"]):
            if not lo <= v <= hi:
                edge = hi if v > hi else lo
                ax.plot(h, edge, "v" if v < lo else "^", color="k", ms=6, clip_on=False, zorder=4)
                ax.annotate("hop %d: %+.2f J, off scale" % (h, v), (h, edge), xytext=(8, -14 if v > hi else 5),
                            textcoords="offset points", fontsize=8, zorder=4)
        ax.axhline(0.0, color="0.3", lw=0.6)
        ax.set_ylabel("energy per hop [J]")
        ax.grid(alpha=0.3, zorder=0)
    axes[-1, 0].set_xlabel("hop")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    order = ["actuator work (in)"] + [label for _, label in ENERGY_FLOWS[1:]]   # the top of the stack first
    pairs = sorted(zip(handles, labels), key=lambda hl: order.index(hl[1]) if hl[1] in order else len(order))
    fig.legend([h for h, _ in pairs[::-1]], [lab for _, lab in pairs[::-1]], loc="lower center", ncol=5,
               fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    save(fig, path, dpi=DPI)


PLOTS = (("hops", plot_hops), ("torque", plot_torque), ("force_penetration", plot_force_penetration),
         ("energy", plot_energy))
"""The figures of a run folder, by file name."""


def plot_runs(results, out_dir: str, parallel: bool = True) -> list[str]:
    """Draw PLOTS into out_dir; returns their paths. With `parallel` (and fork and a second
    core), a forked child draws the torque and energy figures while this process draws the
    other two: each figure is drawn by one process only, so the files are the same; if the
    child fails, its figures are drawn here."""
    import os
    paths = [os.path.join(out_dir, "%s.png" % name) for name, _ in PLOTS]
    mine, theirs = [0, 1, 2, 3], []
    pid = None
    if parallel and hasattr(os, "fork") and (os.cpu_count() or 1) > 1:
        theirs = [1, 3]
        mine = [0, 2]
        pid = os.fork()
        if pid == 0:   # the child: its figures, then out without running the parent's exit handlers
            code = 1
            try:
                for i in theirs:
                    PLOTS[i][1](results, paths[i])
                code = 0
            finally:
                os._exit(code)
    for i in mine:
        PLOTS[i][1](results, paths[i])
    if pid is not None:
        _, status = os.waitpid(pid, 0)
        if status != 0:
            for i in theirs:
                PLOTS[i][1](results, paths[i])
    return paths
