"""Plots of results people look at (PNG, matplotlib without a display)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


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
    fig.savefig(path, dpi=120)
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
    fig.savefig(path, dpi=120)
    plt.close(fig)
