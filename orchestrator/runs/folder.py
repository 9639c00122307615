"""A results folder has one writer and holds one study.

`claim(out_dir, kind, name, runs)` is what `hopper run`, `hopper resume` and `hopper sweep` do
before they write into a folder:
- the lock (orchestrator.files.FolderLock, `DIR/.hopper.lock`): a second process writing into a
  folder in use is refused; a lock left by a dead process is taken over;
- the folder's identity (`DIR/.hopper-folder.json`: kind "run" or "sweep", the scenario or sweep
  name, the run names): a folder holding another scenario's or sweep's results is refused, so
  two studies never mix in one folder, unless `overwrite` is asked for; then the other's
  result files go first. Folders written before the identity file existed are recognized by
  their `sweep.json` (a sweep) or their `<run>.outcome.txt` files (a scenario's runs).
"""
from __future__ import annotations

import contextlib
import errno
import glob
import json
import os
import shutil

from .. import files

IDENTITY = ".hopper-folder.json"


class FolderHoldsOther(files.FileProblem):
    """The folder holds another study's results."""


def identity_of(out_dir: str) -> dict | None:
    """What the folder holds: {kind, name, runs}, or None for an empty or unknown folder."""
    path = os.path.join(out_dir, IDENTITY)
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
        if isinstance(data, dict) and data.get("kind") in ("run", "sweep"):
            return data
    except (OSError, ValueError):
        pass
    try:   # a folder from before the identity file
        with open(os.path.join(out_dir, "sweep.json"), encoding="utf-8") as f:
            sweep = json.load(f)
        return {"kind": "sweep", "name": sweep.get("name"), "runs": sweep.get("runs", [])}
    except (OSError, ValueError, AttributeError):
        pass
    runs = sorted(os.path.basename(p)[:-len(".outcome.txt")] for p in glob.glob(os.path.join(out_dir, "*.outcome.txt")))
    return {"kind": "run", "name": None, "runs": runs} if runs else None


def _same(held: dict, want: dict) -> bool:
    if held["kind"] != want["kind"]:
        return False
    if held.get("name") is None:   # an old run folder: known by its run names only
        return set(held["runs"]) <= set(want["runs"])
    return held["name"] == want["name"]


def _describe(held: dict) -> str:
    what = "scenario" if held["kind"] == "run" else "sweep"
    name = " %r" % held["name"] if held.get("name") else ""
    runs = held.get("runs") or []
    shown = ", ".join(runs[:4]) + (", ..." if len(runs) > 4 else "")
    return "holds the results of %s%s (%d run%s: %s)" % (what, name, len(runs), "" if len(runs) == 1 else "s", shown)


def _remove_results(out_dir: str, held: dict, keep_runs) -> None:
    """The result files of the study the folder held (before `overwrite` replaces it)."""
    if held["kind"] == "run":
        for run in held.get("runs") or []:
            if run in keep_runs:
                continue
            for name in ("%s.csv" % run, "%s.outcome.txt" % run, "%s.profile.toml" % run):
                with contextlib.suppress(FileNotFoundError):
                    os.remove(os.path.join(out_dir, name))
    else:
        for name in ("runs.parquet", "sweep.json", "sweep.png"):
            with contextlib.suppress(FileNotFoundError):
                os.remove(os.path.join(out_dir, name))
        shutil.rmtree(os.path.join(out_dir, "runs"), ignore_errors=True)


@contextlib.contextmanager
def claim(out_dir: str, kind: str, name: str | None = None, runs=(), overwrite: bool = False,
          check_identity: bool = True):
    """Lock out_dir for this process (creating it), check it holds this study (or nothing),
    record that it does; release the lock at the end. Raises files.FileProblem (FolderInUse,
    FolderHoldsOther, or the folder cannot be made)."""
    files.make_folder(out_dir)
    lock = files.FolderLock(out_dir, "%s %s" % (kind, name or ""))
    lock.acquire()
    try:
        want = {"kind": kind, "name": name, "runs": list(runs)}
        if check_identity:
            held = identity_of(out_dir)
            if held is not None and not _same(held, want):
                if not overwrite:
                    raise FolderHoldsOther(out_dir, "use", "%s; choose another --out, or pass --overwrite to "
                                           "replace them" % _describe(held), errno.EEXIST)
                _remove_results(out_dir, held, want["runs"] if held["kind"] == kind else ())
            files.write_json(os.path.join(out_dir, IDENTITY), want, indent=1)
        yield out_dir
    finally:
        lock.release()
