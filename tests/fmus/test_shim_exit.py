"""Tier 3: the FMU binary (the status shim, orchestrator/packaging/fmu_status_shim.c) in the hosts'
hardest moments: process exit, calls with instances that are gone, slave scripts that no longer
import, and the same contract on win64; and the build identity of the binary.

Host behaviour is checked in subprocesses (a crash is an exit code, not a dead pytest). Each
defect here crashed the host or went unnoticed before the fix (issues 14.5, 14.6, 17.9).
"""
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from orchestrator.app import cli
from orchestrator.packaging import build

ROOT = Path(__file__).resolve().parents[2]
FMI2_CS_FUNCTIONS = {
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate", "fmi2FreeInstance",
    "fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate",
    "fmi2Reset", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal",
    "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate",
    "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
    "fmi2GetDirectionalDerivative", "fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives",
    "fmi2DoStep", "fmi2CancelStep", "fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus",
    "fmi2GetBooleanStatus", "fmi2GetStringStatus"}
"""The FMI 2.0 co-simulation API (fmi2Functions.h, without the model-exchange functions)."""


def _require_tool(name: str, package: str):
    if shutil.which(name):
        return
    if os.environ.get("CI"):
        pytest.fail("%s is missing in CI; .ci/run installs %s" % (name, package))
    pytest.skip("%s is not installed (apt-get install %s)" % (name, package))


def _host(script: str, *args, timeout=120) -> subprocess.CompletedProcess:
    """Run a host script (fmpy in a fresh interpreter) on the worktree's code."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(script), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env, cwd=str(ROOT))


HOST_PRELUDE = """
import ctypes, os, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

messages = []
def logger(component, instance, status, category, message):
    messages.append((status, message.decode()))

def instance(path, name, unzip=None):
    md = read_model_description(path)
    unzip = unzip or extract(path)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
    slave.instantiate(loggingOn=True, callbacks=None)
    return slave, unzip

def initialized(slave):
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave
"""


# --- exit ------------------------------------------------------------------------------------
def _valgrind_module():
    spec = importlib.util.spec_from_file_location("valgrind_exit", ROOT / "benchmarks" / "valgrind_exit.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


EXIT_HOST = HOST_PRELUDE + """
slaves = []
for path in sys.argv[1:]:
    slave, _ = instance(path, os.path.basename(path))
    initialized(slave).doStep(0.0, 1e-4)
    slaves.append(slave)
for slave in slaves:
    slave.terminate()
    slave.freeInstance()
