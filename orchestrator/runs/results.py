"""What a run produced, for every engine: RunResult, the files of a results folder
(DIR/<run>.csv, DIR/<run>.outcome.txt, DIR/hops.csv) written and read back, and the per-hop
comparison of two folders."""
from __future__ import annotations

import csv
import os
from dataclasses import dataclass

import numpy as np

from .. import files
from ..engine.master import Outcome
from .hops import HOPS_COLUMNS, add_residuals


@dataclass
class RunResult:
    name: str
    outcome: Outcome
    header: list
    samples: np.ndarray
    hops: list
    late_contacts: int = 0      # long steps that ended in contact (orchestrator.stepping)
    missed_handovers: int = 0   # steps with more maximum compressions than hand-overs (orchestrator.stepping)
    written_to: str = ""        # the folder its <run>.csv and <run>.outcome.txt were written to (write_run)


def failed(name: str, reason: str, message: str) -> RunResult:
    """The result of a run that produced nothing (it failed or was stopped before its first step)."""
    return RunResult(name, Outcome(reason, 0.0, 0, message=message), ["time"], np.zeros((0, 1)), [])


def write_results(results, out_dir: str) -> None:
    """DIR/<run>.csv, DIR/<run>.outcome.txt (write_run; not again for a run whose files are in
    DIR already: a worker process wrote them as its run ended) and DIR/hops.csv, each written
    atomically (orchestrator.files): a file is the new one or the old one, never cut short; a
    file that cannot be written raises files.FileProblem naming it (what was written before stays)."""
    for res in results:
        if res.written_to != os.path.abspath(out_dir):
            write_run(res, out_dir)
    with files.writing(os.path.join(out_dir, "hops.csv"), newline="") as f:
        w = csv.DictWriter(f, fieldnames=HOPS_COLUMNS)
        w.writeheader()
        for res in results:
            for row in res.hops:
                w.writerow({k: ("%.10g" % v if isinstance(v, float) else v) for k, v in row.items()})


def write_run(res: RunResult, out_dir: str) -> None:
    """DIR/<run>.csv (its samples) and DIR/<run>.outcome.txt, written atomically; its hops get
    their energy residuals (for hops.csv). Records the folder in `res.written_to`."""
    add_residuals(res.hops)
    with files.writing(os.path.join(out_dir, "%s.csv" % res.name), newline="") as f:
        csv.writer(f).writerow(res.header)
        # the numbers as csv.writer writes them ("%.10g" each, never quoted), a row per format
        row = ",".join(["%.10g"] * len(res.header)) + "\r\n"
        f.write("".join(row % tuple(values) for values in res.samples.tolist()))
    files.write_text(os.path.join(out_dir, "%s.outcome.txt" % res.name), res.outcome.describe() + "\n")
    res.written_to = os.path.abspath(out_dir)


def read_hops(path: str) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, v in r.items():
            if k != "run":
                r[k] = int(v) if k == "hop" else float(v)
    return rows


def compare(dir_a: str, dir_b: str) -> str:
    """Per-hop differences of two result folders (hops.csv), run by run; the hops and the runs
    present on one side only are named."""
    a, b = read_hops(os.path.join(dir_a, "hops.csv")), read_hops(os.path.join(dir_b, "hops.csv"))
    lines = ["%-8s %4s %12s %12s %12s %12s" % ("run", "hop", "d_apex [mm]", "d_vx [m/s]", "d_t [s]", "d_x [m]")]
    worst = {"apex": 0.0, "vx": 0.0}
    for run in sorted({r["run"] for r in a} & {r["run"] for r in b}):
        ra = {r["hop"]: r for r in a if r["run"] == run}
        rb = {r["hop"]: r for r in b if r["run"] == run}
        for hop in sorted(set(ra) & set(rb)):
            da = (ra[hop]["apex_height"] - rb[hop]["apex_height"]) * 1e3
            dv = ra[hop]["apex_vx"] - rb[hop]["apex_vx"]
            worst["apex"], worst["vx"] = max(worst["apex"], abs(da)), max(worst["vx"], abs(dv))
            lines.append("%-8s %4d %12.4f %12.5f %12.5f %12.5f" % (run, hop, da, dv, ra[hop]["t"] - rb[hop]["t"],
                                                                   ra[hop]["x"] - rb[hop]["x"]))
        for hop in sorted(set(ra) ^ set(rb)):
            lines.append("%-8s %4d   only in %s" % (run, hop, dir_a if hop in ra else dir_b))
    runs_a, runs_b = dict.fromkeys(r["run"] for r in a), dict.fromkeys(r["run"] for r in b)
    for run, here, there in [(r, dir_a, dir_b) for r in runs_a if r not in runs_b] + \
                            [(r, dir_b, dir_a) for r in runs_b if r not in runs_a]:
        lines.append("%-8s only in %s (%s has no run %r): not compared" % (run, here, there, run))
    lines.append("max |d_apex| = %.4f mm, max |d_vx| = %.5f m/s" % (worst["apex"], worst["vx"]))
    return "\n".join(lines)


def load_results(folder: str) -> list:
    """Results written by write_results, read back (for plots and reports of finished runs)."""
    hops = read_hops(os.path.join(folder, "hops.csv"))
    out = []
    for name in dict.fromkeys(r["run"] for r in hops):
        with open(os.path.join(folder, "%s.csv" % name), newline="") as f:
            reader = csv.reader(f)
            header = next(reader)
            samples = np.array([[float(v) for v in row] for row in reader]) if header else np.zeros((0, 1))
        text = open(os.path.join(folder, "%s.outcome.txt" % name)).read().strip()
        reason = text.split(":")[0] if not text.startswith("finished") else "t_end"
        out.append(RunResult(name, Outcome(reason, float(samples[-1, 0]) if len(samples) else 0.0, len(samples),
                                           message=text), header, samples, [r for r in hops if r["run"] == name]))
    return out
