import pytest

from .scenario_viz import make_results


@pytest.fixture(scope="session")
def viz_results(tmp_path_factory):
    """A results folder (runs xmp and mp over stiff, then permanently deforming soft ground)."""
    return make_results(tmp_path_factory)
