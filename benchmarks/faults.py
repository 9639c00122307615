"""Faults outside the happy path, each run as a user or an operator would meet it: signals,
full and read-only disks, damaged FMUs and checkpoints, concurrent runs into one folder, bad
paths and options, leftovers of killed processes, memory over many FMU instances.

    python benchmarks/faults.py [--only CASE,CASE] [--cycles 10000] [--markdown] [--work DIR]

Prints one row per case: what happened, anything lost, the message the user sees, the exit
code, and whether that is what the program promises (the README's "Faults" section holds the table and the
exit codes). tests/integration/test_faults.py runs every case (with fewer memory cycles).
The command line runs in a subprocess (`python -m orchestrator.app.cli`, this checkout first
on the path); signals go to that process alone, as `kill PID` sends them.
The full-disk case mounts a 200 KiB tmpfs when run as root; elsewhere it fills nothing and
makes the one atomic writer (orchestrator.files) fail with ENOSPC in-process instead.
"""
from __future__ import annotations

import argparse
import csv
import errno
import hashlib
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

LONG = """
name = "{name}"
[run]
t_end = 30.0
step = 1e-4
decimation = 10
[robot]
vx0 = 0.0
[controller]
mode = 2
tau_s_fixed = 0.0
"""
"""Hopping in place for 30 s: long enough to be interrupted while it steps."""
SHORT = LONG.replace("t_end = 30.0", "t_end = 0.3")
"""The same for 0.3 s (one hop): a run that finishes in a few seconds."""
PARALLEL = LONG + """
[[runs]]
name = "quick"
run = { t_end = 0.05 }
[[runs]]
name = "slow"
[[runs]]
name = "slower"
"""
SWEEP = """
name = "slow"
[base]
scenario = "fig8"
from_run = "xmp"
[base.run]
t_end = 10.0
max_hops = 12
decimation = 5
[base.terrain]
segment = []
a = 3.0
[grid]
"terrain.k_g" = [4e5, 2e5, 1e5]
"controller.mode" = [0, 1]
"""


@dataclass
class Row:
    case: str
    outcome: str
    lost: str
    message: str
    code: int | None
    ok: bool
    detail: str = ""


# --- running the command line ---------------------------------------------------------------
def env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                PYTHONWARNINGS="ignore::UserWarning")


def cli(*args, timeout=600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "orchestrator.app.cli"] + [str(a) for a in args], cwd=str(ROOT),
                          env=env(), capture_output=True, text=True, timeout=timeout)


class Started:
    """`hopper ...` in the background, stdout and stderr to a file (never a pipe left unread)."""

    def __init__(self, work: Path, *args):
        self.log_path = work / ("log-%d.txt" % time.monotonic_ns())
        self.log = open(self.log_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "orchestrator.app.cli"] + [str(a) for a in args],
                                     cwd=str(ROOT), env=env(), stdout=self.log, stderr=self.log)

    def text(self) -> str:
        return self.log_path.read_text(errors="replace")

    def hops(self) -> int:
        """The highest hop count the run's progress line has shown so far (0 before any)."""
        return max((int(n) for n in re.findall(r"hop +(\d+)", self.text())), default=0)

    def wait_for(self, check, timeout=240.0, what="the run to start stepping"):
        end = time.monotonic() + timeout
        while not check():
            if self.proc.poll() is not None:
                raise RuntimeError("exited early (%s) waiting for %s: %s" % (self.proc.returncode, what, self.text()[-2000:]))
            if time.monotonic() > end:
                state = _proc_state(self.proc.pid)
                self.kill()
                raise RuntimeError("no %s within %g s (process %s): %s" % (what, timeout, state, self.text()[-2000:]))
            time.sleep(0.1)

    def signal(self, signum, timeout=180.0) -> int:
        os.kill(self.proc.pid, signum)
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise RuntimeError("still running %g s after %s: %s" % (timeout, signal.Signals(signum).name,
                                                                    self.text()[-2000:])) from None
        finally:
            self.log.close()

    def kill(self):
        for pid in descendants(self.proc.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _proc_state(pid: int) -> str:
    """State and kernel wait channel of a process, for a report of one that seems stuck."""
    try:
        stat = open("/proc/%d/stat" % pid).read().rsplit(")", 1)[-1].split()[0]
        wchan = open("/proc/%d/wchan" % pid).read()
        return "%s in %s, %d children" % (stat, wchan or "?", len(descendants(pid)))
    except OSError:
        return "gone"


def descendants(pid: int) -> list[int]:
    """Every live process below `pid` (from /proc)."""
    parents = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open("/proc/%s/stat" % name, "rb") as f:
                    fields = f.read().decode("ascii", "replace").rsplit(")", 1)[-1].split()
            except OSError:
                continue
            if fields[0] != "Z":
                parents.setdefault(int(fields[1]), []).append(int(name))
    out, todo = [], [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def alive(pids) -> list[int]:
    """Those of `pids` still running (zombies count as gone: they have exited)."""
    left = []
    for pid in pids:
        try:
            with open("/proc/%d/stat" % pid, "rb") as f:
                state = f.read().decode("ascii", "replace").rsplit(")", 1)[-1].split()[0]
        except OSError:
            continue
        if state != "Z":
            left.append(pid)
    return left


def last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip() and "Warning" not in ln and "legend" not in ln]
    return lines[-1].strip() if lines else ""


def error_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.startswith(("error:", "interrupted"))]
    return lines[-1] if lines else last_line(text)


