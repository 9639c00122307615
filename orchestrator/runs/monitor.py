"""Health of long runs: non-finite values, memory, the terrain's contact memory, energy balance.

RunMonitor is an observer (and, through attach, a `plan` of cosim.run_cosim): after every step
it checks every output the master read for NaN or infinity (remembering the first); at every
new hop it reads the terrain's contact-memory size from its FMU state; at the hops in `marks`
it takes the process's peak and current resident memory and the wall time.
"""
from __future__ import annotations

import json
import math
import os
import resource
import time
from dataclasses import dataclass, field


def peak_rss_mib() -> float:
    """Peak resident memory of this process so far, MiB (ru_maxrss is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def current_rss_mib() -> float:
    """Resident memory of this process now, MiB (nan where /proc is missing)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2.0 ** 20
    except (OSError, ValueError, IndexError):
        return math.nan


def energy_balance(rows: list) -> dict:
    """Energy balance of a whole run from its hops rows (cumulative energies at each apex, J):
    the residual of energy_residual from the first row to the last (the sum of the per-hop
    residuals), the net actuator work E_act, and their ratio."""
    first, last = rows[0], rows[-1]
    robot = (last["E_mech"] - first["E_mech"]) + (last["E_damp"] - first["E_damp"]) \
        + (last["E_impact"] - first["E_impact"]) - (last["E_act"] - first["E_act"])
    terrain = (last["E_terrain_damping"] - first["E_terrain_damping"]) \
        + (last["E_terrain_plastic"] - first["E_terrain_plastic"])
    residual = robot + terrain
    work = last["E_act"] - first["E_act"]
    per_hop = sum(r.get("E_residual", 0.0) for r in rows[1:])
    return {"residual": residual, "sum_per_hop": per_hop, "E_act": work,
            "relative": residual / work if work else math.nan,
            "max_hop": max((abs(r.get("E_residual", 0.0)) for r in rows[1:]), default=0.0)}


@dataclass
class Mark:
    hop: int
    step: int
    t: float
    wall: float
    peak_rss: float
    rss: float
    contact_points: int


@dataclass
class RunMonitor:
    marks: tuple = (100, 1000)
    first_nonfinite: tuple | None = None
    contact_points_max: int = 0
    contact_points: int = 0
    capacity: int = 0
    taken: list = field(default_factory=list)

    def attach(self, master, observers, spec):
        observers.append(self)
        return None

    def start(self, master):
        self.wall0 = time.perf_counter()
        self.hop = -1
        self.after_step(master)

    def after_step(self, master):
        if self.first_nonfinite is None:
            for name, vals in master.values.items():
                for var, v in vals.items():
                    if not math.isfinite(v):
                        self.first_nonfinite = (master.step_index, master.t, "%s.%s" % (name, var), v)
        hop = int(master.values["controller"].get("hop", 0))
        if hop != self.hop:
            self.hop = hop
            self._contact_memory(master)
            if hop in self.marks:
                self.taken.append(Mark(hop, master.step_index, master.t, time.perf_counter() - self.wall0,
                                       peak_rss_mib(), current_rss_mib(), self.contact_points))

    def _contact_memory(self, master):
        slave = master.slaves["terrain"]
        handle = slave.get_state()
        try:
            state = json.loads(slave.serialize(handle).decode("utf-8"))
        finally:
            slave.free_state(handle)
        self.capacity = int(state["memory_capacity"])
        self.contact_points = len(json.loads(state["_terrain"])["memory"]["points"])
        self.contact_points_max = max(self.contact_points_max, self.contact_points)

    def finish(self, master, outcome):
        self.wall = time.perf_counter() - self.wall0
