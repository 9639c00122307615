"""The shipped scenario and sweep files by name, and the message for a name that is none of
them: `hopper run fig9` says which names exist instead of "no such file"."""
from __future__ import annotations

import os
from pathlib import Path

from .. import paths
from ..runs.spec import ScenarioError
from ..studies.sweep import SweepError


def names(folder: Path) -> list[str]:
    """The names (file stems) of the TOML files in `folder`, sorted."""
    return sorted(p.stem for p in Path(folder).glob("*.toml")) if Path(folder).is_dir() else []


def find(name: str, folder: Path, what: str, error) -> str:
    """The file `name` names: an existing path as given, else `folder/name` or
    `folder/name.toml`. A name that is none of these raises `error` (a ValueError class)
    listing the shipped names."""
    for cand in (name, Path(folder) / name, Path(folder) / (name + ".toml")):
        if os.path.isfile(cand):
            return str(cand)
    shipped = names(folder)
    raise error("no %s %r (no such file); shipped: %s" % (what, name, ", ".join(shipped) or "none"))


def scenario_path(name: str) -> str:
    """A scenario file by path or by shipped name (fig7, scenarios/fig7.toml, ./my.toml)."""
    return find(name, paths.SCENARIOS, "scenario", ScenarioError)


def sweep_path(name: str) -> str:
    """A sweep file by path or by shipped name (stability, sweeps/stability.toml)."""
    return find(name, paths.SWEEPS, "sweep", SweepError)