# --- what a results folder holds ------------------------------------------------------------------
def folder_losses(out: Path, runs, decimation_s=1e-3) -> list[str]:
    """What is missing or damaged among the files of the runs in `out`: a missing file, a CSV
    row cut short, a CSV that ends before the time its outcome reports, a temporary file."""
    lost = []
    for run in runs:
        csv_path, outcome_path = out / ("%s.csv" % run), out / ("%s.outcome.txt" % run)
        if not csv_path.exists() or not outcome_path.exists():
            lost.append("%s: no %s" % (run, "csv" if not csv_path.exists() else "outcome"))
            continue
        with open(csv_path, newline="") as f:
            rows = list(csv.reader(f))
        if not rows or any(len(r) != len(rows[0]) for r in rows):
            lost.append("%s.csv cut short" % run)
            continue
        text = outcome_path.read_text()
        t_end = float(text.split("t = ")[1].split()[0]) if "t = " in text else None
        if t_end is not None and len(rows) > 1 and float(rows[-1][0]) < t_end - decimation_s - 1e-9:
            lost.append("%s.csv ends at %s s, the run at %s s" % (run, rows[-1][0], t_end))
    hops = out / "hops.csv"
    if not hops.exists():
        lost.append("no hops.csv")
    tmp = [p.name for p in out.rglob("*.tmp")]
    if tmp:
        lost.append("temporary files left: %s" % ", ".join(tmp))
    return lost


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != ".hopper.lock"}


def outcome_reason(out: Path, run: str) -> str:
    p = out / ("%s.outcome.txt" % run)
    return p.read_text().split(":")[0].split(" (")[0].strip() if p.exists() else "none"


def ok_row(name, outcome, lost, message, code, want_code, extra_ok=True, detail="") -> Row:
    lost_text = "; ".join(lost) if lost else "nothing"
    return Row(name, outcome, lost_text, message, code, code == want_code and not lost and extra_ok, detail)


CASES = []


def case(fn):
    CASES.append(fn)
    return fn


def scenario(work: Path, text: str, name: str) -> Path:
    path = work / ("%s.toml" % name)
    path.write_text(text.replace("{name}", name))
    return path


# --- signals ---------------------------------------------------------------------------------------
def _signal_one_run(work: Path, signum, name) -> Row:
    out = work / "out"
    job = Started(work, "run", scenario(work, LONG, "long"), "--out", out)
    job.wait_for(lambda: "hop" in job.text())
    kids = descendants(job.proc.pid)
    code = job.signal(signum)
    text = job.text()
    lost = folder_losses(out, ["long"])
    reason = outcome_reason(out, "long")
    left = alive(kids)
    names_signal = ("by %s" % signal.Signals(signum).name) in (out / "long.outcome.txt").read_text() \
        if (out / "long.outcome.txt").exists() else False
    return ok_row(name, "run %s, files kept%s" % (reason, ", children left: %s" % left if left else ""), lost,
                  (out / "long.outcome.txt").read_text().strip().split(": ", 2)[-1] if reason != "none" else last_line(text),
                  code, 130, reason == "interrupted" and not left and names_signal and "Traceback" not in text)


@case
def sigterm_run(work: Path) -> Row:
    """SIGTERM during `hopper run` (one run)."""
    return _signal_one_run(work, signal.SIGTERM, "SIGTERM during `hopper run`")


@case
def sighup_run(work: Path) -> Row:
    """SIGHUP (the terminal closed) during `hopper run`."""
    return _signal_one_run(work, signal.SIGHUP, "SIGHUP during `hopper run`")


