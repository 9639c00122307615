"""Fixtures of the integration tier."""
import pytest


SCENARIO = """
name = "viz"
[run]
step = 2e-4
step_stance = 2e-3
step_flight = 1e-2
t_end = 1.6
max_hops = 7
decimation = 5
[robot]
max_substep = 4e-4
max_substep_flight = 5e-4
y0 = 0.32
vx0 = 0.8
[terrain]
beta = 1.0
[[terrain.segment]]
name = "stiff"
x_end = 0.3
k_g = 4e5
a = 0.0
[[terrain.segment]]
name = "soft"
k_g = 8e4
a = 1.0
[setpoints]
h_des = 0.32
vx_des = 0.8
[[runs]]
name = "xmp"
controller = { mode = 1 }
[[runs]]
name = "mp"
controller = { mode = 0 }
"""


def make_results(tmp_path_factory):
    from orchestrator.app import cli
    d = tmp_path_factory.mktemp("viz")
    path = d / "viz.toml"
    path.write_text(SCENARIO)
    out = d / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="session")
def viz_results(tmp_path_factory):
    """A results folder (runs xmp and mp over stiff, then permanently deforming soft ground)."""
    return make_results(tmp_path_factory)
