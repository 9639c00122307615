"""The package as a new user gets it: the wheel built from this checkout, installed into a fresh
virtual environment (dependencies from the package index), then `hopper` run from a folder
that is not the checkout: --version, build, and a shipped scenario found by name (package
data), its results written. Nothing may come from the checkout itself."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    # from a copy of what the wheel is made of: setuptools keeps a build/ folder in the source
    # tree, and a stale one from an earlier build would put modules that no longer exist into it
    src = tmp_path_factory.mktemp("source")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for name in ("terrain_fmu", "robot_fmu", "controller", "fmu_common", "orchestrator", "scenarios", "sweeps"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet",
                    "-w", str(out), str(src)], check=True, cwd=str(out))
    (path,) = out.glob("deformable_hopper-*.whl")
    return path


def test_the_wheel_carries_the_code_the_scenarios_the_sweeps_and_the_shim_source(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for expected in ("orchestrator/scenarios/fig7.toml", "orchestrator/scenarios/fig5.toml",
                     "orchestrator/sweeps/stability.toml", "orchestrator/packaging/fmu_status_shim.c",
                     "orchestrator/engine/master.py", "fmu_common/shell.py", "terrain_fmu/terrain_slave.py",
                     "robot_fmu/robot_slave.py", "controller/controller_slave.py"):
        assert expected in names, expected
    assert not any(n.startswith(("tests/", "benchmarks/", "fmus/")) for n in names)
    stale = [n for n in names if n.endswith(".py") and not (ROOT / n).is_file()]
    assert stale == [], "modules in the wheel that the sources no longer have"


def test_a_fresh_venv_installs_the_wheel_and_runs_hopper_from_another_folder(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py, hopper = venv / "bin" / "python", venv / "bin" / "hopper"
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", str(wheel)],
                   check=True, timeout=1200)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")   # where an installed hopper keeps its FMUs

    def hop(*args, timeout=600):
        return subprocess.run([str(hopper), *args], cwd=str(work), env=env, capture_output=True, text=True,
                              timeout=timeout)

    where = subprocess.run([str(py), "-c", "import orchestrator, terrain_fmu; print(orchestrator.__file__); "
                            "print(terrain_fmu.__file__)"], cwd=str(work), env=env, capture_output=True, text=True)
    assert where.returncode == 0, where.stderr
    assert all(line.startswith(str(venv)) for line in where.stdout.split()), where.stdout
    version = hop("--version")
    assert version.returncode == 0 and version.stdout.startswith("hopper (deformable-hopper) ")
    built = hop("build")
    assert built.returncode == 0, built.stderr
    fmus = tmp_path / "cache" / "deformable-hopper" / "fmus"
    assert sorted(p.name for p in fmus.glob("*.fmu")) == ["controller.fmu", "robot.fmu", "terrain.fmu"]
    run = hop("run", "fig5", "--out", "out", "--quiet")
    assert run.returncode == 0, run.stdout + run.stderr
    written = sorted(os.listdir(work / "out"))
    assert "hops.csv" in written and "fig5.csv" in written and "fig5.outcome.txt" in written, written
    assert not (work / "fmus").exists(), "the FMUs go to the user's cache, not the working folder"


LEAVE = r"""
import atexit, gc, sys, threading, time
from orchestrator.app import cli


class Noisy:
    def __del__(self):
        print("torn down", flush=True)


keep = Noisy()   # deleted only by the interpreter's teardown


def main():
    atexit.register(lambda: print("exit handler ran"))
    if sys.argv[1] == "thread":
        threading.Thread(target=lambda: (time.sleep(0.3), print("thread finished, heap frozen:",
                                                                   gc.get_freeze_count() > 0))).start()
    sys.stdout.write("x" * 200000 + "\n")   # more than a pipe holds: flushed on the way out
    sys.stdout.flush()
    import ctypes
    ctypes.CDLL(None).printf(b"from C\n")   # buffered by C's stdio (a pipe): flushed by fflush
    return 3


cli.main = main
sys.exit(cli.console())
"""


def test_the_hopper_command_ends_without_the_interpreters_teardown(tmp_path):
    """console() (the installed command) runs the exit handlers, flushes its output and ends
    the process with the command's code, skipping the teardown of every module and object;
    while another thread runs it leaves the exit to the interpreter (which waits for the
    thread), with the heap frozen so that its collections do not go over it."""
    import tomllib

    with open(ROOT / "pyproject.toml", "rb") as f:
        assert tomllib.load(f)["project"]["scripts"]["hopper"] == "orchestrator.app.cli:console"
    out = {}
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}   # output buffered, as by default
    for mode in ("plain", "thread"):
        res = subprocess.run([sys.executable, "-c", LEAVE, mode], capture_output=True, text=True, cwd=tmp_path,
                             env=env)
        assert res.returncode == 3, res.stderr
        out[mode] = res.stdout.splitlines()
    assert out["plain"] == ["x" * 200000, "exit handler ran", "from C"]
    assert out["thread"][0] == "x" * 200000 and "from C" in out["thread"]
    assert "thread finished, heap frozen: True" in out["thread"] and "exit handler ran" in out["thread"]
    code = "import sys; from orchestrator.app import cli; sys.argv = ['hopper', 'run', 'no_such_scenario']; cli.console()"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 2 and "no_such_scenario" in res.stderr   # main()'s exit code