@case
def sigterm_parallel(work: Path) -> Row:
    """SIGTERM to the parent of parallel runs: workers stop with it, nothing orphaned or hung."""
    out = work / "out"
    job = Started(work, "run", scenario(work, PARALLEL, "par"), "--out", out, "--jobs", "2")
    job.wait_for(lambda: "slow " in job.text() and len(descendants(job.proc.pid)) >= 2)
    kids = descendants(job.proc.pid)
    code = job.signal(signal.SIGTERM)
    time.sleep(0.5)
    left = alive(kids)
    lost = folder_losses(out, ["quick", "slow", "slower"])
    reasons = {r: outcome_reason(out, r) for r in ("quick", "slow", "slower")}
    good = reasons["quick"] == "finished" and reasons["slow"] == "interrupted" and not left
    return ok_row("SIGTERM during parallel `hopper run`", "%s; %d worker(s) left of %d" % (
        ", ".join("%s %s" % kv for kv in reasons.items()), len(left), len(kids)), lost,
        error_line(job.text()), code, 130, good)


@case
def sigkill_parallel(work: Path) -> Row:
    """SIGKILL to the parent of parallel runs: the workers die with it (PR_SET_PDEATHSIG); the
    next run into the folder takes over the stale lock."""
    out = work / "out"
    path = scenario(work, PARALLEL, "par")
    job = Started(work, "run", path, "--out", out, "--jobs", "2")
    job.wait_for(lambda: "slow " in job.text() and len(descendants(job.proc.pid)) >= 2)
    kids = descendants(job.proc.pid)
    job.signal(signal.SIGKILL)
    deadline = time.monotonic() + 10
    while alive(kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = alive(kids)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    stale_lock = (out / ".hopper.lock").exists()
    again = cli("run", scenario(work, SHORT, "par"), "--out", out, "--quiet", "--overwrite")
    return ok_row("SIGKILL during parallel `hopper run`, then a new run", "%d of %d workers left; stale lock %s, "
                  "next run exit %d" % (len(left), len(kids), "taken over" if stale_lock else "absent",
                                        again.returncode), [] if again.returncode == 0 else ["next run failed"],
                  "(killed: no message)", -9 if job.proc.returncode == -9 else job.proc.returncode, -9,
                  not left and again.returncode == 0, again.stderr[-500:])


@case
def sigterm_sweep(work: Path) -> Row:
    """SIGTERM during `hopper sweep` once a run is on disk: runs.parquet written, no workers
    or semaphores left behind."""
    out = work / "out"
    path = work / "slow.toml"
    path.write_text(SWEEP)
    job = Started(work, "sweep", path, "--workers", "1", "--out", out, "--quiet")

    def written():
        return {p.stem for p in (out / "runs").glob("*.json")} if (out / "runs").exists() else set()

    job.wait_for(lambda: bool(written()), timeout=300, what="the first run on disk")
    kids = descendants(job.proc.pid)
    code = job.signal(signal.SIGTERM)
    time.sleep(1.0)
    left = alive(kids)
    text = job.text()
    table = out / "runs.parquet"
    lost = []
    rows = []
    if not table.exists():
        lost.append("no runs.parquet")
    else:
        import pyarrow.parquet as pq
        rows = pq.read_table(table).to_pylist()
        if {r["run_id"] for r in rows} != written():
            lost.append("runs.parquet differs from runs/")
    leaked = "leaked semaphore" in text
    return ok_row("SIGTERM during `hopper sweep`", "%d runs kept, runs.parquet %s; %d of %d processes left%s" % (
        len(written()), "written" if table.exists() else "missing", len(left), len(kids),
        ", leaked semaphores" if leaked else ""), lost, error_line(text), code, 130, not left and not leaked)


# --- full and read-only disks ------------------------------------------------------------------------
def _mount_tmpfs(folder: Path, options: str) -> bool:
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
                          capture_output=True).returncode == 0


def _umount(folder: Path):
    subprocess.run(["umount", str(folder)], capture_output=True)


@case
def full_disk(work: Path) -> Row:
    """`--out` on a full file system: a run that fits first, then one that does not."""
    disk = work / "disk"
    mounted = _mount_tmpfs(disk, "size=400k")
    if not mounted:
        return _full_disk_simulated(work)
    try:
        out = disk / "out"
        first = cli("run", scenario(work, SHORT.replace("decimation = 10", "decimation = 50"), "long"), "--out", out,
                    "--quiet")
        before = snapshot(out)
        big = scenario(work, LONG.replace("t_end = 30.0", "t_end = 1.0").replace("decimation = 10", "decimation = 1"),
                       "long")
        second = cli("run", big, "--out", out, "--quiet")
        after = snapshot(out)
        lost = [] if before == after else ["files of the first run changed: %s" % sorted(
            k for k in set(before) | set(after) if before.get(k) != after.get(k))]
        lost += ["temporary files left"] if any(".tmp" in k for k in after) else []
        msg = error_line(second.stderr)
        good = first.returncode == 0 and "No space left on device" in msg and "long.csv" in msg \
            and "Traceback" not in second.stderr
        return ok_row("`--out` on a full file system (tmpfs 400 KiB)", "first run written; second stops at its first "
                      "file, the first run's files unchanged", lost, msg, second.returncode, 5, good)
    finally:
        _umount(disk)


