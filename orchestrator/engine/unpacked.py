"""FMUs unpacked once and kept between processes: one folder per archive content (its
SHA-256) and platform, under paths.unpacked_dir(). Every `hopper run` after the first, and
each of its pool workers, then reads the FMUs' files instead of writing them again (unpacking
the three FMUs took 48 ms per process, and the folders left by killed workers cost the next
process another 30 ms to sweep).

- An entry appears whole or not at all: it is unpacked into a `.part-*` folder beside it
  (every member checked, archive.extract) and renamed. When two processes unpack the same FMU
  at once, the first rename wins and the other copy is removed.
- Each use checks that every file listed when the entry was unpacked is there with its size
  (a cache cleaner that removed old files, a half-deleted entry); a damaged entry is unpacked
  again.
- The folder holds code this process loads, so it must be this user's and writable by no one
  else. Otherwise, or when it cannot be written (read-only, full disk), `folder` returns None
  and the caller unpacks into a temporary folder, as it does without the cache.
- Beyond the KEEP entries used last, entries are removed, but never one used within IN_USE
  seconds (a process may be running from it).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time

from .. import files, paths
from ..packaging import archive

KEEP = 24
"""Entries kept (the most recently used); about 1 MB each for our FMUs."""
IN_USE = 24 * 3600.0
"""Seconds after its last use during which an entry is never removed."""
LEFT_BEHIND = 3600.0
"""Seconds after which a `.part-*` or `.trash-*` folder counts as left by a killed process."""
MEMBERS = ".members.json"
"""An entry's list of its files and their sizes, written before it is renamed into place."""
VALIDATED = ".model-description-validated"
"""Present once the entry's modelDescription.xml has been read and validated against the schema."""


def folder(path, keep=None, tag: str = "") -> str | None:
    """The kept folder holding the FMU archive at `path` unpacked (only the members `keep`
    keeps, a predicate on member names; `tag` names what it depends on, e.g. the platform),
    unpacked now if no intact one is kept; None when there is no usable cache folder or it
    cannot be written. An unsafe archive raises archive.ArchiveError, as unpacking it would."""
    root = _root()
    if root is None:
        return None
    try:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        digest = h.hexdigest()
    except OSError:
        return None   # the caller's own unpacking says why the file cannot be read
    stem = os.path.splitext(os.path.basename(str(path)))[0].lstrip(".") or "fmu"   # dot names are the cache's own
    entry = os.path.join(root, "%s-%s%s" % (stem, digest[:32], "-" + tag if tag else ""))
    try:
        if intact(entry):
            os.utime(entry)   # its last use, for the pruning
            return entry
        _unpack(path, root, entry, keep)   # an unsafe archive, or no ZIP file: ArchiveError
        prune(root, spare=entry)
    except OSError:
        return None
    return entry


def intact(entry: str) -> bool:
    """Every file the entry's MEMBERS lists is there, with its size."""
    try:
        with open(os.path.join(entry, MEMBERS)) as f:
            listed = json.load(f)
        return all(os.stat(os.path.join(entry, name)).st_size == size for name, size in listed.items())
    except (OSError, ValueError, AttributeError, TypeError):
        return False


def model_description(entry: str):
    """fmpy's model description of an entry: validated against the schema the first time (a
    marker then records it), read without validating after that (its bytes are the ones
    validated: the entry is named by its content), which takes two thirds of the time."""
    from fmpy import read_model_description

    marker = os.path.join(entry, VALIDATED)
    checked = os.path.isfile(marker)
    md = read_model_description(entry, validate=not checked)
    if not checked:
        try:
            files.write_text(marker, "")
        except OSError:
            pass
    return md


def prune(root: str, spare: str | None = None, now: float | None = None) -> list[str]:
    """Remove the entries beyond the KEEP used last that were not used within IN_USE seconds
    (never `spare`), and the `.part-*`/`.trash-*` folders older than LEFT_BEHIND. Returns
    what it removed."""
    now = time.time() if now is None else now
    entries, removed = [], []
    for name in os.listdir(root):
        where = os.path.join(root, name)
        try:
            used = os.stat(where).st_mtime
        except OSError:
            continue
        if name.startswith((".part-", ".trash-")):
            if now - used > LEFT_BEHIND:
                shutil.rmtree(where, ignore_errors=True)
                removed.append(where)
        elif not name.startswith("."):
            entries.append((used, where))
    for used, where in sorted(entries, reverse=True)[KEEP:]:
        if now - used > IN_USE and where != spare:
            shutil.rmtree(where, ignore_errors=True)
            removed.append(where)
    return removed


def _root() -> str | None:
    """The cache folder, made if needed (this user's only); None if unset, unusable or shared."""
    chosen = paths.unpacked_dir()
    if chosen is None:
        return None
    try:
        os.makedirs(chosen, mode=0o700, exist_ok=True)
        st = os.stat(chosen)
    except OSError:
        return None
    if hasattr(os, "getuid") and (st.st_uid != os.getuid() or st.st_mode & 0o022):
        return None   # another user could put code here that this process would load
    return str(chosen)


def _unpack(path, root: str, entry: str, keep) -> None:
    part = tempfile.mkdtemp(prefix=".part-", dir=root)
    try:
        archive.extract(path, part, keep=keep)
        sizes = {}
        for top, _, names in os.walk(part):
            for name in names:
                full = os.path.join(top, name)
                sizes[os.path.relpath(full, part).replace(os.sep, "/")] = os.path.getsize(full)
        with open(os.path.join(part, MEMBERS), "w") as f:
            json.dump(sizes, f)
        _install(part, entry, root)
    finally:
        if os.path.isdir(part):
            shutil.rmtree(part, ignore_errors=True)


def _install(part: str, entry: str, root: str) -> None:
    """Rename the unpacked `part` to `entry`; if another process put an intact entry there
    first, keep that one; a damaged one is moved aside (and removed) for this one."""
    try:
        os.rename(part, entry)
        return
    except OSError:
        if not os.path.isdir(entry):
            raise
    if intact(entry):
        return
    trash = tempfile.mkdtemp(prefix=".trash-", dir=root)
    try:
        os.rename(entry, os.path.join(trash, "damaged"))
        os.rename(part, entry)
    finally:
        shutil.rmtree(trash, ignore_errors=True)
