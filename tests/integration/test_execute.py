"""Runs in worker processes write their own files as they end (results.write_run), and the
parent writes only what they could not: hops.csv, and any run whose files are not there."""
import os
import time

import numpy as np
import pytest

from orchestrator import files
from orchestrator.engine.master import Outcome
from orchestrator.runs import execute, results


def _result(name, saw=None):
    res = results.RunResult(name, Outcome("t_end", 1.0, 2), ["time", "x"], np.array([[0.0, 1.5], [1.0, 2.5]]), [])
    res.saw = saw
    return res


def _run(task):
    """A worker's run: "slow" waits (up to 20 s) for quick.csv, written by the other worker."""
    spec_name, out_dir = task[0], task[1]
    if spec_name == "quick":
        return _result("quick")
    for _ in range(400):
        if os.path.exists(os.path.join(out_dir, "quick.csv")):
            return _result("slow", saw=True)
        time.sleep(0.05)
    return _result("slow", saw=False)


def test_each_worker_writes_its_run_as_it_ends_and_the_parent_does_not_again(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    monkeypatch.setattr(execute, "_execute", _run)
    got = execute.run_tasks([("quick", str(out)), ("slow", str(out))], jobs=2)
    assert [r.name for r in got] == ["quick", "slow"]
    assert got[1].saw   # quick.csv was there while slow still ran
    assert all(r.written_to == str(out) for r in got)
    assert (out / "quick.csv").read_bytes() == b"time,x\r\n0,1.5\r\n1,2.5\r\n"
    assert (out / "slow.outcome.txt").read_text().startswith("finished (t_end)")
    again = []
    monkeypatch.setattr(results, "write_run", lambda res, d: again.append(res.name))
    results.write_results(got + [results.failed("late", "interrupted", "interrupted by the user")], str(out))
    assert again == ["late"]   # only the run no worker wrote
    assert (out / "hops.csv").exists()


def test_a_run_its_worker_could_not_write_is_written_by_the_parent_which_says_why(tmp_path, monkeypatch):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("")
    out = str(blocker / "out")   # below a file: no worker can write there
    monkeypatch.setattr(execute, "_execute", lambda task: _result(task[0]))
    got = execute.run_tasks([("a", out), ("b", out)], jobs=2)
    assert [(r.outcome.reason, r.written_to) for r in got] == [("t_end", ""), ("t_end", "")]   # kept, unwritten
    with pytest.raises(files.FileProblem, match="a.csv"):
        results.write_results(got, out)
