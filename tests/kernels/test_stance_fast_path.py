"""Tier 1: the controller's stance prediction on its hot path (RK4 with the body acceleration
written out, closures over the model's numbers) gives the numbers of the readable definitions
_rk4 / _accel and ground_reaction, bit for bit."""
import math
import random

from controller.stance_model import NominalModel, _rk4, _stepper, ground_reaction


def test_the_written_out_rk4_and_lift_equal_the_definitions_bit_for_bit():
    rng = random.Random(11)
    for _ in range(3000):
        m = NominalModel(rng.uniform(2, 6), 0.3, rng.uniform(5e3, 2e4), rng.uniform(0, 20), 9.81)
        tau = rng.uniform(-10, 10)
        gamma = rng.uniform(-0.4, 0.4)
        l = rng.uniform(0.2, 0.32)
        s = (-l * math.sin(gamma), l * math.cos(gamma), rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(0, 1))
        step, lift = _stepper(tau, m)
        dt = rng.choice([2e-3, 1e-3, rng.uniform(0, 2e-3)])
        assert step(s, dt) == _rk4(s, dt, tau, m)
        assert lift(s) == ground_reaction(s, tau, m)
