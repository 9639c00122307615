"""Safe unpacking of the ZIP archives the project opens (FMUs, SSPs): they are data from
anywhere, so every member is checked before anything is written or read.

Refused, with an ArchiveError naming the archive and the member: absolute paths, drive
letters, backslashes, '..' components, symlinks and other non-regular members, more than
`max_members` members, a declared uncompressed total above `max_bytes`, and a member whose
compression ratio exceeds `max_ratio` (a zip bomb). Extraction then writes each member with a
byte counter, so an archive that lies about its sizes is stopped too.
"""
from __future__ import annotations

import os
import stat
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath


class ArchiveError(ValueError):
    """An archive that cannot be unpacked safely; the message names the archive and the member."""


@dataclass(frozen=True)
class Limits:
    """max_members: members; max_bytes: total uncompressed size, bytes; max_ratio: uncompressed /
    compressed size of any member above 1 MB (a deflated run of zeros reaches ~1000)."""

    max_members: int = 10_000
    max_bytes: int = 1 << 30
    max_ratio: float = 200.0


DEFAULT = Limits()
_RATIO_FLOOR = 1 << 20   # small members may compress as they like


def check(path, limits: Limits = DEFAULT) -> list[zipfile.ZipInfo]:
    """The members of the ZIP archive at `path` after checking every one of them."""
    with _open(path) as zf:
        return check_members(zf, str(path), limits)


def _open(path) -> zipfile.ZipFile:
    """The ZIP archive at `path`, or ArchiveError when it is not one or cannot be read."""
    try:
        return zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ArchiveError("archive %s: not a readable ZIP file: %s" % (path, exc)) from None


def check_members(zf: zipfile.ZipFile, name: str, limits: Limits = DEFAULT) -> list[zipfile.ZipInfo]:
    members = zf.infolist()
    if len(members) > limits.max_members:
        raise ArchiveError("archive %s: %d members, at most %d allowed" % (name, len(members), limits.max_members))
    total = 0
    for info in members:
        _check_name(name, info.filename)
        kind_bits = stat.S_IFMT(info.external_attr >> 16)   # 0 when the writer left the type out
        if info.create_system == 3 and kind_bits not in (0, stat.S_IFREG, stat.S_IFDIR):
            kind = "a symlink" if kind_bits == stat.S_IFLNK else "not a regular file"
            raise ArchiveError("archive %s: member %r is %s" % (name, info.filename, kind))
        if info.file_size > _RATIO_FLOOR and info.file_size > limits.max_ratio * max(info.compress_size, 1):
            raise ArchiveError("archive %s: member %r expands %d bytes to %d (ratio above %g): a zip bomb"
                               % (name, info.filename, info.compress_size, info.file_size, limits.max_ratio))
        total += info.file_size
        if total > limits.max_bytes:
            raise ArchiveError("archive %s: member %r brings the unpacked size to %d bytes, above %d"
                               % (name, info.filename, total, limits.max_bytes))
    return members


def _check_name(archive: str, member: str) -> None:
    if not member or "\\" in member or "\x00" in member or member.startswith("/") or ":" in member:
        raise ArchiveError("archive %s: member %r has an absolute, drive or backslash path" % (archive, member))
    if any(part == ".." for part in PurePosixPath(member).parts):
        raise ArchiveError("archive %s: member %r leaves the target folder ('..')" % (archive, member))


def extract(path, target, limits: Limits = DEFAULT, keep=None) -> str:
    """Unpack the checked archive at `path` into the folder `target`; returns target. With
    `keep` (a predicate on member names), only the members it keeps; every member is checked
    before any is written, and a file that is no ZIP archive is refused as `check` refuses it.

    Into an empty folder (an FMU's fresh temporary one) a checked member's path is the
    folder's joined with its name: every folder on the way is one this extraction made, so no
    symlink can be on it. Into a folder with content, each member's path is resolved and must
    stay inside (a symlink there may point anywhere); that costs a stat per component, and
    was a quarter of extracting the three FMUs."""
    target = Path(target)
    target.mkdir(parents=True, exist_ok=True)
    root = target.resolve()
    with os.scandir(root) as entries:
        fresh = next(entries, None) is None
    made = {str(root)}
    written = 0
    with _open(path) as zf:
        for info in check_members(zf, str(path), limits):
            if keep is not None and not keep(info.filename):
                continue
            if fresh:
                dest = os.path.join(root, *PurePosixPath(info.filename).parts)
            else:
                resolved = (root / info.filename).resolve()
                if resolved != root and root not in resolved.parents:
                    raise ArchiveError("archive %s: member %r leaves the target folder" % (path, info.filename))
                dest = str(resolved)
            folder = dest if info.is_dir() else os.path.dirname(dest)
            if folder not in made:
                os.makedirs(folder, exist_ok=True)
                made.add(folder)
            if info.is_dir():
                continue
            with zf.open(info) as src, open(dest, "wb") as out:
                while True:
                    chunk = src.read(1 << 16)
                    if not chunk:
                        break
                    written += len(chunk)
                    if written > limits.max_bytes:
                        raise ArchiveError("archive %s: member %r unpacks to more than %d bytes in total"
                                           % (path, info.filename, limits.max_bytes))
                    out.write(chunk)
    return str(target)


def read_member(path, member: str, limits: Limits = DEFAULT, max_bytes: int = 100 << 20) -> bytes:
    """The bytes of one member of the checked archive at `path`, at most max_bytes of them."""
    with zipfile.ZipFile(path) as zf:
        check_members(zf, str(path), limits)
        info = zf.getinfo(member)
        if info.file_size > max_bytes:
            raise ArchiveError("archive %s: member %r is %d bytes, above %d" % (path, member, info.file_size,
                                                                                max_bytes))
        with zf.open(info) as src:
            data = src.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise ArchiveError("archive %s: member %r unpacks to more than %d bytes" % (path, member, max_bytes))
    return data
