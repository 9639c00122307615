"""Build the three FMUs with pythonfmu, post-process their modelDescription.xml, zip them
reproducibly.

Each FMU bundles its own wing (terrain_fmu/, robot_fmu/, controller/) under a package name
unique to that FMU and that build (`<wing>_k<hash>`), pythonfmu's Python runtime, and as its
binary the status shim (fmu_status_shim.c, compiled here) beside pythonfmu's export library.
The post-processing adds what pythonfmu leaves out: UnitDefinitions and a unit on every Real
("1" where dimensionless), min/max, a DefaultExperiment (the default scenario's: 0 to 16 s at
2e-4 s), InitialUnknowns, and output dependencies (none: outputs change only in doStep). Each
FMU carries documentation/index.html (fmu_docs): its variables, host needs and an example. The build is a
pure function of its inputs: the same sources give the same bytes, and `guid` is their hash,
so `ensure_built` rebuilds only what is stale. The bundled modules come with their bytecode
for the building Python (`bytecode`); its cache tag is in the hash, so another Python version
rebuilds the FMUs rather than load modules it would compile at every instantiation.

Verified by content: beside each FMU the build writes `<id>.fmu.sha256` (the SHA-256 of the
FMU's bytes, in `sha256sum` format); an FMU is fresh only when its bytes still have that hash
and its guid is the sources' hash, so a damaged or altered FMU (a truncated binary, a changed
force law under the right modelDescription) is rebuilt before anything loads it.

Unique per build, also the entry module: pythonfmu imports `resources/slavemodule.txt`'s module
by name into the one interpreter, and Python's module cache would hand a rebuilt FMU the first
build's class. The entry is `resources/<slave>_k<hash>.py`, a few lines importing the shell
class from the bundled wing (`<wing>_k<hash>/<slave>.py`). It is short on purpose: pythonfmu 0.7
executes the entry's source again at every fmi2Instantiate (into the module's namespace) and
keeps a reference to each class that run defines, so a full slave script there leaked a class,
with its functions, per instance; the entry defines none. The same code drops one reference to
the module's namespace per instance, which the entry restores (`Py_IncRef`), so the namespace
is never freed while in use.
"""
from __future__ import annotations

import base64
import hashlib
import importlib
import io
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.dom.minidom import parseString
from xml.etree.ElementTree import Element, SubElement, tostring

import pythonfmu

from .. import files, paths

ROOT = paths.SOURCE_ROOT
FMU_DIR = paths.fmu_dir()
SHIM_SOURCE = paths.SHIM_SOURCE
FMU_DOCS_SOURCE = Path(__file__).with_name("fmu_docs.py")
"""The documentation's generator (imported when a build writes it; part of the sources' hash)."""
BUILD_FORMAT = "8"
"""Bumped when the build's own output changes, so older FMUs count as stale."""


@dataclass(frozen=True)
class FmuSpec:
    """One FMU: its model identifier, the wing it bundles and its slave script and class."""

    identifier: str
    wing: str
    slave_module: str
    slave_class: str


SPECS = (
    FmuSpec("terrain", "terrain_fmu", "terrain_slave", "TerrainSlave"),
    FmuSpec("robot", "robot_fmu", "robot_slave", "RobotSlave"),
    FmuSpec("controller", "controller", "controller_slave", "ControllerSlave"),
)

# unit name -> SI base-unit exponents (FMI 2.0 BaseUnit); None: no integer exponents exist
UNITS = {
    "m": {"m": 1}, "m/s": {"m": 1, "s": -1}, "m/s2": {"m": 1, "s": -2}, "s": {"s": 1},
    "kg": {"kg": 1}, "N": {"kg": 1, "m": 1, "s": -2}, "J": {"kg": 1, "m": 2, "s": -2},
    "N/m": {"kg": 1, "s": -2}, "N.s/m": {"kg": 1, "s": -1}, "N.m": {"kg": 1, "m": 2, "s": -2},
    "rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1}, "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1}, "N/m^1.5": None, "N.s/m^2.5": None, "m2/s": {"m": 2, "s": -1},
    "1": {},
}
DEFAULT_EXPERIMENT = {"startTime": "0", "stopTime": "16", "stepSize": "0.0002"}
"""What the default scenario (scenarios/fig7.toml) runs: 16 s at a base step of 2e-4 s."""

