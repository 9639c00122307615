"""Build the three FMUs with pythonfmu, post-process their modelDescription.xml, zip them
reproducibly.

Each FMU bundles its own wing (terrain_fmu/, robot_fmu/, controller/) under a package name
unique to that FMU and that build (`<wing>_k<hash>`), pythonfmu's Python runtime, and as its
binary the status shim (fmu_status_shim.c, compiled here) beside pythonfmu's export library.
The post-processing adds what pythonfmu leaves out: UnitDefinitions and units, min/max,
InitialUnknowns, and output dependencies (none: outputs change only in doStep). The build is a
pure function of its inputs: the same sources give the same bytes, and `guid` is their hash,
so `ensure_built` rebuilds only what is stale.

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

import hashlib
import importlib
import io
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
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
BUILD_FORMAT = "6"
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
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1}, "N/m^1.5": None, "m2/s": {"m": 2, "s": -1},
}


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


def source_hash(spec: FmuSpec) -> str:
    """Hash of everything that goes into the FMU (sources, runtime, shim, build format)."""
    h = hashlib.sha256()
    h.update(("format %s %s %s\n" % (BUILD_FORMAT, spec.identifier, pythonfmu.__version__)).encode())
    for path in _wing_files(spec) + _common_files() + _pythonfmu_files() + _pythonfmu_binaries() + [SHIM_SOURCE, Path(__file__)]:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def guid_of(spec: FmuSpec) -> str:
    return "{%s}" % uuid.UUID(source_hash(spec)[:32])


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


def is_fresh(spec: FmuSpec, out_dir: Path = FMU_DIR) -> bool:
    """The FMU exists, was built from the current sources, and its bytes are the build's."""
    path = fmu_path(spec, out_dir)
    if not path.exists() or content_problem(spec, out_dir) is not None:
        return False
    from .archive import ArchiveError, read_member
    try:
        xml = read_member(path, "modelDescription.xml", max_bytes=10 << 20).decode("utf-8")
    except (ArchiveError, zipfile.BadZipFile, KeyError, UnicodeDecodeError):
        return False
    return ('guid="%s"' % guid_of(spec)) in xml


def ensure_built(out_dir: Path = FMU_DIR, log=print) -> list[Path]:
    """Build the FMUs that are missing or stale; return the paths of all three."""
    paths = []
    for spec in SPECS:
        if not is_fresh(spec, out_dir):
            why = content_problem(spec, out_dir) if fmu_path(spec, out_dir).exists() else None
            log("building %s%s" % (fmu_path(spec, out_dir), ": %s" % why if why and "no build record" not in why else ""))
            build_fmu(spec, out_dir)
        paths.append(fmu_path(spec, out_dir))
    return paths


def build_all(out_dir: Path = FMU_DIR) -> list[Path]:
    return [build_fmu(spec, out_dir) for spec in SPECS]


# --- the shim ---------------------------------------------------------------------------
_SHIM_CACHE: dict[str, bytes | None] = {}


def shim_binary() -> bytes | None:
    """The compiled status shim (compiled once per process and source), or None."""
    key = hashlib.sha256(SHIM_SOURCE.read_bytes()).hexdigest()
    if key not in _SHIM_CACHE:
        with tempfile.TemporaryDirectory(prefix="hopper_shim_") as tmp:
            dest = Path(tmp) / "shim.so"
            _SHIM_CACHE[key] = dest.read_bytes() if compile_shim(dest) else None
    return _SHIM_CACHE[key]


def compile_shim(dest: Path) -> bool:
    """Compile the status shim to dest; False (with a warning) if no C compiler works."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        print("warning: no C compiler found; FMUs use pythonfmu's binary directly (exceptions give fmi2Fatal)",
              file=sys.stderr)
        return False
    cmd = [cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-o", str(dest), str(SHIM_SOURCE), "-ldl"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        print("warning: compiling the status shim failed:\n%s" % res.stderr, file=sys.stderr)
        return False
    return True


# --- model description ------------------------------------------------------------------
def _slave_class(spec: FmuSpec):
    module = importlib.import_module("%s.%s" % (spec.wing, spec.slave_module))
    return module, getattr(module, spec.slave_class)


def model_description(spec: FmuSpec) -> bytes:
    """pythonfmu's modelDescription.xml, completed and with a deterministic guid."""
    module, cls = _slave_class(spec)
    instance = cls(instance_name="build", resources=str(ROOT / spec.wing))
    root = instance.to_xml({"canGetAndSetFMUstate": True, "canSerializeFMUstate": True})
    root.set("guid", guid_of(spec))
    root.set("modelName", spec.identifier)
    root.set("generationTool", "deformable-hopper build on PythonFMU %s" % pythonfmu.__version__)
    root.attrib.pop("generationDateAndTime", None)
    cs = root.find("CoSimulation")
    cs.set("modelIdentifier", spec.identifier)
    meta = {row[0]: row for row in module.VARIABLES}

    used_units = []
    for sv in root.find("ModelVariables"):
        name = sv.get("name")
        _, causality, vtype, unit, description, bounds = meta[name]
        typed = sv[0]
        if vtype == "Real" and unit and unit != "1":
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
            typed.set("start", "0")

    if used_units:
        units = Element("UnitDefinitions")
        for unit in sorted(used_units):
            u = SubElement(units, "Unit", name=unit)
            if UNITS[unit] is not None:
                SubElement(u, "BaseUnit", {k: str(v) for k, v in UNITS[unit].items()})
        root.insert(list(root).index(cs) + 1, units)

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
def build_fmu(spec: FmuSpec, out_dir: Path = FMU_DIR) -> Path:
    """Build one FMU into out_dir; returns its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = source_hash(spec)
    bundle = "%s_k%s" % (spec.wing, digest[:10])
    common = "%s_k%s" % (COMMON, digest[:10])
    entry = entry_module(spec, digest)
    entries: dict[str, bytes] = {"modelDescription.xml": model_description(spec)}
    entries["resources/fmi_variables.txt"] = variable_table(entries["modelDescription.xml"])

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

    src_bin = Path(pythonfmu.__file__).parent / "resources" / "binaries"
    shim = shim_binary()
    for lib in _pythonfmu_binaries():
        platform = lib.parent.relative_to(src_bin).as_posix()
        if platform == "linux64" and shim is not None:
            entries["binaries/linux64/%s.so" % spec.identifier] = shim
            entries["binaries/linux64/libpythonfmu-export.so"] = lib.read_bytes()
        else:
            entries["binaries/%s/%s%s" % (platform, spec.identifier, lib.suffix)] = lib.read_bytes()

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
