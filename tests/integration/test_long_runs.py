"""A CI-sized long run (issue 9, part 3): the x-MP with vx_des = 0 on soft ground with permanent
deformation for 60 hops at a coarse step: the energy balance over the whole run closes within
0.5 % of the actuator work, no output is ever NaN or infinite, and the terrain's contact memory
stays within its capacity. benchmarks/long_runs.py runs the 1000-hop versions."""
import math

import pytest

from orchestrator.runs.hops import add_residuals
from orchestrator.runs.monitor import RunMonitor, energy_balance
from orchestrator.runs.spec import parse_scenario
from orchestrator.runs.wiring import run_cosim

HOPS = 60
CAPACITY = 16
TABLE = {"name": "inplace",
         "run": {"step": 5e-4, "t_end": 0.4 * HOPS + 5.0, "max_hops": HOPS, "decimation": 500},
         "robot": {"max_substep": 4e-5, "y0": 0.32, "vx0": 0.0},
         "terrain": {"k_g": 8e4, "a": 1.0, "beta": 1.0, "memory_capacity": CAPACITY},
         "controller": {"mode": 1}, "setpoints": {"h_des": 0.32, "vx_des": 0.0}}


@pytest.fixture(scope="module")
def long_run(tmp_path_factory):
    spec = parse_scenario(TABLE).runs[0]
    monitor = RunMonitor(marks=(HOPS,))
    res = run_cosim(spec, str(tmp_path_factory.mktemp("long")), progress=False, plan=monitor)
    add_residuals(res.hops)
    return res, monitor


def test_it_runs_every_hop_without_a_nan(long_run):
    res, monitor = long_run
    assert res.outcome.reason == "stop", res.outcome.describe()
    assert res.hops[-1]["hop"] == HOPS
    assert monitor.first_nonfinite is None, monitor.first_nonfinite
    assert all(math.isfinite(v) for row in res.samples for v in row)
    assert all(math.isfinite(v) for r in res.hops for v in r.values() if isinstance(v, float))


def test_energy_balance_closes_within_half_a_percent_of_the_actuator_work(long_run):
    res, _ = long_run
    b = energy_balance(res.hops)
    assert b["E_act"] > 1.0, "the actuator fed the hops"
    # the per-hop residuals of hops.csv add up to the whole run's
    assert b["sum_per_hop"] == pytest.approx(b["residual"], rel=1e-6, abs=1e-9)
    assert abs(b["relative"]) < 0.005, b


def test_contact_memory_stays_within_its_capacity(long_run):
    _, monitor = long_run
    assert monitor.capacity == CAPACITY
    assert 1 <= monitor.contact_points_max <= CAPACITY