print("stepped", len(slaves))
"""


def test_a_host_that_steps_the_three_fmus_and_exits_makes_no_invalid_access(fmu_dir, tmp_path):
    """Under memcheck (about 30 s): no error record has a frame in an FMU's binaries, and the
    only invalid reads are valgrind's known false positive in ld.so. Before the fix the exit
    read the freed interpreter state (benchmarks/valgrind_exit.py shows it with pythonfmu's
    plain binary: an invalid read of size 4 in finalizePythonInterpreter)."""
    _require_tool("valgrind", "valgrind")
    vg = _valgrind_module()
    fmus = [fmu_dir / ("%s.fmu" % s.identifier) for s in build.SPECS]
    rc, log, _ = vg.run_valgrind([sys.executable, "-c", EXIT_HOST, *map(str, fmus)], tmp_path / "vg.txt",
                                 extra=["--undef-value-errors=no"], timeout=300)
    assert rc == 0, log[-3000:]
    found = vg.classify(log)
    assert "ERROR SUMMARY" in found["summary"], log[-3000:]
    assert not found["fmu"], "\n\n".join(r["text"] for r in found["fmu"])
    assert not found["invalid_not_loader"], "\n\n".join(r["text"] for r in found["invalid_not_loader"])


def test_the_cpp_engine_ecos_simulates_the_terrain_and_exits_with_no_memcheck_error(fmu_dir, tmp_path):
    """A C++ host (about 11 s): there pythonfmu owns the embedded interpreter and finalizes it
    at exit, from the shim's exit handler. With pythonfmu's plain binary this run gives 3
    errors, all the invalid read in finalizePythonInterpreter; with the shim none at all."""
    from conftest import require_ecos
    require_ecos()
    _require_tool("valgrind", "valgrind")
    import ecospy
    exe = Path(ecospy.__file__).parent / "binaries" / "ecos"
    os.chmod(exe, 0o755)
    vg = _valgrind_module()
    env = dict(os.environ, LD_PRELOAD=build.libpython_path() or "")
    rc, log, _ = vg.run_valgrind([str(exe), "simulate", "--path", str(fmu_dir / "terrain.fmu"), "--stepSize", "1e-3",
                                  "--stopTime", "0.02"], tmp_path / "vg.txt", extra=["--undef-value-errors=no"],
                                 env=env, timeout=300)
    assert rc == 0, log[-3000:]
    found = vg.classify(log)
    assert found["summary"].startswith("ERROR SUMMARY: 0 errors"), log[-4000:]


def test_the_error_classifier_sees_the_exit_read_in_a_valgrind_log():
    """The check above reads valgrind's text; this is the record pythonfmu's plain binary gave."""
    vg = _valgrind_module()
    log = textwrap.dedent("""\
        ==8406== Invalid read of size 4
        ==8406==    at 0x9BA1865: finalizePythonInterpreter (in /tmp/hopper_fmu_8j/binaries/linux64/libpythonfmu-export.so)
        ==8406==    by 0x400486D: _dl_fini (dl-fini.c:114)
        ==8406==  Address 0x60ebdb8 is 8 bytes inside a block of size 128 free'd
        ==8406==
        ==8406== Invalid read of size 8
        ==8406==    at 0x4023C6C: strncmp (strcmp-sse2.S:160)
        ==8406==    by 0x4004BEE: is_dst (dl-load.c:216)
        ==8406==
        ==8406== ERROR SUMMARY: 2 errors from 2 contexts (suppressed: 0 from 0)
        """)
    found = vg.classify(log)
    assert len(found["invalid"]) == 2 and len(found["fmu"]) == 1 and len(found["invalid_not_loader"]) == 1
    assert "finalizePythonInterpreter" in found["fmu"][0]["text"]


# --- instances that are not live ---------------------------------------------------------------
STRAY_HOST = HOST_PRELUDE + """
from fmpy.fmi2 import fmi2Real, fmi2ValueReference
path = sys.argv[1]
a, unzip = instance(path, "a")
b, _ = instance(path, "b", unzip)
initialized(b)
freed = a.component
a.fmi2FreeInstance(freed)
a.fmi2FreeInstance(freed)                         # the second free: refused, not a read of freed memory
a.fmi2FreeInstance(ctypes.c_void_p(0xdeadbeef))   # never an instance
junk = ctypes.create_string_buffer(b"\\xff" * 256)
vr, value = (fmi2ValueReference * 1)(1), (fmi2Real * 1)()
dll = b.dll
calls = {
    "doStep freed": dll.fmi2DoStep(freed, ctypes.c_double(0.0), ctypes.c_double(1e-4), 1),
    "getReal foreign": dll.fmi2GetReal(ctypes.cast(junk, ctypes.c_void_p), vr, 1, value),
    "setupExperiment null": dll.fmi2SetupExperiment(None, 0, ctypes.c_double(0.0), ctypes.c_double(0.0), 0,
                                                   ctypes.c_double(0.0)),
    "reset freed": dll.fmi2Reset(freed),
    "terminate freed": dll.fmi2Terminate(freed),
}
print("statuses", sorted(set(calls.values())))
b.doStep(0.0, 1e-4)                               # the live instance is untouched
b.terminate(); b.freeInstance()
print("live instance still fine")
"""


def test_calls_with_a_freed_or_foreign_instance_are_refused_and_reported(fmu_dir):
    res = _host(STRAY_HOST, fmu_dir / "terrain.fmu")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "statuses [3]" in res.stdout, res.stdout          # every one fmi2Error
    assert "live instance still fine" in res.stdout
    refused = [l for l in res.stderr.splitlines() if l.startswith("terrain.so: ")]
    assert sum("fmi2FreeInstance refused" in l and "is not a live instance" in l for l in refused) == 2, res.stderr
    for fn in ("fmi2DoStep", "fmi2GetReal", "fmi2Reset", "fmi2Terminate"):
        assert any(l.startswith("terrain.so: %s refused: 0x" % fn) for l in refused), (fn, res.stderr)
    assert "terrain.so: fmi2SetupExperiment refused: null instance" in refused


# --- slave scripts that do not import ------------------------------------------------------------
DAMAGE_HOST = HOST_PRELUDE + """
import shutil
path, damage = sys.argv[1], sys.argv[2]
if damage.endswith("_fresh"):
    good = None
