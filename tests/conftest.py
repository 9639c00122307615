"""Shared test configuration: hypothesis draws fresh examples on a developer's machine and a
fixed, reproducible sequence in CI (CI=true), so a CI run fails the same way when re-run."""
import os
import shutil
import tempfile

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

# the FMUs the tests unpack are kept in a folder of this session's (orchestrator.engine.unpacked),
# not in the user's cache; every process the tests start inherits it
_UNPACKED = tempfile.mkdtemp(prefix="hopper-tests-unpacked-")
os.environ.setdefault("HOPPER_UNPACKED_DIR", _UNPACKED)


def pytest_sessionfinish(session, exitstatus):
    shutil.rmtree(_UNPACKED, ignore_errors=True)


@pytest.fixture
def unpacked_cache(tmp_path, monkeypatch):
    """A kept-copies folder of the test's own (HOPPER_UNPACKED_DIR)."""
    root = tmp_path / "unpacked"
    monkeypatch.setenv("HOPPER_UNPACKED_DIR", str(root))
    return root


@pytest.fixture
def unpack_count(monkeypatch):
    """The archives unpacked (archive.extract calls), in order."""
    from orchestrator.packaging import archive

    calls = []
    real = archive.extract

    def extract(*a, **k):
        calls.append(a[0])
        return real(*a, **k)
    monkeypatch.setattr(archive, "extract", extract)
    return calls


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


def require(why: str | None, what: str):
    """Skip a test whose engine or tool is missing (`why`); in CI a missing one is a failure."""
    import pytest
    if why:
        if os.environ.get("CI"):
            pytest.fail("%s cannot run in CI: %s; .ci/run installs it" % (what, why))
        pytest.skip(why)


def require_libcosim():
    from orchestrator.interop.libcosim import libcosim_missing
    require(libcosim_missing(), "libcosim")


def require_toolbox():
    from orchestrator.interop.container import toolbox_missing
    require(toolbox_missing(), "fmu-manipulation-toolbox")


# --- shared fakes -------------------------------------------------------------------------
class Msg:
    def __init__(self, status, text):
        self.status, self.text = status, text


class MockSlave:
    """A slave with Real variables in a dict; `law(self, t, h)` runs in do_step."""

    def __init__(self, name, variables, law=None, fail_at=None, fail_status=2, message="mock failure"):
        self.name = name
        self.values = dict(variables)
        self.names = list(variables)
        self.law = law
        self.fail_at, self.fail_status, self.message = fail_at, fail_status, message
        self.calls = []
        self.freed = False
        self.messages = []
        self.steps = 0

    def refs(self, names):
        return [self.names.index(n) for n in names]

    def enter_initialization(self, parameters, t0):
        self.calls.append(("initialize", t0))
        self.values.update(parameters)

    def exit_initialization(self):
        self.calls.append(("exit_initialization",))

    def set_real(self, vrs, values):
        self.calls.append(("set", tuple(values)))
        for vr, v in zip(vrs, values):
            self.values[self.names[vr]] = v

    def get_real(self, vrs):
        return [self.values[self.names[vr]] for vr in vrs]

    get_integer = get_boolean = get_real

    def get_values(self, names):
        return {n: self.values[n] for n in names}

    def do_step(self, t, h):
        self.calls.append(("step", t, h))
        if self.fail_at is not None and self.steps == self.fail_at:
            self.messages.append(Msg(self.fail_status, self.message))
            return self.fail_status
        self.steps += 1
        if self.law:
            self.law(self, t, h)
        return 0

    def errors(self):
        return [m for m in self.messages if m.status >= 2]

    def free(self):
        self.freed = True


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """The three FMUs built once per test session into a temporary folder."""
    from orchestrator.packaging import build
    out = tmp_path_factory.mktemp("fmus")
    build.build_all(out)
    return out


# --- a small results folder for the plot and animation tests ------------------------------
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
