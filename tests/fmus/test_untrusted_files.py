"""Untrusted files are data, never code: every archive the project unpacks (FMU, SSP) is
checked against path traversal, symlinks and zip bombs first (orchestrator/archive.py), input
files have size limits, and no source file evaluates or unpickles anything.

Each crafted archive is built here by hand; the assertions are that it is refused with a
message naming the member, and that nothing appears outside the target folder.
"""
import ast
import io
import os
import stat
import zipfile
from pathlib import Path

import pytest

from orchestrator.packaging import archive

from orchestrator.packaging import build
from orchestrator.packaging.archive import ArchiveError, Limits
from orchestrator.engine import fmu as fmu_module
from orchestrator.engine.fmu import Fmu
from orchestrator.runs.spec import MAX_FILE_BYTES as SCENARIO_MAX, ScenarioError, load_scenario
from orchestrator.interop.ssp import check_ssp
from terrain_fmu.params import TerrainParams
from terrain_fmu.profile import MAX_FILE_BYTES as PROFILE_MAX, ProfileError, load_profile

ROOT = Path(__file__).resolve().parents[2]


def make_zip(path, members):
    """members: (name, bytes) or a ZipInfo with its bytes."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members:
            zf.writestr(name, data)
    return path


def symlink_info(name, target):
    info = zipfile.ZipInfo(name)
    info.create_system = 3                                   # Unix: external_attr holds st_mode
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    return info, target


@pytest.fixture
def target(tmp_path):
    """A target folder inside a sandbox; `outside` lists what appeared around it."""
    sandbox = tmp_path / "sandbox"
    dest = sandbox / "target"
    sandbox.mkdir()
    return dest


def outside(dest):
    return sorted(p.name for p in dest.parent.iterdir() if p != dest)


@pytest.mark.parametrize("member", ["../evil.txt", "a/../../evil.txt", "/abs/evil.txt", "C:/evil.txt",
                                    "a\\..\\..\\evil.txt", "./../evil.txt"])
def test_path_traversal_members_are_refused_naming_them(tmp_path, target, member):
    path = make_zip(tmp_path / "bad.fmu", [("modelDescription.xml", b"<x/>"), (member, b"owned")])
    with pytest.raises(ArchiveError) as err:
        archive.extract(path, target)
    assert repr(member) in str(err.value) and str(path) in str(err.value)
    assert outside(target) == [] and not (Path("/abs") / "evil.txt").exists()
    assert not target.exists() or list(target.rglob("*evil*")) == []


def test_symlink_member_is_refused(tmp_path, target):
    path = tmp_path / "link.fmu"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", b"<x/>")
        zf.writestr(*symlink_info("resources/passwd", b"/etc/passwd"))
    with pytest.raises(ArchiveError, match=r"'resources/passwd' is a symlink"):
        archive.extract(path, target)
    assert not (target / "resources" / "passwd").exists()


def test_zip_bomb_is_refused_from_its_declared_sizes_before_anything_is_unpacked(tmp_path, target):
    """64 MB of zeros deflate to ~64 KB (ratio ~1000): refused from the central directory, so
    the test never holds or writes the 64 MB."""
    path = tmp_path / "bomb.fmu"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("resources/zeros.bin", "w", force_zip64=True) as f:
            chunk = bytes(1 << 20)
            for _ in range(64):
                f.write(chunk)
    assert path.stat().st_size < 1 << 20
    with pytest.raises(ArchiveError, match=r"'resources/zeros.bin' expands .* a zip bomb"):
        archive.extract(path, target)
    assert not (target / "resources" / "zeros.bin").exists()


def test_total_size_and_member_count_limits(tmp_path, target):
    path = make_zip(tmp_path / "many.zip", [("m%d" % k, os.urandom(1000)) for k in range(6)])
    with pytest.raises(ArchiveError, match=r"6 members, at most 5"):
        archive.check(path, Limits(max_members=5))
    with pytest.raises(ArchiveError, match=r"member 'm4' brings the unpacked size to 5000 bytes, above 4500"):
        archive.extract(path, target, Limits(max_bytes=4500))
    assert archive.extract(path, target, Limits(max_members=6, max_bytes=6000)) == str(target)
    assert sorted(p.name for p in target.iterdir()) == ["m%d" % k for k in range(6)]


def test_not_a_zip_file_is_an_archive_error(tmp_path):
    path = tmp_path / "text.fmu"
    path.write_text("not a zip")
    with pytest.raises(ArchiveError, match="not a readable ZIP"):
        archive.check(path)
    with pytest.raises(ArchiveError, match="not a readable ZIP"):
        archive.extract(path, tmp_path / "out")


def test_fmu_loading_checks_the_archive_before_reading_it(tmp_path):
    path = make_zip(tmp_path / "evil.fmu", [("modelDescription.xml", b"<x/>"), ("../../evil.txt", b"owned")])
    with pytest.raises(ArchiveError, match=r"'\.\./\.\./evil\.txt'"):
        Fmu(path)
    assert not (tmp_path.parent / "evil.txt").exists()


def test_a_malicious_fmu_in_fmus_is_stale_not_read(tmp_path):
    """build.is_fresh reads the guid from fmus/*.fmu: a planted bomb there is rebuilt over."""
    path = tmp_path / "terrain.fmu"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("modelDescription.xml", "w", force_zip64=True) as f:
            for _ in range(16):
                f.write(bytes(1 << 20))
    assert not build.is_fresh(build.SPECS[0], tmp_path)


def test_ssp_and_the_fmus_inside_it_are_checked(tmp_path):
    inner = io.BytesIO()
    with zipfile.ZipFile(inner, "w") as zf:
        zf.writestr("modelDescription.xml", b"<x/>")
        zf.writestr("../../../evil.so", b"owned")
    path = make_zip(tmp_path / "system.ssp", [("SystemStructure.ssd", b"<x/>"),
                                              ("resources/terrain.fmu", inner.getvalue())])
    with pytest.raises(ArchiveError, match=r"terrain\.fmu.*'\.\./\.\./\.\./evil\.so'"):
        check_ssp(str(path))
    path = make_zip(tmp_path / "top.ssp", [("SystemStructure.ssd", b"<x/>"), ("/etc/cron.d/x", b"* * *")])
    with pytest.raises(ArchiveError, match=r"'/etc/cron.d/x'"):
        check_ssp(str(path))


def test_a_valid_archive_extracts_completely(tmp_path, target):
    members = [("modelDescription.xml", b"<fmiModelDescription/>"), ("resources/a/b.txt", b"data"),
               ("binaries/linux64/x.so", os.urandom(3000))]
    path = make_zip(tmp_path / "ok.fmu", members)
    archive.extract(path, target)
    for name, data in members:
        assert (target / name).read_bytes() == data
    assert outside(target) == []


def test_a_symlink_already_in_the_target_folder_is_not_followed(tmp_path, target):
    """Into a folder with content, members are resolved: one under a symlink that leads out
    of the folder is refused, and nothing is written where it points."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    target.mkdir()
    (target / "resources").symlink_to(elsewhere, target_is_directory=True)
    path = make_zip(tmp_path / "evil.fmu", [("modelDescription.xml", b"<x/>"), ("resources/evil.py", b"boom")])
    with pytest.raises(ArchiveError, match="resources/evil.py"):
        archive.extract(path, target)
    assert list(elsewhere.iterdir()) == []


def test_extracting_into_a_folder_with_content_keeps_it_and_adds_the_members(tmp_path, target):
    target.mkdir()
    (target / "mine.txt").write_bytes(b"kept")
    members = [("modelDescription.xml", b"<x/>"), ("resources/a/b.txt", b"data")]
    archive.extract(make_zip(tmp_path / "ok.fmu", members), target)
    assert (target / "mine.txt").read_bytes() == b"kept"
    for name, data in members:
        assert (target / name).read_bytes() == data
    assert outside(target) == []


def test_an_fmu_leaves_what_no_host_here_reads_in_its_archive_but_checks_it(tmp_path):
    """Fmu unpacks what an instance here may read (engine.fmu.needed_here): not the binaries
    of other platforms, not documentation/; a bad member among those left is still refused."""
    from fmpy import platform

    other = "win64" if platform != "win64" else "linux64"
    members = [("modelDescription.xml", b"<fmiModelDescription/>"), ("resources/a.py", b"x = 1"),
               ("binaries/%s/m.so" % platform, b"here"), ("binaries/%s/m.dll" % other, b"there"),
               ("documentation/index.html", b"<p/>"), ("sources/m.c", b"int x;")]
    target = tmp_path / "out"
    archive.extract(make_zip(tmp_path / "m.fmu", members), target, keep=fmu_module.needed_here)
    assert sorted(str(p.relative_to(target)) for p in target.rglob("*") if p.is_file()) == \
        ["binaries/%s/m.so" % platform, "modelDescription.xml", "resources/a.py", "sources/m.c"]
    bad = make_zip(tmp_path / "bad.fmu", members[:1] + [("documentation/../../x", b"out")])
    with pytest.raises(ArchiveError, match=r"documentation/\.\./\.\./x"):
        archive.extract(bad, tmp_path / "bad", keep=fmu_module.needed_here)


# --- input files have size limits -------------------------------------------------------------
def test_profile_file_above_the_size_limit_is_refused_naming_it(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text("[[segment]]\n" + "#" * PROFILE_MAX)
    with pytest.raises(ProfileError) as err:
        load_profile(str(path), TerrainParams())
    assert str(path) in str(err.value) and "larger than %d bytes" % PROFILE_MAX in str(err.value)


def test_profile_nested_too_deeply_is_a_profile_error(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(ProfileError, match="nested too deeply"):
        load_profile(str(path), TerrainParams())


def test_scenario_file_above_the_size_limit_is_refused_naming_it(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text("[run]\n" + "#" * SCENARIO_MAX)
    with pytest.raises(ScenarioError) as err:
        load_scenario(str(path))
    assert str(path) in str(err.value) and "larger than" in str(err.value)


# --- data, never code -------------------------------------------------------------------------
FORBIDDEN_CALLS = {"eval", "exec", "compile", "__import__"}
FORBIDDEN_MODULES = {"pickle", "cPickle", "dill", "marshal", "shelve", "yaml", "jsonpickle"}


def project_sources():
    for folder in ("terrain_fmu", "robot_fmu", "controller", "orchestrator"):
        yield from sorted((ROOT / folder).rglob("*.py"))


def test_no_source_evaluates_or_unpickles_input():
    """Scenario, sweep, profile and checkpoint files are read with tomllib / json only."""
    found = []
    for path in project_sources():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in FORBIDDEN_CALLS:
                found.append("%s:%d %s()" % (path.name, node.lineno, node.func.id))
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                found += ["%s:%d import %s" % (path.name, node.lineno, n) for n in names
                          if n.split(".")[0] in FORBIDDEN_MODULES]
    assert found == []