else:                                       # this process imports the slave module first
    good, _ = instance(path, "good")
unzip = extract(path)
module = open(os.path.join(unzip, "resources", "slavemodule.txt")).read().split("\\n")[0]
script = os.path.join(unzip, "resources", module + ".py")
if damage.startswith("syntax"):
    open(script, "a").write("\\ndef broken(:\\n")
elif damage == "raises":
    open(script, "a").write("\\nraise RuntimeError('boom at import')\\n")
elif damage == "missing_import":
    open(script, "a").write("\\nimport no_such_module_for_this_test\\n")
elif damage == "no_script":
    os.unlink(script)
elif damage == "no_module_name":
    os.unlink(os.path.join(unzip, "resources", "slavemodule.txt"))
try:
    instance(path, "damaged", unzip)
    print("damaged instance created")
except Exception as exc:
    print("refused:", exc)
if good is not None:
    initialized(good).doStep(0.0, 1e-4)
    good.terminate(); good.freeInstance()
    print("first instance still steps")
print("interpreter alive", sum(range(10)))
"""


@pytest.mark.parametrize("damage,reason", [
    ("syntax", "SyntaxError: invalid syntax"),
    ("syntax_fresh", "SyntaxError: invalid syntax"),
    ("raises", "RuntimeError: boom at import"),
    ("missing_import", "No module named 'no_such_module_for_this_test'"),
    ("no_script", "cannot read the slave script"),
    ("no_module_name", "slavemodule.txt"),
])
def test_a_slave_that_does_not_import_fails_only_its_instantiation(fmu_dir, damage, reason):
    """pythonfmu 0.7.0 called Py_Finalize on the host's interpreter and crashed for a script
    that no longer compiles once its module was imported (syntax, raises, missing_import), and
    dereferenced a null class for a missing one; now fmi2Instantiate returns NULL, the reason
    goes to the host's logger, and the process and its other instances go on."""
    res = _host(DAMAGE_HOST, fmu_dir / "terrain.fmu", damage)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "refused:" in res.stdout and "damaged instance created" not in res.stdout, res.stdout
    assert "interpreter alive 45" in res.stdout
    if not damage.endswith("_fresh"):
        assert "first instance still steps" in res.stdout
    logged = res.stdout + res.stderr   # fmpy's default logger prints the FMU's messages
    assert "fmi2Instantiate refused" in logged and reason in logged, logged


# --- win64 -------------------------------------------------------------------------------------
def _pe_exports_and_imports(dll: Path):
    text = subprocess.run(["x86_64-w64-mingw32-objdump", "-p", str(dll)], capture_output=True, text=True,
                          check=True).stdout
    exports = set(re.findall(r"^\s*\[\s*\d+\]\s+(\w+)\s*$", text, re.M))
    imports = set(re.findall(r"DLL Name: (\S+)", text))
    return exports, imports


def test_win64_shim_cross_compiles_and_exports_the_fmi2_api(fmu_dir):
    _require_tool("x86_64-w64-mingw32-gcc", "gcc-mingw-w64-x86-64")
    _require_tool("x86_64-w64-mingw32-objdump", "binutils-mingw-w64-x86-64")
    with zipfile.ZipFile(fmu_dir / "terrain.fmu") as zf:
        names = set(zf.namelist())
        assert {"binaries/win64/terrain.dll", "binaries/win64/pythonfmu-export.dll"} <= names
        pythonfmu_dll = Path(build.pythonfmu.__file__).parent / "resources/binaries/win64/pythonfmu-export.dll"
        assert zf.read("binaries/win64/pythonfmu-export.dll") == pythonfmu_dll.read_bytes()
        shim = fmu_dir / "terrain_win64_shim.dll"
        shim.write_bytes(zf.read("binaries/win64/terrain.dll"))
    exports, imports = _pe_exports_and_imports(shim)
    assert exports == FMI2_CS_FUNCTIONS, (FMI2_CS_FUNCTIONS ^ exports)
    # nothing beyond Windows itself: no libgcc or winpthread DLL to ship
    assert {i.lower() for i in imports} == {"kernel32.dll", "msvcrt.dll"}, imports
    linux = subprocess.run(["nm", "-D", "--defined-only", str(_linux_shim(fmu_dir))], capture_output=True,
                           text=True, check=True).stdout
    assert {l.split()[-1] for l in linux.splitlines() if " T " in l} == exports, "one API on both platforms"


