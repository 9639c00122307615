"""The measured figures quoted in docs/physics.md, reproduced on the monolithic reference engine.

1. What the x-MP's three departures (flight servo loss, apex energy target, apex bias) and the
   touchdown friction term of E_gdis buy: x-MP on uniform soft ground (k_g = 8e4), h_des =
   0.34 m, vx_des = 0.8 m/s, from h0 = 0.32 m, vx0 = 1.0 m/s; mean apex and speed errors over
   hops 26-30, with the controller as shipped, with the three departures switched off, and
   with the friction term left out of E_gdis; and the flight servo's work per gait.
2. The bias of y_min (eq. 18, used by the paper's identification, ident = 1) when the body
   height is seen only at 2 ms samples, as the controller sees it inside a contact in the
   shipped co-simulations: x-MP stances on k_g = 4e5 and 8e4 integrated with a 2e-5 s maximum
   step, each stance's lowest point against the lowest of 2 ms samples at every sampling phase.

    python benchmarks/physics_doc_figures.py [--skip-ymin]

Takes a few minutes (part 2 is most of it).
"""
import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from controller.params import ControllerParams  # noqa: E402
from controller.xmp import GaitController, HoppingController  # noqa: E402
from orchestrator.plants import RobotPlant  # noqa: E402
from orchestrator.reference import ReferenceEngine, stop_after_hops  # noqa: E402
from robot_fmu import dynamics as rd  # noqa: E402
from robot_fmu.params import RobotParams  # noqa: E402
from terrain_fmu.params import TerrainParams  # noqa: E402


class Shipped(HoppingController):
    """The x-MP as shipped, recording the flight servo's work at each touchdown."""

    def on_touchdown(self, t, s, foot_vx_before=None):
        super().on_touchdown(t, s, foot_vx_before)
        self.servo_log = getattr(self, "servo_log", []) + [self.E_servo]


class NoDepartures(HoppingController):
    """The x-MP without its three departures: no servo loss, no flight loss, no apex bias."""

    def on_touchdown(self, t, s, foot_vx_before=None):
        super().on_touchdown(t, s, foot_vx_before)
        self.E_servo = 0.0

    def on_apex(self, t, s):
        GaitController.on_apex(self, t, s)   # flight_loss and apex_bias stay 0


class NoFrictionTerm(HoppingController):
    """The x-MP with E_gdis = |ground work| only (eq. 21 as printed)."""

    def on_liftoff(self, t, s):
        self.foot_vx_td = 0.0
        super().on_liftoff(t, s)


def soft_ground_errors(cls, hops=30, h_des=0.34, vx_des=0.8):
    p = RobotParams()
    ctrl = cls(ControllerParams(mode=1), setpoints=lambda hop, t: (h_des, vx_des))
    engine = ReferenceEngine(RobotPlant(p), TerrainParams(k_g=8e4), ctrl)
    r = engine.run(rd.apex_state(0.0, 0.32, 1.0, 0.0, p), 20.0, stop=stop_after_hops(hops))
    last = r.apexes[-5:]
    return (1e3 * (np.mean([a["y"] for a in last]) - h_des), np.mean([a["vx"] for a in last]) - vx_des, ctrl)


def y_min_bias(k_g, hops=8, sample=2e-3, phases=40):
    p = RobotParams()
    ctrl = HoppingController(ControllerParams(mode=1))
    engine = ReferenceEngine(RobotPlant(p), TerrainParams(k_g=k_g), ctrl, max_step=2e-5)
    r = engine.run(rd.apex_state(0.0, 0.32, 1.0, 0.0, p), 5.0, stop=stop_after_hops(hops))
    td = [e.t for e in r.events if e.name == "controller_touchdown"]
    lo = [e.t for e in r.events if e.name == "controller_liftoff"]
    worst, worst_rel = 0.0, 0.0
    for a, b in zip(td, lo):
        m = (r.t >= a) & (r.t <= b)
        t, y = r.t[m], r.z[m, rd.I.Y]
        for off in np.arange(phases) * sample / phases:
            ys = np.interp(np.arange(a + off, b, sample), t, y)
            if len(ys):
                err = ys.min() - y.min()
                worst = max(worst, err)
                worst_rel = max(worst_rel, 2 * err / (p.L - y.min()))   # b' ~ 1 / (L - y_min)^2
    return len(lo), worst, worst_rel


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--skip-ymin", action="store_true", help="only part 1")
    args = parser.parse_args()
    print("1. x-MP on soft ground (k_g = 8e4), h_des = 0.34 m, vx_des = 0.8 m/s, hops 26-30:")
    for label, cls in (("as shipped", Shipped), ("three departures off", NoDepartures),
                       ("no friction term in E_gdis", NoFrictionTerm)):
        dh, dv, ctrl = soft_ground_errors(cls)
        print("   %-28s apex %+6.2f mm   speed %+.4f m/s" % (label, dh, dv))
        if cls is Shipped:
            print("   %-28s %.4f J per gait (last five)" % ("flight servo work", np.mean(ctrl.servo_log[-5:])))
    if args.skip_ymin:
        return
    print("2. y_min from 2 ms samples against the stance's lowest point (x-MP gaits):")
    for k_g in (4e5, 8e4):
        n, worst, rel = y_min_bias(k_g)
        print("   k_g = %.0e: %d stances, y_min at most %.2e m high, b' (ident = 1) off by at most %.3f %%"
              % (k_g, n, worst, 100 * rel))


if __name__ == "__main__":
    main()
