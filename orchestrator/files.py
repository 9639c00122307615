"""Files that are whole or absent, problems that say which file and why, and owners of folders
(a leaf module: it imports nothing of the project, so every layer can use it).

- The one atomic writer: `writing(path)` (and write_bytes / write_text / write_json on top)
  writes into a temporary file of its own in the target's folder (`.<name>.<random>.tmp`),
  flushes and fsyncs it, gives it ordinary permissions and renames it over the target. A reader,
  a crash, a signal or a full disk leaves the old file or the new one, never half of one; the
  temporary file is removed when the write fails.
- FileProblem: an OSError (ENOSPC, EACCES, EROFS, ENOTDIR, ...) raised with the file it was
  about and the action, so the command line prints one line, "cannot write PATH: No space left
  on device", and exits with its file-system code.
- Owners: a folder owned by a live process records `pid start-time host` (`claim_owner`); a
  record whose process is gone (or whose pid was reused by another process: the start time
  differs) is stale. The results-folder lock and the FMU extraction folders use it.
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import socket
import tempfile
import time


class FileProblem(OSError):
    """A file or folder that cannot be read, written or used; str() is one line naming it."""

    def __init__(self, path: str, action: str, cause: str, code: int | None = None):
        super().__init__(code if code is not None else errno.EIO, cause, str(path))
        self.path, self.action, self.cause = str(path), action, cause

    def __str__(self) -> str:
        return "cannot %s %s: %s" % (self.action, self.path, self.cause)


def problem(exc: OSError, path=None, action: str = "write") -> FileProblem:
    """The FileProblem of an OSError (itself if it is one already)."""
    if isinstance(exc, FileProblem):
        return exc
    return FileProblem(path or exc.filename or "?", action, exc.strerror or str(exc), exc.errno)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def writing(path, mode: str = "w", **open_kw):
    """A file object writing `path` atomically (mode "w" or "wb"; open_kw as for open()).
    The target changes only when the block ends without an exception."""
    if mode not in ("w", "wb"):
        raise ValueError("mode = %r: must be 'w' or 'wb'" % mode)
    path = os.fspath(path)
    folder = os.path.dirname(path) or "."
    if mode == "w":
        open_kw.setdefault("encoding", "utf-8")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".%s." % os.path.basename(path), suffix=".tmp", dir=folder)
    except OSError as exc:
        raise problem(exc, path) from None
    try:
        with os.fdopen(fd, mode, **open_kw) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())   # as an ordinary file (mkstemp makes it private)
        os.replace(tmp, path)
    except OSError as exc:
        _discard(tmp)
        raise problem(exc, path) from None
    except BaseException:
        _discard(tmp)
        raise


def _discard(tmp: str) -> None:
    try:
        os.unlink(tmp)
    except OSError:
        pass


def write_bytes(path, data: bytes) -> None:
    with writing(path, "wb") as f:
        f.write(data)


def write_text(path, text: str, newline: str | None = None) -> None:
    with writing(path, "w", newline=newline) as f:
        f.write(text)


def write_json(path, data, **dumps_kw) -> None:
    """JSON, written atomically; dumps_kw as for json.dumps (allow_nan=False by default: a
    non-finite number is a bug to report, not a file to write)."""
    dumps_kw.setdefault("allow_nan", False)
    write_text(path, json.dumps(data, **dumps_kw))


def make_folder(path) -> str:
    """os.makedirs(path, exist_ok=True), with a FileProblem naming the path on failure
    (an existing file in the way, no permission, a read-only file system)."""
    path = os.fspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise FileProblem(path, "use", "not a folder (a file of that name exists)", errno.ENOTDIR)
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        raise problem(exc, path, "create folder") from None
    return path


def stale_temporaries(folder: str) -> list[str]:
    """The temporary files `writing` leaves when its process is killed mid-write (SIGKILL, a
    power cut): `.<name>.<random>.tmp` in folder."""
    try:
        names = os.listdir(folder)
    except OSError:
        return []
    return sorted(os.path.join(folder, n) for n in names if n.startswith(".") and n.endswith(".tmp")
                  and os.path.isfile(os.path.join(folder, n)))


# --- owners ---------------------------------------------------------------------------------------
def process_start(pid: int) -> str | None:
    """The start time of process `pid` (clock ticks since boot, from /proc), or None when there
    is no such process or no /proc; with the pid it names one process for good."""
    try:
        with open("/proc/%d/stat" % pid, "rb") as f:
            stat = f.read().decode("ascii", "replace")
    except OSError:
        return None
    return stat.rsplit(")", 1)[-1].split()[19]   # field 22, counted after the command name


def process_alive(pid: int, start: str | None = None) -> bool:
    """Process `pid` exists (and, when `start` is given and /proc is there, started then)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass   # someone else's process: it exists
    if start is not None:
        now = process_start(pid)
        if now is not None and now != start:
            return False   # the pid was reused
    return True


