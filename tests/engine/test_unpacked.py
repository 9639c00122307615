"""The kept copies of unpacked FMUs (orchestrator.engine.unpacked), on small archives made
here: unpacked once per archive content, whole or not at all, checked at every use, never
shared with another user, pruned without touching one in use. With built FMUs (Fmu running
from them): tests/fmus/test_unpacked_fmus.py."""
import os
import time
import zipfile

import pytest

from orchestrator.engine import unpacked
from orchestrator.packaging import archive
from orchestrator.packaging.archive import ArchiveError


def make_zip(path, members):
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members:
            zf.writestr(name, data)
    return str(path)


MEMBERS = [("modelDescription.xml", b"<x/>"), ("resources/a.py", b"A = 1\n"), ("binaries/other/b.so", b"\0" * 9),
           ("documentation/index.html", b"<p/>")]


def test_an_archive_is_unpacked_once_and_then_read(tmp_path, unpacked_cache, unpack_count):
    path = make_zip(tmp_path / "m.fmu", MEMBERS)
    keep = (lambda name: not name.startswith(("binaries/", "documentation/")))
    first = unpacked.folder(path, keep=keep, tag="linux64")
    assert first is not None and os.path.dirname(first) == str(unpacked_cache)
    assert os.path.basename(first).startswith("m-") and first.endswith("-linux64")
    assert open(os.path.join(first, "resources", "a.py"), "rb").read() == b"A = 1\n"
    assert not os.path.exists(os.path.join(first, "binaries")) and not os.path.exists(os.path.join(first, "documentation"))
    assert unpacked.folder(path, keep=keep, tag="linux64") == first
    assert unpack_count == [path]
    assert sorted(os.listdir(unpacked_cache)) == [os.path.basename(first)]   # no .part- folder left


def test_another_content_or_platform_is_another_entry(tmp_path, unpacked_cache, unpack_count):
    path = make_zip(tmp_path / "m.fmu", MEMBERS)
    a = unpacked.folder(path, tag="linux64")
    b = unpacked.folder(path, tag="win64")
    make_zip(path, MEMBERS + [("resources/c.py", b"C = 3\n")])   # rebuilt: same name, other bytes
    c = unpacked.folder(path, tag="linux64")
    assert len({a, b, c}) == 3 and len(unpack_count) == 3
    assert os.path.isfile(os.path.join(c, "resources", "c.py")) and not os.path.exists(os.path.join(a, "resources", "c.py"))


@pytest.mark.parametrize("damage", ["removed", "truncated", "no list"])
def test_a_damaged_entry_is_unpacked_again(tmp_path, unpacked_cache, unpack_count, damage):
    path = make_zip(tmp_path / "m.fmu", MEMBERS)
    entry = unpacked.folder(path)
    target = os.path.join(entry, "resources", "a.py")
    if damage == "removed":
        os.remove(target)
    elif damage == "truncated":
        open(target, "wb").close()
    else:
        os.remove(os.path.join(entry, unpacked.MEMBERS))
    assert not unpacked.intact(entry)
    assert unpacked.folder(path) == entry
    assert open(target, "rb").read() == b"A = 1\n" and unpacked.intact(entry)
    assert len(unpack_count) == 2
    assert sorted(os.listdir(unpacked_cache)) == [os.path.basename(entry)]   # the damaged copy is gone


def test_a_process_that_lost_the_race_keeps_the_winners_entry(tmp_path, unpacked_cache):
    """Two processes unpack the same FMU at once: the second rename finds the first's entry
    (intact: it is kept, the second copy removed; damaged: replaced)."""
    path = make_zip(tmp_path / "m.fmu", MEMBERS)
    entry = unpacked.folder(path)
    winner = os.stat(os.path.join(entry, "resources", "a.py")).st_ino
    part = str(unpacked_cache / ".part-late")
    archive.extract(path, part)
    open(os.path.join(part, unpacked.MEMBERS), "w").write('{"modelDescription.xml": 4}')
    unpacked._install(part, entry, str(unpacked_cache))
    assert os.path.isdir(part)   # left for _unpack's cleanup: the winner's entry is untouched
    assert os.stat(os.path.join(entry, "resources", "a.py")).st_ino == winner
    os.remove(os.path.join(entry, "resources", "a.py"))   # now damaged: the late copy replaces it
    unpacked._install(part, entry, str(unpacked_cache))
    assert not os.path.exists(part) and unpacked.intact(entry)
    assert [n for n in os.listdir(unpacked_cache) if n.startswith(".trash-")] == []


