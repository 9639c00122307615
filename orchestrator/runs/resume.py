"""`hopper resume DIR`: continue every unfinished checkpointed run of a results folder to its
end and write what an uninterrupted run writes (runs.checkpoint holds the format)."""
from __future__ import annotations

import glob
import os
import sys

from ..packaging import build
from . import checkpoint, folder
from .execute import run_tasks
from .results import RunResult, write_results
from .spec import run_spec_from_data


def finished_result(data: dict):
    """The RunResult of a finished checkpoint (what the run recorded to its end)."""
    recorder, hops = checkpoint.saved_observers(data)
    return RunResult(data["run"], checkpoint.outcome_of(data["finished"]), recorder.header, recorder.array(), hops.rows)


class NothingToResume(checkpoint.CheckpointError):
    """Every run checkpointed in the folder has finished and its results are there."""


def resume_dir(out_dir: str, jobs: int | None = None, progress=True) -> list:
    """Continue every unfinished run checkpointed in out_dir to its end; write the results of
    every run of the scenario (as run_scenario does) and return them in the scenario's order.
    The folder is locked meanwhile (runs.folder); temporary files of checkpoint writes cut short
    are removed. When every run has finished and the folder holds its results, nothing is
    rewritten: NothingToResume says so (a folder holding the checkpoints alone gets the results
    written from them)."""
    if not os.path.isdir(checkpoint.folder(out_dir)):
        raise checkpoint.CheckpointError("%s: no checkpoint to resume (hopper run --checkpoint-every N writes them)"
                                         % checkpoint.folder(out_dir))
    with folder.claim(out_dir, "run", check_identity=False):
        return _resume_dir(out_dir, jobs, progress)


def _resume_dir(out_dir, jobs, progress):
    for path in checkpoint.stale_temporaries(out_dir):
        os.remove(path)
    paths = sorted(glob.glob(os.path.join(checkpoint.folder(out_dir), "*.json")))
    if not paths:
        raise checkpoint.CheckpointError("%s: no checkpoint to resume (hopper run --checkpoint-every N writes them)"
                              % checkpoint.folder(out_dir))
    loaded = {}
    for path in paths:
        data = checkpoint.load(path)
        if os.path.basename(path) != "%s.json" % data["run"]:
            raise checkpoint.CheckpointError("checkpoint %s: holds run %r (expected in %s.json)"
                                             % (path, data["run"], data["run"]))
        loaded[data["run"]] = (path, data)
    first = next(iter(loaded.values()))[1]
    for path, data in loaded.values():
        if (data["scenario"], data["runs"]) != (first["scenario"], first["runs"]):
            raise checkpoint.CheckpointError("checkpoint %s: belongs to scenario %r with runs %s, not %r with %s" % (
                path, data["scenario"], data["runs"], first["scenario"], first["runs"]))
    missing = [r for r in first["runs"] if r not in loaded]
    if missing:
        raise checkpoint.CheckpointError("%s: no checkpoint of run %s of scenario %r"
                                         % (checkpoint.folder(out_dir), ", ".join(missing), first["scenario"]))
    todo = [(run_spec_from_data(data["spec"]), out_dir, "cosim", progress, checkpoint.Plan(path, resume=path))
            for path, data in loaded.values() if data["finished"] is None]
    if any(spec.engine != "cosim" for spec, *_ in todo):
        raise checkpoint.CheckpointError("only co-simulation runs resume")
    if not todo and all(os.path.exists(os.path.join(out_dir, name)) for run in first["runs"]
                        for name in ("%s.csv" % run, "%s.outcome.txt" % run)) \
            and os.path.exists(os.path.join(out_dir, "hops.csv")):
        raise NothingToResume("%s: nothing to resume: every run has finished (%s); its results are in %s" % (
            out_dir, ", ".join("%s: %s" % (r, loaded[r][1]["finished"]["reason"]) for r in first["runs"]), out_dir))
    if todo:
        build.ensure_built(log=lambda msg: print(msg, file=sys.stderr))
    done = {res.name: res for res in run_tasks(todo, jobs)}
    results = []
    for name in first["runs"]:
        if name in done:
            results.append(done[name])
            continue
        results.append(finished_result(loaded[name][1]))   # checked by load
    write_results(results, out_dir)
    return results
