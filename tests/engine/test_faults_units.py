"""The parts that keep faults from losing anything, one at a time, without FMUs: the atomic
writer and its errors, the folder lock and owner records, the results-folder identity, the
checkpoint checksum and finite-value rule, deferred signals, the speed after a resume."""
import errno
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from orchestrator import files
from orchestrator.app.summary import summary_table
from orchestrator.engine import interrupt
from orchestrator.engine.master import Outcome
from orchestrator.runs import checkpoint, folder
from orchestrator.runs.results import RunResult

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


# --- the atomic writer ----------------------------------------------------------------------------
def test_a_write_replaces_the_file_whole_with_ordinary_permissions(tmp_path):
    path = tmp_path / "a.csv"
    path.write_text("old\n")
    files.write_text(path, "new\n")
    assert path.read_text() == "new\n"
    assert oct(path.stat().st_mode & 0o777) == oct(0o666 & ~files._umask())
    assert files.stale_temporaries(str(tmp_path)) == []


def test_an_error_inside_the_block_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "a.csv"
    path.write_text("old\n")
    with pytest.raises(ZeroDivisionError):
        with files.writing(path) as f:
            f.write("half of a new fi")
            _ = 1 / 0
    assert path.read_text() == "old\n"
    assert os.listdir(tmp_path) == ["a.csv"]