def _linux_shim(fmu_dir: Path) -> Path:
    out = fmu_dir / "terrain_linux64_shim.so"
    with zipfile.ZipFile(fmu_dir / "terrain.fmu") as zf:
        out.write_bytes(zf.read("binaries/linux64/terrain.so"))
    return out


def test_win64_shim_bytes_are_reproducible(tmp_path):
    _require_tool("x86_64-w64-mingw32-gcc", "gcc-mingw-w64-x86-64")
    outputs = []
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        outputs.append(build.compile_shim(tmp_path / folder / "fmu_status_shim.dll", "win64").read_bytes())
    assert outputs[0] == outputs[1]


# --- build identity and compile errors -----------------------------------------------------------
def _guid(path: Path) -> str:
    with zipfile.ZipFile(path) as zf:
        return re.search(r'guid="([^"]+)"', zf.read("modelDescription.xml").decode()).group(1)


def test_shim_and_plain_builds_have_different_guids_and_binaries(fmu_dir, tmp_path):
    spec = build.SPECS[0]
    plain = build.build_fmu(spec, tmp_path, plain_binary=True)
    assert _guid(plain) != _guid(fmu_dir / "terrain.fmu")
    assert build.is_fresh(spec, tmp_path, plain_binary=True) and not build.is_fresh(spec, tmp_path)
    pythonfmu_lib = Path(build.pythonfmu.__file__).parent / "resources/binaries/linux64/libpythonfmu-export.so"
    with zipfile.ZipFile(plain) as zf:
        names = set(zf.namelist())
        assert zf.read("binaries/linux64/terrain.so") == pythonfmu_lib.read_bytes()
    assert "binaries/linux64/libpythonfmu-export.so" not in names
    with zipfile.ZipFile(fmu_dir / "terrain.fmu") as zf:
        assert zf.read("binaries/linux64/terrain.so") != pythonfmu_lib.read_bytes()
        assert zf.read("binaries/linux64/libpythonfmu-export.so") == pythonfmu_lib.read_bytes()
    # the shim's platforms are part of the identity too
    linux_only = build.build_fmu(spec, tmp_path / "linux", platforms=["linux64"])
    with zipfile.ZipFile(linux_only) as zf:
        assert not [n for n in zf.namelist() if n.startswith("binaries/win64/")]
    if "win64" in build.shim_platforms():
        assert _guid(linux_only) != _guid(fmu_dir / "terrain.fmu")


def test_a_shim_that_does_not_compile_fails_the_build_with_the_compilers_message(tmp_path, monkeypatch):
    broken = tmp_path / "fmu_status_shim.c"
    broken.write_text(build.SHIM_SOURCE.read_text() + '\n#error "this shim is broken on purpose"\n')
    monkeypatch.setattr(build, "SHIM_SOURCE", broken)
    with pytest.raises(build.BuildError) as err:
        build.build_fmu(build.SPECS[0], tmp_path / "out", platforms=["linux64"])
    assert "compiling the linux64 status shim failed" in str(err.value)
    assert "this shim is broken on purpose" in str(err.value)      # the compiler's own output
    assert not (tmp_path / "out" / "terrain.fmu").exists()
    # asked for explicitly, pythonfmu's plain binary needs no compiler
    assert build.build_fmu(build.SPECS[0], tmp_path / "plain", plain_binary=True).exists()


def test_no_compiler_is_a_build_error_not_a_silent_fallback(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(build.BuildError, match="cannot run the C compiler .*no-such-cc.*--plain-binary"):
        build.build_fmu(build.SPECS[0], tmp_path / "out", platforms=["linux64"])
    assert cli.main(["build", "--out", str(tmp_path / "cli"), "--platform", "linux64"]) == 2
    assert "error: cannot run the C compiler" in capsys.readouterr().err
    assert cli.main(["build", "--out", str(tmp_path / "cli"), "--plain-binary"]) == 0
    assert build.is_fresh(build.SPECS[0], tmp_path / "cli", plain_binary=True)


def test_unknown_platforms_are_refused():
    with pytest.raises(build.BuildError, match="platform 'darwin64'"):
        build.shim_platforms(["darwin64"])
