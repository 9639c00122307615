"""Plots of results people look at (PNG, matplotlib without a display)."""
from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .. import files  # noqa: E402


def save(fig, path, dpi) -> None:
    """The figure in the format its file name says (PNG by default), written atomically (a
    failed write leaves the old image)."""
    fmt = os.path.splitext(str(path))[1][1:].lower() or "png"
    with files.writing(path, "wb") as f:
        fig.savefig(f, format=fmt, dpi=dpi)


def _contact_curve(result):
    """(depth in mm, force in N) over the samples with a positive force."""
    depth = -result.z[:, 1] if result.plant_name == "ball" else -result.z[:, 5]
    return depth * 1e3, result.F


def plot_fig4(impacts, path: str) -> None:
    """Force against penetration for each lambda_r, and the split of the dissipated energy."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.5), gridspec_kw={"width_ratios": [2, 1]})
    for imp in impacts:
        d, F = _contact_curve(imp.result)
        mask = (d > 0) | (F > 0)
        ax.plot(d[mask], F[mask], label="lambda_r = %g" % imp.lambda_r)
        ax.plot(imp.y_e * 1e3, 0.0, "k|", markersize=10)
    ax.set_xlabel("penetration y_g [mm]")
    ax.set_ylabel("ground force F_g [N]")
    ax.set_title("1 kg ball from 0.5 m on k_g = 8e4 (lambda_c = 1)")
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
    save(fig, path, dpi=120)
    plt.close(fig)


def plot_fig5(result, path: str) -> None:
    """Force against penetration of the robot's drop, one colour per impact instance, with the
    recompressions (instance starts) and maximum compressions marked; force and heights in time."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5))
    d, F = _contact_curve(result)
    t = result.t
    cmap = plt.get_cmap("viridis", max(len(result.impacts), 1))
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
    save(fig, path, dpi=120)
    plt.close(fig)


# --- co-simulation runs -------------------------------------------------------------------
def _regions(rows):
    """Spans of consecutive hops on the same terrain (k_g, a): [(hop0, hop1, label)]."""
    spans = []
    for r in rows:
        key = (r["k_g"], r["a"])
        if spans and spans[-1][2] == key:
            spans[-1][1] = r["hop"]
        else:
            spans.append([r["hop"], r["hop"], key])
    return [(a, b, "k_g=%.3g, a=%g" % key) for a, b, key in spans]


def plot_hops(results, path: str) -> None:
    """Apex height, forward speed and stance torque per hop against the set points, terrain
    regions (of the first run) shaded."""
    fig, (ax, bx, cx) = plt.subplots(3, 1, figsize=(9, 8.5), sharex=True,
                                     gridspec_kw={"height_ratios": [3, 3, 2]})
    shades = ("#f2f2f2", "#dde8f5", "#f7e6d5", "#e3f2e1", "#efe0f3", "#f5f0d0")
    first = results[0].hops if results and results[0].hops else []
    for k, (a, b, label) in enumerate(_regions(first)):
        for axis in (ax, bx, cx):
            axis.axvspan(a - 0.5, b + 0.5, color=shades[k % len(shades)], zorder=0)
        ax.text((a + b) / 2, 1.0, label, transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=7)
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
    save(fig, path, dpi=120)
    plt.close(fig)


def _col(res, name):
    return res.samples[:, res.header.index(name)] if name in res.header else None


def plot_torque(results, path: str) -> None:
    fig, ax = plt.subplots(figsize=(9, 3.5))
    for res in results:
        tau = _col(res, "robot.tau_applied")
        if tau is not None and len(tau):
            ax.plot(res.samples[:, 0], tau, lw=0.8, label=res.name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("hip torque [N m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save(fig, path, dpi=120)
    plt.close(fig)


def plot_force_penetration(results, path: str, n_impacts: int = 3) -> None:
    """Force against penetration for the first, a middle and the last contact of each run."""
    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 4), squeeze=False)
    for ax, res in zip(axes[0], results):
        F, yf = _col(res, "terrain.F_g"), _col(res, "robot.foot_y")
        if F is None or yf is None or not len(F):
            continue
        on = F > 0
        starts = np.flatnonzero(on & ~np.r_[False, on[:-1]])
        ends = np.flatnonzero(on & ~np.r_[on[1:], False])
        picks = sorted({0, len(starts) // 2, len(starts) - 1}) if len(starts) else []
        for k in picks[:n_impacts]:
            sl = slice(starts[k], ends[k] + 1)
            ax.plot(-yf[sl] * 1e3, F[sl], label="contact %d" % (k + 1))
        ax.set_title(res.name)
        ax.set_xlabel("penetration [mm]")
        ax.set_ylabel("F_g [N]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save(fig, path, dpi=120)
    plt.close(fig)


ENERGY_FLOWS = (("E_act", "actuator work"), ("E_damp", "leg damping"), ("E_impact", "touchdown loss"),
                ("E_terrain_damping", "terrain damping"), ("E_terrain_plastic", "terrain plastic"))


def plot_energy(results, path: str) -> None:
    """Energy flows per hop (differences of the cumulative values between apexes)."""
    fig, axes = plt.subplots(len(results), 1, figsize=(9, 3.2 * len(results)), squeeze=False)
    for ax, res in zip(axes[:, 0], results):
        rows = res.hops
        if len(rows) < 2:
            continue
        hops = [r["hop"] for r in rows[1:]]
        width = 0.8 / len(ENERGY_FLOWS)
        for k, (key, label) in enumerate(ENERGY_FLOWS):
            vals = [b[key] - a[key] for a, b in zip(rows, rows[1:])]
            ax.bar(np.array(hops) + (k - 2) * width, vals, width, label=label)
        ax.set_title(res.name, fontsize=9)
        ax.set_ylabel("energy per hop [J]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("hop")
    fig.tight_layout()
    save(fig, path, dpi=120)
    plt.close(fig)


def plot_runs(results, out_dir: str) -> list[str]:
    import os
    paths = []
    for name, fn in (("hops", plot_hops), ("torque", plot_torque), ("force_penetration", plot_force_penetration),
                     ("energy", plot_energy)):
        path = os.path.join(out_dir, "%s.png" % name)
        fn(results, path)
        paths.append(path)
    return paths