class BuildError(RuntimeError):
    pass


COMMON = "fmu_common"
"""The package every FMU bundles beside its wing (the shell base, shared checks)."""


def _wing_files(spec: FmuSpec) -> list[Path]:
    return sorted(p for p in (ROOT / spec.wing).glob("*.py"))


def _common_files() -> list[Path]:
    return sorted((ROOT / COMMON).glob("*.py"))


def _renamed(text: str, bundle_common: str) -> str:
    """A bundled file's source with the shared package under this build's name."""
    return re.sub(r"\b%s\b" % COMMON, bundle_common, text)


def _pythonfmu_files() -> list[Path]:
    return sorted(Path(pythonfmu.__file__).parent.glob("*.py"))


def _pythonfmu_binaries() -> list[Path]:
    src = Path(pythonfmu.__file__).parent / "resources" / "binaries"
    return sorted(p for p in src.rglob("*") if p.suffix in (".so", ".dll", ".dylib"))


def source_hash(spec: FmuSpec, plain_binary: bool = False, platforms=None) -> str:
    """Hash of everything that goes into the FMU (sources, runtime, build format, and its
    binaries: the shim's source and compile command per platform, or pythonfmu's plain one)."""
    h = hashlib.sha256()
    h.update(("format %s %s %s %s\n" % (BUILD_FORMAT, spec.identifier, pythonfmu.__version__,
                                        sys.implementation.cache_tag)).encode())
    h.update(_binary_identity(plain_binary, platforms).encode())
    for path in _hash_inputs(spec, plain_binary):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _hash_inputs(spec: FmuSpec, plain_binary: bool = False) -> list[Path]:
    """The files source_hash reads."""
    kernel = [KERNEL_SOURCES[spec.identifier]] if spec.identifier in KERNEL_SOURCES and not plain_binary else []
    return _wing_files(spec) + _common_files() + _pythonfmu_files() + _pythonfmu_binaries() + kernel + [
        SHIM_SOURCE, Path(__file__), FMU_DOCS_SOURCE]


def guid_of(spec: FmuSpec, plain_binary: bool = False, platforms=None) -> str:
    return "{%s}" % uuid.UUID(source_hash(spec, plain_binary, platforms)[:32])


def fmu_path(spec: FmuSpec, out_dir: Path = FMU_DIR) -> Path:
    return Path(out_dir) / (spec.identifier + ".fmu")


def hash_path(spec: FmuSpec, out_dir: Path = FMU_DIR) -> Path:
    """Where the build records the SHA-256 of the FMU's bytes."""
    return Path(out_dir) / (spec.identifier + ".fmu.sha256")


def recorded_hash(spec: FmuSpec, out_dir: Path = FMU_DIR) -> str | None:
    try:
        text = hash_path(spec, out_dir).read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError):
        return None
    word = text.split()[0] if text.split() else ""
    return word if re.fullmatch(r"[0-9a-f]{64}", word) else None


def content_problem(spec: FmuSpec, out_dir: Path = FMU_DIR) -> str | None:
    """Why the FMU's bytes are not those the build wrote (None when they are)."""
    path = fmu_path(spec, out_dir)
    want = recorded_hash(spec, out_dir)
    if want is None:
        return "no build record %s" % hash_path(spec, out_dir).name
    try:
        have = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as exc:
        return "cannot read: %s" % (exc.strerror or exc)
    if have != want:
        return "its bytes changed since it was built (sha256 %s..., built %s...)" % (have[:12], want[:12])
    return None


def is_fresh(spec: FmuSpec, out_dir: Path = FMU_DIR, plain_binary: bool = False, platforms=None) -> bool:
    """The FMU exists, was built from the current sources with these binaries, and its bytes
    are the build's."""
    path = fmu_path(spec, out_dir)
    if not path.exists() or content_problem(spec, out_dir) is not None:
        return False
    from .archive import ArchiveError, read_member
    try:
        xml = read_member(path, "modelDescription.xml", max_bytes=10 << 20).decode("utf-8")
    except (ArchiveError, zipfile.BadZipFile, KeyError, UnicodeDecodeError):
        return False
    return ('guid="%s"' % guid_of(spec, plain_binary, platforms)) in xml