def _full_disk_simulated(work: Path) -> Row:
    """Without root: ENOSPC from the one atomic writer, in this process."""
    from orchestrator import files
    from orchestrator.app import cli as app
    out = work / "out"
    path = scenario(work, SHORT, "long")
    assert app.main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    before = snapshot(out)
    real = files.writing

    def full(p, mode="w", **kw):
        if str(p).endswith(".csv"):
            raise files.problem(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), p)
        return real(p, mode, **kw)

    files.writing = full
    import contextlib
    import io
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            code = app.main(["run", str(path), "--out", str(out), "--quiet"])
    finally:
        files.writing = real
    lost = [] if snapshot(out) == before else ["files of the first run changed"]
    msg = error_line(err.getvalue())
    return ok_row("`--out` on a full file system (ENOSPC simulated)", "stops at the first file", lost, msg, code, 5,
                  "No space left on device" in msg)


@case
def read_only_out(work: Path) -> Row:
    """An `--out` that cannot be written: a read-only file system (root) or a folder without
    write permission."""
    ro = work / "ro"
    if _mount_tmpfs(ro, "ro,size=64k"):
        try:
            res = cli("run", scenario(work, SHORT, "long"), "--out", ro / "out", "--quiet")
        finally:
            _umount(ro)
        what = "read-only file system"
    else:
        ro.mkdir(exist_ok=True)
        os.chmod(ro, 0o555)
        try:
            res = cli("run", scenario(work, SHORT, "long"), "--out", ro / "out", "--quiet")
        finally:
            os.chmod(ro, 0o755)
        what = "folder without write permission"
    msg = error_line(res.stderr)
    return ok_row("unwritable `--out` (%s)" % what, "refused before running", [], msg, res.returncode, 5,
                  str(ro) in msg and "Traceback" not in res.stderr)


# --- damaged FMUs ----------------------------------------------------------------------------------
def _fmu_copy(work: Path) -> Path:
    from orchestrator.packaging import build
    folder = work / "fmus"
    build.ensure_built(folder, log=lambda m: None)
    return folder


def _rezip(path: Path, change) -> None:
    """Rewrite the FMU archive with change(name, data) -> data applied to each member."""
    tmp = path.with_suffix(".new")
    with zipfile.ZipFile(path) as zi, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zo:
        for info in zi.infolist():
            zo.writestr(info, change(info.filename, zi.read(info)))
    os.replace(tmp, path)


def _damaged_fmu(work: Path, name: str, change) -> Row:
    fmus = _fmu_copy(work)
    clean = cli("run", scenario(work, SHORT, "long"), "--out", work / "clean", "--quiet")
    _rezip(fmus / "terrain.fmu", change)
    os.environ["HOPPER_FMU_DIR"] = str(fmus)
    try:
        res = cli("run", scenario(work, SHORT, "long"), "--out", work / "out", "--quiet")
    finally:
        del os.environ["HOPPER_FMU_DIR"]
    rebuilt = "its bytes changed since it was built" in res.stderr
    same = (work / "out" / "hops.csv").exists() and \
        (work / "out" / "long.csv").read_bytes() == (work / "clean" / "long.csv").read_bytes()
    lost = [] if same else ["results differ from a run on the intact FMU"]
    msg = [ln for ln in res.stderr.splitlines() if ln.startswith("building")]
    return ok_row(name, "rebuilt before loading; results equal the intact FMU's" if rebuilt and same else
                  "rebuilt %s, same results %s" % (rebuilt, same), lost, msg[0].split(": ", 1)[-1] if msg else
                  last_line(res.stderr), res.returncode, clean.returncode, rebuilt and "Bus error" not in res.stderr)


@case
def fmu_changed_physics(work: Path) -> Row:
    """terrain.fmu with the right modelDescription but a changed force law inside."""
    def change(name, data):
        if name.endswith("/law.py"):
            return data.replace(b"return bracket * d ** s.n", b"return 2.0 * bracket * d ** s.n")
        return data
    return _damaged_fmu(work, "terrain.fmu: right modelDescription, changed force law", change)


