"""Ablation of the x-MP's departures from the paper, on Figs. 7 and 8 (co-simulated, the default
scheme): the x-MP as published, as published plus each departure alone, ours minus each
departure alone, and ours. Per terrain region: final apex-height and speed errors (mean of the
last five hops of the region) and hops to settle (as in `hopper report`: from then on every
hop within 5 mm and 0.02 m/s of the set points).

The departures (controller/params.py, PHYSICS notes section 4):
  ident            identification: 0 = consistent with the stance model (ours), 1 = the paper's
                   closed forms of eqs. (16), (18)-(20)
  servo_loss       eq. (25): the flight servo's work counts as a loss
  apex_target      eq. (25): the energy target at the apex, not at liftoff
  apex_correction  eq. (1): aim off by the last apex prediction error
  td_friction      eq. (21): E_gdis includes the touchdown friction loss
  ye_rule          eq. (10) (terrain): 0 = force-continuous (ours), 1 = as printed; it changes
                   nothing where a = 0 (Fig. 7: no permanent deformation)

    python benchmarks/ablation.py [--figs fig7 fig8] [--jobs 2] [--out docs/ablation.md]

prints the Markdown tables and writes them to --out.
"""
from __future__ import annotations

import argparse
import copy
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orchestrator.packaging import build  # noqa: E402
from orchestrator.runs.execute import run_tasks  # noqa: E402
from orchestrator.runs.metrics import region_stats, regions  # noqa: E402
from orchestrator.runs.spec import load_scenario  # noqa: E402

OURS = {"controller": {"ident": 0, "servo_loss": 1, "apex_target": 1, "apex_correction": 1, "td_friction": 1},
        "terrain": {"ye_rule": 0}}
PAPER = {"controller": {"ident": 1, "servo_loss": 0, "apex_target": 0, "apex_correction": 0, "td_friction": 0},
         "terrain": {"ye_rule": 1}}
DEPARTURES = (("controller", "ident", "consistent identification (ident = 0)"),
              ("controller", "servo_loss", "servo work as a loss"),
              ("controller", "apex_target", "energy target at the apex"),
              ("controller", "apex_correction", "apex-prediction correction"),
              ("controller", "td_friction", "touchdown friction loss"),
              ("terrain", "ye_rule", "force-continuous eq. (10) (ye_rule = 0)"))


def variants():
    """(label, settings) in table order."""
    out = [("as published", PAPER)]
    for comp, key, text in DEPARTURES:
        v = copy.deepcopy(PAPER)
        v[comp][key] = OURS[comp][key]
        out.append(("published + %s" % text, v))
    for comp, key, text in DEPARTURES:
        v = copy.deepcopy(OURS)
        v[comp][key] = PAPER[comp][key]
        out.append(("ours - %s" % text, v))
    out.append(("ours", OURS))
    return out


def spec_for(fig, label, settings, index):
    scenario = load_scenario(str(ROOT / "scenarios" / ("%s.toml" % fig)))
    spec = copy.deepcopy(next(r for r in scenario.runs if r.name == "xmp"))
    spec.name = "v%02d" % index
    spec.controller.update(settings["controller"])
    spec.terrain.update(settings["terrain"])
    return spec


def cell(st):
    settle = "%d" % st["settle"] if st["settle"] is not None else "-"
    return "%+.2f, %+.3f, %s" % (1e3 * st["dh"], st["dv"], settle)


def ablation(fig, jobs, out_dir):
    vs = variants()
    tasks = [(spec_for(fig, label, settings, k), out_dir, "cosim", False) for k, (label, settings) in enumerate(vs)]
    results = run_tasks(tasks, jobs)
    rows, header = [], None
    for (label, _), res in zip(vs, results):
        regs = regions(res.hops)
        if header is None and res.outcome.ok:
            header = ["%d: %.3g, %g" % (k + 1, key[0], 1 + key[1]) for _, k, key, _ in regs]
        cells = [cell(region_stats(g)) for _, _, _, g in regs]
        if not res.outcome.ok:
            cells.append("**%s at t = %.2f s**" % (res.outcome.reason, res.outcome.t))
        rows.append((label, cells))
    n = max(len(header or []), max(len(c) for _, c in rows))
    header = (header or []) + [""] * (n - len(header or []))
    lines = ["| x-MP variant | " + " | ".join(header) + " |", "|---|" + "---|" * n]
    for label, cells in rows:
        lines.append("| %s | %s |" % (label, " | ".join(cells + [""] * (n - len(cells)))))
    return "\n".join(lines)


TITLES = {"fig7": "Fig. 7 (stiff -> moderate -> soft, h_des 0.32 -> 0.33 -> 0.34 m, vx_des 0.8 m/s)",
          "fig8": "Fig. 8 (k_g and max lambda per region, h_des 0.32 m, vx_des 0.8 m/s)"}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--figs", nargs="+", default=["fig7", "fig8"], choices=["fig7", "fig8"])
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--out", default=str(ROOT / "docs" / "ablation.md"))
    args = ap.parse_args()
    build.ensure_built(log=lambda m: print(m, file=sys.stderr))
    parts = ["# Ablation of the x-MP's departures from the paper", "",
             "Generated by `python benchmarks/ablation.py` (co-simulation, the default scheme of "
             "scenarios/fig7.toml and fig8.toml). Each cell: final apex error [mm], final speed error [m/s] "
             "(means of the last five hops of the region), hops to settle within 5 mm and 0.02 m/s "
             "(- = not settled). Column heads: region, k_g [N/m^1.5], max lambda.", ""]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for fig in args.figs:
            d = os.path.join(tmp, fig)
            os.makedirs(d)
            parts += ["## " + TITLES[fig], "", ablation(fig, args.jobs, d), ""]
    text = "\n".join(parts)
    print(text)
    print("(%.0f s)" % (time.perf_counter() - t0), file=sys.stderr)
    with open(args.out, "w", encoding="utf-8") as f:
        f.write(text)
    print("wrote %s" % args.out, file=sys.stderr)


if __name__ == "__main__":
    main()
