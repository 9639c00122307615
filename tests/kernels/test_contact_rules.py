"""Tier 1: the contact rules of docs/physics.md that a gait on deformable ground needs.

- A contact starts only when the foot moves into the ground across the surface at its position.
- No bulldozing: a foot below the local surface that did not cross it (it left a crater
  sideways) gets no force until it has risen above the surface.
- The foot is held horizontally only while F_g >= F_stick, and loses its horizontal velocity
  when the hold begins.
"""
import math

import numpy as np
import pytest

from controller.params import MODE_FIXED, ControllerParams
from controller.xmp import GaitController
from orchestrator.reference.engine import ReferenceEngine, stop_after_hops, stop_on
from orchestrator.reference.plants import BallPlant, RobotPlant
from robot_fmu import dynamics as rd
from robot_fmu.dynamics import I
from robot_fmu.params import RobotParams
from terrain_fmu.contact import Terrain
from terrain_fmu.params import TerrainParams


def make_crater(terrain, x=0.0, depth_in=0.004, h=1e-5):
    """Press the foot into fresh ground at x and pull it out; returns the crater depth y_e."""
    t = 0.0
    path = [(0.001 - k * 1e-4, -1.0) for k in range(int((0.001 + depth_in) / 1e-4) + 1)]
    path += [(-depth_in + k * 1e-4, 1.0) for k in range(int((depth_in + 0.001) / 1e-4) + 1)]
    for y, vy in path:
        t += h
        terrain.sample(t, x, y, vy)
    point = terrain.memory.nearest(x)
    assert point is not None and point.y_e > 0
    return point.y_e, t


def test_foot_crossing_the_surface_downward_starts_a_contact():
    terrain = Terrain(TerrainParams(k_g=8e4, a=1.0))
    assert terrain.sample(0.0, 0.0, 0.002, -1.0).F == 0.0
    r = terrain.sample(1e-3, 0.0, -0.001, -1.0)
    assert r.F > 0 and r.in_contact and r.impact_index == 1


def test_foot_starting_below_the_surface_is_not_in_contact():
    terrain = Terrain(TerrainParams(k_g=8e4))
    r = terrain.sample(0.0, 0.0, -0.003, -0.5)
    r = terrain.sample(1e-3, 0.0, -0.0035, -0.5)
    assert r.F == 0.0 and terrain.submerged


def test_no_bulldozing_after_leaving_a_crater_sideways():
    """The foot leaves the crater floor, swings out of the footprint while still below the
    undeformed level: no force there, even moving down, until it rises above the surface."""
    p = TerrainParams(k_g=8e4, a=2.0, footprint=0.01)
    terrain = Terrain(p)
    y_e, t = make_crater(terrain)
    inside = -0.4 * y_e       # above the crater floor, below the undeformed level
    t += 1e-4
    assert terrain.sample(t, 0.0, inside, 0.5).F == 0.0
    for x in np.linspace(0.0, 0.05, 20):      # sideways out of the footprint
        t += 1e-4
        assert terrain.sample(t, x, inside, 0.0).F == 0.0
    for k in range(5):                         # moving down into fresh ground: still nothing
        t += 1e-4
        assert terrain.sample(t, 0.05, inside - 1e-4 * k, -1.0).F == 0.0
    assert terrain.submerged
    t += 1e-4
    terrain.sample(t, 0.05, 0.002, 1.0)        # up above the surface ...
    assert not terrain.submerged
    t += 1e-4
    r = terrain.sample(t, 0.05, -0.001, -1.0)   # ... and down again: a fresh contact
    assert r.F > 0 and r.impact_index == 1 and r.surface_y == 0.0


def test_touchdown_inside_the_footprint_reuses_the_contact_point():
    p = TerrainParams(k_g=8e4, a=1.0, footprint=0.01)
    terrain = Terrain(p)
    y_e, t = make_crater(terrain, x=0.0)
    t += 1e-4
    terrain.sample(t, 0.004, 0.003, 0.0)
    t += 1e-4
    r = terrain.sample(t, 0.004, -y_e - 0.0005, -1.0)
    assert r.F > 0 and r.impact_index == 2 and r.surface_y == pytest.approx(-y_e)
    assert len(terrain.memory) == 1


def test_reference_engine_submerges_a_ball_that_leaves_its_crater_sideways():
    """Event-driven version: a rolling-free ball (never held) lands with forward speed, so it
    leaves the footprint while still in its crater; it must not hit the crater wall."""
    ball = BallPlant()
    terrain = TerrainParams(k_g=8e4, lambda_c_fixed=1.0, lambda_r_fixed=4.0, footprint=0.01)
    engine = ReferenceEngine(ball, terrain)
    r = engine.run([0.0, 0.3, 1.5, 0.0], 2.0, stop=stop_on("emerge"))
    names = [e.name for e in r.events]
    assert names.count("touchdown") == 1
    k_end = names.index("end_of_restitution")
    assert r.stopped_by == "emerge"
    t_end, t_emerge = r.events[k_end].t, r.events[-1].t
    assert t_emerge > t_end
    between = (r.t > t_end) & (r.t < t_emerge)
    assert between.sum() > 3 and np.all(r.F[between] == 0.0)
    assert np.all(-r.z[between, 1] > 0.0)          # below the undeformed level all along
    # the ball then flies on and lands on fresh ground with an ordinary first impact
    r2 = ReferenceEngine(ball, terrain).run([0.0, 0.3, 1.5, 0.0], 2.0,
                                            stop=lambda e, eng: len(eng.impacts) >= 2 and e.name == "max_compression")
    assert r2.impacts[1].i == 1 and r2.impacts[1].y_start == 0.0


def test_robot_foot_is_held_only_while_the_force_exceeds_f_stick():
    p = RobotParams(F_stick=5.0)
    ctrl = GaitController(ControllerParams(mode=MODE_FIXED, gamma_td_fixed=math.radians(6), tau_s_fixed=-0.5))
    engine = ReferenceEngine(RobotPlant(p), TerrainParams(k_g=8e4, a=1.0), ctrl)
    r = engine.run(rd.apex_state(0.0, 0.32, 1.0, 0.0, p), 5.0, stop=stop_after_hops(2))
    holds = r.events_named("hold")
    releases = r.events_named("liftoff")
    assert len(holds) >= 2 and len(releases) >= 2
    for h, rel in zip(holds, releases):
        sel = (r.t > h.t) & (r.t < rel.t)
        assert np.all(r.F[sel] >= p.F_stick - 1e-6)
        assert np.ptp(r.z[sel, I.XF]) == 0.0          # foot does not slide while held
        assert np.all(r.z[sel, I.VXF] == 0.0)
        assert h.info["E_impact"] >= 0.0
    # the touchdown loss is the foot's horizontal kinetic energy just before the hold
    h = holds[0]
    k = int(np.searchsorted(r.t, h.t))           # the sample at the event, before the hold
    assert r.z[k + 1, I.VXF] == 0.0 and r.z[k, I.VXF] != 0.0
    assert h.info["E_impact"] == pytest.approx(0.5 * p.m * r.z[k, I.VXF] ** 2, rel=1e-12)
    # in contact below F_stick the foot is free to slide
    touch = r.events_named("touchdown")[0].t
    sel = (r.t > touch) & (r.t < holds[0].t)
    assert np.all((r.F[sel] > 0) & (r.F[sel] < p.F_stick))
    assert np.all(r.z[sel, I.VXF] != 0.0)
