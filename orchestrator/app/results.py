"""A finished results folder read back for viewing: its runs, their recorded samples, their
hops and the terrain regions they crossed.

A results folder (`hopper run --out DIR`) holds, per run, DIR/<run>.csv (a `time` column, s,
then one column per recorded variable, `component.variable`), DIR/<run>.outcome.txt, and for
a scenario with [[terrain.segment]] tables DIR/<run>.profile.toml; DIR/hops.csv has one row
per apex of every run. Every error here is a ResultsError with a one-line message for the
user (the folder, the run or the variable and what exists instead).
"""
from __future__ import annotations

import math
import os
from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..runs.results import read_hops

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib


class ResultsError(ValueError):
    """A user's mistake about a results folder: the message is the whole explanation."""


@dataclass(frozen=True)
class Region:
    """Ground of one material along x: from x0 to x1 (m, -inf/+inf at the ends), stiffness
    k_g (N/m^n) and a (max lambda = 1 + a, eq. 8); nan where the results do not tell."""

    x0: float
    x1: float
    k_g: float
    a: float

    @property
    def label(self) -> str:
        from .plots import region_label
        return region_label(self.k_g, self.a)


@dataclass
class Run:
    """One run of a results folder: its samples (rows of `header`), its hops.csv rows and
    the regions of ground along x."""

    name: str
    header: list
    data: np.ndarray
    hops: list
    regions: list

    @property
    def t(self) -> np.ndarray:
        return self.data[:, 0]

    def has(self, name: str) -> bool:
        return name in self.header

    def col(self, name: str):
        """The samples of column `name`, or None when the run did not record it."""
        return self.data[:, self.header.index(name)] if name in self.header else None

    def region_index(self, x) -> np.ndarray:
        """Index into self.regions of the ground at x (m, scalar or array)."""
        ends = np.array([r.x1 for r in self.regions[:-1]])
        return np.searchsorted(ends, np.asarray(x, dtype=float), side="right")

    def region_times(self) -> list:
        """[(t0, t1, region index)]: when the body was over each region (robot.x crossing the
        boundaries; a region never reached is left out)."""
        x, t = self.col("robot.x"), self.t
        if x is None or not len(t):
            return [(t[0], t[-1], 0)] if len(t) else []
        idx = self.region_index(x)
        spans = []
        start = 0
        for k in range(1, len(idx) + 1):
            if k == len(idx) or idx[k] != idx[start]:
                end_t = t[k] if k < len(idx) else t[-1]
                spans.append((t[start], end_t, int(idx[start])))
                start = k
        return spans


def _names(folder, hops):
    order = list(dict.fromkeys(r["run"] for r in hops))
    found = sorted(f[:-len(".outcome.txt")] for f in os.listdir(folder) if f.endswith(".outcome.txt"))
    names = [n for n in order if n in found] + [n for n in found if n not in order]
    return [n for n in names if os.path.exists(os.path.join(folder, "%s.csv" % n))]


def run_names(folder: str) -> list:
    """The runs of a results folder, in the order of hops.csv."""
    if not os.path.isdir(folder):
        raise ResultsError("results folder %r: no such directory" % folder)
    hops_path = os.path.join(folder, "hops.csv")
    hops = read_hops(hops_path) if os.path.exists(hops_path) else []
    names = _names(folder, hops)
    if not names:
        raise ResultsError("results folder %r holds no run (no <run>.csv with <run>.outcome.txt); "
                           "write one with `hopper run --out %s`" % (folder, folder))
    return names


def load(folder: str, names=None) -> list:
    """The runs `names` (default: all) of a results folder, as Run objects."""
    available = run_names(folder)
    names = available if not names else list(names)
    for n in names:
        if n not in available:
            raise ResultsError("--run %r: %s has run%s %s" % (n, folder, "s" if len(available) > 1 else "",
                                                            ", ".join(available)))
    hops_path = os.path.join(folder, "hops.csv")
    hops = read_hops(hops_path) if os.path.exists(hops_path) else []
    return [_load_run(folder, n, [r for r in hops if r["run"] == n]) for n in names]


def _load_run(folder, name, hops):
    path = os.path.join(folder, "%s.csv" % name)
    with open(path, encoding="utf-8") as f:
        header = f.readline().strip().split(",")
    if not header or header[0] != "time":
        raise ResultsError("%s: not a run's samples (the first column is %r, not 'time')" % (path, header[0]))
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise ResultsError("%s: unreadable samples (%s)" % (path, exc)) from None
    if data.size == 0:
        data = np.zeros((0, len(header)))
    return Run(name, header, data, hops, regions(folder, name, hops))


def _majority(values):
    values = [v for v in values if math.isfinite(v)]
    return Counter(values).most_common(1)[0][0] if values else math.nan


def regions(folder: str, name: str, hops: list) -> list:
    """The regions of ground of run `name`: from DIR/<name>.profile.toml when the run had one
    (the exact boundaries; a material value the segment leaves out is the one hops.csv reports
    for the hops landed there), otherwise from hops.csv's k_g and a at each touchdown (a
    boundary halfway between the apexes on either side of the change)."""
    rows = [r for r in hops if r["hop"] >= 1] or list(hops)
    path = os.path.join(folder, "%s.profile.toml" % name)
    if os.path.exists(path):
        try:
            with open(path, "rb") as f:
                segments = tomllib.load(f).get("segment", [])
        except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
            segments = []
        if segments:
            out, x0 = [], -math.inf
            for k, seg in enumerate(segments):
                x1 = float(seg.get("x_end", math.inf)) if k < len(segments) - 1 else math.inf
                inside = [r for r in rows if x0 <= r["x"] < x1]
                k_g = float(seg["k_g"]) if "k_g" in seg else _majority([r["k_g"] for r in inside])
                a = float(seg["a"]) if "a" in seg else _majority([r["a"] for r in inside])
                out.append(Region(x0, x1, k_g, a))
                x0 = x1
            return out
    if not rows:
        return [Region(-math.inf, math.inf, math.nan, math.nan)]
    out = []
    for prev, r in zip([None] + rows[:-1], rows):
        if prev is None or (r["k_g"], r["a"]) != (prev["k_g"], prev["a"]):
            if out:
                mid = 0.5 * (prev["x"] + r["x"])
                out[-1] = Region(out[-1].x0, mid, out[-1].k_g, out[-1].a)
            out.append(Region(out[-1].x1 if out else -math.inf, math.inf, r["k_g"], r["a"]))
    return out


def hop_of(run: Run, t) -> np.ndarray:
    """Hop number at time(s) t: the apexes of hops.csv passed so far (0 before the first)."""
    apex_t = np.array([r["t"] for r in run.hops if r["hop"] >= 1])
    return np.searchsorted(apex_t, np.asarray(t, dtype=float), side="right")
