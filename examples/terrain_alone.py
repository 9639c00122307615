"""Drive the terrain FMU alone with fmpy from a prescribed foot trajectory.

The foot sinks into fresh ground, comes back up, and presses the same spot again: the second
press starts from the crater left by the first and meets stiffer ground (eqs. 6-8). Plots the
force against penetration.

    python examples/terrain_alone.py [fmus/terrain.fmu] [--out results/terrain_alone/terrain_alone.png]
"""
import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from fmpy import simulate_fmu


def foot_trajectory(t_end=0.2, h=1e-4, depth=0.006, period=0.1):
    """Two presses of `depth` metres: foot_y = -depth sin^2(pi t / period) + a small clearance."""
    t = np.arange(0.0, t_end + h / 2, h)
    y = 0.0005 - (depth + 0.0005) * np.sin(np.pi * t / period) ** 2
    vy = -(depth + 0.0005) * np.pi / period * np.sin(2 * np.pi * t / period)
    names = ("time", "foot_x", "foot_y", "foot_vy")
    signals = np.zeros(len(t), dtype=[(n, np.float64) for n in names])
    signals["time"], signals["foot_y"], signals["foot_vy"] = t, y, vy   # foot_x stays 0
    return signals


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fmu", nargs="?", default="fmus/terrain.fmu", help="the terrain FMU (default: fmus/terrain.fmu)")
    ap.add_argument("--out", default=os.path.join("results", "terrain_alone", "terrain_alone.png"),
                    help="the figure to write (default: results/terrain_alone/terrain_alone.png)")
    args = ap.parse_args(argv)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    signals = foot_trajectory()
    result = simulate_fmu(args.fmu, start_values={"k_g": 8e4, "a": 1.0, "beta": 1.0},
                          input=signals, output=["F_g", "depth", "surface_y", "impact_index", "E_plastic"],
                          step_size=1e-4, output_interval=1e-4, stop_time=float(signals["time"][-1]))
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for i in np.unique(result["impact_index"]):
        sel = (result["impact_index"] == i) & (result["F_g"] > 0)
        if i and sel.any():
            ax.plot(result["depth"][sel] * 1e3, result["F_g"][sel], label="impact instance %d" % i)
    ax.set_xlabel("penetration [mm]")
    ax.set_ylabel("ground force F_g [N]")
    ax.set_title("terrain.fmu alone: two presses on one spot (k_g = 8e4, a = 1)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print("crater depth after the run: %.3f mm, plastic loss %.3f J -> %s"
          % (-result["surface_y"][-1] * 1e3, result["E_plastic"][-1], args.out))
    return result


if __name__ == "__main__":
    main()
