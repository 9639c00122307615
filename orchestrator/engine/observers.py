"""Observers of a co-simulation run: an in-memory recorder with decimation.

An observer has start(master), after_step(master) and finish(master, outcome); the master calls
them in that order (after_step once per completed step, with outputs stamped master.t). One
that keeps data across steps has to_data() (plain JSON-safe data) and load_data(data), which
validates what it takes back (a checkpoint file is not trusted) and replaces start() on resume.
"""
from __future__ import annotations

import numpy as np

from . import interrupt
from . import plaindata as pd


class Recorder:
    """A sample every `decimation` base steps (ticks; with a fixed step, every decimation-th
    step), and the first and last, of `columns` ((slave, var) pairs). `refresh`: read the
    master's unwatched outputs before each sample (False when every column is watched)."""

    def __init__(self, columns, decimation: int = 1, refresh: bool = True):
        self.columns = list(columns)
        self.refresh = refresh
        self.decimation = max(1, int(decimation))
        self.times: list[float] = []
        self.rows: list[list[float]] = []
        self._last_step = -1
        self._last_slot = 0

    @property
    def header(self) -> list[str]:
        return ["time"] + ["%s.%s" % c for c in self.columns]

    @interrupt.protect   # a sample is taken whole: an interrupt waits for it
    def _take(self, master):
        if self.refresh and hasattr(master, "refresh"):
            master.refresh()
        row = [float(master.values[s][v]) for s, v in self.columns]
        self.times.append(master.t)
        self.rows.append(row)
        self._last_step = master.step_index
        self._last_slot = getattr(master, "tick", master.step_index) // self.decimation

    def start(self, master):
        self._take(master)

    def after_step(self, master):
        if getattr(master, "tick", master.step_index) // self.decimation != self._last_slot:
            self._take(master)

    def finish(self, master, outcome):
        if master.step_index != self._last_step and master.values and all(
                v in master.values[s] for s, v in self.columns):
            self._take(master)

    def array(self) -> np.ndarray:
        return np.column_stack([np.array(self.times), np.array(self.rows)]) if self.rows else np.zeros((0, 1))

    def to_data(self) -> dict:
        return {"columns": ["%s.%s" % c for c in self.columns], "decimation": self.decimation,
                "times": list(self.times), "rows": [list(r) for r in self.rows], "last_step": self._last_step,
                "last_slot": self._last_slot}

    def load_data(self, data: dict, where: str = "recorder") -> None:
        pd.table(data, where, keys=("columns", "decimation", "times", "rows", "last_step", "last_slot"))
        if data["columns"] != ["%s.%s" % c for c in self.columns]:
            raise pd.DataError("%s.columns: %s, but this run records %s" % (
                where, ", ".join(map(str, pd.array(data["columns"], where + ".columns"))), self.header[1:]))
        if data["decimation"] != self.decimation:
            raise pd.DataError("%s.decimation = %r: this run records every %d-th step" % (
                where, data["decimation"], self.decimation))
        times = [pd.real(t, "%s.times[%d]" % (where, i)) for i, t in enumerate(pd.array(data["times"], where + ".times"))]
        rows = pd.array(data["rows"], where + ".rows", len(times))
        for i, row in enumerate(rows):
            for j, v in enumerate(pd.array(row, "%s.rows[%d]" % (where, i), len(self.columns))):
                pd.real(v, "%s.rows[%d][%d]" % (where, i, j))
        self.times, self.rows = list(times), [list(r) for r in rows]
        self._last_step = pd.integer(data["last_step"], where + ".last_step", minimum=-1)
        self._last_slot = pd.integer(data["last_slot"], where + ".last_slot", minimum=0)