@case
def fmu_truncated_binary(work: Path) -> Row:
    """The FMU's terrain.so and libpythonfmu-export.so truncated."""
    def change(name, data):
        if name in ("binaries/linux64/terrain.so", "binaries/linux64/libpythonfmu-export.so"):
            return data[:len(data) // 3]
        return data
    return _damaged_fmu(work, "terrain.fmu: terrain.so and libpythonfmu-export.so truncated", change)


REBUILD_IN_PROCESS = r'''
import json, os, shutil, sys
from pathlib import Path
from orchestrator.packaging import build
from orchestrator.engine.fmu import extracted
work = Path(sys.argv[1])

def force(folder):
    fmu = extracted(str(folder / "terrain.fmu"))
    s = fmu.instance("terrain")
    s.initialize({})
    s.set_values({"foot_y": 0.001, "foot_vy": -1.0})       # above the ground, then 1 cm into it
    assert s.do_step(0.0, 1e-4) <= 1
    s.set_values({"foot_y": -0.01, "foot_vy": -1.0})
    assert s.do_step(1e-4, 1e-4) <= 1
    f = s.get_values(["F_g"])["F_g"]
    s.free()
    return f

folder = work / "fmus"
build.build_fmu(build.SPECS[0], folder)
first = force(folder)
entry_first = [m for m in sys.modules if m.startswith("terrain_slave")]
src = work / "src"                                  # the same sources with the force law doubled
for name in ("terrain_fmu", "fmu_common"):
    shutil.copytree(build.ROOT / name, src / name)
law = src / "terrain_fmu" / "law.py"
law.write_text(law.read_text().replace("return bracket * d ** s.n", "return 2.0 * bracket * d ** s.n"))
build.ROOT = src
build.build_fmu(build.SPECS[0], folder)             # rebuilt in place, in this process
second = force(folder)
entry_second = [m for m in sys.modules if m.startswith("terrain_slave")]
print(json.dumps({"first": first, "second": second, "modules": entry_first + entry_second}))
'''


@case
def fmu_rebuilt_in_process(work: Path) -> Row:
    """A rebuilt FMU in the same process (a sweep worker, a notebook) gets its own code."""
    res = subprocess.run([sys.executable, "-c", REBUILD_IN_PROCESS, str(work)], cwd=str(ROOT), env=env(),
                         capture_output=True, text=True, timeout=300)
    if res.returncode != 0:
        return Row("rebuilt FMU in the same process", "failed", "?", last_line(res.stderr), res.returncode, False,
                   res.stderr[-2000:])
    data = json.loads(res.stdout.strip().splitlines()[-1])
    ratio = data["second"] / data["first"] if data["first"] else float("nan")
    good = abs(ratio - 2.0) < 1e-9 and len(set(data["modules"])) == 2
    return ok_row("rebuilt FMU in the same process", "new build's force law used (F_g %.6g N -> %.6g N, ratio %.6f); "
                  "entry modules %s" % (data["first"], data["second"], ratio, " then ".join(data["modules"])), [],
                  "(none needed)", 0, 0, good)


# --- checkpoints ------------------------------------------------------------------------------------
def _checkpointed(work: Path, name="ck") -> Path:
    """An interrupted checkpointed run (SIGTERM), to resume."""
    out = work / name
    job = Started(work, "run", scenario(work, LONG, "long"), "--out", out, "--checkpoint-every", "500")
    job.wait_for(lambda: job.hops() >= 2 and (out / "checkpoint" / "long.json").exists(), what="a checkpoint")
    job.signal(signal.SIGTERM)
    return out


def _edit_checkpoint(path: Path, fix_checksum: bool, edit):
    from orchestrator.runs import checkpoint
    data = json.loads(path.read_bytes())
    data.pop("sha256")
    edit(data)
    if fix_checksum:
        path.write_bytes(checkpoint.encode(data))
    else:
        path.write_bytes(json.dumps(data, separators=(",", ":")).encode()[:-1] + b',"sha256":"'
                         + json.loads(path.read_bytes())["sha256"].encode() + b'"}')


@case
def checkpoint_edited(work: Path) -> Row:
    """A number in a checkpoint's FMU state edited (checksum kept), then set to NaN with a
    recomputed checksum: both refused, naming what failed, before anything runs."""
    out = _checkpointed(work)
    path = out / "checkpoint" / "long.json"
    original = path.read_bytes()

    def bump(data):
        data["fmu_states"]["robot"]["_robot"]["z"][1] *= 1.001
    _edit_checkpoint(path, False, bump)
    edited = cli("resume", out, "--quiet")
    path.write_bytes(original)

    def nan(data):
        data["fmu_states"]["terrain"]["k_g"] = float("nan")
    _edit_checkpoint(path, True, nan)
    nanned = cli("resume", out, "--quiet")
    m1, m2 = error_line(edited.stderr), error_line(nanned.stderr)
    good = "checksum mismatch" in m1 and "fmu_states.terrain.k_g = nan" in m2 and edited.returncode == nanned.returncode
    return ok_row("checkpoint: FMU-state number edited / set to NaN", "both refused (exit %d, %d)" % (
        edited.returncode, nanned.returncode), [], m1.split(": ", 2)[-1][:70] + " / " + m2.split(": ", 2)[-1][:60],
        edited.returncode, 2, good)


@case
def sigkill_then_resume(work: Path) -> Row:
    """SIGKILL during a checkpointed run, then `hopper resume`: results equal the uninterrupted
    run's; the stale temporary checkpoint and the dead process's extraction folders go. The
    FMUs are unpacked into temporary folders here (HOPPER_UNPACKED_DIR=off), as where no kept
    copies can be made: the kept copies (engine.unpacked) leave nothing behind a kill."""
    saved = os.environ.get("HOPPER_UNPACKED_DIR")
    os.environ["HOPPER_UNPACKED_DIR"] = "off"
    try:
        return _sigkill_then_resume(work)
    finally:
        if saved is None:
            del os.environ["HOPPER_UNPACKED_DIR"]
        else:
            os.environ["HOPPER_UNPACKED_DIR"] = saved


def _sigkill_then_resume(work: Path) -> Row:
    import glob
    path = scenario(work, LONG.replace("t_end = 30.0", "t_end = 2.0"), "long")
    whole = cli("run", path, "--out", work / "whole", "--quiet")
    out = work / "ck"
    job = Started(work, "run", path, "--out", out, "--checkpoint-every", "500")
    job.wait_for(lambda: job.hops() >= 3)
    pid = job.proc.pid
    owned = [d for d in glob.glob(os.path.join(tempfile.gettempdir(), "hopper_fmu_*"))
             if _owner_pid(d) == pid]
    job.signal(signal.SIGKILL)
    planted = out / "checkpoint" / ".long.json.x1y2z3.tmp"   # what a kill mid-write leaves
    planted.write_text('{"format": "hopper-checkpoint", "ver')
    res = cli("resume", out, "--quiet")
    left = [d for d in owned if os.path.exists(d)]
    lost = []
    for name in ("long.csv", "hops.csv", "long.outcome.txt"):
        if not (out / name).exists() or (out / name).read_bytes() != (work / "whole" / name).read_bytes():
            lost.append("%s differs from the uninterrupted run's" % name)
    if planted.exists():
        lost.append("temporary checkpoint left")
    if left:
        lost.append("%d extraction folder(s) of the killed run left" % len(left))
    return ok_row("SIGKILL during a checkpointed run, then `hopper resume`", "resumed; files byte-identical; %d "
                  "extraction folders of the killed process removed; stale .tmp removed" % len(owned), lost,
                  last_line(res.stdout), res.returncode, whole.returncode, bool(owned))


def _owner_pid(folder):
    try:
        return json.load(open(os.path.join(folder, ".owner.json")))["pid"]
    except (OSError, ValueError, KeyError):
        return None


@case
def resume_finished(work: Path) -> Row:
    """`hopper resume` of a folder whose runs all finished, and the speed printed after a
    resume."""
    path = scenario(work, LONG.replace("t_end = 30.0", "t_end = 2.0"), "long")
    out = work / "ck"
    job = Started(work, "run", path, "--out", out, "--checkpoint-every", "500")
    job.wait_for(lambda: job.hops() >= 4)
    job.signal(signal.SIGTERM)
    resumed = cli("resume", out, "--quiet")
    whole = cli("run", path, "--out", work / "whole", "--quiet")
    rtf_resumed, rtf_whole = _rtf(resumed.stdout), _rtf(whole.stdout)
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.is_file()}
    again = cli("resume", out, "--quiet")
    after = {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.is_file()}
    untouched = before == after
    speed_ok = rtf_whole > 0 and 0.33 < rtf_resumed / rtf_whole < 3.0
    return ok_row("`hopper resume` of a finished folder; speed after a resume", "nothing rewritten: %s; rtf after "
                  "resume %.2f, uninterrupted %.2f" % (untouched, rtf_resumed, rtf_whole), [],
                  last_line(again.stderr)[:110], again.returncode, 0, untouched and speed_ok and
                  "nothing to resume" in again.stderr)


