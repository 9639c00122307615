"""Memcheck on a process that co-simulates the three FMUs and exits (issue 14.6).

pythonfmu 0.7.0's export library frees its interpreter state in a static destructor at exit()
and then reads it in its unload hook (finalizePythonInterpreter); the status shim releases the
state first. This script builds the FMUs twice into a temporary folder, with the status shim
and with pythonfmu's plain binary, and runs under valgrind (PYTHONMALLOC=malloc, so that
Python's own allocator does not hide blocks):
  baseline  a process importing the same modules, no FMU (valgrind's noise: ld.so's strncmp,
            CPython's uninitialised-value reports);
  plain     a short co-simulation of the three plain FMUs through orchestrator.runs.wiring, then exit;
  shim      the same with the FMUs as built by default.
It prints per run valgrind's ERROR SUMMARY line, the invalid reads and writes, and the error
records with a frame in an FMU's binaries.

    python benchmarks/valgrind_exit.py [--t-end 0.05] [--runs baseline,plain,shim] [--keep DIR]
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

ERROR_KINDS = ("Invalid read", "Invalid write", "Invalid free", "Mismatched free", "Conditional jump",
               "Use of uninitialised", "Syscall param", "Source and destination overlap")
FMU_FRAME = re.compile(r"binaries/(linux64|win64)/|libpythonfmu-export|fmu_status_shim|finalizePythonInterpreter")

COSIM = r"""
import dataclasses, sys, tempfile
from orchestrator.runs import wiring as cosim
from orchestrator.runs.spec import load_scenario
fmu_dir, t_end = sys.argv[1], float(sys.argv[2])
spec = dataclasses.replace(load_scenario(%r).runs[0], t_end=t_end, max_hops=0)
fmus = {name: cosim.extracted("%%s/%%s.fmu" %% (fmu_dir, name)) for name in cosim.ORDER}
with tempfile.TemporaryDirectory() as work:
    result = cosim.run_cosim(spec, work, fmus=fmus, progress=False)
print("co-simulated:", result.outcome.reason, result.outcome.steps, "steps")
""" % str(ROOT / "scenarios" / "fig2.toml")

BASELINE = "import orchestrator.runs.wiring, fmpy.fmi2, numpy; print('imported')"


def records(log: str) -> list[dict]:
    """valgrind's error records in log: kind and the text of the record (its frames)."""
    out, current = [], None
    for line in log.splitlines():
        m = re.match(r"==\d+== (.*)$", line)
        if not m:
            continue
        body = m.group(1)
        kind = next((k for k in ERROR_KINDS if body.startswith(k)), None)
        if kind:
            current = {"kind": kind, "head": body, "text": body}
            out.append(current)
        elif current is not None:
            if not body.strip():
                current = None
            else:
                current["text"] += "\n" + body
    return out


def summary(log: str) -> str:
    lines = [l for l in log.splitlines() if "ERROR SUMMARY" in l]
    return re.sub(r"^==\d+== ", "", lines[-1]) if lines else "(no ERROR SUMMARY: valgrind did not finish)"


def is_loader_noise(record: dict) -> bool:
    """An error inside the dynamic loader's own string functions (valgrind cannot redirect the
    strncmp ld.so calls while it reads a library's RPATH: a known false positive)."""
    return "dl-load.c" in record["text"] and "is_dst" in record["text"]


def classify(log: str) -> dict:
    recs = records(log)
    invalid = [r for r in recs if r["kind"].startswith("Invalid")]
    return {"summary": summary(log), "records": recs, "invalid": invalid,
            "invalid_not_loader": [r for r in invalid if not is_loader_noise(r)],
            "fmu": [r for r in recs if FMU_FRAME.search(r["text"])]}


def run_valgrind(argv: list[str], log_path: Path, extra=(), env=None, timeout=900, cwd=None) -> tuple[int, str, float]:
    """argv under memcheck (in cwd, default log_path's folder); returns its exit code, the log
    and the wall time."""
    cmd = ["valgrind", "--log-file=%s" % log_path, *extra, *argv]
    env = dict(os.environ if env is None else env, PYTHONMALLOC="malloc", PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout,
                         cwd=str(cwd or log_path.parent))
    wall = time.perf_counter() - t0
    log = log_path.read_text(errors="replace") if log_path.exists() else ""
    if res.returncode != 0:
        log += "\n[exit %d]\n%s%s" % (res.returncode, res.stdout, res.stderr)
    return res.returncode, log, wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--t-end", type=float, default=0.05, help="simulated seconds (default 0.05)")
    ap.add_argument("--runs", default="baseline,plain,shim", help="which runs, comma separated")
    ap.add_argument("--keep", default=None, help="folder to keep the FMUs and valgrind logs in")
    args = ap.parse_args(argv)
    if not shutil.which("valgrind"):
        print("valgrind is not installed (apt-get install valgrind)", file=sys.stderr)
        return 2
    from orchestrator.packaging import build

    work = Path(args.keep or tempfile.mkdtemp(prefix="hopper_valgrind_"))
    work.mkdir(parents=True, exist_ok=True)
    runs = [r.strip() for r in args.runs.split(",") if r.strip()]
    rows = []
    for run in runs:
        if run == "baseline":
            argv_run = [sys.executable, "-c", BASELINE]
        else:
            fmu_dir = work / ("fmus_" + run)
            build.build_all(fmu_dir, plain_binary=(run == "plain"))
            argv_run = [sys.executable, "-c", COSIM, str(fmu_dir), repr(args.t_end)]
        rc, log, wall = run_valgrind(argv_run, work / ("%s.valgrind.txt" % run))
        c = classify(log)
        rows.append((run, rc, wall, c))
        print("%-8s exit %d, %.0f s: %s" % (run, rc, wall, c["summary"]))
        print("         invalid reads/writes: %d (outside the loader's strncmp: %d); records with a frame in an "
              "FMU binary: %d" % (len(c["invalid"]), len(c["invalid_not_loader"]), len(c["fmu"])))
        for r in c["fmu"][:3]:
            print("           " + r["text"].replace("\n", "\n           ")[:1500])
    print("logs and FMUs in %s" % work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