_FRESH: dict = {}
"""What ensure_built found, in this process: per folder and binaries, the stat signature
(`_signature`) of every file its last full check read, when that check found all three FMUs
fresh. While the signature is the same, the check is not repeated (a file is not written
without its change time changing); forked workers inherit it, so `hopper run`'s workers do not
hash again what their parent checked a moment before (17 ms each). The last one is also kept
in the folder (FRESH_RECORD), for the next process."""
FRESH_RECORD = ".fresh.json"
"""In the FMU folder: the key and signature of the last full check that found the three FMUs
fresh, so that the next `hopper` process does not hash the sources and FMUs again while
nothing it read has changed (written atomically; anything unreadable in it means a full check)."""
RACY_NS = 2_000_000_000
"""A file changed less than this before a check may change again within the same timestamp
tick ("racy" as git calls it): a check that read one is not remembered."""


def _signature(paths, since_ns: int | None = None):
    """(path, inode, size, mtime, ctime) of each file; None if one is missing, or (with
    `since_ns`) changed later than RACY_NS before it."""
    out = []
    for path in paths:
        try:
            st = os.stat(path)
        except OSError:
            return None
        if since_ns is not None and max(st.st_mtime_ns, st.st_ctime_ns) > since_ns - RACY_NS:
            return None
        out.append((str(path), st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns))
    return tuple(out)


def ensure_built(out_dir: Path = FMU_DIR, log=print, plain_binary: bool = False, platforms=None) -> list[Path]:
    """Build the FMUs that are missing or stale; return the paths of all three. A check that
    found them fresh is not repeated while none of the files it read has changed (_FRESH)."""
    key = (os.path.abspath(out_dir), plain_binary, _binary_identity(plain_binary, platforms), BUILD_FORMAT,
           pythonfmu.__version__, str(sys.implementation.cache_tag), sys.executable)
    inputs = list(dict.fromkeys(p for spec in SPECS for p in _hash_inputs(spec, plain_binary)
                                + [fmu_path(spec, out_dir), hash_path(spec, out_dir)]))
    now = _signature(inputs)
    if now is not None and (_FRESH.get(key) == now or _recorded_fresh(out_dir, key) == now):
        _FRESH[key] = now
        return [fmu_path(spec, out_dir) for spec in SPECS]
    started = time.time_ns()
    paths, built = [], False
    for spec in SPECS:
        if not is_fresh(spec, out_dir, plain_binary, platforms):
            why = content_problem(spec, out_dir) if fmu_path(spec, out_dir).exists() else None
            log("building %s%s" % (fmu_path(spec, out_dir), ": %s" % why if why and "no build record" not in why else ""))
            build_fmu(spec, out_dir, plain_binary, platforms)
            built = True
        paths.append(fmu_path(spec, out_dir))
    signature = None if built else _signature(inputs, since_ns=started)
    if signature is None:
        _FRESH.pop(key, None)
    else:
        _FRESH[key] = signature
        try:
            files.write_json(Path(out_dir) / FRESH_RECORD, {"key": list(key), "signature": [list(f) for f in signature]})
        except OSError:
            pass   # a folder that cannot be written: the next process checks in full
    return paths


def _recorded_fresh(out_dir, key):
    """The signature FRESH_RECORD holds for `key` (None if it holds none, for another key, or
    cannot be read)."""
    try:
        with open(Path(out_dir) / FRESH_RECORD, encoding="utf-8") as f:
            record = json.load(f)
        if record.get("key") != list(key):
            return None
        return tuple((str(path), ino, size, mtime, ctime) for path, ino, size, mtime, ctime in record["signature"])
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return None


def build_all(out_dir: Path = FMU_DIR, plain_binary: bool = False, platforms=None) -> list[Path]:
    """Build the three FMUs. plain_binary: pythonfmu's own binaries instead of the status shim
    (exceptions become fmi2Fatal, no checks); platforms: the shim's platforms (shim_platforms)."""
    return [build_fmu(spec, out_dir, plain_binary, platforms) for spec in SPECS]