def _rtf(stdout: str) -> float:
    for line in stdout.splitlines():
        if line.startswith("long "):
            return float(line.split()[-2])
    return float("nan")


# --- folders, paths and options -------------------------------------------------------------------
@case
def two_runs_one_out(work: Path) -> Row:
    """Two runs into one `--out` at once; then another scenario into a finished folder."""
    out = work / "out"
    job = Started(work, "run", scenario(work, LONG, "long"), "--out", out)
    job.wait_for(lambda: "hop" in job.text())
    second = cli("run", scenario(work, SHORT, "long"), "--out", out, "--quiet")
    job.signal(signal.SIGTERM)
    other = cli("run", scenario(work, SHORT, "other"), "--out", out, "--quiet")
    kept = outcome_reason(out, "long") == "interrupted" and not (out / "other.csv").exists()
    forced = cli("run", scenario(work, SHORT, "other"), "--out", out, "--quiet", "--overwrite")
    replaced = (out / "other.csv").exists() and not (out / "long.csv").exists()
    m1, m2 = error_line(second.stderr), error_line(other.stderr)
    good = "in use by another hopper" in m1 and "holds the results of scenario 'long'" in m2 and kept and \
        second.returncode == other.returncode and forced.returncode == 0 and replaced
    return ok_row("two runs into one `--out`; another scenario into it", "second refused while the first runs; other "
                  "scenario refused, --overwrite replaces", [] if kept else ["first run's files touched"],
                  m1.split(": ", 2)[-1][:60] + " / " + m2.split(": ", 2)[-1][:70], second.returncode, 5, good)


