"""What an FMU needs of the Python interpreter that runs it (its host), checked where it is
needed, with a message that says what is missing from which interpreter.

Our FMUs are pythonfmu FMUs: the host process must hold a Python interpreter (a Python host
such as fmpy has one; a C host must load libpython, e.g. LD_PRELOAD), and that interpreter runs
the FMU's code with its own site-packages. Each FMU states its needs as REQUIREMENTS,
{"python": (major, minor), "modules": {module: what for}}; the shells check them at
instantiation (`host_problem`), and a kernel that needs a module only on one path (the terrain's
TOML reader for a profile on Python 3.10) says so there (`missing_module`). No third-party
module is imported by any FMU at import time, so a missing one is a message, never a failed
import inside the host.
"""
from __future__ import annotations

import importlib.util
import sys

PYTHON = (3, 10)
"""The oldest Python every FMU runs on (pyproject's requires-python)."""


def interpreter() -> str:
    """The interpreter running this code, as messages name it."""
    return "%s (Python %s)" % (sys.executable or "embedded interpreter", sys.version.split()[0])


def has_module(name: str) -> bool:
    """The module can be imported here (found on the path; an import hook that refuses it
    counts as missing)."""
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def missing_module(fmu: str, module: str, why: str) -> str:
    """The message for a module an FMU needs and this interpreter lacks."""
    return "%s.fmu: the Python module %r is missing from the interpreter %s; it is needed %s (pip install %s " \
           "into that interpreter)" % (fmu, module, interpreter(), why, module)


def host_problem(fmu: str, requirements: dict) -> str | None:
    """Why this interpreter cannot run FMU `fmu` (None when it can), from its REQUIREMENTS."""
    need = tuple(requirements.get("python", PYTHON))
    if sys.version_info[:2] < need:
        return "%s.fmu needs Python >= %d.%d; the interpreter %s is older" % ((fmu,) + need + (interpreter(),))
    for module, why in requirements.get("modules", {}).items():
        if not has_module(module):
            return missing_module(fmu, module, why)
    return None