# --- the shim ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ShimTarget:
    """One platform the status shim is compiled for: the compiler (the environment variable
    that overrides it, then the commands tried), its flags, and pythonfmu's library there,
    which the shim loads from its own folder under the same name."""

    platform: str
    compiler_env: str
    compilers: tuple
    flags: tuple
    suffix: str
    inner: str
    package: str   # where the compiler comes from (for the error message)


SHIM_TARGETS = {
    "linux64": ShimTarget("linux64", "CC", ("cc", "gcc"),
                          ("-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-ldl", "-lpthread"),
                          ".so", "libpythonfmu-export.so", "gcc"),
    # no timestamp, a fixed image base and no symbol table: the same source gives the same bytes
    "win64": ShimTarget("win64", "CC_WIN64", ("x86_64-w64-mingw32-gcc",),
                        ("-shared", "-O2", "-s", "-static-libgcc", "-Wl,--no-insert-timestamp",
                         "-Wl,--disable-auto-image-base"),
                        ".dll", "pythonfmu-export.dll", "Debian's gcc-mingw-w64-x86-64"),
}
KERNEL_SOURCES = {"robot": ROOT / "robot_fmu" / "kernel.c", "controller": ROOT / "controller" / "kernel.c"}
"""The compiled kernels an FMU ships beside its binary (binaries/<platform>/<id>_kernel.so):
the robot's RK4 substeps and the controller's stance prediction, which their Python loads with
ctypes and falls back from (robot_fmu.ckernel, controller.ckernel)."""
KERNEL_FLAGS = {"linux64": ("-shared", "-fPIC", "-O2", "-ffp-contract=off", "-fvisibility=hidden", "-lm")}
"""Per platform the kernel is built for: no fused multiply-add and no fast-math, so that it
computes what the Python computes. linux64 only: elsewhere the C library's pow and atan2 may
round differently from the ones the host's Python calls, and the Python runs."""
PLAIN_BINARY_HINT = ("or build with pythonfmu's plain binary (build_all(..., plain_binary=True), "
                     "`hopper build --plain-binary`), where exceptions become fmi2Fatal and calls are not checked")


def _compiler(target: ShimTarget) -> str | None:
    """The compiler command for target (the environment override, else the first on PATH)."""
    override = os.environ.get(target.compiler_env)
    if override:
        return override
    for name in target.compilers:
        if shutil.which(name):
            return name
    return None


def shim_platforms(platforms=None) -> tuple:
    """The platforms a shim build ships: `platforms` if given (each must be compilable), else
    linux64 and, when its cross compiler is installed, win64. A platform whose shim cannot be
    compiled is left out, never shipped with pythonfmu's plain binary (another error contract)."""
    available = {lib.parent.name for lib in _pythonfmu_binaries()}
    if platforms is None:
        chosen = ["linux64"] + (["win64"] if _compiler(SHIM_TARGETS["win64"]) else [])
    else:
        chosen = list(dict.fromkeys(platforms))
        if not chosen:
            raise BuildError("platforms: no platform given (choose from %s)" % ", ".join(SHIM_TARGETS))
    for name in chosen:
        if name not in SHIM_TARGETS:
            raise BuildError("platform %r: the shim is built for %s only" % (name, ", ".join(SHIM_TARGETS)))
        if name not in available:
            raise BuildError("platform %r: pythonfmu %s has no binary for it" % (name, pythonfmu.__version__))
    return tuple(sorted(chosen))


def _binary_identity(plain: bool, platforms) -> str:
    """What the binaries of a build depend on besides pythonfmu's files: the shim's source and
    compile command per platform, or "plain"."""
    if plain:
        return "binary plain\n"
    lines = ["binary shim %s" % hashlib.sha256(SHIM_SOURCE.read_bytes()).hexdigest()]
    for name in shim_platforms(platforms):
        target = SHIM_TARGETS[name]
        compiler = os.path.basename(_compiler(target) or target.compilers[0])
        lines.append("%s %s %s" % (name, compiler, " ".join(target.flags)))
        if name in KERNEL_FLAGS:
            lines.append("kernel %s %s" % (name, " ".join(KERNEL_FLAGS[name])))
    return "\n".join(lines) + "\n"


