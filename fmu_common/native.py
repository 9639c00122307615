"""Compiled kernels beside an FMU's binary: where they are for this host, and loading them with
ctypes (standard library). An FMU that has none for the host, or cannot load it, runs its
Python; the kernels compute what the Python computes (see each FMU's ckernel module)."""
from __future__ import annotations

import ctypes
import os
import struct
import sys

SUFFIX = ".dll" if os.name == "nt" else ".so"


def platform_folder() -> str:
    """The FMI 2.0 binaries folder of this host: linux64, win64, darwin64 (32-bit hosts and
    other systems: their own name, for which no FMU here ships a kernel)."""
    if struct.calcsize("P") != 8:
        return sys.platform
    return {"linux": "linux64", "win32": "win64", "darwin": "darwin64"}.get(sys.platform, sys.platform)


def kernel_path(resources, stem: str) -> tuple:
    """(path, None) of the kernel `stem` + SUFFIX in the FMU whose resources folder is
    `resources`, or (None, why not)."""
    if not resources:
        return None, "no resources folder"
    path = os.path.join(os.path.dirname(os.path.abspath(resources)), "binaries", platform_folder(), stem + SUFFIX)
    if not os.path.isfile(path):
        return None, "no compiled kernel for %s in this FMU" % platform_folder()
    return path, None


def load(path, symbol: str, restype, argtypes) -> tuple:
    """(function, None) for `symbol` in the library at `path`, or (None, why not)."""
    try:
        fn = getattr(ctypes.CDLL(os.fspath(path)), symbol)
    except (OSError, AttributeError) as exc:
        return None, "kernel %s cannot be loaded: %s" % (path, exc)
    fn.restype, fn.argtypes = restype, argtypes
    return fn, None
