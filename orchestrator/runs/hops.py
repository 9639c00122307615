"""The hops table of a run: one row per apex (hops.csv), from a co-simulation observer or
the reference engine, and the per-hop energy residual."""
from __future__ import annotations

import math

from fmu_common import hermite

from ..engine import interrupt
from ..engine import plaindata as pd

HOPS_COLUMNS = ("run", "hop", "t", "x", "apex_height", "apex_vx", "h_des", "vx_des", "gamma_td", "tau_s",
                "k_est", "b_est", "E_gdis", "E_dampgait", "k_g", "a",
                "E_act", "E_damp", "E_impact", "E_terrain_damping", "E_terrain_plastic", "E_mech", "E_residual")
"""hops.csv: the columns of the public interface (docs/fmus.md), then cumulative energies at the apex (J), then the
energy residual of the hop (J, see energy_residual)."""


CONTROLLER_FIELDS = ("gamma_td", "tau_s", "k_est", "b_est", "E_gdis", "E_dampgait")
ENERGY_FIELDS = ("E_act", "E_damp", "E_impact", "E_terrain_damping", "E_terrain_plastic", "E_mech")
READS = {"robot": {"E_act": "Real", "E_damp": "Real", "E_impact": "Real", "E_mech": "Real"},
         "terrain": {"E_damping": "Real", "E_plastic": "Real"},
         "controller": {k: "Real" for k in CONTROLLER_FIELDS}}
"""The outputs besides the watched ones that HopsObserver reads at an apex (it refreshes them)."""


def hop_row(run, hop, t, x, y, vx, setpoints: dict, controller: dict, material, energies: dict) -> dict:
    """One hops.csv row (E_residual is added per run by add_residuals): the apex (t in s; x, y
    in m; vx in m/s), the set points it was planned for, the controller's CONTROLLER_FIELDS,
    the terrain material under the last touchdown, and the cumulative ENERGY_FIELDS (J)."""
    row = {"run": run, "hop": hop, "t": t, "x": x, "apex_height": y, "apex_vx": vx,
           "h_des": setpoints.get("h_des", math.nan), "vx_des": setpoints.get("vx_des", math.nan)}
    row.update({k: controller.get(k, math.nan) for k in CONTROLLER_FIELDS})
    row.update({"k_g": material.k_g, "a": material.a})
    row.update({k: energies.get(k, math.nan) for k in ENERGY_FIELDS})
    return row


def energy_residual(prev: dict, row: dict) -> float:
    """Coupling-error monitor of one hop, J: the change of robot energy plus its losses minus
    the actuator work (= the work the ground did on the foot, by the robot's bookkeeping) plus
    what the terrain absorbed (by its own bookkeeping). Exactly zero for a monolithic solution;
    in co-simulation it measures the energy the coupling created or lost."""
    robot = (row["E_mech"] - prev["E_mech"]) + (row["E_damp"] - prev["E_damp"]) \
        + (row["E_impact"] - prev["E_impact"]) - (row["E_act"] - prev["E_act"])
    terrain = (row["E_terrain_damping"] - prev["E_terrain_damping"]) \
        + (row["E_terrain_plastic"] - prev["E_terrain_plastic"])
    return robot + terrain


def add_residuals(rows: list) -> list:
    for prev, row in zip(rows, rows[1:]):
        row["E_residual"] = energy_residual(prev, row)
    if rows:
        rows[0]["E_residual"] = 0.0
    return rows


def apex_between(before, after, g: float = 9.81):
    """The apex (t, x, y, vx) between two samples (t, x, y, vx, vy) of the body, the first
    rising and the second not: where the cubic Hermite curve through their heights and vertical
    velocities peaks, with x and vx from the Hermite curve through their x and vx there. A
    communication step in flight may be long (the leg's pull makes the body's fall differ from
    g's, so that a step aimed at the ballistic apex can end milliseconds past it); the curves
    see both ends of the step. Without a peak inside (not a sampled flight), the ballistic
    apex from the rising sample, y + vy^2 / (2 g) after vy / g."""
    t0, x0, y0, vx0, vy0 = before
    t1, x1, y1, vx1, vy1 = after
    h = t1 - t0
    u = hermite.first_stationary_point(y0, h * vy0, y1, h * vy1) if h > 0.0 else None
    if u is not None:
        return (t0 + u * h, hermite.value(u, x0, h * vx0, x1, h * vx1), hermite.value(u, y0, h * vy0, y1, h * vy1),
                hermite.slope(u, x0, h * vx0, x1, h * vx1) / h)
    tau = vy0 / g
    return t0 + tau, x0 + vx0 * tau, y0 + vy0 * vy0 / (2 * g), vx0