_SHIM_CACHE: dict[tuple, bytes] = {}


def shim_binary(platform: str = "linux64") -> bytes:
    """The status shim compiled for `platform` (once per process, source and compiler)."""
    target = SHIM_TARGETS[platform]
    key = (platform, _compiler(target), hashlib.sha256(SHIM_SOURCE.read_bytes()).hexdigest())
    if key not in _SHIM_CACHE:
        with tempfile.TemporaryDirectory(prefix="hopper_shim_") as tmp:
            dest = Path(tmp) / ("fmu_status_shim" + target.suffix)
            compile_shim(dest, platform)
            _SHIM_CACHE[key] = dest.read_bytes()
    return _SHIM_CACHE[key]


def compile_shim(dest: Path, platform: str = "linux64") -> Path:
    """Compile the status shim for `platform` to dest; BuildError with the compiler's output
    if there is no compiler or it fails."""
    return _compile(SHIM_SOURCE, dest, platform, SHIM_TARGETS[platform].flags, "status shim")


def compile_kernel(identifier: str, dest: Path, platform: str = "linux64") -> Path:
    """Compile FMU `identifier`'s kernel (KERNEL_SOURCES) for `platform` to dest; BuildError
    as compile_shim."""
    return _compile(KERNEL_SOURCES[identifier], dest, platform, KERNEL_FLAGS[platform], "%s kernel" % identifier)


def _compile(source: Path, dest: Path, platform: str, all_flags, what: str) -> Path:
    target = SHIM_TARGETS[platform]
    cc = _compiler(target)
    if not cc:
        raise BuildError("no C compiler for the %s %s (set %s, or install %s), %s"
                         % (platform, what, target.compiler_env, target.package, PLAIN_BINARY_HINT))
    flags = [f for f in all_flags if not f.startswith("-l")]
    libs = [f for f in all_flags if f.startswith("-l")]
    cmd = [cc, *flags, "-o", str(dest), str(source), *libs]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:
        raise BuildError("cannot run the C compiler %r for the %s %s: %s; %s"
                         % (cc, platform, what, exc, PLAIN_BINARY_HINT)) from None
    if res.returncode != 0 or not dest.is_file():
        raise BuildError("compiling the %s %s failed (exit %d): %s\n%s%s"
                         % (platform, what, res.returncode, " ".join(cmd), res.stdout, res.stderr))
    return dest


def kernel_binary(identifier: str, platform: str = "linux64") -> bytes:
    """FMU `identifier`'s kernel compiled for `platform` (once per process, source and compiler)."""
    target = SHIM_TARGETS[platform]
    source = KERNEL_SOURCES[identifier]
    key = ("kernel", identifier, platform, _compiler(target), hashlib.sha256(source.read_bytes()).hexdigest())
    if key not in _SHIM_CACHE:
        with tempfile.TemporaryDirectory(prefix="hopper_kernel_") as tmp:
            dest = Path(tmp) / ("%s_kernel%s" % (identifier, target.suffix))
            compile_kernel(identifier, dest, platform)
            _SHIM_CACHE[key] = dest.read_bytes()
    return _SHIM_CACHE[key]


# --- model description ------------------------------------------------------------------
def _slave_class(spec: FmuSpec):
    module = importlib.import_module("%s.%s" % (spec.wing, spec.slave_module))
    return module, getattr(module, spec.slave_class)


