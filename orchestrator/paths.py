"""Where things are, in a source checkout and in an installed package alike (a leaf module:
it imports nothing of the project).

- SOURCE_ROOT: the folder holding the wings (terrain_fmu/, robot_fmu/, controller/) and
  fmu_common/, which the build bundles into the FMUs: the repository root in a checkout,
  site-packages once installed.
- SCENARIOS, SWEEPS: the shipped scenario and sweep files (scenarios/, sweeps/ of the
  repository; installed as package data orchestrator/scenarios, orchestrator/sweeps).
- FMU_DIR: where `hopper build` puts the FMUs and `hopper run` looks for them: $HOPPER_FMU_DIR
  if set, else fmus/ of the checkout, else a per-user cache folder
  ($XDG_CACHE_HOME or ~/.cache)/deformable-hopper/fmus for an installed package.
- unpacked_dir(): where unpacked FMUs are kept between runs ($HOPPER_UNPACKED_DIR, "off" for
  none; else deformable-hopper/unpacked in the same per-user cache folder).
"""
from __future__ import annotations

import os
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
SOURCE_ROOT = PACKAGE.parent
CHECKOUT = (SOURCE_ROOT / "pyproject.toml").is_file() and (SOURCE_ROOT / "scenarios").is_dir()
SCENARIOS = SOURCE_ROOT / "scenarios" if CHECKOUT else PACKAGE / "scenarios"
SWEEPS = SOURCE_ROOT / "sweeps" if CHECKOUT else PACKAGE / "sweeps"
SHIM_SOURCE = PACKAGE / "packaging" / "fmu_status_shim.c"


def fmu_dir() -> Path:
    """The default FMU folder (see the module docstring); read when asked, so a test or a user
    can point HOPPER_FMU_DIR elsewhere."""
    if os.environ.get("HOPPER_FMU_DIR"):
        return Path(os.environ["HOPPER_FMU_DIR"])
    if CHECKOUT:
        return SOURCE_ROOT / "fmus"
    return _user_cache() / "fmus"


def unpacked_dir() -> Path | None:
    """Where unpacked FMUs are kept between processes (orchestrator.engine.unpacked):
    $HOPPER_UNPACKED_DIR if set ("off": none, every FMU is unpacked afresh into the temporary
    folder), else ($XDG_CACHE_HOME or ~/.cache)/deformable-hopper/unpacked."""
    chosen = os.environ.get("HOPPER_UNPACKED_DIR")
    if chosen:
        return None if chosen.strip().lower() == "off" else Path(chosen)
    return _user_cache() / "unpacked"


def _user_cache() -> Path:
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "deformable-hopper"