@case
def bad_paths(work: Path) -> Row:
    """`--out` an existing file (run, sweep, reference, report, build), `compare` on a missing
    folder: one line naming the path, exit 5, no traceback."""
    afile = work / "afile"
    afile.write_text("x")
    sweep = work / "slow.toml"
    sweep.write_text(SWEEP)
    runs = {
        "run": cli("run", scenario(work, SHORT, "long"), "--out", afile, "--quiet"),
        "sweep": cli("sweep", sweep, "--out", afile, "--quiet"),
        "reference": cli("reference", "fig4", "--out", afile),
        "report": cli("report", "--out", afile),
        "build": cli("build", "--out", afile),
        "compare": cli("compare", work / "missing_a", work / "missing_b"),
        "resume": cli("resume", work / "missing"),
    }
    codes = {k: r.returncode for k, r in runs.items()}
    bad = [k for k, r in runs.items() if r.returncode != 5 or "Traceback" in r.stderr or
           len([ln for ln in r.stderr.splitlines() if ln.startswith("error:")]) != 1]
    return ok_row("`--out` a file (run, sweep, reference, report, build); compare/resume a missing folder",
                  "all refused with one line" if not bad else "wrong: %s" % bad, [], error_line(runs["run"].stderr),
                  5 if len(set(codes.values())) == 1 else None, 5, not bad, json.dumps(codes))


@case
def bad_counts(work: Path) -> Row:
    """`--jobs 0` and `--workers 0`."""
    sweep = work / "slow.toml"
    sweep.write_text(SWEEP)
    jobs = cli("run", scenario(work, SHORT, "long"), "--out", work / "o", "--jobs", "0")
    workers = cli("sweep", sweep, "--out", work / "s", "--workers", "0")
    resume = cli("resume", work / "o", "--jobs", "-1")
    m = error_line(jobs.stderr)
    good = (jobs.returncode, workers.returncode, resume.returncode) == (2, 2, 2) and "--jobs = 0" in m and \
        "--workers = 0" in workers.stderr and not (work / "o").exists()
    return ok_row("`--jobs 0`, `--workers 0`, `resume --jobs -1`", "refused before anything runs", [], m,
                  jobs.returncode, 2, good)


# --- memory ----------------------------------------------------------------------------------------
MEMORY = r'''
import gc, json, os, sys
from orchestrator.packaging import build
from orchestrator.engine.fmu import extracted
name, cycles, warm = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
build.ensure_built(log=lambda m: None)
fmu = extracted(str(build.fmu_path([s for s in build.SPECS if s.identifier == name][0])))

def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

def cycle(n):
    for _ in range(n):
        s = fmu.instance(name)
        s.initialize({})
        s.free()

cycle(warm)   # first-time costs (caches, arenas)
gc.collect()
r0, p0, m0, b0 = rss(), len(sys.path), len(sys.modules), sys.getallocatedblocks()
samples = [r0]
for k in range(10):   # resident memory after each tenth of the cycles
    cycle(cycles * (k + 1) // 10 - cycles * k // 10)
    gc.collect()
    samples.append(rss())
print(json.dumps({"rss": samples[-1] - r0, "path": len(sys.path) - p0, "modules": len(sys.modules) - m0,
                  "blocks": sys.getallocatedblocks() - b0, "cycles": cycles,
                  "steps": [b - a for a, b in zip(samples, samples[1:])]}))
'''

WARM_UP = 500
'''Cycles before the measured ones (first-time costs: caches, arenas).'''