def model_description(spec: FmuSpec, plain_binary: bool = False, platforms=None) -> bytes:
    """pythonfmu's modelDescription.xml, completed and with a deterministic guid."""
    module, cls = _slave_class(spec)
    instance = cls(instance_name="build", resources=str(ROOT / spec.wing))
    root = instance.to_xml({"canGetAndSetFMUstate": True, "canSerializeFMUstate": True})
    root.set("guid", guid_of(spec, plain_binary, platforms))
    root.set("modelName", spec.identifier)
    root.set("generationTool", "deformable-hopper build on PythonFMU %s" % pythonfmu.__version__)
    root.attrib.pop("generationDateAndTime", None)
    cs = root.find("CoSimulation")
    cs.set("modelIdentifier", spec.identifier)
    meta = {row[0]: row for row in tuple(module.VARIABLES) + (_shell_message_row(module),)}

    used_units = []
    for sv in root.find("ModelVariables"):
        name = sv.get("name")
        _, causality, vtype, unit, description, bounds = meta[name]
        typed = sv[0]
        if vtype == "Real":
            if not unit:
                raise BuildError("%s.%s: a Real without a unit (\"1\" if dimensionless)" % (spec.identifier, name))
            if unit not in UNITS:
                raise BuildError("%s.%s: unit %r has no definition" % (spec.identifier, name, unit))
            typed.set("unit", unit)
            if unit not in used_units:
                used_units.append(unit)
        if bounds is not None:
            lo, hi = bounds
            if lo is not None:
                typed.set("min", _num(lo))
            if hi is not None:
                typed.set("max", _num(hi))
        if causality == "local":
            sv.set("initial", "exact")
            typed.set("start", "" if vtype == "String" else "0")

    if used_units:
        units = Element("UnitDefinitions")
        for unit in sorted(used_units):
            u = SubElement(units, "Unit", name=unit)
            if UNITS[unit] is not None:
                SubElement(u, "BaseUnit", {k: str(v) for k, v in UNITS[unit].items()})
        root.insert(list(root).index(cs) + 1, units)
    for old in root.findall("DefaultExperiment"):
        root.remove(old)
    root.insert(list(root).index(root.find("ModelVariables")), Element("DefaultExperiment", DEFAULT_EXPERIMENT))

    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs = [i + 1 for i, sv in enumerate(root.find("ModelVariables")) if sv.get("causality") == "output"]
    if outputs:
        out_node = SubElement(structure, "Outputs")
        for index in outputs:
            # co-simulation outputs change only in doStep: no direct feed-through from inputs
            SubElement(out_node, "Unknown", index=str(index), dependencies="")
        init_node = SubElement(structure, "InitialUnknowns")
        for index in outputs:
            SubElement(init_node, "Unknown", index=str(index))
    return parseString(tostring(root, "UTF-8")).toprettyxml(encoding="UTF-8")


def _shell_message_row(module):
    """The `message` variable the shell base adds to every table."""
    return module.shell.MESSAGE


def requirements(spec: FmuSpec) -> dict:
    """The FMU's stated host needs (its slave module's REQUIREMENTS)."""
    module, _ = _slave_class(spec)
    return module.REQUIREMENTS


def documentation(spec: FmuSpec, xml: bytes) -> bytes:
    """documentation/index.html of the FMU."""
    from . import fmu_docs

    return fmu_docs.index_html(xml, fmu_docs.requirements_text(spec.identifier, requirements(spec)),
                               fmu_docs.EXAMPLES[spec.identifier]).encode("utf-8")


KIND_LETTERS = {("parameter", "fixed"): "f", ("parameter", "tunable"): "t", ("input", None): "i",
                ("output", None): "o"}


def variable_table(xml: bytes) -> bytes:
    """resources/fmi_variables.txt, read by the status shim: one line `vr type kind name` per
    variable; type R, I, B or S; kind f (fixed parameter), t (tunable), i (input), o (output) or
    l (anything else, e.g. the local status)."""
    from xml.etree.ElementTree import fromstring

    lines = []
    for sv in fromstring(xml).find("ModelVariables"):
        causality, variability = sv.get("causality", "local"), sv.get("variability", "continuous")
        kind = KIND_LETTERS.get((causality, variability if causality == "parameter" else None), "l")
        lines.append("%s %s %s %s" % (sv.get("valueReference"), sv[0].tag[0], kind, sv.get("name")))
    return ("\n".join(lines) + "\n").encode()


def _num(v) -> str:
    return repr(float(v)) if isinstance(v, float) else str(v)


