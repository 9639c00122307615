"""MP and x-MP on the Fig. 7 grounds under each contact model (terrain parameter `model`).

The Fig. 7 grounds are Hunt-Crossley with n = 1.5 and c_a = 0.2 (a = 0): for model 0
(viscoplastic) and model 1 (Hunt-Crossley) they are the same law, so those rows must agree
to the co-simulation's rounding (a check, not a finding). For model 2 (Kelvin-Voigt) each
ground needs its own linear stiffness and damping: we take the Kelvin-Voigt law fitted (by
`fit-terrain`'s least squares, orchestrator.studies.terrain_fit) to the contacts the robot
itself makes on that ground, hopping under the x-MP on the reference engine. A Hunt-Crossley
fit to the same contacts is reported beside it (it must return k_g, c_a, n: a check of the
fit).

    python benchmarks/terrain_models_fig7.py [--out results/terrain_models]

Prints the fitted Kelvin-Voigt grounds and a Markdown table: per model, controller and ground,
the final apex-height and speed errors (mean of the last five hops of the region) and the hop
from which the run stays within 5 mm and 0.02 m/s (settled), as `hopper report` counts them.
"""
import argparse
import copy
import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

from orchestrator.runs.execute import run_scenario  # noqa: E402
from orchestrator.runs.metrics import region_stats, regions  # noqa: E402
from orchestrator.runs.results import read_hops  # noqa: E402
from orchestrator.runs.spec import parse_scenario  # noqa: E402
from orchestrator.studies import terrain_fit as tf  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
FIG7 = os.path.join(ROOT, "scenarios", "fig7.toml")
MODEL_NAMES = {0: "viscoplastic", 1: "Hunt-Crossley", 2: "Kelvin-Voigt (fitted)"}


def fig7_data():
    with open(FIG7, "rb") as f:
        return tomllib.load(f)


def robot_contacts(k_g, c_a, work):
    """The robot's own contacts on a uniform Hunt-Crossley ground: 8 hops of the x-MP on the
    reference engine, as contact-form data (foot path and ground force)."""
    data = fig7_data()
    data["name"] = "contacts"
    data["terrain"] = {"k_g": k_g, "c_a": c_a, "a": 0.0}
    data["run"] = dict(data["run"], max_hops=8, t_end=4.0)
    data["setpoints"] = {"h_des": 0.32, "vx_des": 0.8}
    data["runs"] = [{"name": "xmp", "controller": {"mode": 1}}]
    res = run_scenario(parse_scenario(data, FIG7), work, engine="reference", jobs=1, progress=False)[0]
    cols = {name: res.samples[:, j] for j, name in enumerate(res.header)}
    t = cols["time"]
    keep = np.concatenate([np.diff(t) > 0, [True]])      # an event repeats its time: keep the later row
    return tf.ContactData("robot on k_g = %g" % k_g, t[keep], cols["robot.foot_x"][keep], cols["robot.foot_y"][keep],
                          cols["robot.foot_vy"][keep], cols["terrain.F_g"][keep], True)


def kv_grounds(work):
    """{segment name: (KV fit, HC fit)} for the Fig. 7 segments."""
    data = fig7_data()
    out = {}
    for seg in data["terrain"]["segment"]:
        contacts = robot_contacts(seg["k_g"], data["terrain"]["c_a"], os.path.join(work, seg["name"]))
        out[seg["name"]] = (tf.fit_contact(contacts, 2), tf.fit_contact(contacts, 1))
    return out


def scenario_for(model, kv):
    data = copy.deepcopy(fig7_data())
    data["name"] = "fig7_model%d" % model
    data["terrain"]["model"] = model
    if model == 2:
        data["terrain"]["n"] = 1.0
        for seg in data["terrain"]["segment"]:
            fit = kv[seg["name"]][0]
            seg["k_g"] = fit.values["k_g"]
            seg["c_a"] = fit.values["c_a"]
    return parse_scenario(data, FIG7)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join("results", "terrain_models"))
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as work:
        kv = kv_grounds(work)
    print("Kelvin-Voigt grounds fitted to the robot's contacts on each Fig. 7 ground (x-MP, 8 hops, reference "
          "engine); the Hunt-Crossley fit to the same contacts beside it:")
    print("| ground | HC truth k_g [N/m^1.5], c_a | HC fit k_g, c_a, n | KV fit k [N/m], c_a [s] (b = 1.5 c_a k) "
          "| KV residual RMS [N] | HC residual RMS [N] |")
    print("|---|---|---|---|---|---|")
    for seg in fig7_data()["terrain"]["segment"]:
        k, h = kv[seg["name"]]
        print("| %s | %.3g, 0.2 | %.4g, %.4g, %.4g | %.4g +- %.2g, %.3g +- %.1g (b = %.3g N s/m) | %.3g | %.3g |" % (
            seg["name"], seg["k_g"], h.values["k_g"], h.values["c_a"], h.values["n"], k.values["k_g"],
            k.stderr["k_g"], k.values["c_a"], k.stderr["c_a"], 1.5 * k.values["c_a"] * k.values["k_g"], k.rms, h.rms))
    table = ["| model | controller | ground | hops | final apex error [mm] | final speed error [m/s] | settled from hop | "
             "outcome |", "|---|---|---|---|---|---|---|---|"]
    for model in (0, 1, 2):
        out = os.path.join(args.out, "model%d" % model)
        results = run_scenario(scenario_for(model, kv), out, jobs=2, progress=False)
        outcome = {r.name: r.outcome.reason + ("" if r.outcome.ok else " at t = %.2f s" % r.outcome.t)
                   for r in results}
        rows = read_hops(os.path.join(out, "hops.csv"))
        for run, _, key, group in regions(rows):
            st = region_stats(group)
            ground = {4e5: "stiff", 2e5: "moderate", 8e4: "soft"}.get(key[0], "k = %.3g" % key[0])
            if model == 2:
                ground = next((name for name, (fit, _) in kv.items() if abs(fit.values["k_g"] - key[0]) < 1e-6 *
                               key[0]), ground)
            table.append("| %s | %s | %s | %d | %+.2f | %+.4f | %s | %s |" % (
                MODEL_NAMES[model], run.upper() if run == "mp" else "x-MP", ground, st["n"], st["dh"] * 1e3,
                st["dv"], "-" if st["settle"] is None else st["settle"] + 1, outcome[run]))
    print()
    print("\n".join(table))


if __name__ == "__main__":
    main()