class HopsObserver:
    """One row per apex of the body in flight (and hop 0 at the start).

    The apex is located between two samples where the body's vy turns from positive to not
    positive during the controller's flight phase, on the cubic Hermite curve between them
    (apex_between). k_g and a are the terrain's values under the foot at the
    last touchdown (from `profile`); h_des and vx_des are the set points in force at the last
    liftoff, where the controller planned this apex.
    """

    def __init__(self, run: str, profile, g: float = 9.81):
        self.run = run
        self.profile = profile
        self.g = g
        self.rows: list[dict] = []
        self.prev = None
        self.prev_phase = 0
        self.touchdown_x = math.nan
        self.planned_for = {}

    @property
    def hops(self) -> int:
        return self.rows[-1]["hop"] if self.rows else 0

    def _row(self, master, hop, t, x, y, vx):
        if hasattr(master, "refresh"):
            master.refresh()
        r, tr = master.values["robot"], master.values["terrain"]
        mat = self.profile.params_at(self.touchdown_x if math.isfinite(self.touchdown_x) else x)
        energies = {"E_act": r.get("E_act", math.nan), "E_damp": r.get("E_damp", math.nan),
                    "E_impact": r.get("E_impact", math.nan), "E_mech": r.get("E_mech", math.nan),
                    "E_terrain_damping": tr.get("E_damping", math.nan),
                    "E_terrain_plastic": tr.get("E_plastic", math.nan)}
        return hop_row(self.run, hop, t, x, y, vx, self.planned_for or master.external.get("controller", {}),
                       master.values["controller"], mat, energies)

    def start(self, master):
        r = master.values["robot"]
        self.rows.append(self._row(master, 0, master.t, r["x"], r["y"], r["vx"]))
        self.prev = (master.t, r["x"], r["y"], r["vx"], r["vy"])

    @interrupt.protect   # a hop row is written whole: an interrupt waits for it
    def after_step(self, master):
        r, c = master.values["robot"], master.values["controller"]
        phase = int(c.get("phase", 0))
        if phase == 1 and self.prev_phase == 0:
            self.touchdown_x = r["foot_x"]
        if phase == 0 and self.prev_phase == 1:
            self.planned_for = dict(master.external.get("controller", {}))
        t0, x0, y0, vx0, vy0 = self.prev
        if phase == 0 and vy0 > 0.0 >= r["vy"] and int(c.get("hop", 0)) >= 1:
            t, x, y, vx = apex_between((t0, x0, y0, vx0, vy0), (master.t, r["x"], r["y"], r["vx"], r["vy"]), self.g)
            self.rows.append(self._row(master, int(c["hop"]), t, x, y, vx))
        self.prev = (master.t, r["x"], r["y"], r["vx"], r["vy"])
        self.prev_phase = phase

    def finish(self, master, outcome):
        pass

    def to_data(self) -> dict:
        return {"rows": [dict(r) for r in self.rows], "prev": None if self.prev is None else list(self.prev),
                "prev_phase": self.prev_phase, "touchdown_x": self.touchdown_x, "planned_for": dict(self.planned_for)}

    def load_data(self, data: dict, where: str = "hops") -> None:
        pd.table(data, where, keys=("rows", "prev", "prev_phase", "touchdown_x", "planned_for"))
        keys = [k for k in HOPS_COLUMNS if k != "E_residual"]   # E_residual is added when written
        rows = []
        for i, row in enumerate(pd.array(data["rows"], where + ".rows")):
            w = "%s.rows[%d]" % (where, i)
            pd.table(row, w, keys=keys)
            if row["run"] != self.run:
                raise pd.DataError("%s.run = %r: this is run %r" % (w, row["run"], self.run))
            pd.integer(row["hop"], w + ".hop", minimum=0)
            for k in keys[2:]:
                pd.real(row[k], "%s.%s" % (w, k))
            rows.append(dict(row))
        prev = data["prev"]
        if prev is not None:
            prev = tuple(pd.real(v, "%s.prev[%d]" % (where, i)) for i, v in enumerate(pd.array(prev, where + ".prev", 5)))
        planned = pd.table(data["planned_for"], where + ".planned_for")
        for k, v in planned.items():
            pd.real(v, "%s.planned_for.%s" % (where, k))
        self.rows, self.prev = rows, prev
        self.prev_phase = pd.integer(data["prev_phase"], where + ".prev_phase")
        self.touchdown_x = pd.real(data["touchdown_x"], where + ".touchdown_x")
        self.planned_for = dict(planned)