# --- the archive ------------------------------------------------------------------------
def _binaries(spec: FmuSpec, plain_binary: bool, platforms) -> dict[str, bytes]:
    """binaries/: per platform the status shim as <identifier> beside pythonfmu's library
    (under its own name, which the shim loads), or pythonfmu's library as <identifier>; and
    the FMU's compiled kernel where KERNEL_FLAGS has the platform (not in a plain-binary build,
    which needs no compiler: the Python runs)."""
    libs = {lib.parent.name: lib for lib in _pythonfmu_binaries()}
    entries = {}
    if plain_binary:
        if platforms is not None:
            raise BuildError("platforms: a plain-binary build ships all of pythonfmu's (%s)" % ", ".join(sorted(libs)))
        for platform, lib in libs.items():
            entries["binaries/%s/%s%s" % (platform, spec.identifier, lib.suffix)] = lib.read_bytes()
        return entries
    chosen = shim_platforms(platforms)
    if platforms is None and "win64" not in chosen and "win64" in libs:
        _warn_once("note: no x86_64-w64-mingw32-gcc (Debian's gcc-mingw-w64-x86-64): the FMUs ship no win64 binary")
    for platform in chosen:
        target = SHIM_TARGETS[platform]
        lib = libs[platform]
        if lib.name != target.inner:
            raise BuildError("pythonfmu's %s library is %s; the shim loads %s" % (platform, lib.name, target.inner))
        entries["binaries/%s/%s%s" % (platform, spec.identifier, target.suffix)] = shim_binary(platform)
        entries["binaries/%s/%s" % (platform, target.inner)] = lib.read_bytes()
        if spec.identifier in KERNEL_SOURCES and platform in KERNEL_FLAGS:
            entries["binaries/%s/%s_kernel%s" % (platform, spec.identifier, target.suffix)] = \
                kernel_binary(spec.identifier, platform)
    return entries


_WARNED: set = set()


def _warn_once(message: str) -> None:
    if message not in _WARNED:
        _WARNED.add(message)
        print(message, file=sys.stderr)


def build_fmu(spec: FmuSpec, out_dir: Path = FMU_DIR, plain_binary: bool = False, platforms=None) -> Path:
    """Build one FMU into out_dir; returns its path. BuildError when the shim does not compile
    (with the compiler's message), unless plain_binary asks for pythonfmu's own binaries."""
    out_dir = Path(out_dir)
    binaries = _binaries(spec, plain_binary, platforms)   # first: a compile error leaves no file
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = source_hash(spec, plain_binary, platforms)
    bundle = "%s_k%s" % (spec.wing, digest[:10])
    common = "%s_k%s" % (COMMON, digest[:10])
    entry = entry_module(spec, digest)
    entries: dict[str, bytes] = {"modelDescription.xml": model_description(spec, plain_binary, platforms)}
    entries["resources/fmi_variables.txt"] = variable_table(entries["modelDescription.xml"])
    entries["documentation/index.html"] = documentation(spec, entries["modelDescription.xml"])

    script = (ROOT / spec.wing / (spec.slave_module + ".py")).read_text(encoding="utf-8")
    for marker, name in (('KERNELS = "%s"' % spec.wing, bundle), ('COMMON = "%s"' % COMMON, common)):
        if marker not in script:
            raise BuildError("%s.py must define %s" % (spec.slave_module, marker))
        script = script.replace(marker, marker.split("=")[0] + '= "%s"' % name)
    entries["resources/%s/%s.py" % (bundle, spec.slave_module)] = script.encode()
    entries["resources/%s.py" % entry] = ENTRY.format(identifier=spec.identifier, package=bundle,
                                                      module=spec.slave_module, cls=spec.slave_class).encode()
    entries["resources/slavemodule.txt"] = entry.encode()
    for path in _wing_files(spec):
        if path.stem != spec.slave_module:
            entries["resources/%s/%s" % (bundle, path.name)] = _renamed(path.read_text(encoding="utf-8"),
                                                                        common).encode()
    for path in _common_files():
        entries["resources/%s/%s" % (common, path.name)] = _renamed(path.read_text(encoding="utf-8"), common).encode()
    for path in _pythonfmu_files():
        entries["resources/pythonfmu/%s" % path.name] = path.read_bytes()

    entries.update(bytecode({name: data for name, data in entries.items()
                             if name.endswith(".py") and name.count("/") >= 2}))
    entries.update(binaries)

    target = fmu_path(spec, out_dir)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, entries[name])
    # a temporary file of this writer's own, then an atomic rename (orchestrator.files):
    # concurrent builders (two `hopper run` at once) never write into each other's file, and
    # readers see whole FMUs; the content hash follows the FMU (a reader in between sees a
    # mismatch and builds again: the same bytes)
    data = buffer.getvalue()
    files.write_bytes(target, data)
    files.write_text(hash_path(spec, out_dir), "%s  %s\n" % (hashlib.sha256(data).hexdigest(), target.name))
    return target


