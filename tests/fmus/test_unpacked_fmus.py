"""Fmu on the kept unpacked copies (orchestrator.engine.unpacked) of the built FMUs: it runs
from them and leaves them for the next process, validates their model description once,
shares one copy between two Fmu objects, and without the cache unpacks into a temporary
folder as before."""
import os
import sys

from orchestrator.engine import unpacked
from orchestrator.engine.fmu import EXTRACTED, PREFIX, Fmu


def test_the_model_description_is_validated_once(tmp_path, fmu_dir, unpacked_cache, monkeypatch):
    import fmpy
    seen = []
    real = fmpy.read_model_description
    monkeypatch.setattr(fmpy, "read_model_description", lambda *a, **k: seen.append(k.get("validate", True)) or real(*a, **k))
    entry = unpacked.folder(str(fmu_dir / "terrain.fmu"))
    first, second = unpacked.model_description(entry), unpacked.model_description(entry)
    assert seen == [True, False]
    assert first.guid == second.guid and len(first.modelVariables) == len(second.modelVariables) > 10
    assert [v.name for v in first.modelVariables] == [v.name for v in second.modelVariables]


def test_an_fmu_runs_from_its_kept_copy_and_leaves_it(fmu_dir, unpacked_cache, unpack_count):
    """Two Fmu objects of one archive (two processes, in effect) unpack it once; each one's
    cleanup drops its sys.path entry and modules but leaves the copy for the next."""
    path = fmu_dir / "terrain.fmu"
    fmu = Fmu(path)
    assert fmu.shared and not fmu.owns_dir and os.path.dirname(fmu.unzip_dir) == str(unpacked_cache)
    assert not os.path.exists(os.path.join(fmu.unzip_dir, "documentation"))
    slave = fmu.instance("terrain")
    assert fmu.resources in sys.path and os.path.abspath(fmu.unzip_dir) in EXTRACTED
    slave.initialize({})
    assert slave.do_step(0.0, 1e-3) == 0
    slave.free()
    fmu.cleanup()
    assert fmu.resources not in sys.path and os.path.abspath(fmu.unzip_dir) not in EXTRACTED
    assert unpacked.intact(fmu.unzip_dir)
    again = Fmu(path)
    assert again.unzip_dir == fmu.unzip_dir and len(unpack_count) == 1
    again.cleanup()


def test_without_the_cache_an_fmu_is_unpacked_into_a_temporary_folder(fmu_dir, monkeypatch):
    monkeypatch.setenv("HOPPER_UNPACKED_DIR", "off")
    fmu = Fmu(fmu_dir / "terrain.fmu")
    assert fmu.owns_dir and not fmu.shared and os.path.basename(fmu.unzip_dir).startswith(PREFIX)
    fmu.cleanup()
    assert not os.path.exists(fmu.unzip_dir)


def test_two_fmus_on_one_kept_copy_release_it_when_both_are_done(fmu_dir, unpacked_cache):
    """Two Fmu objects of one archive in one process share its kept copy: the first one's
    cleanup leaves the folder on sys.path and among the FMU folders (interrupt.py) for the
    second; the second's takes them away; a second cleanup does nothing."""
    path = fmu_dir / "robot.fmu"
    a, b = Fmu(path), Fmu(path)
    assert a.unzip_dir == b.unzip_dir
    b.instance("robot").free()   # pythonfmu puts the resources folder on sys.path
    a.cleanup()
    a.cleanup()
    assert b.resources in sys.path and os.path.abspath(b.unzip_dir) in EXTRACTED
    b.cleanup()
    assert b.resources not in sys.path and os.path.abspath(b.unzip_dir) not in EXTRACTED
    b.cleanup()
    assert unpacked.intact(b.unzip_dir)
