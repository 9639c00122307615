"""What each FMU needs of its host interpreter, and what it says when that is missing.

Each test runs fmpy in a fresh interpreter whose import system refuses some modules (a
meta-path finder raising ImportError, as an interpreter without them would), loads one of the
built FMUs and reports what reached fmpy's logger. The robot and the controller need no module
beyond the standard library (numpy, scipy blocked: they run); the terrain needs a TOML reader
only to read a profile (tomllib and tomli blocked, as on a Python 3.10 without tomli: uniform
ground runs, a profile gives an error-level message naming the module and the interpreter)."""
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from fmu_common import host
from orchestrator.packaging import build, fmu_docs

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent('''
    import builtins, json, os, sys, importlib.abc
    from fmpy import simulate_fmu          # fmpy itself needs numpy: imported before the block
    BLOCK = set(sys.argv[1].split(",")) - {""}
    class Blocker(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCK:
                raise ImportError("No module named %r (blocked by the test)" % name)
    sys.meta_path.insert(0, Blocker())
    for m in list(sys.modules):
        if m.split(".")[0] in BLOCK and m.split(".")[0] in ("tomllib", "tomli"):
            del sys.modules[m]
    real_import = builtins.__import__
    def fmu_import(name, globals=None, locals=None, fromlist=(), level=0):
        # modules fmpy has loaded already are refused to the FMU's own code (its files are
        # under the extracted FMU's resources/)
        where = (globals or {}).get("__file__") or ""
        if name.split(".")[0] in BLOCK and level == 0 and os.sep + "resources" + os.sep in where:
            raise ImportError("No module named %r (blocked by the test)" % name)
        return real_import(name, globals, locals, fromlist, level)
    builtins.__import__ = fmu_import
    log = []
    def logger(env, instance, status, category, message):
        log.append((int(status), message.decode(errors="replace")))
    out = {"log": log, "error": None}
    try:
        simulate_fmu(sys.argv[2], stop_time=0.002, step_size=2e-4, start_values=json.loads(sys.argv[3]),
                     debug_logging=sys.argv[4] == "1", logger=logger)
    except Exception as exc:
        out["error"] = str(exc)
    print("RESULT" + json.dumps(out))
''')


@pytest.fixture(scope="module")
def fmus():
    build.ensure_built(log=lambda m: None)
    return build.FMU_DIR


def run_blocked(fmu, block, start_values=None, debug_logging=True):
    proc = subprocess.run([sys.executable, "-c", SCRIPT, ",".join(block), str(fmu), json.dumps(start_values or {}),
                           "1" if debug_logging else "0"], capture_output=True, text=True, timeout=120)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")), None)
    assert line, "the child died: rc %s\n%s\n%s" % (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    return json.loads(line[len("RESULT"):])


FMI2_ERROR = 3


@pytest.mark.parametrize("fmu, block", [("robot", ["numpy"]), ("controller", ["scipy", "numpy"]),
                                        ("terrain", ["tomllib", "tomli", "numpy"])])
def test_fmus_run_without_third_party_modules(fmus, fmu, block):
    """numpy, scipy and a TOML reader are not needed to run the robot, the controller, or
    the terrain on uniform ground."""
    out = run_blocked(fmus / ("%s.fmu" % fmu), block)
    assert out["error"] is None, out
    assert not [m for s, m in out["log"] if s >= FMI2_ERROR]


def test_the_block_works(fmus, tmp_path):
    """The blocking itself: an FMU that imports a blocked module fails to instantiate (the
    built robot with numpy blocked after a source that imports it at module level)."""
    import zipfile
    src, dest = fmus / "robot.fmu", tmp_path / "robot.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        script = "resources/%s.py" % zin.read("resources/slavemodule.txt").decode().strip()
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == script:
                data = b"import numpy\n" + data
            zout.writestr(info, data)
    out = run_blocked(dest, ["numpy"])
    assert out["error"] and "instantiate" in out["error"]


def test_terrain_profile_without_a_toml_reader_names_module_and_interpreter(fmus, tmp_path):
    profile = tmp_path / "p.toml"
    profile.write_text('[[segment]]\nname = "soft"\nk_g = 8e4\n')
    out = run_blocked(fmus / "terrain.fmu", ["tomllib", "tomli"], {"profile": str(profile)})
    assert out["error"] and "3" in out["error"], "initialization fails with fmi2Error: %s" % out
    errors = [m for s, m in out["log"] if s == FMI2_ERROR]
    assert errors, "an error-level message reached fmpy's logger: %s" % out["log"]
    text = errors[0]
    assert "'tomli' is missing" in text and sys.executable in text and sys.version.split()[0] in text
    assert str(profile) in text and "pip install tomli" in text


def test_error_message_reaches_fmpy_with_its_default_settings(fmus, tmp_path):
    profile = tmp_path / "p.toml"
    profile.write_text('[[segment]]\nname = "soft"\nk_g = 8e4\n')
    out = run_blocked(fmus / "terrain.fmu", ["tomllib", "tomli"], {"profile": str(profile)}, debug_logging=False)
    assert any("'tomli' is missing" in m for s, m in out["log"] if s == FMI2_ERROR), out


def test_host_problem_names_what_is_missing_and_where():
    assert host.host_problem("robot", {"python": (3, 10), "modules": {}}) is None
    old = host.host_problem("robot", {"python": (99, 0)})
    assert "robot.fmu needs Python >= 99.0" in old and sys.executable in old
    missing = host.host_problem("controller", {"python": (3, 10), "modules": {"no_such_module_x": "for a test"}})
    assert "'no_such_module_x' is missing" in missing and "for a test" in missing and sys.executable in missing


def test_shell_fails_the_instance_with_the_host_problem(monkeypatch):
    """At instantiation the shell checks REQUIREMENTS; initialization then fails with status 3
    and the message kept in the String variable `message`."""
    pytest.importorskip("pythonfmu")
    from robot_fmu import robot_slave
    monkeypatch.setattr(robot_slave.RobotSlave, "REQUIREMENTS", {"python": (3, 10), "modules": {"no_such_mod": "x"}})
    s = robot_slave.RobotSlave(instance_name="t", resources=str(ROOT / "robot_fmu"))
    assert s.status == 3 and "'no_such_mod' is missing" in s.message
    s.setup_experiment(0.0)
    assert s.exit_initialization_mode() is False and s.status == 3


def test_each_fmu_states_its_requirements():
    for spec in build.SPECS:
        req = build.requirements(spec)
        assert tuple(req["python"]) == host.PYTHON
        text = fmu_docs.requirements_text(spec.identifier, req)
        assert "Python 3.10 or newer" in text and "LD_PRELOAD" in text
