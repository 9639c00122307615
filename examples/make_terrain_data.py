"""Synthetic measurements for `hopper fit-terrain`, made with the terrain kernel.

examples/terrain_data.csv (contact form): a 1 kg mass dropped from 5 cm four times on one spot
(x = 0) and twice on another (x = 0.05 m) of a viscoplastic ground, sampled at 10 kHz, with
Gaussian noise of 2 N on the force, 10 um on the height and 3 mm/s on the velocity.
examples/terrain_drop.csv (drop-test form): the same mass released from 10 cm, its height only,
bouncing for 0.5 s, sampled at 2 kHz with 10 um of noise.

The true parameters are printed (and are in TRUTH below), so a fit can be checked against them.

    python examples/make_terrain_data.py
    hopper fit-terrain examples/terrain_data.csv --out examples/terrain_fit.toml
"""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from orchestrator.studies import terrain_fit as tf  # noqa: E402
from terrain_fmu.params import TerrainParams  # noqa: E402

TRUTH = TerrainParams(k_g=2e5, c_a=0.25, n=1.5, a=1.0, beta=0.7)
HERE = os.path.dirname(os.path.abspath(__file__))


def main():
    data = tf.synthetic_contact_data(TRUTH, drops=((0.0, 0.05),) * 4 + ((0.05, 0.05),) * 2, mass=1.0, dt=1e-4,
                                     force_noise=2.0, position_noise=1e-5, velocity_noise=3e-3, seed=16)
    # keep the file small: the contacts and a few ms of flight around each
    keep = tf.contact_window(data, margin=0.01)
    data = tf.ContactData(data.path, *(getattr(data, c)[keep] for c in ("t", "foot_x", "foot_y", "foot_vy", "F_g")),
                          has_x=True)
    path = os.path.join(HERE, "terrain_data.csv")
    tf.write_contact_csv(path, data)
    drop = tf.synthetic_drop_data(TRUTH, height=0.1, mass=1.0, t_end=0.5, dt=5e-4, position_noise=1e-5, seed=16)
    drop_path = os.path.join(HERE, "terrain_drop.csv")
    tf.write_drop_csv(drop_path, drop)
    print("wrote %s (%d rows) and %s (%d rows); truth: k_g = %g, c_a = %g, n = %g, a = %g, beta = %g"
          % (path, len(data.t), drop_path, len(drop.t), TRUTH.k_g, TRUTH.c_a, TRUTH.n, TRUTH.a, TRUTH.beta))


if __name__ == "__main__":
    main()