def steady_growth(g: dict) -> float:
    '''Resident memory gained per cycle at the steady rate: the median of the gains within each
    tenth of the measured cycles, over the cycles of a tenth. A leak grows in every tenth; a
    process also takes a few steps of about 0.5 MB in its first 10,000 cycles and is flat after
    them, while its count of Python blocks does not move (the robot FMU, measured to 27,500
    cycles: +532 KB by cycle 2,500, +464 KB near 10,000, nothing after): CPython's table of
    interned strings is rebuilt larger (tracemalloc: one block, allocated in sys.intern). A step
    falls in one tenth, and moves the median only when it falls in five.'''
    tenth = len(g["steps"])
    return statistics.median(g["steps"]) * tenth / g["cycles"]


def memory_growth(name: str, cycles: int, warm: int = WARM_UP) -> dict:
    res = subprocess.run([sys.executable, "-c", MEMORY, name, str(cycles), str(warm)], cwd=str(ROOT), env=env(),
                         capture_output=True, text=True, timeout=3600)
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-2000:])
    return json.loads(res.stdout.strip().splitlines()[-1])


MEMORY_BOUND = 64
'''Bytes of resident memory per instantiate-and-free cycle at the steady rate (steady_growth)
above which the case fails. pythonfmu's own fmi2Instantiate leaks about 1.2 KB a cycle (the status shim now
parks freed instances and serves the next instantiation from them); the build before the entry
module leaked about 25 KB per terrain instance.'''

BLOCKS_NOISE, BLOCKS_BOUND = 500, 0.02
'''Python object blocks (sys.getallocatedblocks) gained over the measured cycles above which the
case fails: BLOCKS_NOISE (the count moves by up to about 300 between two moments of a process
that holds nothing more) plus BLOCKS_BOUND per cycle. pythonfmu's leak was 14 blocks a cycle
(7,000 over the test's 500 cycles).'''


def memory_case(cycles: int):
    def memory(work: Path) -> Row:
        '''Instantiate-and-free cycles of each FMU in one process: resident memory, Python blocks, sys.path.'''
        grown = {n: memory_growth(n, cycles) for n in ("terrain", "robot", "controller")}
        per = {n: steady_growth(g) for n, g in grown.items()}
        good = all(g["path"] == 0 and g["modules"] == 0 and g["blocks"] <= BLOCKS_NOISE + BLOCKS_BOUND * cycles
                   for g in grown.values()) and max(per.values()) < MEMORY_BOUND
        return ok_row("%d instances of each FMU created and freed in one process (after %d)" % (cycles, WARM_UP),
                      "sys.path +%s; Python blocks %s; RSS %s" % (
                          "/".join(str(g["path"]) for g in grown.values()),
                          "/".join("%+d" % g["blocks"] for g in grown.values()),
                          ", ".join("%s %+.0f KB, steady %.1f B/instance" % (n, g["rss"] / 1024, per[n])
                                    for n, g in grown.items())), [], "(none)", 0, 0, good, json.dumps(grown))
    memory.__name__ = "memory"
    return memory


# --- the table ---------------------------------------------------------------------------------------
def run_case(fn, work_root: Path) -> Row:
    work = work_root / fn.__name__
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    t0 = time.perf_counter()
    try:
        row = fn(work)
    except Exception as exc:   # a case that could not run is a row too
        row = Row(fn.__name__, "could not run", "?", "%s: %s" % (type(exc).__name__, exc), None, False)
    row.detail = (row.detail + " " if row.detail else "") + "(%.0f s)" % (time.perf_counter() - t0)
    return row


def table(rows, markdown=False) -> str:
    head = ("case", "outcome", "lost", "message", "exit", "as promised")
    cells = [[r.case, r.outcome, r.lost, r.message.replace("|", "/"), "" if r.code is None else str(r.code),
              "yes" if r.ok else "NO"] for r in rows]
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(c) + " |" for c in cells]
        return "\n".join(lines)
    return "\n".join("  ".join(c) for c in [list(head)] + cells)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", default=None, help="comma-separated case function names")
    parser.add_argument("--cycles", type=int, default=10000, help="instantiate-and-free cycles per FMU")
    parser.add_argument("--markdown", action="store_true")
    parser.add_argument("--work", default=None, help="folder for the cases' files (default: a temporary one)")
    args = parser.parse_args(argv)
    cases = CASES + [memory_case(args.cycles)]
    if args.only:
        want = set(args.only.split(","))
        cases = [c for c in cases if c.__name__ in want]
    work = Path(args.work or tempfile.mkdtemp(prefix="hopper_faults_"))
    rows = []
    for fn in cases:
        row = run_case(fn, work)
        rows.append(row)
        print("%-22s %s  %s" % (fn.__name__, "ok" if row.ok else "NOT AS PROMISED", row.detail), file=sys.stderr)
    print(table(rows, args.markdown))
    if not args.work:
        shutil.rmtree(work, ignore_errors=True)
    return 0 if all(r.ok for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
