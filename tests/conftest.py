"""Shared test configuration: hypothesis draws fresh examples on a developer's machine and a
fixed, reproducible sequence in CI (CI=true), so a CI run fails the same way when re-run."""
import os

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


def ecos_missing() -> str | None:
    """Why the C++ engine ecos cannot run here (None when it can): it needs the PyPI package
    ecospy and Debian's libtbb12 (both installed by .ci/run)."""
    import ctypes
    import importlib.util
    if importlib.util.find_spec("ecospy") is None:
        return "ecospy is not installed (pip install -e '.[test]')"
    try:
        ctypes.CDLL("libtbb.so.12")
    except OSError:
        return "Debian's libtbb12 is missing (apt-get install libtbb12)"
    return None


def require_ecos():
    """Skip a test that needs ecos where it is missing; in CI a missing ecos is a failure."""
    import pytest
    why = ecos_missing()
    if why:
        if os.environ.get("CI"):
            pytest.fail("ecos cannot run in CI: %s; .ci/run installs it" % why)
        pytest.skip(why)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """The three FMUs built once per test session into a temporary folder."""
    from orchestrator.packaging import build
    out = tmp_path_factory.mktemp("fmus")
    build.build_all(out)
    return out
