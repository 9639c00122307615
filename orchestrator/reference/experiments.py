"""The paper's impact experiments (Figs. 4 and 5), run on the monolithic reference engine.

Fig. 4: a 1 kg ball dropped from 0.5 m onto k_g = 8e4 (c_a = 0.2, n = 1.5) with fixed lambdas
(lambda_c = 1, lambda_r in {1, 1.5, 2, 3, 4}); one impact each.
Fig. 5: the robot (M = 4, m = 0.1, L = 0.30, k = 12000, b = 0, gamma = 0, no torque) released
at rest with the foot 1 cm above k_g = 1e6 (a = 0.5, beta = 1, eq. 8): many recompressions.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.params import MODE_FIXED, ControllerParams
from controller.xmp import GaitController
from robot_fmu import dynamics as rd
from robot_fmu.params import RobotParams
from terrain_fmu.params import TerrainParams

from .. import files
from .engine import ReferenceEngine, ReferenceResult, stop_after_hops, stop_on
from .plants import BallParams, BallPlant, RobotPlant

FIG4_LAMBDAS = (1.0, 1.5, 2.0, 3.0, 4.0)
FIG4_COLUMNS = ("lambda_r", "v_in", "y_max", "y_e", "v_out", "E_damping", "E_plastic")
FIG5_COLUMNS = ("i", "y_start", "y_max", "y_e", "lambda_c", "lambda_r")
PLOT_STEP = 1e-4
"""Largest solver step in the experiments, s: dense enough samples for smooth force curves."""


@dataclass(frozen=True)
class BallImpact:
    """One Fig. 4 impact: speeds in m/s (magnitudes), depths in m, losses in J."""

    lambda_r: float
    v_in: float
    y_max: float
    y_e: float
    v_out: float
    E_damping: float
    E_plastic: float
    result: ReferenceResult

    def row(self) -> tuple:
        return tuple(getattr(self, c) for c in FIG4_COLUMNS)


def ball_drop(lambda_r: float, *, height: float = 0.5, k_g: float = 8e4, c_a: float = 0.2,
              n: float = 1.5, lambda_c: float = 1.0, ye_rule: int = 0, mass: float = 1.0,
              **solver) -> BallImpact:
    """Drop a ball from `height` (m, bottom of the ball) onto fresh ground; one impact."""
    terrain = TerrainParams(k_g=k_g, c_a=c_a, n=n, ye_rule=ye_rule,
                            lambda_c_fixed=lambda_c, lambda_r_fixed=lambda_r)
    solver.setdefault("max_step", PLOT_STEP)
    engine = ReferenceEngine(BallPlant(BallParams(m=mass)), terrain, **solver)
    r = engine.run([0.0, height, 0.0, 0.0], 10.0, stop=stop_on("end_of_restitution"))
    if r.stopped_by != "end_of_restitution":
        raise RuntimeError("ball drop with lambda_r = %r did not finish its impact (%s)" % (lambda_r, r.stopped_by))
    td = r.events_named("touchdown")[0].t
    k_td = int(np.searchsorted(r.t, td))
    imp = r.impacts[0]
    return BallImpact(lambda_r, -r.z[k_td, 3], imp.y_max, imp.y_e, r.z[-1, 3],
                      r.extra("D_terrain")[-1], r.E_plastic[-1], r)


def fig4(lambdas=FIG4_LAMBDAS, **kw) -> list[BallImpact]:
    return [ball_drop(lr, **kw) for lr in lambdas]


FIG5_ROBOT = RobotParams(M=4.0, m=0.1, L=0.30, k=12000.0, b=0.0)
FIG5_TERRAIN = TerrainParams(k_g=1e6, a=0.5, beta=1.0)


def robot_drop(robot: RobotParams = FIG5_ROBOT, terrain: TerrainParams = FIG5_TERRAIN,
               clearance: float = 0.01, **solver) -> ReferenceResult:
    """Vertical drop of the robot: at rest, leg at free length, gamma = 0, foot `clearance` m
    above the ground, no torque; runs until the apex after the stance (the system as a whole
    has cleared the terrain)."""
    ctrl = GaitController(ControllerParams(mode=MODE_FIXED, gamma_td_fixed=0.0, tau_s_fixed=0.0))
    solver.setdefault("max_step", PLOT_STEP)
    engine = ReferenceEngine(RobotPlant(robot), terrain, ctrl, **solver)
    z0 = rd.apex_state(0.0, robot.L + clearance, 0.0, 0.0, robot)
    return engine.run(z0, 5.0, stop=stop_after_hops(1))


def fig5_rows(result: ReferenceResult) -> list[tuple]:
    return [(r.i, r.y_start, r.y_max, r.y_e, r.lambda_c, r.lambda_r) for r in result.impacts]


def write_csv(path: str, columns, rows) -> None:
    with files.writing(path) as f:
        f.write(",".join(columns) + "\n")
        for row in rows:
            f.write(",".join(_fmt(v) for v in row) + "\n")


def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    return repr(float(v)) if math.isfinite(v) else "nan"