PYC_COMPILER = r'''
import base64, json, os, py_compile, sys, tempfile
sources = {name: base64.b64decode(text) for name, text in json.load(sys.stdin).items()}
out = {}
with tempfile.TemporaryDirectory() as tmp:
    for k, (name, source) in enumerate(sorted(sources.items())):
        src, pyc = os.path.join(tmp, "%d.py" % k), os.path.join(tmp, "%d.pyc" % k)
        with open(src, "wb") as f:
            f.write(source)
        py_compile.compile(src, cfile=pyc, dfile=name, doraise=True,
                           invalidation_mode=py_compile.PycInvalidationMode.CHECKED_HASH)
        with open(pyc, "rb") as f:
            out[name] = base64.b64encode(f.read()).decode("ascii")
json.dump(out, sys.stdout)
'''


def bytecode(sources: dict[str, bytes]) -> dict[str, bytes]:
    """The bundled packages' modules compiled for this Python, as the import system caches them
    (`<package>/__pycache__/<module>.<cache tag>.pyc`), so that no process compiles them again
    when it instantiates the FMU: half the time of instantiating the three (0.076 -> 0.037 s),
    paid by every process that loads them: with PYTHONDONTWRITEBYTECODE the import system
    writes no cache of its own, neither into a fresh extraction folder nor into the kept
    unpacked copy (engine.unpacked) the processes share. Checked-hash pycs
    (PEP 552): valid while the source beside them has their hash, whatever the files' times,
    and ignored by another Python (another cache tag). The same sources give the same bytes
    whatever the builder's environment: they are compiled in a subprocess with a fixed hash
    seed (Python 3.10 marshals set constants in hash order), without `site` (3.10 marks a
    string shared when something else holds it) and without the PYTHON* variables
    (PYTHONOPTIMIZE would strip the asserts and docstrings of a pyc that every process loads)."""
    tag = sys.implementation.cache_tag
    if tag is None or not sources:
        return {}
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON") or k == "PYTHONHOME"}
    sent = json.dumps({name: base64.b64encode(source).decode("ascii") for name, source in sources.items()})
    res = subprocess.run([sys.executable, "-S", "-c", PYC_COMPILER], input=sent.encode("ascii"),
                         capture_output=True, env={**env, "PYTHONHASHSEED": "0"})
    if res.returncode != 0:
        raise BuildError("compiling the FMU's Python modules failed: %s" % res.stderr.decode(errors="replace")[-2000:])
    compiled = {name: base64.b64decode(text) for name, text in json.loads(res.stdout).items()}
    out = {}
    for name, pyc in compiled.items():
        folder, module = name.rsplit("/", 1)
        out["%s/__pycache__/%s.%s.pyc" % (folder, module[:-3], tag)] = pyc
    return out


ENTRY = '''"""Entry module of the {identifier} FMU for pythonfmu (resources/slavemodule.txt names it):
the shell class from this build's bundled wing. pythonfmu 0.7 runs this source again at each
fmi2Instantiate and then drops one reference to this module's namespace: the Py_IncRef below
gives it back, and no class is defined here (each run would leak one)."""
import ctypes as _ctypes

from {package}.{module} import {cls}

_ctypes.pythonapi.Py_IncRef(_ctypes.py_object(globals()))
'''


def entry_module(spec: FmuSpec, digest: str | None = None) -> str:
    """The name of the FMU's entry module: the slave script's, unique to this build."""
    return "%s_k%s" % (spec.slave_module, (digest or source_hash(spec))[:10])


def libpython_path() -> str | None:
    """The shared libpython a non-Python host must LD_PRELOAD, if this Python has one."""
    libdir = sysconfig.get_config_var("LIBDIR")
    name = sysconfig.get_config_var("LDLIBRARY")
    if libdir and name:
        path = os.path.join(libdir, name)
        if os.path.exists(path) and (path.endswith(".so") or ".so." in path):
            return path
    return None
