"""Ctrl-C end to end: `hopper run` in a subprocess gets SIGINT (to its process group, as a
terminal sends it) after it has started stepping; it exits with 130 and keeps what it had
written: each run's CSV with the samples recorded so far and DIR/<run>.outcome.txt with the
reason, also for runs that had finished in parallel worker processes."""
import csv
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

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


def start(args):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "orchestrator.app.cli", "run"] + args, cwd=str(ROOT), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def wait_for(proc, marker: bytes, timeout=240.0) -> bytes:
    """stderr until `marker` appears (the progress report of a run that is stepping)."""
    seen, end = b"", time.monotonic() + timeout
    while marker not in seen:
        assert proc.poll() is None, "exited early: %r" % (seen + proc.stderr.read())
        assert time.monotonic() < end, "no %r within %g s: %r" % (marker, timeout, seen)
        ready, _, _ = select.select([proc.stderr], [], [], 1.0)
        if ready:
            seen += os.read(proc.stderr.fileno(), 4096)
    return seen


def ctrl_c(proc, timeout=120.0):
    os.killpg(proc.pid, signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    return proc.returncode, out.decode(), err.decode()


def times(path):
    with open(path, newline="") as f:
        return [float(r["time"]) for r in csv.DictReader(f)]


def test_ctrl_c_keeps_the_partial_run_and_exits_130(tmp_path):
    scenario = tmp_path / "long.toml"
    scenario.write_text(LONG.format(name="long"))
    out = tmp_path / "out"
    proc = start([str(scenario), "--out", str(out)])
    wait_for(proc, b"hop")
    code, stdout, stderr = ctrl_c(proc)
    assert code == 130, stdout + stderr
    assert "Traceback" not in stderr
    outcome = (out / "long.outcome.txt").read_text()
    assert outcome.startswith("interrupted:") and "interrupted by the user" in outcome
    t = times(out / "long.csv")
    assert len(t) > 10 and 0.0 < t[-1] < 30.0          # stepping had started and was stopped
    assert t == sorted(t)
    assert (out / "hops.csv").exists()
    assert "interrupted" in stdout                       # the summary says so


def test_ctrl_c_during_parallel_runs_keeps_the_finished_runs(tmp_path):
    scenario = tmp_path / "two.toml"
    scenario.write_text(LONG.format(name="two") + """
[[runs]]
name = "quick"
run = { t_end = 0.05 }
[[runs]]
name = "slow"
""")
    out = tmp_path / "out"
    proc = start([str(scenario), "--out", str(out), "--jobs", "2"])
    wait_for(proc, b"slow ")                             # the progress line of the long run
    code, stdout, stderr = ctrl_c(proc)
    assert code == 130, stdout + stderr
    assert (out / "quick.outcome.txt").read_text().startswith("finished (t_end)")
    assert abs(times(out / "quick.csv")[-1] - 0.05) < 1e-9
    assert (out / "slow.outcome.txt").read_text().startswith("interrupted:")
    t = times(out / "slow.csv")
    assert len(t) > 10 and 0.0 < t[-1] < 30.0
