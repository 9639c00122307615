"""Terrain profiles: regions of different material along x, read from a TOML file.

File format (all values SI, the same units as TerrainParams)::

    # Each [[segment]] covers x from the previous segment's x_end (the first from -infinity)
    # up to its own x_end, exclusive. The last segment has no x_end: it extends to +infinity.
    # Keys a segment leaves out take the value of the terrain's own parameters.
    [[segment]]
    name = "stiff"          # optional label, shown in plots and tables
    x_end = 3.0             # m, strictly increasing from segment to segment
    k_g = 4e5               # N/m^n
    a = 0.0

    [[segment]]
    name = "soft"
    k_g = 8e4
    a = 1.0
    beta = 1.0

Allowed keys in a segment: name, x_end, and the material keys k_g, c_a, n, a, beta. The
undeformed surface is y = 0 everywhere; a profile changes material, not geometry.
"""
from __future__ import annotations

import bisect
import math
import os
from dataclasses import dataclass

from fmu_common.checks import finite_number as _finite_number
from fmu_common.host import missing_module

from .params import MATERIAL_KEYS, TerrainParameterError, TerrainParams

SEGMENT_KEYS = ("name", "x_end") + MATERIAL_KEYS
MAX_SEGMENTS = 10_000
MAX_FILE_BYTES = 1_000_000


class ProfileError(TerrainParameterError):
    """A missing or malformed profile file; the message names the file, the key and the value."""


@dataclass(frozen=True)
class Segment:
    """One region: material `params` for x < x_end (m), after the previous segment."""

    name: str
    x_end: float
    params: TerrainParams


@dataclass(frozen=True)
class Profile:
    """Segments along x with strictly increasing x_end; the last one ends at +inf."""

    segments: tuple[Segment, ...]

    def __post_init__(self):
        ends = [s.x_end for s in self.segments]
        if not ends or ends[-1] != math.inf or any(b <= a for a, b in zip(ends, ends[1:])):
            raise ProfileError("profile segments must have increasing x_end, the last +inf: %r" % ends)
        object.__setattr__(self, "_ends", ends)

    def index_at(self, x: float) -> int:
        """Index of the segment holding x (m)."""
        return bisect.bisect_right(self._ends, x)

    def segment_at(self, x: float) -> Segment:
        return self.segments[min(self.index_at(x), len(self.segments) - 1)]

    def params_at(self, x: float) -> TerrainParams:
        """Material under horizontal position x (m)."""
        return self.segment_at(x).params


def uniform(params: TerrainParams, name: str = "uniform") -> Profile:
    """One material everywhere."""
    return Profile((Segment(name, math.inf, params),))


def parse_profile(data: dict, base: TerrainParams, source: str = "profile") -> Profile:
    """Profile from the parsed TOML table `data`; omitted keys come from `base`."""
    if not isinstance(data, dict):
        raise ProfileError("%s: expected a table, got %r" % (source, type(data).__name__))
    unknown = sorted(set(data) - {"segment"})
    if unknown:
        raise ProfileError("%s: unknown key %r (expected [[segment]] tables)" % (source, unknown[0]))
    rows = data.get("segment")
    if not isinstance(rows, list) or not rows:
        raise ProfileError("%s: key 'segment' must be a non-empty array of tables [[segment]]" % source)
    if len(rows) > MAX_SEGMENTS:
        raise ProfileError("%s: %d segments, at most %d allowed" % (source, len(rows), MAX_SEGMENTS))
    segments = []
    for k, row in enumerate(rows):
        where = "%s: segment[%d]" % (source, k)
        if not isinstance(row, dict):
            raise ProfileError("%s: expected a table, got %r" % (where, row))
        bad = sorted(set(row) - set(SEGMENT_KEYS))
        if bad:
            raise ProfileError("%s: unknown key %r (allowed: %s)" % (where, bad[0], ", ".join(SEGMENT_KEYS)))
        last = k == len(rows) - 1
        if last and "x_end" in row:
            raise ProfileError("%s: x_end = %r: the last segment extends to +inf and has no x_end"
                               % (where, row["x_end"]))
        if not last and "x_end" not in row:
            raise ProfileError("%s: key 'x_end' is missing" % where)
        x_end = math.inf if last else _number(row["x_end"], where, "x_end")
        name = row.get("name", "segment %d" % k)
        if not isinstance(name, str):
            raise ProfileError("%s: name = %r: must be a string" % (where, name))
        changes = {key: _number(row[key], where, key) for key in MATERIAL_KEYS if key in row}
        try:
            params = base.replaced(**changes)
        except TerrainParameterError as exc:
            raise ProfileError("%s: %s" % (where, exc)) from None
        segments.append(Segment(name, x_end, params))
    ends = [s.x_end for s in segments]
    for k in range(1, len(ends)):
        if not ends[k] > ends[k - 1]:
            raise ProfileError("%s: segment[%d]: x_end = %r must exceed the previous x_end = %r"
                               % (source, k, ends[k], ends[k - 1]))
    return Profile(tuple(segments))


def load_profile(path: str, base: TerrainParams) -> Profile:
    """Read a profile file (format in the module docstring); errors name the file and key."""
    if not isinstance(path, str) or not path:
        raise ProfileError("terrain parameter profile = %r: must be a file path" % (path,))
    if not os.path.isfile(path):
        raise ProfileError("terrain parameter profile = %r: no such file" % path)
    if os.path.getsize(path) > MAX_FILE_BYTES:
        raise ProfileError("terrain parameter profile = %r: larger than %d bytes" % (path, MAX_FILE_BYTES))
    tomllib = _toml_reader(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ProfileError("terrain parameter profile = %r: malformed TOML: %s" % (path, exc)) from None
    except RecursionError:
        raise ProfileError("terrain parameter profile = %r: malformed TOML: nested too deeply" % path) from None
    except OSError as exc:
        raise ProfileError("terrain parameter profile = %r: cannot be read: %s" % (path, exc)) from None
    return parse_profile(data, base, source=path)


def _toml_reader(path):
    """The TOML reader, imported only when a profile is read: the standard library's tomllib
    (Python 3.11 and newer), else the tomli package; uniform ground needs neither."""
    try:
        import tomllib
        return tomllib
    except ImportError:
        pass
    try:
        import tomli
        return tomli
    except ImportError:
        raise ProfileError("terrain parameter profile = %r: %s" % (
            path, missing_module("terrain", "tomli", "to read a terrain profile on Python < 3.11"))) from None


def _number(value, where, key):
    if not _finite_number(value):
        raise ProfileError("%s: %s = %r: must be a finite number" % (where, key, value))
    return float(value)