def owner_record(extra: dict | None = None) -> dict:
    """This process as the owner of something: pid, start, host, since."""
    pid = os.getpid()
    record = {"pid": pid, "start": process_start(pid), "host": socket.gethostname(),
              "since": time.strftime("%Y-%m-%d %H:%M:%S")}
    record.update(extra or {})
    return record


def read_owner(path: str) -> dict | None:
    try:
        with open(path, encoding="utf-8") as f:
            record = json.load(f)
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and isinstance(record.get("pid"), int) else None


def owner_alive(record: dict | None) -> bool:
    """The owner recorded is a live process (on another host: assumed alive, it cannot be asked)."""
    if record is None:
        return False
    if record.get("host") not in (None, socket.gethostname()):
        return True
    return process_alive(record["pid"], record.get("start"))


OWNER_FILE = ".owner.json"
"""The owner record of a temporary folder (e.g. an extracted FMU)."""


UNREADABLE_GRACE = 60.0
"""Seconds an unreadable owner record is left alone (its writer may be an older hopper that
wrote it in place, caught half-way) before its folder counts as an orphan."""


def claim_owner(folder: str) -> None:
    """Record this process as the owner of the temporary folder `folder`. The record appears
    whole or not at all (`write_json`: written beside and renamed), so a process sweeping
    orphans never reads it half-written and takes a live folder for a dead one's."""
    write_json(os.path.join(folder, OWNER_FILE), owner_record())


def remove_orphans(parent: str, prefix: str) -> list[str]:
    """Remove the folders parent/<prefix>* whose recorded owner is dead (killed before it could
    clean up); folders without a record (made by an older hopper, or being set up now) stay, and
    so do those whose record cannot be read for UNREADABLE_GRACE seconds after it was written.
    Returns the folders removed."""
    removed = []
    try:
        names = [n for n in os.listdir(parent) if n.startswith(prefix)]
    except OSError:
        return removed
    for name in names:
        folder = os.path.join(parent, name)
        record_path = os.path.join(folder, OWNER_FILE)
        if not os.path.isfile(record_path):
            continue
        record = read_owner(record_path)
        if record is not None and record.get("pid") == os.getpid():
            continue
        if record is None and _age(record_path) < UNREADABLE_GRACE:
            continue
        if record is None or not owner_alive(record):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def _age(path: str) -> float:
    """Seconds since `path` was last written (0 when it cannot be asked)."""
    try:
        return time.time() - os.stat(path).st_mtime
    except OSError:
        return 0.0


# --- the lock of a folder ---------------------------------------------------------------------------
LOCK_FILE = ".hopper.lock"


class FolderInUse(FileProblem):
    """Another live process holds the folder's lock."""


class FolderLock:
    """One writer per folder: `FOLDER/.hopper.lock` holds the owner record of the process
    writing into it; a second process is refused while that one lives; a lock left by a dead
    process (SIGKILL, a crash) is taken over. Re-entrant within one process."""

    _held: dict = {}

    def __init__(self, folder: str, what: str = ""):
        self.folder, self.what = os.fspath(folder), what
        self.path = os.path.join(self.folder, LOCK_FILE)

    def acquire(self) -> FolderLock:
        key = os.path.abspath(self.path)
        if key in FolderLock._held:
            FolderLock._held[key] += 1
            return self
        data = json.dumps(owner_record({"what": self.what}))
        for _attempt in range(3):
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                holder = read_owner(self.path)
                if holder is None and self._young(self.path):
                    time.sleep(0.05)   # being written by its owner this instant
                    continue
                if holder is not None and owner_alive(holder) and holder.get("pid") != os.getpid():
                    raise FolderInUse(self.folder, "use", "in use by another hopper (pid %d%s, since %s)" % (
                        holder["pid"], ", %s" % holder["what"] if holder.get("what") else "",
                        holder.get("since", "?")), errno.EBUSY) from None
                _discard(self.path)   # stale: its owner is dead
                continue
            except OSError as exc:
                raise problem(exc, self.path) from None
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())
            except OSError as exc:
                _discard(self.path)
                raise problem(exc, self.path) from None
            FolderLock._held[key] = 1
            return self
        raise FolderInUse(self.folder, "use", "its lock %s keeps changing" % self.path, errno.EBUSY)

    @staticmethod
    def _young(path) -> bool:
        try:
            return time.time() - os.stat(path).st_mtime < 2.0
        except OSError:
            return False

    def release(self) -> None:
        key = os.path.abspath(self.path)
        if key not in FolderLock._held:
            return
        FolderLock._held[key] -= 1
        if FolderLock._held[key] == 0:
            del FolderLock._held[key]
            holder = read_owner(self.path)
            if holder is not None and holder.get("pid") == os.getpid():
                _discard(self.path)

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