class _Full:
    """A file object of a full disk: every write fails with ENOSPC."""

    def __init__(self, real):
        self.real = real

    def write(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def __getattr__(self, name):
        return getattr(self.real, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.real.close()


def test_enospc_is_one_line_naming_the_file_and_the_cause(tmp_path, monkeypatch):
    path = tmp_path / "xmp.csv"
    path.write_text("complete before\n")
    real = os.fdopen
    monkeypatch.setattr(files.os, "fdopen", lambda fd, *a, **k: _Full(real(fd, *a, **k)))
    with pytest.raises(files.FileProblem) as err:
        files.write_text(path, "x" * 1000)
    assert str(err.value) == "cannot write %s: No space left on device" % path
    assert err.value.errno == errno.ENOSPC and isinstance(err.value, OSError)
    monkeypatch.undo()
    assert path.read_text() == "complete before\n"
    assert sorted(os.listdir(tmp_path)) == ["xmp.csv"]


def test_a_folder_where_a_file_is_is_named(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(files.FileProblem, match="cannot use .*f: not a folder"):
        files.make_folder(tmp_path / "f")
    with pytest.raises(files.FileProblem, match="cannot create folder .*f/sub: Not a directory"):
        files.make_folder(tmp_path / "f" / "sub")


def test_json_with_a_non_finite_number_is_refused_not_written(tmp_path):
    with pytest.raises(ValueError):
        files.write_json(tmp_path / "a.json", {"x": float("nan")})
    assert os.listdir(tmp_path) == []


# --- owners and the lock --------------------------------------------------------------------------
def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_process_alive_knows_a_dead_pid_and_a_reused_one():
    me = os.getpid()
    assert files.process_alive(me, files.process_start(me))
    assert not files.process_alive(dead_pid())
    assert not files.process_alive(me, "1"), "same pid, other start time: another process"


LOCK_OTHER = """
import sys
from orchestrator import files
try:
    files.FolderLock(sys.argv[1], "run other").acquire()
except files.FolderInUse as exc:
    print(exc)
    sys.exit(7)
"""


def test_a_second_process_is_refused_while_the_first_holds_the_folder(tmp_path):
    with files.FolderLock(str(tmp_path), "run mine"):
        res = subprocess.run([sys.executable, "-c", LOCK_OTHER, str(tmp_path)], cwd=ROOT, capture_output=True,
                             text=True)
        assert res.returncode == 7, res.stderr
        assert "in use by another hopper (pid %d, run mine" % os.getpid() in res.stdout
        with files.FolderLock(str(tmp_path)):   # re-entrant in the holding process
            pass
        assert (tmp_path / files.LOCK_FILE).exists()
    assert not (tmp_path / files.LOCK_FILE).exists()


def test_a_lock_left_by_a_dead_process_is_taken_over(tmp_path):
    record = files.owner_record({"what": "run killed"})
    record["pid"] = dead_pid()
    (tmp_path / files.LOCK_FILE).write_text(json.dumps(record))
    with files.FolderLock(str(tmp_path)):
        assert files.read_owner(str(tmp_path / files.LOCK_FILE))["pid"] == os.getpid()


def test_orphaned_folders_of_dead_owners_go_and_the_others_stay(tmp_path):
    dead, live, unknown = tmp_path / "hopper_fmu_a", tmp_path / "hopper_fmu_b", tmp_path / "hopper_fmu_c"
    for d in (dead, live, unknown):
        d.mkdir()
    files.claim_owner(str(live))
    record = files.owner_record()
    record["pid"] = dead_pid()
    (dead / files.OWNER_FILE).write_text(json.dumps(record))
    parent = files.owner_record()
    parent["pid"], parent["start"] = os.getppid(), files.process_start(os.getppid())
    (live / files.OWNER_FILE).write_text(json.dumps(parent))
    assert files.remove_orphans(str(tmp_path), "hopper_fmu_") == [str(dead)]
    assert not dead.exists() and live.exists() and unknown.exists()


# --- the results folder ---------------------------------------------------------------------------------
def test_a_folder_holding_another_scenario_is_refused_unless_overwritten(tmp_path):
    out = str(tmp_path / "out")
    with folder.claim(out, "run", "fig7", ["mp", "xmp"]):
        for name in ("mp.csv", "mp.outcome.txt", "xmp.csv", "xmp.outcome.txt", "hops.csv"):
            (tmp_path / "out" / name).write_text("x")
    with folder.claim(out, "run", "fig7", ["mp", "xmp"]):   # the same scenario again: fine
        pass
    with pytest.raises(folder.FolderHoldsOther, match="holds the results of scenario 'fig7' \\(2 runs: mp, xmp\\)"):
        with folder.claim(out, "run", "fig8", ["xmp8"]):
            pass
    with pytest.raises(folder.FolderHoldsOther, match="scenario 'fig7'"):
        with folder.claim(out, "sweep", "stability", ["r1"]):
            pass
    with folder.claim(out, "run", "fig8", ["xmp8"], overwrite=True):
        pass
    left = sorted(os.listdir(out))
    assert "mp.csv" not in left and "xmp.outcome.txt" not in left
    assert folder.identity_of(out) == {"kind": "run", "name": "fig8", "runs": ["xmp8"]}


def test_a_folder_from_before_the_identity_file_is_known_by_its_outcome_files(tmp_path):
    (tmp_path / "mp.outcome.txt").write_text("finished")
    assert folder.identity_of(str(tmp_path)) == {"kind": "run", "name": None, "runs": ["mp"]}
    with folder.claim(str(tmp_path), "run", "fig7", ["mp", "xmp"]):
        pass
    with pytest.raises(folder.FolderHoldsOther):
        with folder.claim(str(tmp_path / "x"), "run", "a", ["a"]):
            (tmp_path / "x" / "zz.outcome.txt").write_text("finished")
            (tmp_path / "x" / folder.IDENTITY).unlink()
        with folder.claim(str(tmp_path / "x"), "run", "b", ["b"]):
            pass


# --- checkpoints ---------------------------------------------------------------------------------------
CK = {"format": "hopper-checkpoint", "version": 2, "master": {"t": 0.25, "values": {"robot": {"x": 0.5}}},
      "fmu_states": {"robot": {"x": 0.5, "_robot": {"t_td": float("nan")}},
                     "terrain": {"k_g": 80000.0, "_profile": [[0.0, float("inf")]]}}}


def test_the_checksum_covers_every_byte_and_is_the_last_field():
    raw = checkpoint.encode(CK)
    data = json.loads(raw)
    checkpoint.verify(raw, data)
    assert raw.endswith(b'"}') and list(data)[-1] == "sha256"
    edited = raw.replace(b'"k_g":80000.0', b'"k_g":80000.5')
    with pytest.raises(checkpoint.pd.DataError, match="checksum mismatch: the file was changed"):
        checkpoint.verify(edited, json.loads(edited))
    flipped = raw.replace(b'"x":0.5}', b'"x":0.4}', 1)
    with pytest.raises(checkpoint.pd.DataError, match="checksum mismatch"):
        checkpoint.verify(flipped, json.loads(flipped))
    bare = json.dumps(CK).encode()
    with pytest.raises(checkpoint.pd.DataError, match="no checksum"):
        checkpoint.verify(bare, json.loads(bare))


def test_checkpoint_load_refuses_edits_and_non_finite_values_naming_them(tmp_path):
    path = tmp_path / "x.json"
    path.write_bytes(checkpoint.encode(CK).replace(b"80000.0", b"80001.0"))
    with pytest.raises(checkpoint.CheckpointError, match="x.json: checksum mismatch"):
        checkpoint.load(str(path))
    for where, key in ((("master", "values", "robot"), "x"), (("fmu_states", "terrain"), "k_g")):
        data = json.loads(json.dumps(CK))
        node = data
        for k in where:
            node = node[k]
        node[key] = float("nan")
        path.write_bytes(checkpoint.encode(data))   # a valid checksum: the value itself is refused
        with pytest.raises(checkpoint.CheckpointError, match=r"%s\.%s = nan: not a finite number" % (
                ".".join(where), key)):
            checkpoint.load(str(path))


def test_sentinels_in_private_state_are_not_non_finite_values():
    assert checkpoint.non_finite_value(json.loads(json.dumps(CK))) is None


# --- signals -----------------------------------------------------------------------------------------------
def test_sigterm_raises_keyboard_interrupt_naming_it():
    with interrupt.as_interrupt():
        with pytest.raises(KeyboardInterrupt) as err:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)
    assert err.value.args == ("SIGTERM",)


def test_deferred_signals_arrive_after_the_block_or_are_dropped():
    done = []
    with interrupt.as_interrupt():
        with pytest.raises(KeyboardInterrupt):
            with interrupt.deferred():
                os.kill(os.getpid(), signal.SIGHUP)
                time.sleep(0.05)
                done.append("written whole")
        assert done == ["written whole"]
        with interrupt.deferred(then=False):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
    assert signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None) or callable(signal.getsignal(signal.SIGTERM))


# --- the speed after a resume --------------------------------------------------------------------------
def test_speed_counts_the_simulated_time_of_this_session_only():
    res = RunResult("xmp", Outcome("t_end", 10.0, 100, wall=2.0, t_start=8.0), ["time"], np.zeros((0, 1)), [])
    line = summary_table([res]).splitlines()[1]
    assert line.split()[-2] == "1.00", line   # (10 - 8) s in 2 s, not 10 s in 2 s


def test_an_owner_record_being_written_does_not_make_its_folder_an_orphan(tmp_path):
    """A sweep that reads a record half-written (empty) must not take the live folder for a
    dead one's: CI lost a run's extracted FMU that way (two workers starting together)."""
    young, old = tmp_path / "hopper_fmu_young", tmp_path / "hopper_fmu_old"
    for d in (young, old):
        d.mkdir()
        (d / files.OWNER_FILE).write_text("")
    past = time.time() - 2 * files.UNREADABLE_GRACE
    os.utime(old / files.OWNER_FILE, (past, past))
    assert files.remove_orphans(str(tmp_path), "hopper_fmu_") == [str(old)]
    assert young.exists()
    files.claim_owner(str(young))   # written beside and renamed: no temporary left
    assert os.listdir(young) == [files.OWNER_FILE]
    assert files.read_owner(str(young / files.OWNER_FILE))["pid"] == os.getpid()


def test_a_sweep_while_the_owner_record_is_being_written_leaves_the_folder(tmp_path, monkeypatch):
    """The owner's writer is held while its record is written but not yet in place, and
    another sweep runs (the writer before this fix wrote the record in place: held, it was
    half-written where the sweep reads it)."""
    folder_ = tmp_path / "hopper_fmu_setting_up"
    folder_.mkdir()
    half_written, go_on = threading.Event(), threading.Event()
    real_replace = os.replace

    def slow_replace(src, dst):
        half_written.set()
        go_on.wait(10)
        real_replace(src, dst)

    monkeypatch.setattr(files.os, "replace", slow_replace)
    writer = threading.Thread(target=files.claim_owner, args=(str(folder_),))
    writer.start()
    try:
        assert half_written.wait(10)
        assert files.remove_orphans(str(tmp_path), "hopper_fmu_") == []
    finally:
        go_on.set()
        writer.join()
    assert folder_.exists() and files.read_owner(str(folder_ / files.OWNER_FILE))["pid"] == os.getpid()