def test_an_unsafe_or_unreadable_archive_is_refused_as_without_the_cache(tmp_path, unpacked_cache):
    evil = make_zip(tmp_path / "evil.fmu", [("modelDescription.xml", b"<x/>"), ("../../evil.txt", b"owned")])
    with pytest.raises(ArchiveError, match=r"'\.\./\.\./evil\.txt'"):
        unpacked.folder(evil)
    text = tmp_path / "text.fmu"
    text.write_text("not a zip")
    with pytest.raises(ArchiveError, match="not a readable ZIP"):
        unpacked.folder(str(text))
    assert unpacked.folder(str(tmp_path / "missing.fmu")) is None   # the caller's own open says why
    assert [n for n in os.listdir(unpacked_cache)] == [] and not (tmp_path.parent / "evil.txt").exists()


def test_no_cache_when_it_is_off_shared_or_cannot_be_made(tmp_path, monkeypatch):
    path = make_zip(tmp_path / "m.fmu", MEMBERS)
    monkeypatch.setenv("HOPPER_UNPACKED_DIR", "off")
    assert unpacked.folder(path) is None
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    monkeypatch.setenv("HOPPER_UNPACKED_DIR", str(shared))
    assert unpacked.folder(path) is None and os.listdir(shared) == []
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    monkeypatch.setenv("HOPPER_UNPACKED_DIR", str(blocked / "unpacked"))
    assert unpacked.folder(path) is None
    mine = tmp_path / "mine"
    monkeypatch.setenv("HOPPER_UNPACKED_DIR", str(mine))
    assert unpacked.folder(path) is not None
    assert mine.stat().st_mode & 0o077 == 0   # made for this user only


def test_pruning_keeps_the_recent_and_those_in_use(tmp_path, monkeypatch):
    monkeypatch.setattr(unpacked, "KEEP", 2)
    now = time.time()
    ages = {"a": 10.0, "b": 20.0, "c": unpacked.IN_USE - 60, "d": unpacked.IN_USE + 60, "e": unpacked.IN_USE + 120,
            ".part-x": unpacked.LEFT_BEHIND + 1, ".part-y": 1.0, ".trash-z": unpacked.LEFT_BEHIND + 1}
    for name, age in ages.items():
        (tmp_path / name).mkdir()
        os.utime(tmp_path / name, (now - age, now - age))
    removed = unpacked.prune(str(tmp_path), spare=str(tmp_path / "e"), now=now)
    # a, b: the KEEP newest; c: used within IN_USE; e: spared (just made); d: old and beyond KEEP
    assert sorted(os.path.basename(p) for p in removed) == [".part-x", ".trash-z", "d"]
    assert sorted(os.listdir(tmp_path)) == [".part-y", "a", "b", "c", "e"]


def test_a_use_counts_as_recent_for_the_pruning(tmp_path, unpacked_cache):
    path = make_zip(tmp_path / "m.fmu", MEMBERS)
    entry = unpacked.folder(path)
    os.utime(entry, (1e9, 1e9))
    unpacked.folder(path)
    assert time.time() - os.stat(entry).st_mtime < 60


def test_an_archive_named_like_the_caches_own_folders_is_kept_and_pruned_as_any(tmp_path, unpacked_cache):
    entry = unpacked.folder(make_zip(tmp_path / ".part-x.fmu", MEMBERS))
    assert os.path.basename(entry).startswith("part-x-")   # not a leftover .part- folder to the pruning
